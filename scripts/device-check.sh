#!/usr/bin/env bash
# Device check of the GPU backend, for a machine with an NVIDIA GPU.
#
# Runs a prebuilt, stripped `device_check` binary (`--bin PATH`, or
# DEVICE_CHECK_BIN=PATH) — the device machine has no Rust toolchain — or,
# without one, builds the release example with cargo. Build it for carrying
# with (docs/gpu-workstation.md, "Carrying the device check to a machine
# without a Rust toolchain"):
#   cargo build --release --example device_check
#   mkdir -p dist && strip -o dist/device_check target/release/examples/device_check
# (7 MB stripped; 90 MB with line tables). It prints the adapters and their limits, runs GPU-vs-CPU
# parity in every mode (host/device weights × workgroup/storage memory, and
# arcs over lanes with device weights, on 256 paper-lattice realizations,
# and the same on 253 realizations of
# isotropic draws redrawn every 7, in chunks that mix draws and batches) and
# benchmarks a grid — the paper-scale lattice and 128², 256² square8
# lattices × workgroup size 64/128/256 × Δ factor 1/2/4 × workgroup /
# storage memory × (host weights, device weights, device weights with arcs
# dealt over lanes), each configuration under its own
# timeout (a configuration that hangs is reported and the run continues with
# the next), plus the CPU path — as JSON lines on stdout. With OUT set it
# writes $OUT/device-check.jsonl and $OUT/device-check-ranking.txt (per graph, the
# configurations ranked by measured throughput, the device model's estimate
# beside each, docs/gpu.md §10). The full grid is sized for ~3.7 minutes on
# a large GPU (162 configurations × ~1.2 s: 0.6 s measured after a warm-up
# of one chunk, plus a pipeline compile; ~20 s of parity; 3 CPU
# measurements of 1.5 s), under a hard limit of 290 s.
#
# --smoke: a tiny grid that runs end to end on lavapipe in well under a
# minute (CI runs it): parity on 4 paper-lattice realizations and on 45
# realizations of small isotropic draws (chunks of 16 over 7 draws) in every
# mode, a self-test that a tampered count fails the check (exit 1), then
# square8 16² × workgroup 64/256 × Δ factor 1/4 × both memory variants ×
# (host, device, device with arcs over lanes), 0.2 s per measurement.
#
# Exit status: 0 all good, 1 parity failed or the GPU failed, 3 no adapter.
# Extra arguments go to the example (e.g. --deltas 1 --batch 2048 --sizes 64).
set -euo pipefail
smoke=0
bin="${DEVICE_CHECK_BIN:-}"
while [ $# -gt 0 ]; do
    case "$1" in
        --smoke) smoke=1; shift ;;
        --bin) bin="${2:?--bin needs a path}"; shift 2 ;;
        *) break ;;
    esac
done
if [ -n "$bin" ]; then
    # Relative to the caller's directory, before the cd below.
    bin="$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")"
    if [ ! -x "$bin" ]; then
        echo "device check: $bin is not an executable file" >&2
        exit 2
    fi
fi
cd "$(dirname "$0")/.."

# Vulkan loader: some machines with an NVIDIA driver ship without one. Put
# the Debian packages of the loader (libvulkan1_*.deb) in .gl/ beside the
# tree and the script unpacks them when no libvulkan is installed.
if ! ldconfig -p 2>/dev/null | grep -q libvulkan && compgen -G ".gl/*.deb" >/dev/null; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
# NVIDIA's ICD file lives outside the default search path on some machines.
nv_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -z "${VK_DRIVER_FILES:-}${VK_ICD_FILENAMES:-}" ] && [ -f "$nv_icd" ] \
    && ! ls /usr/share/vulkan/icd.d/nvidia_icd*.json /etc/vulkan/icd.d/nvidia_icd*.json >/dev/null 2>&1; then
    export VK_DRIVER_FILES="$nv_icd"
fi
export WGPU_BACKEND="${WGPU_BACKEND:-vulkan}"
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR="$(mktemp -d)"
    chmod 700 "$XDG_RUNTIME_DIR"
    export XDG_RUNTIME_DIR
fi

if [ -z "$bin" ]; then
    if ! command -v cargo >/dev/null; then
        echo "device check: no --bin given and no cargo here; build and carry dist/device_check (docs/gpu-workstation.md)" >&2
        exit 2
    fi
    echo "building release example device_check ..." >&2
    cargo build --release --example device_check >&2
    bin=target/release/examples/device_check
fi

{ nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>/dev/null || true; } >&2
date -u +"device check started %Y-%m-%dT%H:%M:%SZ" >&2

out="${OUT:-}"
log="$(mktemp)"
if [ -n "$out" ]; then
    mkdir -p "$out"
    log="$out/device-check.jsonl"
fi
: >"$log"
adapter_args=()
if [ "$smoke" = 1 ]; then
    grid=(--parity 4 --mixed 45 --mixed-batch 16
          --mixed-set cell.width_cm=1.2 --mixed-set cell.height_cm=1.0 --mixed-set lattice.spacing_cm=0.05
          --seconds 0.2 --cpu-seconds 0.2 --sizes 16 --no-paper-grid --batch 64 --max 4000
          --wg 64,256 --deltas 1,4 --config-timeout 20)
    # lavapipe is a software adapter: name it unless the caller chose one.
    case " $* " in *" --adapter "*) ;; *) adapter_args=(--adapter llvmpipe) ;; esac
    grid+=("${adapter_args[@]}")
    limit=120
else
    grid=(--parity 256 --mixed 253 --mixed-batch 64 --seconds 0.6 --cpu-seconds 1.5 --sizes 128,256
          --config-timeout 20)
    limit=290
fi
start=$SECONDS
status=0
if [ "$smoke" = 1 ]; then
    # Self-test: a GPU count changed by one must fail the parity check.
    st=0
    # (its own per-configuration limit after the caller's options, which
    # may set a tiny one to test the resume path below)
    "$bin" "${adapter_args[@]}" "$@" --parity 2 --mixed 0 --no-paper-grid --sizes "" --no-cpu \
        --tamper --config-timeout 20 >/dev/null 2>&1 || st=$?
    if [ "$st" != 1 ]; then
        echo "device check: a tampered parity run exited with $st, not 1" >&2
        status=1
    fi
fi
from=0
# Each configuration has its own timeout inside the example; on one (exit
# 4) the run continues after it, within the overall limit.
while :; do
    left=$((limit - (SECONDS - start)))
    if [ "$left" -le 5 ]; then
        echo "device check: overall limit of ${limit} s reached" >&2
        status=1
        break
    fi
    st=0
    timeout "$left" "$bin" "${grid[@]}" --from "$from" "$@" | tee -a "$log" || st=$?
    if [ "$st" = 4 ]; then
        last=$(grep '"kind":"timeout"' "$log" | tail -n 1 | grep -o '"index":[0-9]*' | grep -o '[0-9]*$')
        from=$((last))
        status=1
        # Index 0 is a parity mode: go on with the grid, without parity.
        [ "$from" = 0 ] && grid+=(--parity 0)
        continue
    fi
    status=$((status > st ? status : st))
    break
done
if [ -n "$out" ]; then
    "$bin" --report "$log" >"$out/device-check-ranking.txt" || status=1
    cat "$out/device-check-ranking.txt" >&2
else
    "$bin" --report "$log" >&2 || status=1
    rm -f "$log"
fi
date -u +"device check finished %Y-%m-%dT%H:%M:%SZ (status $status)" >&2
exit "$status"
