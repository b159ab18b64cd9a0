#!/usr/bin/env python3
"""Width-scaling study: top width s = std(exit) against the filling height H.

Homogeneous cell, no gravity (pressure.law = "uniform"), W = 3H unless a
point says otherwise. Every point is one `shearzone run` on the CPU backend
with its own seed (so the points are independent for the fits); the script
reads `summary.json` (s and its batch-means standard error over whole
lattice blocks) and `exits.npy` (every realization's exit, for the split of
the variance into a within-lattice and a between-lattice part).

The model is scale free without gravity: scaling every length by λ scales
every bond cost by λ and leaves the optimal path's shape unchanged, and the
isotropic lattice's point density 1/a² scales with it. So s/a is a function
of H/a alone, and a coarse spacing reaches a given H/a as cheaply as a fine
one (the `scale` group checks this on the overlap).

Usage:
  scripts/width-scaling.py [--quick] [--out DIR] [--docs] [--bin PATH]

  --quick   a < 1 min smoke run (tiny lattices, few realizations)
  --out     folder for the run folders and the outputs
            (default results/width-scaling, results/width-scaling-quick)
  --docs    also write docs/width-scaling.csv, docs/width-scaling-fits.csv
            and docs/width-scaling.png (full mode only)

Finished run folders are reused (a run is identified by its folder name,
which spells every setting), so an interrupted study continues where it
stopped. Needs numpy and matplotlib, and a built `target/release/shearzone`.
"""

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TWO_THIRDS = 2.0 / 3.0

# (group, lattice, spacing a [cm], H/a values, delta, W/H, redraw_every, N)
HA_DEFAULT = [20, 28.28, 40, 56.57, 80, 113.1, 160]  # H = 1 ... 8 cm at a = 0.05
FULL = [
    # 1. the setting: a = 0.05 cm, H = 1-8 cm, delta = 0.5, W = 3H
    ("default", "isotropic", 0.05, HA_DEFAULT, 0.5, 3, 200, 6000),
    ("default", "triangular12", 0.05, HA_DEFAULT, 0.5, 3, 200, 6000),
    ("default", "square8", 0.05, HA_DEFAULT, 0.5, 3, 200, 6000),
    # 2c. walls: W = 1.5H and 6H beside the default 3H
    ("walls", "isotropic", 0.2, [40], 0.5, 1.5, 200, 6000),
    ("walls", "isotropic", 0.2, [40], 0.5, 6, 200, 6000),
    ("walls", "isotropic", 0.2, [40], 0.5, 3, 200, 6000),
    # 2b. geometry only (delta -> 0): 10 realizations per lattice, 300 lattices
    ("geometry", "isotropic", 0.2, [5, 10, 20, 40], 0.01, 3, 10, 3000),
    ("geometry", "isotropic", 0.1, [80], 0.01, 3, 10, 3000),
    ("geometry", "isotropic", 0.05, [160], 0.01, 3, 10, 2000),
    ("geometry-fine", "isotropic", 0.2, [5, 10, 20, 40], 0.001, 3, 10, 3000),
    # 2b. delta = 0.5 with many lattice draws (10 realizations per lattice)
    ("redraw10", "isotropic", 0.2, [10, 20, 40], 0.5, 3, 10, 3000),
    ("redraw10", "isotropic", 0.1, [80], 0.5, 3, 10, 3000),
    ("redraw10", "isotropic", 0.05, [160], 0.5, 3, 10, 3000),
    # 2a. corrections to scaling: small H/a on a coarse spacing, large H/a
    ("scale", "isotropic", 0.2, [5, 7.071, 10, 14.14, 20, 28.28, 40], 0.5, 3, 200, 6000),
    ("scale", "triangular12", 0.2, [5, 7.071, 10, 14.14, 20, 28.28, 40], 0.5, 3, 200, 6000),
    ("scale", "square8", 0.2, [5, 7.071, 10, 14.14, 20, 28.28, 40], 0.5, 3, 200, 6000),
    # (20 realizations per lattice: the lattice-to-lattice spread of the
    # width dominates the error bar on the isotropic lattice)
    ("large", "isotropic", 0.1, [320], 0.5, 3, 20, 1500),
    # strong noise: is the isotropic lattice's extra correction its geometric disorder?
    # (0.8, not 0.9: at 0.9 a run on the isotropic lattice can stop with
    # "batch_counts holds a count of 18446744073709551615" when writing
    # result.nc: a negative crossing sum in a batch, see docs/studies.md, "Width scaling")
    ("delta0.8", "isotropic", 0.2, [10, 20, 40, 80], 0.8, 3, 10, 3000),
    ("delta0.8", "triangular12", 0.2, [10, 20, 40, 80], 0.8, 3, 200, 4000),
]
QUICK = [
    ("default", "isotropic", 0.2, [5, 10, 20], 0.5, 3, 50, 400),
    ("default", "square8", 0.2, [5, 10, 20], 0.5, 3, 50, 400),
    ("geometry", "isotropic", 0.2, [5, 10], 0.01, 3, 5, 100),
]


def fmt(x):
    return f"{x:g}"


def points(plan):
    """Expand the plan into one dict per run."""
    out = []
    for group, kind, a, has, delta, wfac, redraw, n in plan:
        for ha in has:
            h = round(ha * a, 4)
            out.append(
                dict(
                    group=group,
                    lattice=kind,
                    spacing_cm=a,
                    height_cm=h,
                    width_cm=round(wfac * h, 4),
                    w_over_h=wfac,
                    delta=delta,
                    redraw_every=redraw,
                    realizations=n,
                )
            )
    return out


def folder(p):
    return (
        f"{p['group']}-{p['lattice']}-a{fmt(p['spacing_cm'])}-H{fmt(p['height_cm'])}"
        f"-W{fmt(p['width_cm'])}-d{fmt(p['delta'])}-r{p['redraw_every']}-n{p['realizations']}"
    )


def seed_of(name):
    """A fixed seed per run folder (FNV-1a of the name), so points are independent."""
    h = 0xCBF29CE484222325
    for c in name.encode():
        h = ((h ^ c) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h & 0x7FFFFFFFFFFFFFFF


def run_point(binary, p, out, batches):
    name = folder(p)
    d = os.path.join(out, name)
    summ = os.path.join(d, "summary.json")
    if os.path.exists(summ):
        with open(summ) as f:
            if json.load(f).get("complete"):
                return d, False
    h, w = p["height_cm"], p["width_cm"]
    grid = round(min(h, w) / 16, 4)  # a coarse map: only the exits matter here
    cmd = [
        binary, "run", "--preset", "homogeneous", "--backend", "cpu", "--quiet", "--force",
        "--realizations", str(p["realizations"]), "--seed", str(seed_of(name)),
        "--set", 'pressure.law="uniform"',
        "--set", f"cell.height_cm={h}", "--set", f"cell.width_cm={w}",
        "--set", f'lattice.kind="{p["lattice"]}"',
        "--set", f"lattice.spacing_cm={p['spacing_cm']}",
        "--set", f"lattice.redraw_every={p['redraw_every']}",
        "--set", f"noise.delta={p['delta']}",
        "--set", f"ensemble.batches={batches(p)}",
        "--set", f"grid.cell_cm={grid}",
        "--checkpoint-every", "0", "--out", d,
    ]
    t = time.time()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    print(f"  {name}: {time.time() - t:.1f} s", flush=True)
    return d, True


def npy_f32(path):
    return np.load(path).astype(np.float64)


def measure(p, d):
    with open(os.path.join(d, "summary.json")) as f:
        s = json.load(f)
    exits = npy_f32(os.path.join(d, "exits.npy"))
    n = len(exits)
    assert n == p["realizations"], (d, n)
    s_cm = float(s["top_width_cm"])
    assert abs(s_cm - exits.std(ddof=1)) < 1e-4 * max(s_cm, 1e-9) + 1e-6, d
    # variance components over lattice blocks of L realizations (one point
    # set each on the isotropic lattice; on a regular lattice the split is a
    # check: the between part must vanish within its error)
    L = p["redraw_every"]
    m = n // L
    blocks = exits[: m * L].reshape(m, L)
    within = blocks.var(axis=1, ddof=1)
    vw = within.mean()
    vw_se = within.std(ddof=1) / math.sqrt(m)
    # scatter of the per-lattice width between lattice blocks, against the
    # scatter that sampling alone gives (from the kurtosis of the exits)
    bstd = np.sqrt(within)
    kurt = float(np.mean((exits - exits.mean()) ** 4) / exits.var() ** 2)
    spread = float(bstd.std(ddof=1) / bstd.mean())
    spread_iid = math.sqrt(max(kurt - 1.0, 0.0) / L) / 2.0
    means = blocks.mean(axis=1)
    vm = means.var(ddof=1)
    vb = vm - vw / L
    vb_se = math.sqrt(2.0 / (m - 1)) * vm
    return dict(
        H_over_a=round(p["height_cm"] / p["spacing_cm"], 2),
        lattices_drawn=int(s["lattice"]["lattices_drawn"]),
        s_cm=s_cm,
        s_stderr_cm=float(s["top_width_stderr_cm"]),
        error_method=s["error_method"],
        var_within_cm2=vw,
        var_within_stderr_cm2=vw_se,
        var_between_cm2=vb,
        var_between_stderr_cm2=vb_se,
        mean_exit_cm=float(exits.mean()),
        block_width_spread=spread,
        block_width_spread_sampling=spread_iid,
        elapsed_s=float(s["elapsed_s"]),
    )


def wls(x, y, se):
    """Weighted straight line y = c + k x; returns k, its s.e. from the
    per-point errors, chi2 and dof."""
    x, y, w = np.asarray(x), np.asarray(y), 1.0 / np.asarray(se) ** 2
    A = np.vstack([np.ones_like(x), x]).T
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    c, k = cov @ (A.T @ (w * y))
    chi2 = float(np.sum(w * (y - c - k * x) ** 2))
    return float(k), float(math.sqrt(cov[1, 1])), chi2, len(x) - 2, float(c)


def fit_rows(rows, lo=0, hi=1e9):
    sel = [r for r in rows if lo <= r["H_over_a"] <= hi]
    if len(sel) < 2:
        return None
    x = [math.log(r["H_over_a"]) for r in sel]
    y = [math.log(r["s_cm"] / r["spacing_cm"]) for r in sel]  # s/a: rows may differ in a
    se = [r["s_stderr_cm"] / r["s_cm"] for r in sel]
    return wls(x, y, se), sel


def windows(s):
    """Exponent of weighted fits over windows of 5 successive points spanning
    a factor 4 in H/a: (geometric centre, exponent, s.e.)."""
    out = []
    for i in range(0, max(0, len(s) - 4)):
        w = s[i : i + 5]
        if not 3.9 < w[-1]["H_over_a"] / w[0]["H_over_a"] < 4.1:
            continue
        k, e = fit_rows(w)[0][:2]
        out.append((math.sqrt(w[0]["H_over_a"] * w[-1]["H_over_a"]), k, e))
    return out


def local_slopes(rows):
    rows = sorted(rows, key=lambda r: r["H_over_a"])
    out = []
    for r0, r1 in zip(rows, rows[1:]):
        dx = math.log(r1["H_over_a"] / r0["H_over_a"])
        k = math.log((r1["s_cm"] / r1["spacing_cm"]) / (r0["s_cm"] / r0["spacing_cm"])) / dx
        e = math.hypot(r0["s_stderr_cm"] / r0["s_cm"], r1["s_stderr_cm"] / r1["s_cm"]) / dx
        out.append((math.sqrt(r0["H_over_a"] * r1["H_over_a"]), k, e))
    return out


COMBINED = ("default", "scale", "redraw10", "walls", "large")


def series(rows, kind):
    """One lattice's s/a against H/a over the whole range at delta = 0.5 and
    W = 3H: every such point of the groups in COMBINED (independent seeds;
    s/a depends on H/a only, checked by `overlap`), averaged per H/a with
    inverse-variance weights. Rows come back with spacing_cm = 1, so s_cm is
    s/a."""
    by = {}
    for r in rows:
        if (r["group"] in COMBINED and r["lattice"] == kind and r["delta"] == 0.5
                and r["w_over_h"] == 3):
            by.setdefault(r["H_over_a"], []).append(r)
    out = []
    for ha, rs in sorted(by.items()):
        w = np.array([(r["spacing_cm"] / r["s_stderr_cm"]) ** 2 for r in rs])
        y = np.array([r["s_cm"] / r["spacing_cm"] for r in rs])
        out.append(dict(H_over_a=ha, spacing_cm=1.0, s_cm=float(np.sum(w * y) / np.sum(w)),
                        s_stderr_cm=float(1.0 / math.sqrt(np.sum(w))), points=len(rs)))
    return out


def overlap(rows, kind):
    """Scale invariance: s/a at the same H/a from the coarse ('scale') and the
    default spacing; returns (H/a, ratio, its s.e.) per shared H/a."""
    d = {r["H_over_a"]: r for r in rows if r["group"] == "default" and r["lattice"] == kind}
    out = []
    for r in rows:
        if r["group"] == "scale" and r["lattice"] == kind and r["H_over_a"] in d:
            q = d[r["H_over_a"]]
            ratio = (r["s_cm"] / r["spacing_cm"]) / (q["s_cm"] / q["spacing_cm"])
            e = ratio * math.hypot(r["s_stderr_cm"] / r["s_cm"], q["s_stderr_cm"] / q["s_cm"])
            out.append((r["H_over_a"], ratio, e))
    return out


def fit_with_offset(rows):
    """s/a = A (H/a)^zeta + B (the leading correction to scaling: an
    H-independent offset B of the width), weighted by the per-point s.e.:
    zeta on a grid, A and B by weighted linear least squares at each zeta;
    zeta's 1-sigma interval from chi2 <= chi2_min + 1. Returns
    (zeta, lo, hi, A, B, chi2_min, dof, chi2 at zeta = 2/3)."""
    x = np.array([r["H_over_a"] for r in rows])
    y = np.array([r["s_cm"] / r["spacing_cm"] for r in rows])
    w = 1.0 / np.array([r["s_stderr_cm"] / r["spacing_cm"] for r in rows]) ** 2

    def solve(z):
        A = np.vstack([x**z, np.ones_like(x)]).T
        coef = np.linalg.solve(A.T @ (A * w[:, None]), A.T @ (w * y))
        return float(np.sum(w * (y - A @ coef) ** 2)), coef

    zs = np.arange(0.40, 0.9001, 0.0005)
    chi = np.array([solve(z)[0] for z in zs])
    i = int(np.argmin(chi))
    ok = zs[chi <= chi[i] + 1.0]
    c2, coef = solve(zs[i])
    c23, coef23 = solve(TWO_THIRDS)
    return (float(zs[i]), float(ok.min()), float(ok.max()), float(coef[0]), float(coef[1]),
            c2, len(x) - 3, c23, float(coef23[0]), float(coef23[1]))


def component_fit(rows, comp):
    """Exponent of a variance component: ln sqrt(v) against ln(H/a)."""
    sel = [r for r in rows if r[f"var_{comp}_cm2"] > 0]
    if len(sel) < 2:
        return None
    x = [math.log(r["H_over_a"]) for r in sel]
    y = [0.5 * math.log(r[f"var_{comp}_cm2"] / r["spacing_cm"] ** 2) for r in sel]
    se = [0.5 * r[f"var_{comp}_stderr_cm2"] / r[f"var_{comp}_cm2"] for r in sel]
    return wls(x, y, se)


def analyse(rows, out, quick):
    fits = []

    def add(label, kind, res, ha_lo, ha_hi, npts):
        if res is None:
            return
        k, e, chi2, dof, _ = res
        scale = math.sqrt(chi2 / dof) if dof > 0 and chi2 > dof else 1.0
        fits.append(
            dict(
                fit=label, lattice=kind, H_over_a_min=ha_lo, H_over_a_max=ha_hi, points=npts,
                exponent=round(k, 4), stderr=round(e, 4), chi2=round(chi2, 2), dof=dof,
                stderr_scaled=round(e * scale, 4),
            )
        )

    kinds = sorted({r["lattice"] for r in rows})
    for kind in kinds:
        d = [r for r in rows if r["group"] == "default" and r["lattice"] == kind]
        if len(d) >= 2:
            (res, sel) = fit_rows(d)
            add("default a, all H", kind, res, sel[0]["H_over_a"], sel[-1]["H_over_a"], len(sel))
        s = series(rows, kind)
        # windows of a factor 4 in H/a (5 points at sqrt(2) steps)
        for i in range(0, max(0, len(s) - 4)):
            w = s[i : i + 5]
            if not 3.9 < w[-1]["H_over_a"] / w[0]["H_over_a"] < 4.1:
                continue
            if len({r["H_over_a"] for r in w}) < 5:
                continue
            res = fit_rows(w)[0]
            add("window x4", kind, res, w[0]["H_over_a"], w[-1]["H_over_a"], 5)
        for comp in ("within", "between"):
            for grp in ("default", "geometry", "geometry-fine", "redraw10"):
                g = [r for r in rows if r["group"] == grp and r["lattice"] == kind]
                res = component_fit(g, comp)
                if res is not None:
                    add(f"{grp}: sqrt(var {comp})", kind, res,
                        min(r["H_over_a"] for r in g), max(r["H_over_a"] for r in g), len(g))
        for grp in ("geometry", "geometry-fine", "redraw10", "delta0.8"):
            g = [r for r in rows if r["group"] == grp and r["lattice"] == kind]
            if len(g) >= 2:
                res, sel = fit_rows(g)
                add(f"{grp}: s", kind, res, sel[0]["H_over_a"], sel[-1]["H_over_a"], len(sel))

    print()
    for kind in kinds:
        s = series(rows, kind)
        if len(s) >= 4:
            z, lo, hi, A, B, c2, dof, c23, A23, B23 = fit_with_offset(s)
            print(f"s/a = A (H/a)^zeta + B, {kind}, H/a {s[0]['H_over_a']:g}-{s[-1]['H_over_a']:g}:"
                  f" zeta = {z:.3f} (+{hi - z:.3f} -{z - lo:.3f}), A = {A:.3f}, B = {B:.3f},"
                  f" chi2 = {c2:.1f}/{dof}; at zeta = 2/3: A = {A23:.3f}, B = {B23:.3f},"
                  f" chi2 = {c23:.1f}/{dof + 1}")
            fits.append(dict(fit="A (H/a)^zeta + B", lattice=kind,
                             H_over_a_min=s[0]["H_over_a"], H_over_a_max=s[-1]["H_over_a"],
                             points=len(s), exponent=round(z, 4),
                             stderr=round((hi - lo) / 2, 4), chi2=round(c2, 2), dof=dof,
                             stderr_scaled=round((hi - lo) / 2 * max(1.0, math.sqrt(c2 / dof)),
                                                 4)))
        for x, k, e in local_slopes(s):
            print(f"local slope, {kind}, H/a ~ {x:.1f}: {k:.3f} ± {e:.3f}")
    for kind in kinds:
        for ha, ratio, e in overlap(rows, kind):
            print(f"scale invariance, {kind}, H/a = {ha:g}: (s/a)[a = 0.2] / (s/a)[a = 0.05]"
                  f" = {ratio:.4f} ± {e:.4f}")
    for r in sorted((r for r in rows if r["group"] == "walls"), key=lambda r: r["w_over_h"]):
        print(f"walls, {r['lattice']}, H/a = {r['H_over_a']:g}, W = {r['w_over_h']:g} H:"
              f" s = {r['s_cm']:.4f} ± {r['s_stderr_cm']:.4f} cm")
    for r in rows:
        if r["var_between_cm2"] > 3 * r["var_between_stderr_cm2"] or r["group"] != "default":
            vt = r["var_within_cm2"] + r["var_between_cm2"]
            print(f"components, {r['group']}, {r['lattice']}, H/a = {r['H_over_a']:g}:"
                  f" between / total variance = {r['var_between_cm2'] / vt:.3f}"
                  f" ± {r['var_between_stderr_cm2'] / vt:.3f}")
    with open(os.path.join(out, "width-scaling-fits.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(fits[0].keys()))
        wr.writeheader()
        wr.writerows(fits)
    print()
    print(f"{'fit':32s} {'lattice':13s} {'H/a':>13s} {'n':>2s} {'exponent':>16s} chi2/dof")
    for ft in fits:
        rng = f"{ft['H_over_a_min']:g}-{ft['H_over_a_max']:g}"
        print(f"{ft['fit']:32s} {ft['lattice']:13s} {rng:>13s} {ft['points']:2d} "
              f"{ft['exponent']:8.4f} ± {ft['stderr']:.4f} {ft['chi2']:.1f}/{ft['dof']}")
    plot(rows, out)
    return fits


def plot(rows, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"isotropic": "C0", "triangular12": "C1", "square8": "C2"}
    fig, ax = plt.subplots(1, 2, figsize=(17 / 2.54, 7 / 2.54), dpi=300)
    for kind, c in colours.items():
        s = series(rows, kind)
        if not s:
            continue
        x = np.array([r["H_over_a"] for r in s])
        y = np.array([r["s_cm"] / r["spacing_cm"] for r in s])
        e = np.array([r["s_stderr_cm"] / r["spacing_cm"] for r in s])
        ax[0].errorbar(x, y, e, fmt="o", ms=3, color=c, label=kind)
        win = windows(s)
        ax[1].errorbar([q[0] for q in win], [q[1] for q in win], [q[2] for q in win],
                       fmt="o-", ms=3, color=c, label=f"{kind} (fit over × 4 in H/a)")
    extra = [
        ("redraw10", "D", "isotropic, 10 per lattice", "C0"),
        ("delta0.8", "v", "isotropic, Δ = 0.8", "C5"),
        ("geometry", "s", "isotropic, Δ = 0.01", "C3"),
        ("geometry-fine", "^", "isotropic, Δ = 0.001", "C4"),
    ]
    for grp, marker, label, c in extra:
        g = [r for r in rows if r["group"] == grp and r["lattice"] == "isotropic"]
        if not g:
            continue
        g = sorted(g, key=lambda r: r["H_over_a"])
        ax[0].errorbar([r["H_over_a"] for r in g], [r["s_cm"] / r["spacing_cm"] for r in g],
                       [r["s_stderr_cm"] / r["spacing_cm"] for r in g], fmt=marker, ms=3,
                       mfc="none", color=c, label=label)
        sl = local_slopes(g)
        ax[1].errorbar([q[0] for q in sl], [q[1] for q in sl], [q[2] for q in sl],
                       fmt=marker + "--", ms=3, mfc="none", color=c, lw=0.8, label=label)
    xs = np.array([4, 400])
    ax[0].plot(xs, 0.5 * xs**TWO_THIRDS, "k:", lw=0.8, label=r"$\propto (H/a)^{2/3}$")
    ax[1].axhline(TWO_THIRDS, color="k", ls=":", lw=0.8)
    for a_ in ax:
        a_.set_xscale("log")
        a_.set_xlabel("H / a")
    ax[0].set_yscale("log")
    ax[0].set_ylabel("s / a  (std of the exit)")
    ax[0].set_title("Δ = 0.5 unless marked; W = 3H", fontsize=7)
    ax[1].set_ylabel("exponent: windows (solid), local (dashed)")
    ax[0].legend(fontsize=6, frameon=False, loc="upper left")
    ax[0].set_ylim(0.3, 400)
    ax[1].legend(fontsize=6, frameon=False)
    for a_ in ax:
        a_.tick_params(labelsize=7)
        a_.xaxis.label.set_size(8)
        a_.yaxis.label.set_size(8)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "width-scaling.png"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out")
    ap.add_argument("--docs", action="store_true")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "shearzone"))
    ap.add_argument("--analyse-only", action="store_true", help="use the finished runs only")
    ap.add_argument("--only", help="run only the points of this group (comma-separated list)")
    args = ap.parse_args()
    if args.docs and args.quick:
        ap.error("--docs writes the full study's numbers; drop --quick")
    if not args.analyse_only and not os.access(args.bin, os.X_OK):
        ap.error(f"--bin {args.bin}: no executable there (run `cargo build --release` first)")
    out = args.out or os.path.join(
        ROOT, "results", "width-scaling-quick" if args.quick else "width-scaling")
    os.makedirs(out, exist_ok=True)
    plan = points(QUICK if args.quick else FULL)
    if args.only:
        plan = [p for p in plan if p["group"] in args.only.split(",")]

    def batches(p):
        # one lattice block per batch
        return max(2, min(1000, p["realizations"] // p["redraw_every"]))

    rows = []
    t0 = time.time()
    for p in plan:
        d = os.path.join(out, folder(p))
        if args.analyse_only:
            if not os.path.exists(os.path.join(d, "summary.json")):
                continue
        else:
            d, _ = run_point(args.bin, p, out, batches)
        r = dict(p)
        r.update(measure(p, d))
        rows.append(r)
    print(f"{len(rows)} points, {time.time() - t0:.0f} s")
    with open(os.path.join(out, "width-scaling.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        wr.writeheader()
        for r in rows:
            wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    analyse(rows, out, args.quick)
    if args.docs:
        import shutil

        for f in ("width-scaling.csv", "width-scaling-fits.csv", "width-scaling.png"):
            shutil.copy(os.path.join(out, f), os.path.join(ROOT, "docs", f))
    print(f"outputs in {out}")


if __name__ == "__main__":
    sys.exit(main())
