"""The headline numbers of a result as typed values of its Dataset.

``result.nc`` keeps its bytes (the summary is its ``summary_json`` text
attribute, ``complete`` the text ``"true"``/``"false"``, ``seed`` a text,
``realizations`` a double); :func:`typed` makes, in Python, for a Dataset of
:func:`shearzone.run` or :func:`shearzone.load`:

- scalar data variables with ``units``, a short ``long_name`` and the detail
  in ``description``: :data:`SCALARS` (NaN or ``""`` where the scenario has
  none, e.g. no Snell angles without an interface);
- the attributes ``realizations`` (int), ``seed`` (int) and ``complete``
  (bool).

The sweep Dataset (:func:`sweep_attrs`) has the same variable names per
point. The accessor ``ds.shearzone`` (:class:`Accessor`) reads the rest.
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

#: name: (units, long_name, description). The same names as the columns of
#: ``sweep.csv`` (``ratio_stderr`` is its ``stderr``).
VARIABLES = {
    "top_center_cm": (
        "cm",
        "top centre",
        "mean exit position of the shear zone at the free surface (y, cm)",
    ),
    "top_center_stderr_cm": (
        "cm",
        "top centre s.e.",
        "standard error of the top centre (batch means over whole lattice draws, or iid "
        "when fewer than two batches hold data: summary error_method)",
    ),
    "top_width_cm": (
        "cm",
        "top width",
        "standard deviation of the exit position at the free surface (the zone's width)",
    ),
    "top_width_stderr_cm": (
        "cm",
        "top width s.e.",
        "standard error of the top width (as the centre's)",
    ),
    "alpha_deg": (
        "degree",
        "Snell α",
        "measured angle of incidence of the zone on the exit side of the interface",
    ),
    "beta_deg": (
        "degree",
        "Snell β",
        "measured angle of incidence of the zone on the split side of the interface",
    ),
    "ratio": (
        "1",
        "sin α / sin β",
        "measured Snell ratio of a refracted zone (compare with friction_ratio, "
        "μ_split / μ_far)",
    ),
    "ratio_stderr": (
        "1",
        "sin α / sin β s.e.",
        "batch standard error of the Snell ratio",
    ),
    "friction_ratio": (
        "1",
        "μ ratio",
        "friction ratio μ_split / μ_far of the scenario, what the Snell ratio is compared with",
    ),
    "crossing": (
        "",
        "crossing",
        "how the measured zone crosses the interface: refracted or deflected "
        "(\"\" without an interface)",
    ),
    "deflected_fraction": (
        "1",
        "deflected fraction",
        "fraction of realizations whose own zone is deflected at the interface",
    ),
    "deflected_fraction_stderr": (
        "1",
        "deflected fraction s.e.",
        "batch-means standard error of the deflected fraction",
    ),
    "continuum_top_cm": (
        "cm",
        "noise-free top",
        "exit position of the noise-free (continuum) zone at the free surface",
    ),
    "continuum_crossing": (
        "",
        "noise-free crossing",
        "how the noise-free zone crosses the interface: refracted, deflected or none",
    ),
    "surface_y_cm": (
        "cm",
        "free-surface point",
        "the point of the free surface the sweep's geometry aims the zone at",
    ),
    "width_cm": ("cm", "cell width", "width of the cell of this point (cell.width_cm)"),
}

#: The scalar data variables :func:`typed` gives a run's Dataset.
SCALARS = (
    "top_center_cm",
    "top_center_stderr_cm",
    "top_width_cm",
    "top_width_stderr_cm",
    "alpha_deg",
    "beta_deg",
    "ratio",
    "ratio_stderr",
    "crossing",
    "deflected_fraction",
    "deflected_fraction_stderr",
    "continuum_top_cm",
    "continuum_crossing",
)


def var_attrs(name: str) -> dict[str, str]:
    units, long_name, description = VARIABLES[name]
    attrs = {"long_name": long_name, "description": description}
    if units:
        attrs["units"] = units
    return attrs


def _num(x) -> float:
    return float("nan") if x is None else float(x)


def summary_of(ds) -> dict:
    text = ds.attrs.get("summary_json")
    return {} if text is None else json.loads(text)


def headline(s: dict) -> dict:
    """The scalars of :data:`SCALARS` from a summary.json dict."""
    snell = s.get("snell") or {}
    cont = s.get("continuum") or {}
    return {
        "top_center_cm": _num(s.get("top_center_cm")),
        "top_center_stderr_cm": _num(s.get("top_center_stderr_cm")),
        "top_width_cm": _num(s.get("top_width_cm")),
        "top_width_stderr_cm": _num(s.get("top_width_stderr_cm")),
        "alpha_deg": _num(snell.get("alpha_deg")),
        "beta_deg": _num(snell.get("beta_deg")),
        "ratio": _num(snell.get("ratio")),
        "ratio_stderr": _num(snell.get("ratio_stderr")),
        "crossing": s.get("crossing") or "",
        "deflected_fraction": _num(s.get("deflected_fraction")),
        "deflected_fraction_stderr": _num(s.get("deflected_fraction_stderr")),
        "continuum_top_cm": _num(s.get("continuum_top_cm")),
        "continuum_crossing": cont.get("crossing") or "",
    }


def _as_bool(v) -> bool:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, str) and v in ("true", "false"):
        return v == "true"
    raise ValueError(f"`complete` = {v!r} is neither \"true\" nor \"false\"")


def _as_int(v) -> int:
    f = np.asarray(v).reshape(-1)[0] if not isinstance(v, str) else v
    if isinstance(f, str):
        return int(f)
    if float(f) != int(f):
        raise ValueError(f"{v!r} is not an integer")
    return int(f)


#: Shorter axis labels than the engine's long names (whose detail moves to
#: ``description``).
_COORDS = {
    "y": "y",
    "z": "z",
}


def typed(ds):
    """``ds`` with the typed headline values (see the module docs)."""
    s = summary_of(ds)
    for name, value in headline(s).items():
        if name in ds.variables:
            continue
        dtype = object if isinstance(value, str) else float
        ds[name] = xr.DataArray(np.array(value, dtype=dtype), attrs=var_attrs(name))
    if "realizations" in ds.attrs:
        ds.attrs["realizations"] = _as_int(ds.attrs["realizations"])
    if "seed" in ds.attrs:
        ds.attrs["seed"] = _as_int(ds.attrs["seed"])
    if "complete" in ds.attrs:
        ds.attrs["complete"] = _as_bool(ds.attrs["complete"])
    for name, short in _COORDS.items():
        if name in ds.coords:
            a = ds[name].attrs
            if "long_name" in a and a["long_name"] != short:
                a.setdefault("description", a["long_name"])
                a["long_name"] = short
    for name in ds.variables:
        a = ds[name].attrs
        long = a.get("long_name")
        if isinstance(long, str) and len(long) > 40 and "description" not in a:
            a["description"] = long
            a["long_name"] = _short(name, long)
    return ds


def _short(name: str, long: str) -> str:
    # The engine's long name up to its first qualification.
    for sep in (" (", "; ", ": ", ", "):
        head = long.split(sep, 1)[0]
        if len(head) < len(long):
            long = head
    return long if len(long) <= 40 else name.replace("_", " ")


@xr.register_dataset_accessor("shearzone")
class Accessor:
    """``ds.shearzone``: a result's summary and plots.

    - ``summary``: ``summary.json`` as a dict (run Datasets);
    - ``continuum``: the noise-free solution of the summary (a dict with
      ``top_cm``, ``crossing``, ``alpha_deg``, ``beta_deg``, ``path``...), or
      ``None``;
    - ``headline``: the scalars as a dict of Python numbers;
    - ``plot(field="strain", ...)``: :func:`shearzone.plot`.
    """

    def __init__(self, ds) -> None:
        self._ds = ds

    @property
    def summary(self) -> dict:
        return summary_of(self._ds)

    @property
    def continuum(self) -> dict | None:
        return self.summary.get("continuum")

    @property
    def headline(self) -> dict:
        out = {}
        for name in SCALARS:
            if name in self._ds.data_vars and self._ds[name].ndim == 0:
                out[name] = self._ds[name].item()
        return out

    def plot(self, field: str = "strain", ax=None, **kwargs):
        from .plotting import plot

        return plot(self._ds, field=field, ax=ax, **kwargs)
