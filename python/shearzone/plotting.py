"""``shearzone.plot``: a result drawn with matplotlib, as the run folder's
``strain.png`` / ``displacement.png`` are drawn by the engine: the field as a
colour map on the cell's cross-section (equal aspect, axes in cm, y across
the cell, z up), a colour bar with the field's name and units, the material
interfaces (white) and the noise-free path (dashed)."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot", "lines"]

#: Fields a map can show, with the colour bar label and the quantile the
#: colour scale is clipped at (the strain is singular at the split).
FIELDS = {
    "strain": ("shear strain ½|∇D| (1/cm)", 0.99),
    "displacement": ("displacement D (slider travel)", 1.0),
    "displacement_stderr": ("standard error of D", 1.0),
    "counts": ("realizations in which the cell moved", 1.0),
}


def lines(ds, name: str) -> list[np.ndarray]:
    """The polylines of the CF geometry container ``name`` (``interfaces``,
    ``noise_free_path``) as ``(n, 2)`` arrays of (y, z) in cm; empty when the
    result has none."""
    if name not in ds.variables:
        return []
    attrs = ds[name].attrs
    ycoord, zcoord = attrs["node_coordinates"].split()
    counts = np.asarray(ds[attrs["node_count"]].values, dtype=int)
    y, z = np.asarray(ds[ycoord].values), np.asarray(ds[zcoord].values)
    ends = np.cumsum(counts)
    return [np.column_stack([y[e - n : e], z[e - n : e]]) for n, e in zip(counts, ends)]


def plot(data, field: str = "strain", ax=None, *, clip: float | None = None, cmap=None):
    """Draws ``field`` of a result (an :class:`xarray.Dataset` from
    :func:`shearzone.run` / :func:`shearzone.load`, or a result folder) on
    ``ax`` (a new figure when ``None``) and returns the axes.

    ``field``: ``"strain"`` (default), ``"displacement"``,
    ``"displacement_stderr"`` or ``"counts"``. ``clip``: the quantile the
    colour scale ends at (default 0.99 for the strain, whose singular point
    at the split would otherwise hide the zone; 1 for the others).
    """
    import matplotlib.pyplot as plt

    from . import load
    from ._errors import ScenarioError

    ds = load(data) if isinstance(data, (str, os.PathLike)) else data
    if field not in FIELDS or field not in ds.data_vars:
        raise ScenarioError(
            f"invalid argument: `field` = {field!r}: one of {', '.join(map(repr, FIELDS))}",
            field="field",
            value=repr(field),
            allowed=", ".join(FIELDS),
        )
    label, default_clip = FIELDS[field]
    q = default_clip if clip is None else clip
    values = np.asarray(ds[field].transpose("z", "y").values, dtype=float)
    y, z = np.asarray(ds["y"].values), np.asarray(ds["z"].values)
    dy = y[1] - y[0] if y.size > 1 else 1.0
    dz = z[1] - z[0] if z.size > 1 else 1.0
    extent = (y[0] - dy / 2, y[-1] + dy / 2, z[0] - dz / 2, z[-1] + dz / 2)
    finite = values[np.isfinite(values)]
    vmax = float(np.quantile(finite, q)) if finite.size else 1.0
    vmin = min(0.0, float(finite.min())) if finite.size else 0.0
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 6.4 * (extent[3] - extent[2]) / (extent[1] - extent[0]) + 0.8))
    im = ax.imshow(
        values,
        origin="lower",
        extent=extent,
        aspect="equal",
        cmap=cmap or ("magma" if field == "strain" else "viridis"),
        vmin=vmin,
        vmax=vmax if vmax > vmin else vmin + 1.0,
        interpolation="nearest",
    )
    clipped = "" if q >= 1 else f", clipped at the {100 * q:g}th percentile"
    ax.figure.colorbar(im, ax=ax, label=label + clipped, shrink=0.85)
    for i, seg in enumerate(lines(ds, "interfaces")):
        ax.plot(seg[:, 0], seg[:, 1], color="white", lw=1.5, label="interface" if i == 0 else None)
    for i, path in enumerate(lines(ds, "noise_free_path")):
        ax.plot(
            path[:, 0],
            path[:, 1],
            color="cyan",
            lw=1.2,
            ls="--",
            label="noise-free path" if i == 0 else None,
        )
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("y (cm)")
    ax.set_ylabel("z (cm)")
    name = _scenario_name(ds)
    n = ds.attrs.get("realizations")
    ax.set_title(f"{field.replace('_', ' ')}, {name}" + (f" (N = {int(n)})" if n is not None else ""))
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower left", fontsize="small", framealpha=0.6)
    return ax


def _scenario_name(ds) -> str:
    import json

    try:
        return json.loads(ds.attrs["summary_json"])["scenario"]["name"]
    except (KeyError, TypeError, ValueError):
        return ""
