// Memory variant "workgroup" of the solve kernel (prepended to solve.wgsl).
//
// The realization's distances and both active bitmaps live in workgroup
// memory. The arrays are sized by pipeline overrides, which the host sets
// from the lattice (rounded up so that lattices of similar size share one
// pipeline); it picks this variant only when they fit
// `max_compute_workgroup_storage_size`.
//
// Rust side: `backend::gpu::MemoryVariant::Workgroup`, overrides set in
// `backend::gpu::pipeline` (NODES_CAP >= Params.nodes, ACT_CAP >= 2 * Params.words).

override NODES_CAP: u32 = 1024u;
override ACT_CAP: u32 = 64u;

var<workgroup> wg_dist: array<atomic<u32>, NODES_CAP>;
var<workgroup> wg_act: array<atomic<u32>, ACT_CAP>;

// Nothing to bind: workgroup memory is private to the realization already.
fn mem_bind(slot: u32) {}

fn dist_load(v: u32) -> u32 { return atomicLoad(&wg_dist[v]); }
fn dist_store(v: u32, x: u32) { atomicStore(&wg_dist[v], x); }
fn dist_min(v: u32, x: u32) -> u32 { return atomicMin(&wg_dist[v], x); }

fn act_store(i: u32, x: u32) { atomicStore(&wg_act[i], x); }
fn act_take(i: u32) -> u32 { return atomicExchange(&wg_act[i], 0u); }
fn act_or(i: u32, m: u32) { atomicOr(&wg_act[i], m); }

// All state is in workgroup memory, so a workgroup barrier publishes it.
fn sync() { workgroupBarrier(); }
