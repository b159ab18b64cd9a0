"""shearzone from Python: shear zones in layered granular materials.

The fluctuating narrow band model, computed by the shearzone engine (Rust,
CPU or GPU) and returned as :class:`xarray.Dataset` objects::

    import shearzone
    ds = shearzone.run(preset="refraction", realizations=2000, seed=7)
    ds["strain"]                    # (z, y) shear strain, 1/cm
    shearzone.plot(ds)              # the strain map with interface and noise-free path

Every function releases the GIL while the engine computes, and Ctrl-C (in a
terminal or a notebook) stops a run after the piece in progress (about half
a second) and raises :class:`KeyboardInterrupt`; a run with ``out=`` has then
written the finished part as a partial result that ``shearzone resume OUT``
continues, exactly like the command line.

Scenarios: ``scenario`` is a TOML text, a path to a TOML file, or a dict of
the same structure; ``preset`` names a built-in one (:func:`presets`); with
neither, the ``refraction`` preset. ``overrides`` takes dotted keys, like
``--set``: a dict ``{"noise.delta": 0.3, "layout.regions.0.phi_deg": 60}`` or
a list of ``"key=value"`` strings (TOML values).

Errors from the engine raise :class:`ShearzoneError`; bad input raises its
subclass :class:`ScenarioError`, which is also a :class:`ValueError` and names
the ``field``, the ``value`` and what is ``allowed``.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from . import _core
from ._errors import ScenarioError, ShearzoneError
from ._progress import make_reporter

__version__ = _core.__version__

__all__ = [
    "ScenarioError",
    "ShearzoneError",
    "continuum",
    "load",
    "load_sweep",
    "plot",
    "preset_text",
    "presets",
    "run",
    "scenario_toml",
    "sweep",
]

#: The parameter a sweep varies unless told otherwise (as ``shearzone sweep``).
DEFAULT_SWEEP_PARAM = "layout.regions.0.phi_deg"


def _bad(field: str, value: Any, allowed: str) -> ScenarioError:
    return ScenarioError(
        f"invalid argument: `{field}` = {value!r}: {allowed}",
        field=field,
        value=repr(value),
        allowed=allowed,
    )


def _jsonable(x: Any) -> Any:
    # numpy scalars and arrays in a scenario dict or in overrides.
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not a TOML value")


def _source(scenario: Any, preset: str | None) -> tuple[str, str, str | None]:
    """``(kind, text, origin)`` for ``_core``."""
    if scenario is not None and preset is not None:
        raise _bad("preset", preset, "either `scenario` or `preset`, not both")
    if scenario is None:
        if preset is not None and not isinstance(preset, str):
            raise _bad("preset", preset, "a preset name (see shearzone.presets())")
        return ("preset", preset or "refraction", None)
    if isinstance(scenario, Mapping):
        try:
            text = json.dumps(scenario, default=_jsonable)
        except (TypeError, ValueError) as e:
            raise _bad("scenario", scenario, f"a dict of TOML values ({e})") from None
        return ("json", text, "scenario dict")
    if isinstance(scenario, os.PathLike) or (
        isinstance(scenario, str) and not _looks_like_toml(scenario)
    ):
        path = Path(scenario)
        try:
            return ("toml", path.read_text(encoding="utf-8"), str(path))
        except OSError as e:
            raise _bad(
                "scenario",
                str(scenario),
                f"TOML text, a dict, or the path of a TOML file ({e.strerror})",
            ) from None
    if isinstance(scenario, str):
        return ("toml", scenario, "scenario text")
    raise _bad("scenario", scenario, "TOML text, a dict, or the path of a TOML file")


def _looks_like_toml(s: str) -> bool:
    # A file name has no newline, `=` or `[`; TOML text of a scenario has.
    return "\n" in s or "=" in s or "[" in s


def _overrides(overrides: Any) -> list[str]:
    if overrides is None:
        return []
    if isinstance(overrides, str):
        return [overrides]
    if isinstance(overrides, Mapping):
        out = []
        for k, v in overrides.items():
            try:
                out.append(f"{k}={json.dumps(v, default=_jsonable)}")
            except (TypeError, ValueError):
                raise _bad(f"overrides[{k!r}]", v, "a TOML value (number, bool, string, list)") from None
        return out
    if isinstance(overrides, Iterable) and all(isinstance(o, str) for o in overrides):
        return list(overrides)
    raise _bad("overrides", overrides, 'a dict {"key": value} or a list of "key=value" strings')


def _count(field: str, v: Any, top: int) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not hasattr(v, "__index__") or not 0 <= int(v) <= top:
        raise _bad(field, v, f"an integer in 0 ... {top}")
    return int(v)


def _out(out: Any) -> str | None:
    return None if out is None else os.fspath(out)


#: Variables that hold integers: NetCDF-3 has no 64-bit integer type, so
#: ``result.nc`` stores them as doubles (exact up to 2**53, which the engine
#: checks); they come back as uint64, the dtype of the ``.npy`` files.
_COUNTS = ("counts", "batch_counts", "batch_realizations", "exit_histogram")


def _open_netcdf(source: Any):
    import numpy as np
    import xarray as xr

    with xr.open_dataset(source, engine="scipy") as ds:
        ds = ds.load()
    for name in _COUNTS:
        if name in ds.data_vars and ds[name].dtype.kind == "f":
            v = ds[name].values
            if np.all(np.isfinite(v)) and np.all(v == np.round(v)) and np.all(v >= 0):
                ds[name] = ds[name].copy(data=v.astype(np.uint64))
    return ds


def presets() -> dict[str, str]:
    """The built-in scenarios: name → one-line description."""
    return dict(_core.presets())


def preset_text(name: str) -> str:
    """A preset's TOML text (a starting point for a scenario of your own)."""
    return _core.preset_text(name)


def scenario_toml(
    scenario: Any = None,
    *,
    preset: str | None = None,
    overrides: Any = None,
    realizations: int | None = None,
    seed: int | None = None,
) -> str:
    """The validated scenario, as the TOML text a run's ``scenario.toml``
    holds. Raises :class:`ScenarioError` naming the field when it is invalid."""
    return _core.scenario_toml(
        _source(scenario, preset),
        _overrides(overrides),
        _count("realizations", realizations, 2**64 - 1),
        _count("seed", seed, 2**64 - 1),
    )


def run(
    scenario: Any = None,
    *,
    preset: str | None = None,
    realizations: int | None = None,
    seed: int | None = None,
    backend: str = "auto",
    overrides: Any = None,
    out: str | os.PathLike | None = None,
    progress: Any = True,
    threads: int = 0,
    adapter: str | None = None,
    force: bool = False,
    checkpoint_every: float | None = 60.0,
):
    """Runs one ensemble and returns it as an :class:`xarray.Dataset`.

    The numbers are the command line's: ``counts`` is byte for byte the
    ``counts.npy`` of ``shearzone run`` with the same scenario and seed, on
    any backend and thread count. ``backend`` is ``"auto"`` (a hardware GPU
    when there is one, else the CPU), ``"cpu"`` or ``"gpu"``; ``threads``
    (0 = all cores) and ``adapter`` (a GPU name substring, ``pci:BUSID`` or
    ``#N``) as on the command line.

    Without ``out`` nothing is written: the ensemble is solved in memory.
    With ``out``, it is ``shearzone run --out OUT`` (every file, a checkpoint
    every ``checkpoint_every`` seconds, ``force`` to replace an earlier
    result) and the Dataset is :func:`load` of that folder.

    ``progress``: True (a tqdm bar when tqdm is installed, else plain lines on
    stderr), False, or a reporter object (see ``shearzone._progress``).

    Ctrl-C stops the run after the piece in progress and raises
    :class:`KeyboardInterrupt`; with ``out``, the finished realizations are in
    ``out`` (``"complete": false``) and ``shearzone resume OUT`` continues.
    """
    source = _source(scenario, preset)
    overrides = _overrides(overrides)
    if not isinstance(backend, str):
        raise _bad("backend", backend, '"auto", "cpu" or "gpu"')
    threads = _count("threads", threads, 1 << 16)
    reporter = make_reporter(progress)
    try:
        nc = _core.run(
            source,
            overrides,
            _count("realizations", realizations, 2**64 - 1),
            _count("seed", seed, 2**64 - 1),
            backend,
            threads,
            adapter,
            _out(out),
            bool(force),
            None if checkpoint_every is None else float(checkpoint_every),
            reporter,
        )
    finally:
        reporter.close()
    if out is not None:
        return load(out)
    return _open_netcdf(io.BytesIO(nc))


def load(directory: str | os.PathLike):
    """The :class:`xarray.Dataset` of a result folder (its ``result.nc``)."""
    path = Path(directory) / "result.nc"
    if not path.is_file():
        raise ScenarioError(
            f"{directory}: no result.nc (not a shearzone result folder?)",
            field="directory",
            value=str(directory),
            allowed="a folder written by shearzone run",
        )
    return _open_netcdf(path)


def continuum(
    scenario: Any = None, *, preset: str | None = None, overrides: Any = None
) -> dict:
    """The exact noise-free solution (``shearzone continuum --json``): a dict
    with ``top_cm``, ``alpha_deg``, ``beta_deg``, ``crossing_cm``, ``cost``,
    ``crossing``, the ``path`` polyline, ``critical_angle_deg`` and
    ``deflection_threshold_deg``."""
    return json.loads(_core.continuum(_source(scenario, preset), _overrides(overrides)))


def _values(values: Any) -> str:
    if isinstance(values, str):
        return values
    try:
        return ",".join(repr(float(v)) for v in values)
    except (TypeError, ValueError):
        raise _bad(
            "values", values, 'a list of numbers, or "A:B:STEP" / "A,B,C" as on the command line'
        ) from None


def sweep(
    scenario: Any = None,
    *,
    values: Any,
    param: str = DEFAULT_SWEEP_PARAM,
    preset: str | None = None,
    gravity: str = "both",
    fixed_geometry: bool = False,
    realizations: int | None = None,
    backend: str = "auto",
    overrides: Any = None,
    out: str | os.PathLike | None = None,
    progress: Any = True,
    threads: int = 0,
    adapter: str | None = None,
    force: bool = False,
):
    """One ensemble per value of ``param`` (and per pressure law), as
    ``shearzone sweep``: an :class:`xarray.Dataset` with dimensions
    ``gravity`` (True: hydrostatic, False: uniform pressure, in the order
    run) and ``value``, holding every column of ``sweep.csv`` (``ratio``,
    ``ratio_stderr``, ``alpha_deg``, ``beta_deg``, ``top_center_cm``,
    ``top_center_stderr_cm``, ``top_width_cm``, ``top_width_stderr_cm``, ``crossing``,
    ``deflected_fraction``, ``deflected_fraction_stderr``,
    ``continuum_top_cm``, ``continuum_crossing``, ``surface_y_cm``,
    ``width_cm``; NaN or "" where a point has none). ``values``: numbers, or
    the command line's ``"A:B:STEP"``. ``realizations`` per point. With
    ``out`` the sweep folder is written too (and resumes point by point).
    """
    if not isinstance(backend, str):
        raise _bad("backend", backend, '"auto", "cpu" or "gpu"')
    if not isinstance(gravity, str):
        raise _bad("gravity", gravity, '"on", "off" or "both"')
    source = _source(scenario, preset)
    reporter = make_reporter(progress)
    try:
        text = _core.sweep(
            source,
            _overrides(overrides),
            _count("realizations", realizations, 2**64 - 1),
            str(param),
            _values(values),
            gravity,
            bool(fixed_geometry),
            backend,
            _count("threads", threads, 1 << 16),
            adapter,
            _out(out),
            bool(force),
            reporter,
        )
    finally:
        reporter.close()
    if out is not None:
        return load_sweep(out)
    return _sweep_dataset(json.loads(text))


def load_sweep(directory: str | os.PathLike):
    """The :class:`xarray.Dataset` of a sweep folder (its ``sweep.json``), as
    :func:`sweep` returns it."""
    path = Path(directory) / "sweep.json"
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError(
            f"{path}: {e.strerror} (not a shearzone sweep folder?)",
            field="directory",
            value=str(directory),
            allowed="a folder written by shearzone sweep",
        ) from None
    return _sweep_dataset(json.loads(text))


_SWEEP_FLOATS = (
    "ratio",
    "ratio_stderr",
    "alpha_deg",
    "beta_deg",
    "top_center_cm",
    "top_center_stderr_cm",
    "top_width_cm",
    "top_width_stderr_cm",
    "deflected_fraction",
    "deflected_fraction_stderr",
    "continuum_top_cm",
    "surface_y_cm",
    "width_cm",
)
_SWEEP_STRINGS = ("crossing", "continuum_crossing")


def _sweep_dataset(j: dict):
    import numpy as np
    import xarray as xr

    rows = j["rows"]
    laws = list(dict.fromkeys(r["gravity"] for r in rows))
    nv = len(rows) // max(len(laws), 1)
    values = [r["value"] for r in rows[:nv]]

    def grid(key, fill, dtype):
        # .get: a sweep.json of an older version lacks the newer columns.
        a = np.array([fill if r.get(key) is None else r[key] for r in rows], dtype=dtype)
        return a.reshape(len(laws), nv)

    data = {k: (("gravity", "value"), grid(k, np.nan, float)) for k in _SWEEP_FLOATS}
    data.update({k: (("gravity", "value"), grid(k, "", object)) for k in _SWEEP_STRINGS})
    attrs = {"param": j["param"]}
    if j.get("friction_ratio") is not None:
        attrs["friction_ratio"] = j["friction_ratio"]
    if "extrapolation_to_zero_delta" in j:
        attrs["extrapolation_to_zero_delta"] = json.dumps(j["extrapolation_to_zero_delta"])
    ds = xr.Dataset(
        data,
        coords={
            "gravity": ("gravity", np.array(laws, dtype=bool)),
            "value": ("value", np.array(values, dtype=float), {"long_name": j["param"]}),
        },
        attrs=attrs,
    )
    return ds


def plot(data, field: str = "strain", ax=None, **kwargs):
    """Draws a result (a Dataset of :func:`run` / :func:`load`, or a result
    folder) with matplotlib; see :func:`shearzone.plotting.plot`."""
    from .plotting import plot as _plot

    return _plot(data, field=field, ax=ax, **kwargs)
