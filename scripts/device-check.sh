#!/usr/bin/env bash
# Device check of the GPU backend, for a machine with an NVIDIA GPU.
#
# Builds the release example `device_check` (unless DEVICE_CHECK_BIN points
# at a prebuilt one), prints the adapters and their limits, runs GPU-vs-CPU
# parity on the paper-scale isotropic lattice (256 realizations, both memory
# variants) and benchmarks the paper-scale lattice plus 64², 128² and 256²
# square8 lattices (GPU in each variant that fits, and the CPU path), as
# JSON lines on stdout; a copy goes to $OUT/device-check.jsonl when OUT is
# set. The measurements are sized to finish in well under 5 minutes.
#
# Exit status: 0 all good, 1 parity failed or the GPU failed, 3 no adapter.
# Extra arguments go to the example (e.g. --delta 1 --batch 2048 --sizes 64).
set -euo pipefail
cd "$(dirname "$0")/.."

# Vulkan loader: some device machines ship without one; the device notes
# say to unpack libvulkan1 from .gl/*.deb (carried) in that case.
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

bin="${DEVICE_CHECK_BIN:-}"
if [ -z "$bin" ]; then
    echo "building release example device_check ..." >&2
    cargo build --release --example device_check >&2
    bin=target/release/examples/device_check
fi

{ nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>/dev/null || true; } >&2
date -u +"device check started %Y-%m-%dT%H:%M:%SZ" >&2

out="${OUT:-}"
log=/dev/null
if [ -n "$out" ]; then
    mkdir -p "$out"
    log="$out/device-check.jsonl"
fi
status=0
timeout 290 "$bin" --parity 256 --seconds 4 --cpu-seconds 2 --sizes 64,128,256 "$@" | tee "$log" || status=$?
date -u +"device check finished %Y-%m-%dT%H:%M:%SZ (status $status)" >&2
exit "$status"
