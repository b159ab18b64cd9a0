"""presets(), continuum(), sweep(), plot(): the command line's numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest

import shearzone


def test_presets_are_the_programs(cli):
    p = shearzone.presets()
    # Same names, same order as `shearzone presets` lists them.
    listed = [line.split()[0] for line in cli("presets").splitlines() if line.strip()]
    assert list(p) == listed
    assert {"refraction", "deflection", "homogeneous", "fermat", "lens", "couette"} <= set(p)
    assert all(isinstance(v, str) and v for v in p.values())
    for name in p:
        # The text is the preset: run from it, the scenario is the preset's.
        assert shearzone.scenario_toml(shearzone.preset_text(name)) == shearzone.scenario_toml(preset=name)


@pytest.mark.parametrize("preset", ["refraction", "deflection"])
def test_continuum_is_the_programs_json(preset, cli):
    mine = shearzone.continuum(preset=preset, overrides={"cell.height_cm": 4.0})
    theirs = json.loads(cli("continuum", "--preset", preset, "--set", "cell.height_cm=4.0", "--json"))
    assert mine == theirs


def test_continuum_numbers():
    r = shearzone.continuum(preset="refraction")
    assert r["crossing"] == "refracted" and r["top_cm"] == pytest.approx(0.8633, abs=1e-4)
    d = shearzone.continuum(preset="deflection")
    assert d["deflection_threshold_deg"]["gravity"] == pytest.approx(37.902, abs=1e-3)


SWEEP = dict(preset="refraction", param="noise.delta", values=[0.3, 0.5], gravity="on",
             fixed_geometry=True, realizations=200, backend="cpu", progress=False)


@pytest.fixture(scope="module")
def swept():
    return shearzone.sweep(**SWEEP)


def test_sweep_dataset_shape(swept):
    assert swept.sizes == {"gravity": 1, "value": 2}
    assert list(swept.value.values) == [0.3, 0.5] and bool(swept.gravity[0])
    assert swept.attrs["param"] == "noise.delta"
    assert swept.attrs["friction_ratio"] == pytest.approx(1.6278, abs=1e-4)
    fits = json.loads(swept.attrs["extrapolation_to_zero_delta"])
    assert fits[0]["gravity"] == "on"
    assert np.all(np.isfinite(swept.ratio.values)) and set(swept.crossing.values.ravel()) == {"refracted"}


def test_sweep_is_the_programs_sweep(swept, cli, tmp_path):
    out = tmp_path / "cli"
    cli("sweep", "--preset", "refraction", "--param", "noise.delta", "--values", "0.3,0.5",
        "--gravity", "on", "--fixed-geometry", "--realizations", "200", "--backend", "cpu",
        "--quiet", "--out", str(out))
    theirs = shearzone.load_sweep(out)
    folder = shearzone.sweep(out=tmp_path / "py", **SWEEP)
    for other in (theirs, folder):
        assert other.attrs == swept.attrs
        for name in swept.data_vars:
            np.testing.assert_array_equal(other[name].values, swept[name].values, err_msg=name)


def test_plot_draws_the_map_with_interface_and_path(tmp_path):
    import matplotlib.pyplot as plt

    ds = shearzone.run(preset="refraction", realizations=100, backend="cpu", progress=False)
    ax = shearzone.plot(ds)
    assert ax.get_aspect() == 1.0
    assert ax.get_xlabel() == "y (cm)" and ax.get_ylabel() == "z (cm)"
    labels = [line.get_label() for line in ax.lines]
    assert labels == ["interface", "noise-free path"]
    bar = ax.figure.axes[-1]
    assert "1/cm" in bar.get_ylabel()
    path = ax.lines[1].get_xydata()
    assert path[-1][1] == pytest.approx(4.5) and path[-1][0] == pytest.approx(0.8633, abs=1e-3)
    png = tmp_path / "strain.png"
    ax.figure.savefig(png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    plt.close("all")


def test_plot_re_renders_a_result_folder(tmp_path):
    import matplotlib.pyplot as plt

    out = tmp_path / "h"
    shearzone.run(preset="homogeneous", realizations=50, backend="cpu", progress=False, out=out)
    fig, ax = plt.subplots()
    assert shearzone.plot(out, field="displacement", ax=ax) is ax
    assert [line.get_label() for line in ax.lines] == ["noise-free path"]
    with pytest.raises(shearzone.ScenarioError):
        shearzone.plot(out, field="temperature")
    fig.savefig(tmp_path / "d.png")
    plt.close("all")
