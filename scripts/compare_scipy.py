#!/usr/bin/env python3
"""Side-by-side speed of shearzone's CPU Dijkstra and scipy's on square8 128x128.

Builds the graph shearzone's `bench --lattice square8 --size 128x128` solves
(128 x 128 nodes, 8 neighbours, bonds inside the top row removed, bottom nodes
other than the split bond-less, weights = bond length x U(0.5, 1.5)), times
`scipy.sparse.csgraph.dijkstra` from the split node, then runs the shearzone
benchmark with 1 and 2 threads in the same session and prints the ratios.

scipy solves all nodes; shearzone stops when the cheapest top node is settled
and also generates the weights, traces the path and rasterizes it per
realization, so its timing includes more work than the solve alone.

Usage: python3 scripts/compare_scipy.py [--realizations N] [--binary PATH]
"""
import argparse
import json
import subprocess
import time

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


def square8(n):
    ids = np.arange(n * n).reshape(n, n)  # [row z][col y]
    rows, cols, lens = [], [], []
    for dz, dy in [(0, 1), (1, -1), (1, 0), (1, 1)]:
        length = float(np.hypot(dz, dy))
        for z in range(n):
            for y in range(n):
                z2, y2 = z + dz, y + dy
                if z2 >= n or not (0 <= y2 < n):
                    continue
                if z == n - 1 and z2 == n - 1:
                    continue  # top-top bond
                rows.append(ids[z, y])
                cols.append(ids[z2, y2])
                lens.append(length)
    rows, cols, lens = map(np.asarray, (rows, cols, lens))
    src = ids[0, n // 2]
    bottom = (rows < n) & (rows != src)
    keep = ~bottom
    return rows[keep], cols[keep], lens[keep], src


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--realizations", type=int, default=300)
    ap.add_argument("--binary", default="target/release/shearzone")
    args = ap.parse_args()
    n = 128
    r, c, l, src = square8(n)
    rng = np.random.default_rng(1)
    times = []
    for _ in range(args.realizations):
        w = l * rng.uniform(0.5, 1.5, size=l.size)
        g = csr_matrix((w, (r, c)), shape=(n * n, n * n))
        t0 = time.perf_counter()
        dijkstra(g, directed=False, indices=src)
        times.append(time.perf_counter() - t0)
    scipy_ms = 1e3 * float(np.median(times))
    print(f"scipy.sparse.csgraph.dijkstra: {scipy_ms:.3f} ms per realization "
          f"(median of {args.realizations}, {r.size} bonds)")
    out = {}
    for threads in (1, 2):
        line = subprocess.run(
            [args.binary, "bench", "--lattice", "square8", "--size", "128x128",
             "--threads", str(threads), "--realizations", "3000", "--json"],
            check=True, capture_output=True, text=True).stdout.strip()
        rep = json.loads(line)
        out[threads] = rep["us_per_realization"] / 1e3
        print(f"shearzone cpu, {threads} thread(s): {out[threads]:.3f} ms per realization "
              f"({rep['realizations_per_s']:.0f}/s)")
    print(f"speed-up over scipy, 1 thread: {scipy_ms / out[1]:.2f}x")
    print(f"scaling 1 -> 2 threads: {out[1] / out[2]:.2f}x")


if __name__ == "__main__":
    main()
