// Lane work "arc" of the solve kernel (prepended to solve.wgsl).
//
// The scan appends the near nodes it finds to a workgroup queue (the CSR
// index of the node's first arc, the distance read at the scan, the running
// sum of the degrees before it);
// after a barrier, arc t of the round goes to lane t mod WG_SIZE, which
// finds its node by a binary search over the running sums. One hot node's
// arcs are so spread over lanes: the busiest lane does about
// arcs / WG_SIZE relaxations per round instead of a whole front's share.
// The price: QUEUE_CAP * 12 bytes of workgroup memory and one barrier per
// round.
//
// One atomicAdd on `q_fill` hands out both the slot (high bits) and the
// arc offset (low ARC_BITS bits), so the offsets grow with the slot
// whatever order the lanes arrive in. A node the queue has no room for
// (more than QUEUE_CAP near nodes in a round: `q_tickets` counts every
// attempt, so `q_fill` never holds more than QUEUE_CAP entries), or with
// more than MAX_QUEUED_DEGREE arcs (none on the project's lattices; with
// QUEUE_CAP <= 1024, which the host enforces, it keeps the count below 2^11
// and the offsets below 2^ARC_BITS), is relaxed at once by its lane, as
// in lane work "node". Relaxations commute (docs/gpu.md §5), so neither the
// queue order nor the fallback changes a single bit of the results.
//
// Rust side: `twin::LaneWork::Arc`, `twin::ARC_QUEUE_CAP` (QUEUE_CAP),
// `twin::MAX_QUEUED_DEGREE`, `backend::gpu::options::MAX_ARC_QUEUE`; the plan
// counts `twin::model::arc_queue_bytes` into the workgroup memory.

override QUEUE_CAP: u32 = 1024u;
const ARC_BITS: u32 = 21u;
const ARC_MASK: u32 = 0x1FFFFFu;
const MAX_QUEUED_DEGREE: u32 = 2047u;

var<workgroup> q_tickets: atomic<u32>;
var<workgroup> q_fill: atomic<u32>;
var<workgroup> q_start: array<u32, QUEUE_CAP>;
var<workgroup> q_row: array<u32, QUEUE_CAP>;
var<workgroup> q_dist: array<u32, QUEUE_CAP>;

// Round start (lane 0, before the barrier that opens the scan).
fn lanes_reset() {
    atomicStore(&q_tickets, 0u);
    atomicStore(&q_fill, 0u);
}

// A near node v at distance bits dvb, found by this lane's scan.
fn near_node(v: u32, dvb: u32, thr: f32, best: u32, q: u32) {
    let s = graph[lat.off_offsets + v];
    let deg = graph[lat.off_offsets + v + 1u] - s;
    if deg <= MAX_QUEUED_DEGREE && atomicAdd(&q_tickets, 1u) < QUEUE_CAP {
        let old = atomicAdd(&q_fill, (1u << ARC_BITS) | deg);
        let slot = old >> ARC_BITS;
        q_start[slot] = old & ARC_MASK;
        q_row[slot] = s;
        q_dist[slot] = dvb;
    } else {
        relax_row(v, bitcast<f32>(dvb), thr, best, q);
    }
}

// After the scan, in uniform control flow: deal the queued arcs over lanes.
fn near_flush(lid: u32, thr: f32, best: u32, q: u32) {
    // The queue is complete.
    workgroupBarrier();
    let fill = atomicLoad(&q_fill);
    let len = fill >> ARC_BITS;
    let arcs = fill & ARC_MASK;
    // Invariant: q_start[lo] <= t (q_start[0] = 0); t only grows.
    var lo = 0u;
    for (var t = lid; t < arcs; t += WG_SIZE) {
        var hi = len;
        while hi - lo > 1u {
            let mid = (lo + hi) / 2u;
            if q_start[mid] <= t {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        relax_arc(bitcast<f32>(q_dist[lo]), q_row[lo] + (t - q_start[lo]), thr, best, q);
    }
}
