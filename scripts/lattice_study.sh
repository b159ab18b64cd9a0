#!/usr/bin/env bash
# Lattice study (a benchmark, not a CI test): the Snell ratio without gravity
# at phi = 40, 50, 60, 70 deg on each lattice, and the n = 1 control (equal
# frictions, tilted "interface", ratio 1). Prints one markdown table row per
# lattice and keeps each sweep's files under results/lattice-study/.
#
# Usage: scripts/lattice_study.sh [REALIZATIONS]   (default 3000 per point)
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-3000}
bin=target/release/shearzone
cargo build --release --quiet
out=results/lattice-study
mkdir -p "$out"
row() { # kind label extra-set...
  local kind=$1 label=$2; shift 2
  "$bin" sweep --preset refraction --gravity off --values 40:70:10 --realizations "$n" \
    --backend cpu --quiet --force --set "lattice.kind=$kind" "$@" --out "$out/$label" >/dev/null
  python3 - "$out/$label/sweep.csv" "$label" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
cells = [f"{float(r['ratio']):.3f} ± {float(r['stderr']):.3f}" if r['ratio'] else "–" for r in rows]
print(f"| {sys.argv[2]} | " + " | ".join(cells) + " |")
PY
}
echo "| lattice | φ = 40° | 50° | 60° | 70° |"
echo "|---|---|---|---|---|"
for k in isotropic triangular12 square8 square16; do
  row "$k" "$k"
done
for k in isotropic square8; do
  row "$k" "$k, n = 1 control" --set materials.glass.repose_deg=33.2
done
