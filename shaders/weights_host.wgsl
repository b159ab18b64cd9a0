// Weights source "host" of the solve kernel (prepended to solve.wgsl).
//
// The host generated every bond weight with `Medium::fill_weights` and
// uploaded them: `lat.bonds` f32 per realization, realization r of the
// chunk at its job table entry's `wbase`. Nothing to prepare on the device.
//
// Rust side: `backend::gpu::GpuBackend` with device weights off (default).

@group(0) @binding(2) var<storage, read> weights: array<f32>;

fn weights_prepare(lid: u32, r: u32, wbase: u32) {}
