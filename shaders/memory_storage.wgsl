// Memory variant "storage" of the solve kernel (prepended to solve.wgsl).
//
// The realization's distances and both active bitmaps live in its own slice
// of a storage buffer: slot r owns words [r * stride, (r + 1) * stride) with
// stride = Params.stride >= nodes + 2 * words of every lattice in the chunk
// (distances first, then the two bitmaps). Used when the lattice is too large for workgroup memory; on a
// real GPU the slices of the resident workgroups stay in L2.
//
// Rust side: `backend::gpu::MemoryVariant::Storage`; the buffer is sized by
// `backend::gpu::layout::scratch_words`.

@group(0) @binding(5) var<storage, read_write> scratch: array<atomic<u32>>;

var<private> dist_base: u32;
var<private> act_base: u32;

fn mem_bind(slot: u32) {
    dist_base = slot * params.stride;
    act_base = dist_base + lat.nodes;
}

fn dist_load(v: u32) -> u32 { return atomicLoad(&scratch[dist_base + v]); }
fn dist_store(v: u32, x: u32) { atomicStore(&scratch[dist_base + v], x); }
fn dist_min(v: u32, x: u32) -> u32 { return atomicMin(&scratch[dist_base + v], x); }

fn act_store(i: u32, x: u32) { atomicStore(&scratch[act_base + i], x); }
fn act_take(i: u32) -> u32 { return atomicExchange(&scratch[act_base + i], 0u); }
fn act_or(i: u32, m: u32) { atomicOr(&scratch[act_base + i], m); }

// Distances are in storage and the round counters in workgroup memory:
// both must be published at the end of a round.
fn sync() {
    storageBarrier();
    workgroupBarrier();
}
