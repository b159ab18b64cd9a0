// Lane work "node" of the solve kernel (prepended to solve.wgsl).
//
// A lane relaxes every arc of each near node it finds in its own bitmap
// words, at once: no queue, no extra barrier. One hot node's arcs (19 on
// average on the isotropic lattice) all fall to the lane that owns it.
//
// Rust side: `twin::LaneWork::Node` (the default of every plan rule).

// Round start (lane 0, before the scan): nothing to reset.
fn lanes_reset() {}

// A near node v at distance bits dvb, found by this lane's scan.
fn near_node(v: u32, dvb: u32, thr: f32, best: u32, q: u32) {
    relax_row(v, bitcast<f32>(dvb), thr, best, q);
}

// After the scan, in uniform control flow: nothing was deferred.
fn near_flush(lid: u32, thr: f32, best: u32, q: u32) {}
