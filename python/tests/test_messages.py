"""One channel for each kind of message: warnings as ShearzoneWarning at the
caller's line (in memory as with out=), information through logging, and
nothing else on stderr."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import warnings

import pytest

import shearzone
from shearzone import NoContinuumWarning, ShearzoneWarning
from shearzone._messages import quiet_headless_vulkan

KW = dict(preset="refraction", realizations=20, seed=1, backend="cpu", progress=False)


def stray(err: str) -> list[str]:
    """stderr lines but the one a driver prints on its own: Mesa's lavapipe
    (CI's software Vulkan) announces itself as non-conformant when the
    `auto` backend enumerates adapters, in the program as in Python."""
    return [line for line in err.splitlines()
            if not line.startswith("WARNING: lavapipe is not a conformant")]


def slipped(**extra):
    """A run with φ = 1.2 (radians written as degrees), and its warnings."""
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        shearzone.run(overrides={"layout.regions.0.phi_deg": 1.2}, **KW, **extra)
    return [x for x in w if issubclass(x.category, ShearzoneWarning)]


def test_a_unit_slip_warns_in_memory_at_the_callers_line():
    w = slipped()
    assert len(w) == 1, [str(x.message) for x in w]
    assert "radians" in str(w[0].message) and "phi_deg" in str(w[0].message)
    assert w[0].filename == __file__


def test_a_unit_slip_warns_once_with_out_too(tmp_path):
    w = slipped(out=tmp_path / "o")
    assert len(w) == 1 and "radians" in str(w[0].message)
    assert w[0].filename == __file__


def test_a_wide_cell_warns():
    with pytest.warns(ShearzoneWarning, match="cell.width_cm") as rec:
        shearzone.run(overrides={"cell.width_cm": 42}, **KW)
    assert all(r.filename == __file__ for r in rec)


def test_no_noise_free_solution_is_a_warning_of_its_own():
    # A second half-plane region: no exact noise-free solution.
    text = shearzone.preset_text("refraction") + (
        '\n[[layout.regions]]\nkind = "half_plane"\nmaterial = "glass"\nphi_deg = 60.0\n'
        'surface_y_cm = 1.0\nside = "above"\n'
    )
    with pytest.warns(NoContinuumWarning, match="noise-free") as rec:
        shearzone.run(text, **{k: v for k, v in KW.items() if k != "preset"})
    assert rec[0].filename == __file__
    # A scenario with a solution does not warn.
    with warnings.catch_warnings():
        warnings.simplefilter("error", ShearzoneWarning)
        shearzone.run(**KW)


def test_information_goes_to_logging_not_stderr(caplog, capfd):
    with caplog.at_level(logging.INFO, logger="shearzone"):
        shearzone.run(preset="homogeneous", realizations=20, backend="auto", progress=False)
    assert any("backend auto" in r.getMessage() for r in caplog.records)
    out, err = capfd.readouterr()
    assert out == "" and stray(err) == [], (out, err)


def test_a_headless_process_prints_nothing(tmp_path):
    # As a notebook kernel started without a session: no XDG_RUNTIME_DIR.
    env = {k: v for k, v in os.environ.items()
           if k not in ("XDG_RUNTIME_DIR", "NODEVICE_SELECT", "MESA_VK_DEVICE_SELECT")}
    code = ("import os, shearzone; "
            "shearzone.run(preset='homogeneous', realizations=20, progress=False); "
            "print(os.environ.get('NODEVICE_SELECT'))")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert stray(r.stderr) == [], r.stderr
    assert r.stdout == "1\n"


def test_the_environment_logic_is_the_programs(tmp_path):
    env = {}
    assert quiet_headless_vulkan(env) and env == {"NODEVICE_SELECT": "1"}
    env = {"XDG_RUNTIME_DIR": str(tmp_path)}
    assert not quiet_headless_vulkan(env) and "NODEVICE_SELECT" not in env
    for bad in ("relative/dir", str(tmp_path / "missing")):
        env = {"XDG_RUNTIME_DIR": bad}
        assert quiet_headless_vulkan(env) and env["NODEVICE_SELECT"] == "1"
    for configured in ("MESA_VK_DEVICE_SELECT", "NODEVICE_SELECT"):
        env = {configured: "x"}
        assert not quiet_headless_vulkan(env) and env == {configured: "x"}


def test_tqdm_without_ipywidgets_is_the_text_bar(monkeypatch):
    # Stand-ins for tqdm's two front ends: which one the reporter takes.
    import types

    from shearzone._progress import TqdmReporter

    std, auto = types.ModuleType("tqdm.std"), types.ModuleType("tqdm.auto")
    std.tqdm, auto.tqdm = type("StdBar", (), {}), type("AutoBar", (), {})
    pkg = types.ModuleType("tqdm")
    pkg.std, pkg.auto = std, auto
    monkeypatch.setitem(sys.modules, "tqdm", pkg)
    monkeypatch.setitem(sys.modules, "tqdm.std", std)
    monkeypatch.setitem(sys.modules, "tqdm.auto", auto)
    monkeypatch.setitem(sys.modules, "ipywidgets", None)  # import fails
    assert TqdmReporter().tqdm is std.tqdm
    monkeypatch.setitem(sys.modules, "ipywidgets", types.ModuleType("ipywidgets"))
    assert TqdmReporter().tqdm is auto.tqdm
