//! Twin: a CPU mirror of the GPU solve kernel (`shaders/solve.wgsl`) that
//! counts the kernel's work, in the spirit of vello's CPU shaders.
//!
//! Input: a [`Lattice`], one realization's stored f32 weights and
//! [`TwinOptions`] (workgroup size W, Δ, where the weights live, how work is
//! assigned to lanes). Output: a [`TwinRun`] — the converged distances (f32
//! bits, [`BIG`] = unreached, as on the device), the exit, the traced path
//! and flag, and [`Counters`] of everything the kernel would do: rounds,
//! relaxations attempted / pruned / successful, atomics, the busiest lane's
//! relaxations per round, graph and weight bytes read and how many of the
//! weight reads start a new 32-byte sector (scattered) or stay in the
//! lane's previous one (contiguous).
//!
//! What is mirrored exactly (docs/gpu.md §2, §4 and §10): the round
//! protocol (the counters of round r are read at the start of round r + 1,
//! thr ← max(thr, far_min) + Δ in f32 when no near node is left), the
//! interleaved bitmaps (node v is bit v >> word_shift of word v & (words − 1);
//! invocation i scans words i, i + W, …), the pruning by the best sink
//! (loaded once per round), the single f32 addition, the exit and the
//! predecessor rules, and both lane works of the kernel ([`LaneWork`]:
//! shaders/lanes_node.wgsl, shaders/lanes_arc.wgsl with its queue capacity
//! and overflow rule). The two memory variants run the same code with other
//! accessors, so they do the same work; the [`model`] charges the scratch
//! accesses to shared or global memory. [`WeightOrder::Arc`] is an
//! alternative the kernel does not implement (docs/gpu.md §10.3).
//!
//! The schedule: the kernel's atomics may interleave in any order; the twin
//! runs one legal interleaving, lockstep by item — in step k every lane
//! processes its k-th active node (in lane order 0, 1, …, W − 1) — which is
//! close to how a SIMT machine advances the lanes of a workgroup. Every
//! legal interleaving converges to the same distances (docs/gpu.md §5.1);
//! the counts depend on the interleaving a little, not on its shape.

pub mod model;

use crate::backend::kernel::{bitmap_words, mean_cost, near_width};
use serde::Serialize;

use crate::engine::lattice::{Lattice, NOT_SINK};
use crate::engine::path::{PathFlag, Step};

/// Bits of 1e30, the kernel's finite "unreached" sentinel (`BIG` in
/// solve.wgsl).
pub const BIG: u32 = 0x7149_F2CA;
const NONE: u32 = u32::MAX;
/// Bytes of a memory sector (the unit of NVIDIA's L1/L2 traffic).
pub const SECTOR_BYTES: u64 = 32;
/// Lanes that advance together (a warp, a SIMD group); used for
/// [`Counters::warp_relaxations`].
pub const WARP: u32 = 32;

/// Where a realization's bond weights live (option (a) of docs/gpu.md §10.3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WeightOrder {
    /// One weight per bond, indexed by bond (what the kernel does):
    /// a node's weights are scattered over the realization's slice.
    #[default]
    Bond,
    /// One weight per CSR arc (each bond twice), in CSR order: a node's
    /// weights are contiguous. Same values, twice the bytes.
    Arc,
}

/// Entries of the kernel's arc queue by default (`QUEUE_CAP` of
/// shaders/lanes_arc.wgsl, `GpuOptions::arc_queue`): the near nodes of one
/// round it can deal over lanes; further ones are relaxed by the lane that
/// found them.
pub const ARC_QUEUE_CAP: u32 = 1024;
/// Nodes with more arcs than this are never queued (`MAX_QUEUED_DEGREE` of
/// shaders/lanes_arc.wgsl: keeps the queue's arc offsets below 2^21).
pub const MAX_QUEUED_DEGREE: u32 = 2047;

/// How a round's work is assigned to lanes (option (b) of docs/gpu.md §10.3; the
/// kernel's lane work, shaders/lanes_node.wgsl and shaders/lanes_arc.wgsl).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LaneWork {
    /// A lane relaxes every arc of the near nodes of its bitmap words (the
    /// default of every plan rule).
    #[default]
    Node,
    /// The near nodes found in the scan are appended to a workgroup queue
    /// (at most [`TwinOptions::queue_cap`] per round, each with the distance read at
    /// the scan), and after a barrier their arcs are dealt round-robin over
    /// all lanes, so that one hot node's neighbours are spread: the busiest
    /// lane does ⌈arcs / W⌉ relaxations per round. The twin queues in lane
    /// order (one legal order of the kernel's atomics).
    Arc,
}

/// Knobs of the twin: the kernel's overrides and the alternatives of
/// docs/gpu.md §10.3.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TwinOptions {
    /// Invocations per workgroup (`WG_SIZE`).
    pub workgroup_size: u32,
    /// Width of the near bucket (`DELTA`), in the units of the weights.
    pub delta: f32,
    /// Where the weights live.
    pub weights: WeightOrder,
    /// How the relaxations are dealt to lanes.
    pub lanes: LaneWork,
    /// [`LaneWork::Arc`] only: entries of the arc queue (`QUEUE_CAP`).
    pub queue_cap: u32,
}

impl TwinOptions {
    /// The kernel as the GPU backend configures it today for `lattice`:
    /// 256 invocations, Δ = [`near_width`] of `delta_factor` mean base costs,
    /// weights by bond, lanes by node.
    pub fn kernel(lattice: &Lattice, delta_factor: f64) -> Self {
        TwinOptions {
            workgroup_size: 256,
            delta: near_width(mean_cost(&lattice.base_cost), delta_factor),
            weights: WeightOrder::Bond,
            lanes: LaneWork::Node,
            queue_cap: ARC_QUEUE_CAP,
        }
    }
}

/// The work of one realization (or, summed, of several).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Counters {
    /// Relaxation rounds (barrier steps), as `RealizationResult::rounds`.
    pub rounds: u64,
    /// Rounds that started by raising the threshold (no near node left).
    pub threshold_raises: u64,
    /// Active nodes whose arcs were relaxed (d < thr).
    pub nodes_relaxed: u64,
    /// Active nodes put back into the far set (d ≥ thr).
    pub nodes_deferred: u64,
    /// Active nodes dropped by the best-sink bound.
    pub nodes_pruned: u64,
    /// Relaxations attempted: arcs of relaxed nodes, one weight read each.
    pub relaxations: u64,
    /// Candidates above the best sink, not written.
    pub relaxations_pruned: u64,
    /// Relaxations whose `atomicMin` lowered the distance.
    pub relaxations_won: u64,
    /// Atomic operations on distances (`atomicMin`, init and final loads
    /// excluded).
    pub atomics_dist: u64,
    /// Atomic operations on the active bitmaps (`atomicExchange` of every
    /// word each round, `atomicOr` per won relaxation and per deferred word).
    pub atomics_bitmap: u64,
    /// Atomics on the workgroup's counters (round flags, far_min,
    /// best_sink, exit rank, predecessor pick).
    pub atomics_control: u64,
    /// `atomicAdd`s into the grid differences (rasterization).
    pub atomics_raster: u64,
    /// Σ over rounds of the busiest lane's relaxations: the latency-bound
    /// critical path of the solve, in relaxations.
    pub busiest_lane: u64,
    /// Σ over rounds and warps of the warp's busiest lane's relaxations:
    /// the issue slots a SIMT machine spends (times [`WARP`] lanes).
    pub warp_relaxations: u64,
    /// Σ over rounds of the bitmap words the busiest lane scans.
    pub busiest_lane_words: u64,
    /// [`LaneWork::Arc`] only: Σ over rounds of the arcs the busiest
    /// scanning lane writes into the workgroup's queue.
    pub busiest_lane_enqueued: u64,
    /// Bytes read from the `graph` buffer (CSR, sink ranks, crossings).
    pub graph_bytes: u64,
    /// Bytes of weights read (4 per relaxation and per predecessor test).
    pub weight_bytes: u64,
    /// Weight reads that start a new 32-byte sector for their lane.
    pub weight_reads_scattered: u64,
    /// Weight reads within the sector of the lane's previous weight read.
    pub weight_reads_contiguous: u64,
    /// Distinct 32-byte weight sectors touched (a lower bound on the
    /// weight traffic from DRAM).
    pub weight_sectors_unique: u64,
    /// Reads and atomics on the distances and bitmaps (workgroup or
    /// storage scratch, 4 bytes each), initialisation included.
    pub scratch_accesses: u64,
    /// Steps of the traced path.
    pub path_steps: u64,
}

impl Counters {
    /// Adds `o` into `self` field by field.
    pub fn add(&mut self, o: &Counters) {
        macro_rules! sum {
            ($($f:ident),*) => { $( self.$f += o.$f; )* };
        }
        sum!(
            rounds,
            threshold_raises,
            nodes_relaxed,
            nodes_deferred,
            nodes_pruned,
            relaxations,
            relaxations_pruned,
            relaxations_won,
            atomics_dist,
            atomics_bitmap,
            atomics_control,
            atomics_raster,
            busiest_lane,
            warp_relaxations,
            busiest_lane_words,
            busiest_lane_enqueued,
            graph_bytes,
            weight_bytes,
            weight_reads_scattered,
            weight_reads_contiguous,
            weight_sectors_unique,
            scratch_accesses,
            path_steps
        );
    }

    /// Every atomic operation.
    pub fn atomics(&self) -> u64 {
        self.atomics_dist + self.atomics_bitmap + self.atomics_control + self.atomics_raster
    }
}

/// What the twin returns for one realization.
#[derive(Clone, Debug, PartialEq)]
pub struct TwinRun {
    /// Converged distances (f32 bits); [`BIG`] where nothing arrived. Exact
    /// for every node with d ≤ d(exit), like the kernel's.
    pub dist: Vec<u32>,
    /// The exit (cheapest sink, lowest rank on ties), `None` if no sink was
    /// reached.
    pub exit: Option<u32>,
    /// The path from the exit back to the source (as `path::trace`), as far
    /// as it was walked.
    pub steps: Vec<Step>,
    /// `None` when the path reached the source, else why not.
    pub flag: Option<PathFlag>,
    /// The work done.
    pub counters: Counters,
}

/// Per-lane sector tracker for the weight reads of one realization.
struct WeightReads {
    last: Vec<u64>,
    seen: Vec<u64>,
}

impl WeightReads {
    fn new(lanes: usize, words: usize) -> Self {
        WeightReads {
            last: vec![u64::MAX; lanes],
            seen: vec![0; (words / 8 + 1).div_ceil(64)],
        }
    }

    /// Lane `lane` reads weight word `addr`.
    fn read(&mut self, c: &mut Counters, lane: usize, addr: u64) {
        let sector = addr * 4 / SECTOR_BYTES;
        c.weight_bytes += 4;
        if self.last[lane] == sector {
            c.weight_reads_contiguous += 1;
        } else {
            c.weight_reads_scattered += 1;
            self.last[lane] = sector;
        }
        let (w, b) = ((sector / 64) as usize, sector % 64);
        if self.seen[w] & (1 << b) == 0 {
            self.seen[w] |= 1 << b;
            c.weight_sectors_unique += 1;
        }
    }
}

/// Runs the kernel's algorithm on one realization (`weights`: one f32 per
/// bond, as stored on the device) and counts its work.
pub fn solve(lattice: &Lattice, weights: &[f32], opts: &TwinOptions) -> TwinRun {
    assert_eq!(weights.len(), lattice.bonds.len(), "one weight per bond");
    let wg = opts.workgroup_size.max(1) as usize;
    let n = lattice.nodes();
    let words = bitmap_words(n as u32) as usize;
    let shift = words.trailing_zeros();
    let delta = opts.delta;
    let arc_weights = opts.weights == WeightOrder::Arc;
    let mut c = Counters::default();
    let weight_words = if arc_weights {
        lattice.adj.len()
    } else {
        lattice.bonds.len()
    };
    let mut wr = WeightReads::new(wg, weight_words);
    // Address of the weight of CSR arc i (bond b).
    let waddr = |i: usize, b: u32| -> u64 { if arc_weights { i as u64 } else { u64::from(b) } };

    // Initialisation.
    let mut dist = vec![BIG; n];
    let mut act = [vec![0u32; words], vec![0u32; words]];
    c.scratch_accesses += (n + 2 * words) as u64 + 2;
    let src = lattice.source as usize;
    dist[src] = 0;
    act[0][src & (words - 1)] |= 1 << (src >> shift);
    let (mut cnt_any, mut cnt_near, mut far_min) = (true, true, BIG);
    let mut best_sink = BIG;
    c.atomics_control += 3;

    let mut p = 0usize;
    let mut thr = delta;
    // Per-lane work lists of one round.
    let mut lane_nodes: Vec<Vec<u32>> = vec![Vec::new(); wg];
    let mut lane_relax = vec![0u64; wg];
    let mut lane_queue = vec![0u64; wg];
    let mut near_list: Vec<(u32, u32)> = Vec::new();
    // Round in which a word last had far bits put back.
    let mut far_round = vec![0u64; words];
    loop {
        // Round start: invocation 0 reads and clears the counters.
        let (any, near, fmin) = (cnt_any, cnt_near, far_min);
        cnt_any = false;
        cnt_near = false;
        far_min = BIG;
        c.atomics_control += 3;
        if !any {
            break;
        }
        if !near {
            thr = thr.max(f32::from_bits(fmin)) + delta;
            c.threshold_raises += 1;
        }
        c.rounds += 1;
        let q = 1 - p;
        let best = best_sink;
        // Every lane takes each of its words (the bitmap of this round is
        // only read, the next one only written, so the lists are fixed).
        for l in lane_nodes.iter_mut() {
            l.clear();
        }
        for wi in 0..words {
            let mut m = std::mem::take(&mut act[p][wi]);
            c.atomics_bitmap += 1;
            c.scratch_accesses += 1;
            while m != 0 {
                let b = m.trailing_zeros();
                m &= m - 1;
                lane_nodes[wi % wg].push((b << shift) | wi as u32);
            }
        }
        c.busiest_lane_words += words.div_ceil(wg) as u64;
        lane_relax.fill(0);
        lane_queue.fill(0);
        let mut l_any = vec![false; wg];
        let mut l_near = vec![false; wg];
        let mut l_min = vec![BIG; wg];
        let steps = lane_nodes.iter().map(Vec::len).max().unwrap_or(0);

        // One relaxation of arc i of v (at distance dv) by lane `lane`.
        let relax = |lane: usize,
                     dv: f32,
                     i: usize,
                     dist: &mut [u32],
                     act_q: &mut [u32],
                     best_sink: &mut u32,
                     c: &mut Counters,
                     wr: &mut WeightReads,
                     l_any: &mut [bool],
                     l_near: &mut [bool],
                     l_min: &mut [u32],
                     lane_relax: &mut [u64]| {
            let a = lattice.adj[i];
            c.graph_bytes += 8;
            c.relaxations += 1;
            lane_relax[lane] += 1;
            wr.read(c, lane, waddr(i, a.bond));
            let cb = (dv + weights[a.bond as usize]).to_bits();
            if cb > best {
                c.relaxations_pruned += 1;
                return;
            }
            let u = a.node as usize;
            let old = dist[u];
            dist[u] = old.min(cb);
            c.atomics_dist += 1;
            c.scratch_accesses += 1;
            if cb < old {
                c.relaxations_won += 1;
                act_q[u & (words - 1)] |= 1 << (u >> shift);
                c.atomics_bitmap += 1;
                c.scratch_accesses += 1;
                l_any[lane] = true;
                if f32::from_bits(cb) < thr {
                    l_near[lane] = true;
                } else {
                    l_min[lane] = l_min[lane].min(cb);
                }
                c.graph_bytes += 4;
                if lattice.sink_rank[u] != NOT_SINK {
                    *best_sink = (*best_sink).min(cb);
                    c.atomics_control += 1;
                }
            }
        };

        near_list.clear();
        let [a0, a1] = &mut act;
        let act_q: &mut [u32] = if q == 0 { a0 } else { a1 };
        for k in 0..steps {
            for lane in 0..wg {
                let Some(&v) = lane_nodes[lane].get(k) else {
                    continue;
                };
                let vi = v as usize;
                let dvb = dist[vi];
                c.scratch_accesses += 1;
                if dvb > best {
                    c.nodes_pruned += 1;
                    continue;
                }
                let dv = f32::from_bits(dvb);
                if dv >= thr {
                    // Back into the far set (the kernel ORs a word's far bits
                    // once, after the word).
                    c.nodes_deferred += 1;
                    let w = vi & (words - 1);
                    act_q[w] |= 1 << (vi >> shift);
                    if far_round[w] != c.rounds {
                        // One atomicOr per word with far bits.
                        far_round[w] = c.rounds;
                        c.atomics_bitmap += 1;
                    }
                    l_min[lane] = l_min[lane].min(dvb);
                    l_any[lane] = true;
                    continue;
                }
                c.nodes_relaxed += 1;
                c.graph_bytes += 8;
                // Lanes by arc: queue it if there is room (the ticket, then
                // the fill atomic); otherwise, and with lanes by node, the
                // lane relaxes its arcs at once.
                let deg = lattice.offsets[vi + 1] - lattice.offsets[vi];
                let queued = opts.lanes == LaneWork::Arc && deg <= MAX_QUEUED_DEGREE && {
                    c.atomics_control += 1;
                    near_list.len() < opts.queue_cap as usize
                };
                if queued {
                    near_list.push((v, dvb));
                    lane_queue[lane] += u64::from(deg);
                    c.atomics_control += 1;
                } else {
                    for i in lattice.offsets[vi] as usize..lattice.offsets[vi + 1] as usize {
                        relax(
                            lane,
                            dv,
                            i,
                            &mut dist,
                            act_q,
                            &mut best_sink,
                            &mut c,
                            &mut wr,
                            &mut l_any,
                            &mut l_near,
                            &mut l_min,
                            &mut lane_relax,
                        );
                    }
                }
            }
        }
        if opts.lanes == LaneWork::Arc && !near_list.is_empty() {
            // The queue in slot order (the kernel's one atomicAdd per entry
            // hands out slot and arc offset together), then arc j of the
            // round goes to lane j mod W, lockstep by arc.
            let arcs: Vec<(u32, usize)> = near_list
                .iter()
                .flat_map(|&(v, dvb)| {
                    let (s, e) = (
                        lattice.offsets[v as usize] as usize,
                        lattice.offsets[v as usize + 1] as usize,
                    );
                    (s..e).map(move |i| (dvb, i))
                })
                .collect();
            c.scratch_accesses += 2 * near_list.len() as u64;
            for (j, &(dvb, i)) in arcs.iter().enumerate() {
                relax(
                    j % wg,
                    f32::from_bits(dvb),
                    i,
                    &mut dist,
                    act_q,
                    &mut best_sink,
                    &mut c,
                    &mut wr,
                    &mut l_any,
                    &mut l_near,
                    &mut l_min,
                    &mut lane_relax,
                );
            }
        }
        // One atomic per invocation and flag, not per relaxation.
        for lane in 0..wg {
            if l_any[lane] {
                cnt_any = true;
                c.atomics_control += 1;
            }
            if l_near[lane] {
                cnt_near = true;
                c.atomics_control += 1;
            }
            if l_min[lane] != BIG {
                far_min = far_min.min(l_min[lane]);
                c.atomics_control += 1;
            }
        }
        c.busiest_lane += lane_relax.iter().copied().max().unwrap_or(0);
        c.busiest_lane_enqueued += lane_queue.iter().copied().max().unwrap_or(0);
        c.warp_relaxations += lane_relax
            .chunks(WARP as usize)
            .map(|w| w.iter().copied().max().unwrap_or(0))
            .sum::<u64>();
        p = q;
    }

    // Exit: the sink with the smallest distance, lowest rank on ties.
    let mut exit = None;
    if best_sink != BIG {
        for &s in &lattice.sinks {
            c.graph_bytes += 4;
            c.scratch_accesses += 1;
            if dist[s as usize] == best_sink {
                // Sinks are in rank order: the first match is the lowest rank.
                exit = exit.or(Some(s));
                c.atomics_control += 1;
            }
        }
    }
    let (steps, flag) = match exit {
        None => (Vec::new(), Some(PathFlag::NoExit)),
        Some(e) => walk(lattice, weights, &dist, e, &mut c, &mut wr, &waddr),
    };
    TwinRun {
        dist,
        exit,
        steps,
        flag,
        counters: c,
    }
}

/// The kernel's backtrack: the lowest CSR index among the strict
/// predecessor candidates (all lanes test the row at once), at most
/// `nodes` steps. The rasterization (mark toggles and row emission) is
/// counted by [`count_raster`] for traced paths.
#[allow(
    clippy::too_many_arguments,
    reason = "the walk reads the kernel's per-realization state, each a separate WGSL binding"
)]
fn walk(
    lattice: &Lattice,
    weights: &[f32],
    dist: &[u32],
    exit: u32,
    c: &mut Counters,
    wr: &mut WeightReads,
    waddr: &dyn Fn(usize, u32) -> u64,
) -> (Vec<Step>, Option<PathFlag>) {
    let n = lattice.nodes();
    let mut steps = Vec::new();
    let mut v = exit;
    while v != lattice.source {
        if steps.len() >= n {
            return (steps, Some(PathFlag::StepCap));
        }
        let dv = dist[v as usize];
        let (s, e) = (
            lattice.offsets[v as usize] as usize,
            lattice.offsets[v as usize + 1] as usize,
        );
        c.graph_bytes += 8;
        c.scratch_accesses += 1;
        let mut pick = NONE;
        for i in s..e {
            let a = lattice.adj[i];
            c.graph_bytes += 8;
            c.scratch_accesses += 1;
            // The lanes read consecutive CSR entries in one instruction: coalesced.
            wr.read(c, 0, waddr(i, a.bond));
            let du = dist[a.node as usize];
            if du < dv
                && (f32::from_bits(du) + weights[a.bond as usize]).to_bits() == dv
                && pick == NONE
            {
                pick = i as u32;
            }
        }
        if pick == NONE {
            return (steps, Some(PathFlag::NoPredecessor));
        }
        c.atomics_control += 2;
        let a = lattice.adj[pick as usize];
        let upward = lattice.bonds[a.bond as usize][0] == a.node;
        // The picked entry (node, bond); the kernel no longer reads the
        // bond's lower endpoint (the parity raster needs no direction).
        c.graph_bytes += 8;
        steps.push(Step {
            bond: a.bond,
            upward,
        });
        c.path_steps += 1;
        v = a.node;
    }
    (steps, None)
}

/// Adds the rasterization of a traced path (docs/gpu.md §4.3): per step the
/// bond's crossing-table reads and one mark toggle (read and write) per
/// crossing cell; per realization the clearing and the row scan of the
/// `mark_words` words of marks; and one `atomicAdd` per crossing, an upper
/// bound on the entries the parity rule emits (`cells_of_bond`: per-bond
/// cell counts).
pub fn count_raster(
    c: &mut Counters,
    steps: &[Step],
    mark_words: u64,
    cells_of_bond: impl Fn(u32) -> u64,
) {
    for s in steps {
        let k = cells_of_bond(s.bond);
        c.atomics_raster += k;
        c.graph_bytes += 8 + 4 * k;
        c.scratch_accesses += 2 * k;
    }
    c.scratch_accesses += 2 * mark_words;
}

#[cfg(test)]
mod tests;
