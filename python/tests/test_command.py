"""The package's ``shearzone`` command is the program itself: for the same
arguments it prints, writes and exits exactly as the binary does."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _script() -> Path:
    # pip puts console scripts beside the interpreter of the environment.
    exe = Path(sys.executable).parent / "shearzone"
    if not exe.is_file():
        found = shutil.which("shearzone")
        assert found, "the package installs no `shearzone` command"
        exe = Path(found)
    return exe


def _binary() -> Path:
    exe = Path(os.environ.get("SHEARZONE_BIN", REPO / "target" / "release" / "shearzone"))
    if not exe.is_file():
        if os.environ.get("SHEARZONE_REQUIRE_CLI") == "1":
            pytest.fail(f"the shearzone program is not built at {exe}")
        pytest.skip(f"the shearzone program is not built at {exe}")
    return exe


def _both(*args: str, cwd: Path | None = None):
    run = lambda exe: subprocess.run(  # noqa: E731
        [str(exe), *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )
    return run(_script()), run(_binary())


@pytest.mark.parametrize(
    "args",
    [
        ("--version",),
        ("--help",),
        ("presets", "--json"),
        ("continuum", "--preset", "refraction", "--json"),
        ("run", "--help"),
    ],
)
def test_the_command_prints_what_the_binary_prints(args):
    script, binary = _both(*args)
    assert script.returncode == binary.returncode == 0, script.stderr
    assert script.stdout == binary.stdout
    assert script.stdout.strip()


def test_bad_input_gets_the_same_error_and_exit_code():
    script, binary = _both(
        "run", "--preset", "refraction", "--set", "noise.delta=-1", "--out", "/nonexistent/x"
    )
    assert script.returncode == binary.returncode == 2
    assert script.stderr == binary.stderr
    assert "noise.delta" in script.stderr


def test_a_run_writes_the_same_result(tmp_path):
    args = ["run", "--preset", "homogeneous", "--set", "ensemble.realizations=40", "--set",
            "ensemble.batches=2", "--backend", "cpu", "--threads", "1", "--json"]
    a, b = tmp_path / "script", tmp_path / "binary"
    s = subprocess.run([str(_script()), *args, "--out", str(a)], capture_output=True, text=True, timeout=300)
    r = subprocess.run([str(_binary()), *args, "--out", str(b)], capture_output=True, text=True, timeout=300)
    assert s.returncode == r.returncode == 0, s.stderr
    # The integers are the result: byte for byte.
    assert (a / "ensemble.bin").read_bytes() == (b / "ensemble.bin").read_bytes()
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    printed = json.loads(s.stdout), json.loads(r.stdout)
    assert printed[0]["out"] == str(a) and printed[1]["out"] == str(b)
    # Execution facts differ from run to run of the same binary; nothing else
    # (and the folder, which differs by construction).
    for d in (sa, sb, *printed):
        for fact in ("elapsed_s", "realizations_per_s", "backend_info", "out"):
            d.pop(fact, None)
    assert sa == sb
    assert printed[0] == printed[1] == sa
