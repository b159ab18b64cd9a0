"""Bad input raises ScenarioError (a ValueError) naming the field, the value
and what is allowed; nothing is computed or written."""

from __future__ import annotations

import pytest

import shearzone
from shearzone import ScenarioError, ShearzoneError


def test_a_bad_field_is_named_with_its_value_and_what_is_allowed(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ScenarioError) as e:
        shearzone.run(preset="refraction", overrides={"noise.delta": 1.5}, out=out, progress=False)
    err = e.value
    assert isinstance(err, ValueError) and isinstance(err, ShearzoneError)
    assert (err.field, err.value) == ("noise.delta", "1.5")
    assert "(0, 1)" in err.allowed
    assert "noise.delta" in str(err) and "1.5" in str(err)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(preset="nope"), "preset"),
        (dict(backend="tpu"), "backend"),
        (dict(realizations=-1), "realizations"),
        (dict(realizations=0), "realizations"),
        (dict(seed=2**63), "seed"),
        (dict(seed="one"), "seed"),
        (dict(scenario="no/such/file.toml"), "scenario"),
        (dict(scenario="name = 'x'", preset="refraction"), "preset"),
        (dict(overrides={"ensemble.batches": 0}), "ensemble.batches"),
        (dict(overrides=42), "overrides"),
        (dict(threads=10**6), "threads"),
        (dict(progress="yes"), "progress"),
    ],
)
def test_each_bad_argument_names_its_field(kwargs, field):
    kwargs.setdefault("progress", False)
    with pytest.raises(ScenarioError) as e:
        shearzone.run(realizations=kwargs.pop("realizations", 10), **kwargs)
    assert e.value.field == field, str(e.value)
    assert e.value.allowed


def test_an_unknown_key_or_a_bad_name_is_a_parse_error_naming_it():
    with pytest.raises(ScenarioError, match="frobnicate"):
        shearzone.run(
            shearzone.preset_text("homogeneous") + "\nfrobnicate = 1\n", realizations=10, progress=False
        )
    with pytest.raises(ScenarioError, match="lattice.kind") as e:
        shearzone.run(overrides={"lattice.kind": "hexagonal"}, realizations=10, progress=False)
    assert "square8" in str(e.value)


def test_a_foreign_non_empty_folder_is_never_replaced(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("keep me")
    for force in (False, True):
        with pytest.raises(ScenarioError):
            shearzone.run(preset="homogeneous", realizations=10, out=out, force=force, progress=False)
    assert (out / "thesis.tex").read_text() == "keep me"


def test_continuum_and_sweep_errors_are_scenario_errors():
    with pytest.raises(ScenarioError) as e:
        shearzone.continuum(preset="refraction", overrides={"cell.width_cm": -1})
    assert e.value.field == "cell.width_cm"
    with pytest.raises(ScenarioError) as e:
        shearzone.sweep(preset="refraction", values="70:40:10", progress=False)
    assert e.value.field == "values"
    assert "--values" not in str(e.value) and "`values`" in str(e.value)
    with pytest.raises(ScenarioError) as e:
        shearzone.sweep(preset="refraction", values=[50], gravity="sometimes", progress=False)
    assert e.value.field == "gravity"


def test_load_of_a_folder_that_is_no_result():
    with pytest.raises(ScenarioError, match="result.nc"):
        shearzone.load("/")


def test_unknown_keys_name_the_field_with_a_suggestion():
    with pytest.raises(ScenarioError) as e:
        shearzone.run(shearzone.preset_text("homogeneous") + "\nfrobnicate = 1\n",
                      realizations=10, progress=False)
    assert e.value.field.endswith("frobnicate"), e.value.field
    with pytest.raises(ScenarioError) as e:
        shearzone.run(overrides={"noise.delt": 0.3}, realizations=10, progress=False)
    assert e.value.field is not None and "delt" in e.value.field, str(e.value)
    assert "did you mean `delta`" in str(e.value)


def test_an_override_out_of_range_names_the_key():
    with pytest.raises(ScenarioError) as e:
        shearzone.run(overrides={"layout.regions.3.phi_deg": 50}, realizations=10, progress=False)
    assert e.value.field is not None and "layout.regions.3" in e.value.field, str(e.value)
    assert "--set" not in str(e.value)


def test_numbers_as_typed_and_the_real_ranges():
    with pytest.raises(ScenarioError) as e:
        shearzone.run(seed=2**63, progress=False)
    assert "9223372036854775808" in str(e.value) and "e18" not in str(e.value)
    assert "2**63 - 1" in e.value.allowed
    with pytest.raises(ScenarioError) as e:
        shearzone.run(realizations=-5, progress=False)
    assert "from 1" in e.value.allowed


def test_an_existing_result_says_force_true(tmp_path):
    out = tmp_path / "r"
    shearzone.run(preset="homogeneous", realizations=10, out=out, backend="cpu", progress=False)
    with pytest.raises(ScenarioError) as e:
        shearzone.run(preset="homogeneous", realizations=10, out=out, backend="cpu",
                      progress=False)
    assert "force=True" in str(e.value) and "--force" not in str(e.value)
    assert e.value.field == "out" and e.value.value == str(out)


def test_no_gpu_is_a_backend_unavailable_error():
    with pytest.raises(shearzone.BackendUnavailableError) as e:
        shearzone.run(preset="homogeneous", realizations=10, backend="gpu",
                      adapter="no such adapter 7f3a", progress=False)
    assert isinstance(e.value, ShearzoneError) and not isinstance(e.value, ScenarioError)
