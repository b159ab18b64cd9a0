"""Shared fixtures of the Python package's tests.

Environment (as ``.ci/run`` sets it):
- ``SHEARZONE_BIN``: the ``shearzone`` program to compare with (default:
  ``target/release/shearzone`` of the repository). Tests that need it skip
  when it is missing, unless ``SHEARZONE_REQUIRE_CLI=1``.
- ``SHEARZONE_REQUIRE_GPU=1``: a GPU test fails instead of skipping when no
  adapter can be opened (lavapipe in CI).
"""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

# A process started in the background of a non-interactive shell inherits
# SIGINT ignored, and Python then keeps it ignored: the Ctrl-C tests
# (test_cancel.py) would send SIGINT to nobody and run a 10^7-realization
# ensemble to the end. Restore Python's handler so they test the engine.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def cli():
    """A function running the ``shearzone`` program; returns its stdout."""
    exe = Path(os.environ.get("SHEARZONE_BIN", REPO / "target" / "release" / "shearzone"))
    if not exe.is_file():
        msg = f"the shearzone program is not built at {exe} (cargo build --release)"
        if os.environ.get("SHEARZONE_REQUIRE_CLI") == "1":
            pytest.fail(msg)
        pytest.skip(msg)

    def call(*args: str) -> str:
        r = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"shearzone {' '.join(args)}: exit {r.returncode}\n{r.stderr}"
        return r.stdout

    return call


@pytest.fixture(scope="session")
def require_gpu() -> bool:
    return os.environ.get("SHEARZONE_REQUIRE_GPU") == "1"
