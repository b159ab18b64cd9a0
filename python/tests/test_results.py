"""The headline numbers are typed values of the Dataset (made in Python;
result.nc keeps its bytes), in run, load and the sweep alike."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import xarray as xr

import shearzone
from shearzone._results import SCALARS

N, SEED = 200, 5


@pytest.fixture(scope="module")
def refraction_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("typed") / "refraction"
    ds = shearzone.run(preset="refraction", realizations=N, seed=SEED, backend="cpu",
                       progress=False, out=out)
    return out, ds


@pytest.fixture(scope="module")
def refraction_memory():
    return shearzone.run(preset="refraction", realizations=N, seed=SEED, backend="cpu", progress=False)


def same(a, b):
    if isinstance(b, float) and math.isnan(b):
        return isinstance(a, float) and math.isnan(a)
    return a == b


def check_headline(ds, s):
    expect = {
        "top_center_cm": s["top_center_cm"],
        "top_center_stderr_cm": s["top_center_stderr_cm"],
        "top_width_cm": s["top_width_cm"],
        "top_width_stderr_cm": s["top_width_stderr_cm"],
        "alpha_deg": s["snell"]["alpha_deg"],
        "beta_deg": s["snell"]["beta_deg"],
        "ratio": s["snell"]["ratio"],
        "ratio_stderr": s["snell"]["ratio_stderr"],
        "crossing": s["crossing"],
        "deflected_fraction": s["deflected_fraction"],
        "deflected_fraction_stderr": s["deflected_fraction_stderr"],
        "continuum_top_cm": s["continuum_top_cm"],
        "continuum_crossing": s["continuum"]["crossing"],
    }
    assert set(expect) == set(SCALARS)
    for name, value in expect.items():
        value = float("nan") if value is None else value
        assert ds[name].ndim == 0, name
        got = ds[name].item()
        assert type(got) is type(value), (name, got, value)
        assert same(got, value), (name, got, value)
        assert ds[name].attrs["long_name"] and ds[name].attrs["description"], name
    assert ds["top_center_cm"].attrs["units"] == "cm"
    assert ds["ratio"].attrs["units"] == "1"
    assert ds.attrs["realizations"] == N and type(ds.attrs["realizations"]) is int
    assert ds.attrs["seed"] == SEED and type(ds.attrs["seed"]) is int
    assert ds.attrs["complete"] is True


def test_run_and_load_give_the_summary_as_typed_values(refraction_folder, refraction_memory):
    out, ds = refraction_folder
    s = json.loads((out / "summary.json").read_text())
    # The refraction preset has every value: the comparison is of numbers.
    assert s["snell"]["ratio"] > 0 and s["crossing"] == "refracted"
    assert s["deflected_fraction"] is not None
    for d in (ds, shearzone.load(out), refraction_memory):
        check_headline(d, s)


def test_result_nc_keeps_its_bytes_and_types(refraction_folder):
    out, _ = refraction_folder
    with xr.open_dataset(out / "result.nc", engine="scipy") as raw:
        assert raw.attrs["complete"] == "true"
        assert raw.attrs["seed"] == str(SEED)
        assert not set(SCALARS) & set(raw.variables)


def test_short_long_names_with_the_detail_in_description(refraction_memory):
    ds = refraction_memory
    for name in list(ds.variables):
        long = ds[name].attrs.get("long_name")
        if long is not None:
            assert len(long) <= 40, (name, long)
    assert ds["y"].attrs["long_name"] == "y"
    assert "[-W/2, W/2]" in ds["y"].attrs["description"]


def test_an_interface_less_scenario_has_nan_and_empty_values():
    ds = shearzone.run(preset="homogeneous", realizations=30, seed=1, backend="cpu", progress=False)
    assert math.isnan(ds["ratio"].item()) and ds["crossing"].item() == ""
    assert ds["top_width_cm"].item() > 0


def test_the_accessor_reads_the_summary(refraction_memory):
    ds = refraction_memory
    s = json.loads(ds.attrs["summary_json"])
    assert ds.shearzone.summary == s
    assert ds.shearzone.continuum == s["continuum"]
    assert ds.shearzone.headline["ratio"] == s["snell"]["ratio"]
    ax = ds.shearzone.plot()
    assert ax.get_xlabel()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "s"
    # A friction sweep: the points' friction ratios differ.
    ds = shearzone.sweep(preset="refraction", param="materials.glass.repose_deg",
                         values=[21.9, 28.0], gravity="off", realizations=60, backend="cpu",
                         progress=False, out=out)
    return out, ds


def test_the_sweep_has_every_csv_column_with_units(swept):
    out, ds = swept
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    columns = set(rows[0]) - {"value", "gravity"}
    names = {"stderr": "ratio_stderr"}
    for col in columns:
        name = names.get(col, col)
        assert name in ds.data_vars, col
        assert ds[name].attrs.get("long_name"), col
        got = ds[name].values.reshape(-1)
        for r, g in zip(rows, got):
            if isinstance(g, str):
                assert g == r[col], col
            elif r[col] == "":
                assert np.isnan(g), col
            else:
                assert g == float(r[col]), col
    fr = ds["friction_ratio"].values.reshape(-1)
    assert fr[0] != fr[1] and np.all(np.isfinite(fr))
    assert ds["top_center_cm"].attrs["units"] == "cm"
