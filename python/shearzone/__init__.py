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
the ``field``, the ``value`` and what is ``allowed``; a backend that cannot be
opened (no GPU) raises :class:`BackendUnavailableError`.

Warnings (a likely unit slip, a missing noise-free solution) are
:class:`ShearzoneWarning` warnings at your line; information (the backend
chosen) goes to the ``logging`` logger ``"shearzone"``.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ._messages import Channel, quiet_headless_vulkan

# Before the engine is loaded and starts any thread: as the program does.
quiet_headless_vulkan()

from . import _core  # noqa: E402
from ._errors import (  # noqa: E402
    BackendUnavailableError,
    NoContinuumWarning,
    OutOfMemoryError,
    ScenarioError,
    ShearzoneError,
    ShearzoneWarning,
)
from ._progress import make_reporter  # noqa: E402
from ._results import Accessor, typed  # noqa: E402, F401

__version__ = _core.__version__

__all__ = [
    "BackendUnavailableError",
    "NoContinuumWarning",
    "OutOfMemoryError",
    "ScenarioError",
    "ShearzoneError",
    "ShearzoneWarning",
    "analyse",
    "calibrate",
    "continuum",
    "load",
    "load_sweep",
    "merge",
    "plot",
    "preset_text",
    "presets",
    "resume",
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


def _count(field: str, v: Any, top: int, bottom: int = 0, what: str = "") -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not hasattr(v, "__index__") or not bottom <= int(v) <= top:
        top_s = {2**64 - 1: "2**64 - 1", 2**63 - 1: "2**63 - 1"}.get(top, str(top))
        raise _bad(field, v, f"an integer from {bottom} to {top_s}{what}")
    return int(v.__index__())


def _realizations(v: Any) -> int | None:
    return _count("realizations", v, 2**64 - 1, 1)


def _seed(v: Any) -> int | None:
    return _count("seed", v, 2**63 - 1)


def _threads(v: Any) -> int:
    return _count("threads", v, 1 << 16, 0, " (0: all cores)")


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
    return typed(ds)


@contextlib.contextmanager
def _call(progress: Any, *, sigterm: bool):
    """One library call's message channel (progress, warnings, logging) and,
    with ``sigterm``, SIGTERM (what Slurm sends) handled like Ctrl-C for the
    call: the run stops after the piece in progress and writes its partial
    result. The previous handler is restored afterwards."""
    channel = Channel(make_reporter(progress))
    installed, previous = False, None
    main = threading.current_thread() is threading.main_thread()
    if sigterm and main and hasattr(signal, "SIGTERM"):

        def on_sigterm(signum, frame):
            raise KeyboardInterrupt("shearzone: SIGTERM")

        # None: a handler set from C, which Python cannot set back (SIG_DFL).
        previous = signal.signal(signal.SIGTERM, on_sigterm)
        installed = True
    try:
        yield channel
    finally:
        try:
            channel.close()
        finally:
            if installed:
                signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def _announce(channel: Channel, source, overrides, realizations=None, seed=None) -> None:
    """What the program announces before a run of this scenario."""
    for kind, message in _core.scenario_notices(source, overrides, realizations, seed):
        channel.announce(kind, message)


def _with_partial(e: BaseException, out: Any, sweep: bool = False) -> None:
    """Attaches the finished part of a stopped run to its exception as
    ``e.partial`` (a Dataset, or None when nothing was finished)."""
    nc = getattr(e, "partial_nc", None)
    partial = None
    try:
        if nc is not None:
            partial = _open_netcdf(io.BytesIO(nc))
        elif out is not None and getattr(e, "out", None) is not None and not sweep:
            partial = load(out)
    except (OSError, ScenarioError):
        partial = None
    e.partial = partial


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
        _realizations(realizations),
        _seed(seed),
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
    range: tuple[int, int] | None = None,  # noqa: A002 (the command line's --range)
    shard: tuple[int, int] | None = None,
):
    """Runs one ensemble and returns it as an :class:`xarray.Dataset`.

    The numbers are the command line's: ``counts`` is byte for byte the
    ``counts.npy`` of ``shearzone run`` with the same scenario and seed, on
    any backend and thread count. ``backend`` is ``"auto"`` (a hardware GPU
    when there is one, else the CPU), ``"cpu"`` or ``"gpu"``; ``threads``
    (0 = all cores) and ``adapter`` (a GPU name substring, ``pci:BUSID`` or
    ``#N``) as on the command line.

    The headline numbers are scalar variables (``ds["top_center_cm"]``,
    ``top_width_cm``, ``ratio``, ``crossing``... with their ``*_stderr``);
    ``ds.attrs`` has ``realizations`` and ``seed`` (int) and ``complete``
    (bool); ``ds.shearzone.summary`` is the whole ``summary.json``.

    Without ``out`` nothing is written: the ensemble is solved in memory.
    With ``out``, it is ``shearzone run --out OUT`` (every file, a checkpoint
    every ``checkpoint_every`` seconds, ``force=True`` to replace an earlier
    result) and the Dataset is :func:`load` of that folder. ``range=(a, b)``
    computes only realizations ``[a, b)`` and ``shard=(i, k)`` the i-th of k
    parts (0-based), into ``out``, for :func:`merge`.

    ``progress``: True (a tqdm bar when tqdm is installed, else plain lines on
    stderr), False, or a reporter object (see ``shearzone._progress``).

    Ctrl-C stops the run after the piece in progress and raises
    :class:`KeyboardInterrupt` whose ``partial`` attribute is the Dataset of
    the realizations finished (``attrs["complete"]`` False), or None; with
    ``out`` they are also in ``out`` and :func:`resume` continues. With
    ``out``, SIGTERM (what Slurm sends before it kills a job) does the same
    during the call.
    """
    source = _source(scenario, preset)
    overrides = _overrides(overrides)
    if not isinstance(backend, str):
        raise _bad("backend", backend, '"auto", "cpu" or "gpu"')
    threads = _threads(threads)
    realizations = _realizations(realizations)
    seed = _seed(seed)
    if range is not None and shard is not None:
        raise _bad("shard", shard, "either range= or shard=, not both")
    part, is_shard = None, False
    for name, v in (("range", range), ("shard", shard)):
        if v is None:
            continue
        ok = (
            isinstance(v, (tuple, list))
            and len(v) == 2
            and all(hasattr(x, "__index__") and not isinstance(x, bool) for x in v)
            and all(0 <= int(x) < 2**64 for x in v)
        )
        if not ok:
            raise _bad(name, v, "a pair of integers (a, b)" if name == "range" else "(i, k)")
        part, is_shard = (int(v[0]), int(v[1])), name == "shard"
    if part is not None and out is None:
        raise _bad("range" if not is_shard else "shard", range or shard,
                   "a part of the ensemble only with out= (a folder for merge)")
    with _call(progress, sigterm=out is not None) as channel:
        _announce(channel, source, overrides, realizations, seed)
        try:
            nc = _core.run(
                source,
                overrides,
                realizations,
                seed,
                backend,
                threads,
                adapter,
                _out(out),
                bool(force),
                None if checkpoint_every is None else float(checkpoint_every),
                channel,
                part,
                is_shard,
            )
        except (KeyboardInterrupt, ShearzoneError) as e:
            _with_partial(e, out)
            raise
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
    overrides = _overrides(overrides)
    realizations = _realizations(realizations)
    threads = _threads(threads)
    with _call(progress, sigterm=out is not None) as channel:
        _announce(channel, source, overrides, realizations)
        text = _core.sweep(
            source,
            overrides,
            realizations,
            str(param),
            _values(values),
            gravity,
            bool(fixed_geometry),
            backend,
            threads,
            adapter,
            _out(out),
            bool(force),
            channel,
        )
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
    "friction_ratio",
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

    from ._results import var_attrs

    dims = ("gravity", "value")
    data = {k: (dims, grid(k, np.nan, float), var_attrs(k)) for k in _SWEEP_FLOATS}
    data.update({k: (dims, grid(k, "", object), var_attrs(k)) for k in _SWEEP_STRINGS})
    attrs = {"param": j["param"]}
    if j.get("friction_ratio") is not None:
        attrs["friction_ratio"] = j["friction_ratio"]
    if "extrapolation_to_zero_delta" in j:
        attrs["extrapolation_to_zero_delta"] = json.dumps(j["extrapolation_to_zero_delta"])
    ds = xr.Dataset(
        data,
        coords={
            "gravity": (
                "gravity",
                np.array(laws, dtype=bool),
                {"long_name": "hydrostatic pressure",
                 "description": "True: hydrostatic pressure (gravity), False: uniform"},
            ),
            "value": ("value", np.array(values, dtype=float), {"long_name": j["param"]}),
        },
        attrs=attrs,
    )
    return ds


def _engine_args(backend: Any, threads: Any) -> tuple[str, int]:
    if not isinstance(backend, str):
        raise _bad("backend", backend, '"auto", "cpu" or "gpu"')
    return backend, _threads(threads)


def _folder(field: str, d: Any) -> str:
    if not isinstance(d, (str, os.PathLike)):
        raise _bad(field, d, "a folder (str or os.PathLike)")
    return os.fspath(d)


def resume(
    out: str | os.PathLike,
    *,
    backend: str = "auto",
    progress: Any = True,
    threads: int = 0,
    adapter: str | None = None,
    checkpoint_every: float | None = 60.0,
):
    """``shearzone resume OUT``: continues the run (or sweep) that a
    checkpoint beside ``out`` holds (after Ctrl-C, SIGTERM, ``kill -9``, a
    lost GPU) and returns the complete result: :func:`load` of ``out``, or
    :func:`load_sweep` for a sweep. Ctrl-C and SIGTERM stop it again with the
    checkpoint kept."""
    out = _folder("out", out)
    backend, threads = _engine_args(backend, threads)
    with _call(progress, sigterm=True) as channel:
        try:
            kind = _core.resume(
                out,
                backend,
                threads,
                adapter,
                None if checkpoint_every is None else float(checkpoint_every),
                channel,
            )
        except (KeyboardInterrupt, ShearzoneError) as e:
            _with_partial(e, out)
            raise
    return load_sweep(out) if kind == "sweep" else load(out)


def merge(
    dirs: Iterable[str | os.PathLike],
    *,
    out: str | os.PathLike,
    force: bool = False,
    progress: Any = True,
):
    """``shearzone merge DIR... --out OUT``: the parts of one ensemble (runs
    with ``range=``/``shard=``, or a finished run and its extension) as one
    result in ``out``, byte for byte the result of one run; sweep parts as
    one sweep. Returns :func:`load` (or :func:`load_sweep`) of ``out``."""
    if isinstance(dirs, (str, os.PathLike)):
        raise _bad("dirs", dirs, "a list of folders (a single folder is not a merge)")
    folders = [_folder("dirs", d) for d in dirs]
    out = _folder("out", out)
    with _call(progress, sigterm=False) as channel:
        kind = _core.merge(folders, out, bool(force), channel)
    return load_sweep(out) if kind == "sweep" else load(out)


def analyse(
    directory: str | os.PathLike,
    *,
    overrides: Any = None,
    out: str | os.PathLike | None = None,
    force: bool = False,
    progress: Any = True,
):
    """``shearzone analyse DIR``: the analysis of a result folder recomputed
    from its stored integers (e.g. after an upgrade, or with other analysis
    settings in ``overrides``, which may set only keys that leave the
    ensemble unchanged). Into ``directory`` itself, or a new folder ``out``.
    Returns :func:`load` of the folder written."""
    d = _folder("directory", directory)
    with _call(progress, sigterm=False) as channel:
        written = _core.analyse(
            d, _overrides(overrides), None if out is None else _folder("out", out),
            bool(force), channel,
        )
    return load(written)


def calibrate(
    scenario: Any = None,
    *,
    target_top_width: float,
    preset: str | None = None,
    overrides: Any = None,
    realizations: int | None = None,
    iterations: int = 6,
    per_step: int = 1,
    backend: str = "auto",
    progress: Any = True,
    threads: int = 0,
    adapter: str | None = None,
) -> dict:
    """``shearzone calibrate --json``: the noise amplitude Δ
    (``noise.delta``) that gives the top width ``target_top_width`` (cm), by
    bracketing in ``iterations`` steps of ``per_step`` ensembles of
    ``realizations`` each. Returns a dict with ``delta``,
    ``delta_uncertainty``, ``target_top_width_cm``, ``realizations``,
    ``per_step`` and every ``evaluations`` entry (``delta``,
    ``top_width_cm``, ``top_width_stderr_cm``)."""
    source = _source(scenario, preset)
    overrides = _overrides(overrides)
    backend, threads = _engine_args(backend, threads)
    realizations = _realizations(realizations)
    try:
        target = float(target_top_width)
    except (TypeError, ValueError):
        raise _bad("target_top_width", target_top_width, "a width > 0 cm") from None
    iterations = _count("iterations", iterations, 30, 1)
    per_step = _count("per_step", per_step, 16, 1)
    with _call(progress, sigterm=False) as channel:
        _announce(channel, source, overrides, realizations)
        text = _core.calibrate(
            source, overrides, realizations, target, iterations, per_step,
            backend, threads, adapter, channel,
        )
    return json.loads(text)


def plot(data, field: str = "strain", ax=None, **kwargs):
    """Draws a result (a Dataset of :func:`run` / :func:`load`, or a result
    folder) with matplotlib; see :func:`shearzone.plotting.plot`."""
    from .plotting import plot as _plot

    return _plot(data, field=field, ax=ax, **kwargs)
