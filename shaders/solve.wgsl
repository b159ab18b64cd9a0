// Solve kernel: one workgroup per realization; a chunk may mix lattices.
//
// Input:  the chunk's lattices packed into `graph` (a GraphHeader table,
//         then per lattice: CSR offsets, CSR entries (node, bond), sinks
//         in tie order, sink rank per node, crossing
//         table per bond, base costs, first closure row per sink rank), the
//         job table `jobs` (per workgroup:
//         realization index, lattice, accumulator region, weights offset,
//         medium key and noise amplitude),
//         and the bond weights of `params.count` realizations (`weights`,
//         `lat.bonds` f32 each at the entry's `wbase`, generated on the host
//         or by weights_device.wgsl).
// Output: per realization its exit node and a flag (`results`), and the
//         crossing differences of every traced path added into its
//         accumulator region of `diff` (wrapping u32 = two's-complement i32,
//         one word per cell of its own grid at the entry's `region` offset;
//         a chunk may mix the points of a sweep, each with its own grid).
//         `marks` is scratch: per workgroup one bit per cell, the cells its
//         path's crossings toggled (src/raster.rs, the parity rule: along a
//         row the differences alternate +1, -1, ... from the left, so a path
//         that crosses itself still adds 0 or 1 to every cell).
//
// Rust mirrors: `Params` <-> `backend::gpu::layout::Params`,
//               `GraphHeader` <-> `backend::gpu::layout::GraphHeader`,
//               `WorkItem` <-> `backend::gpu::layout::WorkItem`,
//               `RealizationResult` <-> `backend::gpu::layout::RealizationResult`.
//
// The host prepends a memory variant (memory_workgroup.wgsl or
// memory_storage.wgsl: mem_bind, dist_*, act_*, sync), a weights source
// (weights_host.wgsl or weights_device.wgsl: the `weights` binding and
// weights_prepare) and a lane work (lanes_node.wgsl or lanes_arc.wgsl:
// lanes_reset, near_node, near_flush: how a round's near nodes' arcs are
// dealt to lanes).
//
// Determinism (docs/gpu.md §5): distances are atomic<u32> bit patterns of
// non-negative f32, whose integer order is the numeric order, so atomicMin
// is a float min. Every tentative distance is ONE f32 addition of a stored
// weight to a stored distance, so any relaxation order converges to the same
// bits as CPU Dijkstra. The predecessor, exit and backtrack rules below are
// the ones of src/path.rs, evaluated on the converged distances only.

struct Params {
    // Realizations in this chunk (workgroups beyond it return at once).
    count: u32,
    // Storage variant: scratch words per realization.
    stride: u32,
    // Lattices packed in `graph`.
    graphs: u32,
    // Device weights only: a zero the compiler cannot see (blocks FMA
    // contraction).
    zero: u32,
    // Words of `marks` per workgroup (one bit per cell of the largest grid).
    marks: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// One packed lattice: sizes, and the absolute offsets of its sections in
// `graph` (u32 words). The chunk's headers open `graph`, 20 words each.
struct GraphHeader {
    nodes: u32,
    bonds: u32,
    sinks: u32,
    source: u32,
    // Bitmap words per active set: ceil(nodes / 32) rounded up to a power
    // of two, 1 << word_shift.
    words: u32,
    word_shift: u32,
    off_offsets: u32,
    off_adj: u32,
    off_sinks: u32,
    off_sink_rank: u32,
    off_cross_offsets: u32,
    off_cross_cells: u32,
    // Base costs (f32 bits), read by device weights only.
    off_base_cost: u32,
    // Per sink rank, the first row a path ending there is closed through
    // along the left wall (grid_nz: none).
    off_closure: u32,
    // The evaluation grid of the crossing table: cells across, rows.
    grid_ny: u32,
    grid_nz: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
}

// The job table: what workgroup r of the chunk solves.
struct WorkItem {
    // Realization index k (64-bit): the medium key of its weights.
    k_lo: u32,
    k_hi: u32,
    // Which packed lattice.
    graph: u32,
    // Word offset in `diff` of its accumulator region (one batch of one
    // point's accumulator; as many words as that point's grid has cells).
    region: u32,
    // Word offset of its weights in `weights`.
    wbase: u32,
    // Device weights only: its medium's Philox key and noise amplitude
    // (f32 bits); a chunk may mix media.
    key0: u32,
    key1: u32,
    delta_bits: u32,
}

struct RealizationResult {
    // Exit node (a sink), or NONE.
    exit: u32,
    // FLAG_* below; 0 means the workgroup never wrote its result.
    flag: u32,
    // Relaxation rounds (barrier steps) the solve took.
    rounds: u32,
    // Path steps walked.
    steps: u32,
}

// Bits of 1e30: the finite "unreached" sentinel. 1e30 + w == 1e30 for every
// weight, so it can never satisfy the predecessor test, and it is larger
// than every real distance. (Inf would be indeterminate under WGSL's
// finite-math rules.)
const BIG: u32 = 0x7149F2CAu;
const NONE: u32 = 0xFFFFFFFFu;

const FLAG_OK: u32 = 1u;
const FLAG_NO_EXIT: u32 = 2u;
const FLAG_NO_PREDECESSOR: u32 = 3u;
const FLAG_STEP_CAP: u32 = 4u;

override WG_SIZE: u32 = 256u;
// Width of the near bucket (same units as the weights).
override DELTA: f32 = 1.0;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> graph: array<u32>;
@group(0) @binding(3) var<storage, read_write> results: array<RealizationResult>;
@group(0) @binding(4) var<storage, read_write> diff: array<atomic<u32>>;
@group(0) @binding(6) var<storage, read> jobs: array<WorkItem>;
// Written by lane 0 during the walk, read by every lane after a barrier;
// never by two workgroups (each owns `params.marks` words).
@group(0) @binding(7) var<storage, read_write> marks: array<u32>;

// This workgroup's job table entry and lattice header (set first in main).
var<private> item: WorkItem;
var<private> lat: GraphHeader;
// First word of this workgroup's marks.
var<private> mark_base: u32;

fn load_header(g: u32) -> GraphHeader {
    let b = 20u * g;
    return GraphHeader(
        graph[b], graph[b + 1u], graph[b + 2u], graph[b + 3u],
        graph[b + 4u], graph[b + 5u], graph[b + 6u], graph[b + 7u],
        graph[b + 8u], graph[b + 9u], graph[b + 10u], graph[b + 11u],
        graph[b + 12u], graph[b + 13u], graph[b + 14u], graph[b + 15u],
        graph[b + 16u], graph[b + 17u], graph[b + 18u], graph[b + 19u],
    );
}

// Active bitmaps interleave nodes: node v is bit v >> word_shift of word
// v & (words - 1). Consecutive node indices (a row of a square lattice,
// hence a stretch of the front) land in different words, so they are spread
// over invocations instead of piling up on one.

// Per-round flags: some node is pending / some pending node is near.
var<workgroup> cnt_any: atomic<u32>;
var<workgroup> cnt_near: atomic<u32>;
// Smallest distance among pending far nodes (bits).
var<workgroup> far_min: atomic<u32>;
// Smallest distance of any sink so far: an upper bound on the exit's.
var<workgroup> best_sink: atomic<u32>;
var<workgroup> exit_rank: atomic<u32>;
// Round control, read by every invocation through workgroupUniformLoad.
var<workgroup> ctl: vec4<u32>;

// Walk state, published to every invocation through workgroupUniformLoad:
// (current node, steps so far, flag: 0 while walking, 0).
var<workgroup> walk_state: vec4<u32>;
// Lowest CSR index among the current node's predecessor candidates.
var<workgroup> pick: atomic<u32>;

// This invocation's flags of the current round, folded into the workgroup
// counters once per round (not once per relaxation).
var<private> l_any: bool;
var<private> l_near: bool;
var<private> l_min: u32;

// Relaxes CSR arc i of a node at distance dv in a round with threshold thr,
// best-sink bound `best`, writing the next active bitmap q.
fn relax_arc(dv: f32, i: u32, thr: f32, best: u32, q: u32) {
    let u = graph[lat.off_adj + 2u * i];
    let bond = graph[lat.off_adj + 2u * i + 1u];
    // The single f32 addition of the determinism contract.
    let cb = bitcast<u32>(dv + weights[item.wbase + bond]);
    if cb > best {
        return;
    }
    let old = dist_min(u, cb);
    if cb < old {
        act_or(q * lat.words + (u & (lat.words - 1u)), 1u << (u >> lat.word_shift));
        l_any = true;
        if bitcast<f32>(cb) < thr {
            l_near = true;
        } else {
            l_min = min(l_min, cb);
        }
        if graph[lat.off_sink_rank + u] != NONE {
            atomicMin(&best_sink, cb);
        }
    }
}

// Relaxes every arc of node v (at distance dv) on this lane.
fn relax_row(v: u32, dv: f32, thr: f32, best: u32, q: u32) {
    let s = graph[lat.off_offsets + v];
    let e = graph[lat.off_offsets + v + 1u];
    for (var i = s; i < e; i++) {
        relax_arc(dv, i, thr, best, q);
    }
}

fn toggle(c: u32) {
    marks[mark_base + (c >> 5u)] ^= 1u << (c & 31u);
}

// Lane 0 only: toggles the mark of every crossing of bond b.
fn mark_crossings(b: u32) {
    let s = graph[lat.off_cross_offsets + b];
    let e = graph[lat.off_cross_offsets + b + 1u];
    for (var i = s; i < e; i++) {
        toggle(graph[lat.off_cross_cells + i]);
    }
}

// After a traced path's marks are complete and published: each lane takes
// rows, walks their marked cells from the left and adds +1, -1, +1, ... to
// the accumulator region (the parity rule of src/raster.rs). Reads only, so
// two lanes may share a word at a row boundary.
fn emit_rows(lid: u32) {
    let ny = lat.grid_ny;
    for (var j = lid; j < lat.grid_nz; j += WG_SIZE) {
        let first = j * ny;
        let end = first + ny;
        var inside = false;
        let last = (end - 1u) / 32u;
        for (var w = first / 32u; w <= last; w++) {
            var m = marks[mark_base + w];
            let lo = w << 5u;
            if first > lo {
                m &= ~((1u << (first - lo)) - 1u);
            }
            if end - lo < 32u {
                m &= (1u << (end - lo)) - 1u;
            }
            while m != 0u {
                let c = lo + firstTrailingBit(m);
                m &= m - 1u;
                atomicAdd(&diff[item.region + c], select(1u, NONE, inside));
                inside = !inside;
            }
        }
    }
}

// Walks back from `exit` for at most `max_steps` steps, toggling the marks
// of each step's crossings. Returns (steps, flag), uniform across the
// workgroup.
//
// The predecessor of v is the first CSR neighbour u with d[u] < d[v] and
// bits(f32(d[u]) + w) == d[v] (src/path.rs). The workgroup tests all
// neighbours at once and keeps the lowest CSR index with an atomicMin, so
// a step costs two barriers instead of deg(v) dependent loads on one lane.
// Must be called from uniform control flow.
fn walk(lid: u32, exit: u32, wbase: u32, max_steps: u32) -> vec2<u32> {
    if lid == 0u {
        var flag = 0u;
        if exit == lat.source {
            flag = FLAG_OK;
        } else if max_steps == 0u {
            flag = FLAG_STEP_CAP;
        }
        walk_state = vec4<u32>(exit, 0u, flag, 0u);
        atomicStore(&pick, NONE);
    }
    loop {
        let st = workgroupUniformLoad(&walk_state);
        if st.z != 0u {
            return st.yz;
        }
        let v = st.x;
        let dv = dist_load(v);
        let s = graph[lat.off_offsets + v];
        let e = graph[lat.off_offsets + v + 1u];
        for (var i = s + lid; i < e; i += WG_SIZE) {
            let u = graph[lat.off_adj + 2u * i];
            let b = graph[lat.off_adj + 2u * i + 1u];
            let du = dist_load(u);
            if du < dv && bitcast<u32>(bitcast<f32>(du) + weights[wbase + b]) == dv {
                atomicMin(&pick, i);
            }
        }
        workgroupBarrier();
        if lid == 0u {
            let i = atomicExchange(&pick, NONE);
            if i == NONE {
                walk_state.z = FLAG_NO_PREDECESSOR;
            } else {
                let u = graph[lat.off_adj + 2u * i];
                let b = graph[lat.off_adj + 2u * i + 1u];
                mark_crossings(b);
                let steps = st.y + 1u;
                var flag = 0u;
                if u == lat.source {
                    flag = FLAG_OK;
                } else if steps >= max_steps {
                    flag = FLAG_STEP_CAP;
                }
                walk_state = vec4<u32>(u, steps, flag, 0u);
            }
        }
    }
    // Unreachable: the loop only returns.
    return vec2<u32>(0u, FLAG_STEP_CAP);
}

@compute @workgroup_size(WG_SIZE)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    // 2-D dispatch when a chunk has more workgroups than one dimension allows.
    let r = wid.x + wid.y * nwg.x;
    if r >= params.count {
        return;
    }
    item = jobs[r];
    lat = load_header(item.graph);
    mem_bind(r);
    mark_base = r * params.marks;
    let n = lat.nodes;
    let words = lat.words;
    let shift = lat.word_shift;
    let wbase = item.wbase;
    let src = lat.source;

    // Explicit initialisation (the pipeline skips zero-filling workgroup memory).
    for (var i = lid; i < n; i += WG_SIZE) {
        dist_store(i, BIG);
    }
    for (var i = lid; i < 2u * words; i += WG_SIZE) {
        act_store(i, 0u);
    }
    // This grid's marks (the words of the previous realization in the slot).
    let grid_words = (lat.grid_ny * lat.grid_nz + 31u) / 32u;
    for (var i = lid; i < grid_words; i += WG_SIZE) {
        marks[mark_base + i] = 0u;
    }
    weights_prepare(lid, r, wbase);
    // The cleared marks must be visible to lane 0's walk (sync() alone
    // publishes only workgroup memory in the workgroup variant).
    storageBarrier();
    if lid == 0u {
        atomicStore(&far_min, BIG);
        atomicStore(&best_sink, BIG);
        atomicStore(&exit_rank, NONE);
    }
    sync();
    if lid == 0u {
        dist_store(src, 0u);
        act_or(src & (words - 1u), 1u << (src >> shift));
        atomicStore(&cnt_any, 1u);
        atomicStore(&cnt_near, 1u);
    }

    // Near-far rounds: process pending nodes with d < thr, defer the others;
    // raise thr when no near node is left.
    var p = 0u;
    var thr = DELTA;
    var rounds = 0u;
    loop {
        if lid == 0u {
            ctl = vec4<u32>(
                atomicExchange(&cnt_any, 0u),
                atomicExchange(&cnt_near, 0u),
                atomicExchange(&far_min, BIG),
                0u,
            );
            lanes_reset();
        }
        // Contains the barrier that ends the previous round; the value is
        // uniform, so the loop's barriers stay in uniform control flow.
        let c = workgroupUniformLoad(&ctl);
        if c.x == 0u {
            break;
        }
        if c.y == 0u {
            // Jump straight to the cheapest pending node, then one bucket on.
            thr = max(thr, bitcast<f32>(c.z)) + DELTA;
        }
        rounds++;
        let q = 1u - p;
        // Nodes above the best sink's distance cannot lie on the exit's path
        // nor be a predecessor candidate on it (their d exceeds the exit's).
        let best = atomicLoad(&best_sink);
        l_any = false;
        l_near = false;
        l_min = BIG;
        for (var wi = lid; wi < words; wi += WG_SIZE) {
            var m = act_take(p * words + wi);
            var far = 0u;
            while m != 0u {
                let b = firstTrailingBit(m);
                m &= m - 1u;
                let v = (b << shift) | wi;
                let dvb = dist_load(v);
                if dvb > best {
                    continue;
                }
                if bitcast<f32>(dvb) >= thr {
                    far |= 1u << b;
                    l_min = min(l_min, dvb);
                    continue;
                }
                near_node(v, dvb, thr, best, q);
            }
            if far != 0u {
                act_or(q * words + wi, far);
                l_any = true;
            }
        }
        near_flush(lid, thr, best, q);
        // One atomic per invocation and round, not per relaxation.
        if l_any {
            atomicOr(&cnt_any, 1u);
        }
        if l_near {
            atomicOr(&cnt_near, 1u);
        }
        if l_min != BIG {
            atomicMin(&far_min, l_min);
        }
        p = q;
        sync();
    }

    // Exit: the sink with the smallest distance, lowest rank on ties.
    let best = atomicLoad(&best_sink);
    if best != BIG {
        for (var i = lid; i < lat.sinks; i += WG_SIZE) {
            if dist_load(graph[lat.off_sinks + i]) == best {
                atomicMin(&exit_rank, i);
            }
        }
    }
    sync();

    // Backtrack and rasterize, the whole workgroup in lockstep.
    let rank = atomicLoad(&exit_rank);
    // Uniform copy of the exit rank (the branch below contains barriers).
    if lid == 0u {
        walk_state = vec4<u32>(rank, 0u, 0u, 0u);
    }
    let urank = workgroupUniformLoad(&walk_state).x;
    var res: RealizationResult;
    res.rounds = rounds;
    if urank == NONE {
        res.exit = NONE;
        res.flag = FLAG_NO_EXIT;
        res.steps = 0u;
    } else {
        let exit = graph[lat.off_sinks + urank];
        let w = walk(lid, exit, wbase, n);
        if lid == 0u && w.y == FLAG_OK {
            // The closure along the left wall of an axis exit: a crossing
            // at k = 0 in every row from its first.
            for (var j = graph[lat.off_closure + urank]; j < lat.grid_nz; j++) {
                toggle(j * lat.grid_ny);
            }
        }
        // Publish lane 0's marks to every lane.
        storageBarrier();
        workgroupBarrier();
        // Flagged realizations add nothing (as on the CPU).
        if w.y == FLAG_OK {
            emit_rows(lid);
        }
        res.exit = exit;
        res.flag = w.y;
        res.steps = w.x;
    }
    if lid == 0u {
        results[r] = res;
    }
}
