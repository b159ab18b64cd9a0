//! Device model: a first-order throughput estimate of the solve kernel on a
//! named GPU, from the twin's counters and a table of published specs.
//!
//! Input: a [`Profile`] (the twin's mean counters per realization of one
//! scenario, plus the lattice's sizes and the host's measured rates of
//! weight generation and lattice building, [`HostRates`]) and a
//! [`DeviceSpec`]. Output: an [`Estimate`] per
//! weights mode and memory variant — resident workgroups, the time each
//! bound allows, the binding one, realizations per second.
//!
//! The model (docs/gpu.md §10 states it with its assumptions): every bound
//! is a time per realization, they overlap (double-buffered chunks, many
//! resident workgroups), so the estimate is their maximum:
//!
//! - latency: one workgroup's critical path — Σ over rounds of the busiest
//!   lane's relaxations × cycles per dependent relaxation, plus a fixed cost
//!   per round and per path step — divided by the workgroups resident on
//!   the device (occupancy from shared memory per workgroup, threads and the
//!   workgroup limit per SM);
//! - issue: the warp slots (Σ over warps of the warp's busiest lane) ×
//!   instructions per relaxation, over the SMs' issue rate;
//! - DRAM: weight bytes written (upload or generation) plus the distinct
//!   weight sectors read, over the memory bandwidth;
//! - host weights only: the upload over the host link;
//! - host: the host's threads, which build the lattice draws (isotropic
//!   lattices: one draw per `lattice.redraw_every` realizations) and, with
//!   host weights, generate the weights and copy them into staging memory,
//!   at the per-thread rates measured on this machine.

use serde::Serialize;

use super::{Counters, SECTOR_BYTES, TwinOptions, WARP, solve};
use crate::backend::kernel::bitmap_words;
use crate::engine::lattice::Lattice;
use crate::engine::medium::Medium;
use crate::engine::raster::{Crossings, Grid};
use crate::scenario::Scenario;

/// Published specs of one device, plus the model's per-family latencies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DeviceSpec {
    /// Name for `--device`.
    pub name: &'static str,
    /// What it is, and where the numbers come from.
    pub description: &'static str,
    /// Streaming multiprocessors (compute units, GPU cores); 0 = this
    /// machine's CPU cores (lavapipe).
    pub sms: u32,
    /// FP32 lanes per SM.
    pub lanes_per_sm: u32,
    /// Boost clock (GHz).
    pub clock_ghz: f64,
    /// Shared (workgroup) memory per SM (bytes).
    pub shared_per_sm: u64,
    /// Largest workgroup memory one workgroup may use, as the Vulkan /
    /// Metal driver reports it (bytes).
    pub shared_per_workgroup: u64,
    /// Resident threads per SM.
    pub threads_per_sm: u32,
    /// Resident workgroups per SM.
    pub workgroups_per_sm: u32,
    /// Memory bandwidth (GB/s).
    pub dram_gbs: f64,
    /// Host → device bandwidth (GB/s; unified memory: the memory bandwidth).
    pub link_gbs: f64,
    /// Host threads generating weights on the machine that holds it.
    pub host_threads: u32,
    /// Latencies (cycles) of the memory levels and the costs the model uses.
    pub cost: Costs,
}

/// Per-family costs in cycles (assumed, from published microbenchmarks;
/// docs/gpu.md §10).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Costs {
    /// L1 hit.
    pub l1: f64,
    /// L2 hit (also a global atomic that hits L2).
    pub l2: f64,
    /// DRAM access.
    pub dram: f64,
    /// Shared-memory atomic.
    pub shared_atomic: f64,
    /// One workgroup barrier.
    pub barrier: f64,
    /// Instructions issued per relaxation (per lane).
    pub instr_relax: f64,
    /// Instructions per round per warp (control, flags, bitmap scan).
    pub instr_round: f64,
}

const NVIDIA: Costs = Costs {
    l1: 35.0,
    l2: 260.0,
    dram: 550.0,
    shared_atomic: 40.0,
    barrier: 40.0,
    instr_relax: 16.0,
    instr_round: 60.0,
};

/// The device table (`shearzone bench --model --device NAME`).
pub const DEVICES: &[DeviceSpec] = &[
    DeviceSpec {
        name: "h100",
        description: "NVIDIA H100 SXM5 80 GB (Hopper): 132 SMs, 1.98 GHz, 228 KiB shared/SM, 3.35 TB/s HBM3, PCIe 5.0 x16",
        sms: 132,
        lanes_per_sm: 128,
        clock_ghz: 1.98,
        shared_per_sm: 228 << 10,
        shared_per_workgroup: 48 << 10,
        threads_per_sm: 2048,
        workgroups_per_sm: 32,
        dram_gbs: 3350.0,
        link_gbs: 64.0,
        host_threads: 16,
        cost: NVIDIA,
    },
    DeviceSpec {
        name: "h200",
        description: "NVIDIA H200 141 GB (Hopper): 132 SMs, 1.98 GHz, 228 KiB shared/SM, 4.8 TB/s HBM3e, PCIe 5.0 x16",
        sms: 132,
        lanes_per_sm: 128,
        clock_ghz: 1.98,
        shared_per_sm: 228 << 10,
        shared_per_workgroup: 48 << 10,
        threads_per_sm: 2048,
        workgroups_per_sm: 32,
        dram_gbs: 4800.0,
        link_gbs: 64.0,
        host_threads: 16,
        cost: NVIDIA,
    },
    DeviceSpec {
        name: "rtx4090",
        description: "NVIDIA GeForce RTX 4090 (Ada): 128 SMs, 2.52 GHz, 100 KiB shared/SM, 1.0 TB/s GDDR6X, PCIe 4.0 x16",
        sms: 128,
        lanes_per_sm: 128,
        clock_ghz: 2.52,
        shared_per_sm: 100 << 10,
        shared_per_workgroup: 48 << 10,
        threads_per_sm: 1536,
        workgroups_per_sm: 24,
        dram_gbs: 1008.0,
        link_gbs: 32.0,
        host_threads: 16,
        cost: NVIDIA,
    },
    DeviceSpec {
        name: "m2max",
        description: "Apple M2 Max, 38-core GPU: 128 ALUs/core, 1.4 GHz, 32 KiB threadgroup memory, 400 GB/s unified \
                      (threadgroup memory and threads per core are not published: 64 KiB and 1024 assumed)",
        sms: 38,
        lanes_per_sm: 128,
        clock_ghz: 1.398,
        shared_per_sm: 64 << 10,
        shared_per_workgroup: 32 << 10,
        threads_per_sm: 1024,
        workgroups_per_sm: 16,
        dram_gbs: 400.0,
        link_gbs: 400.0,
        host_threads: 12,
        cost: Costs {
            l1: 40.0,
            l2: 300.0,
            dram: 600.0,
            shared_atomic: 50.0,
            barrier: 50.0,
            instr_relax: 16.0,
            instr_round: 60.0,
        },
    },
    DeviceSpec {
        name: "lavapipe",
        description: "Mesa lavapipe on this machine's CPU cores (one workgroup per core at a time, 8-wide AVX2, \
                      ~3 GHz, 32 KiB workgroup memory): a software rasterizer, modelled only to compare rankings; \
                      its per-relaxation cost is fitted to the smoke run (docs/gpu.md §10)",
        sms: 0,
        lanes_per_sm: 8,
        clock_ghz: 3.0,
        shared_per_sm: 32 << 10,
        shared_per_workgroup: 32 << 10,
        threads_per_sm: 256,
        workgroups_per_sm: 1,
        dram_gbs: 20.0,
        link_gbs: 10.0,
        host_threads: 0,
        cost: Costs {
            l1: 4.0,
            l2: 14.0,
            dram: 80.0,
            shared_atomic: 4.0,
            barrier: 4000.0,
            instr_relax: 1200.0,
            instr_round: 6000.0,
        },
    },
];

/// The device called `name` (case-insensitive).
pub fn device(name: &str) -> Option<&'static DeviceSpec> {
    DEVICES.iter().find(|d| d.name.eq_ignore_ascii_case(name))
}

/// The model of a wgpu adapter, recognised by its name (`NVIDIA H100 …`,
/// `llvmpipe (LLVM …)`), if the table has one.
pub fn device_for_adapter(adapter: &str) -> Option<&'static DeviceSpec> {
    let a = adapter.to_ascii_lowercase();
    let name = if a.contains("h100") {
        "h100"
    } else if a.contains("h200") {
        "h200"
    } else if a.contains("4090") {
        "rtx4090"
    } else if a.contains("m2 max") {
        "m2max"
    } else if a.contains("llvmpipe") || a.contains("lavapipe") {
        "lavapipe"
    } else {
        return None;
    };
    device(name)
}

/// The names of [`DEVICES`], for error messages.
pub fn device_names() -> String {
    DEVICES
        .iter()
        .map(|d| d.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// The twin's mean work per realization on one scenario's lattice.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Profile {
    /// What ran (kernel, or an alternative).
    pub label: String,
    /// The twin's options.
    pub options: TwinOptions,
    /// Nodes of the lattice.
    pub nodes: u32,
    /// Bonds of the lattice.
    pub bonds: u32,
    /// Realizations averaged.
    pub realizations: u64,
    /// Counters summed over the realizations.
    pub total: Counters,
    /// What one host thread prepares per second (measured here).
    pub host: HostRates,
    /// Realizations per lattice draw (`lattice.redraw_every`; a fixed
    /// lattice is built once and costs nothing per realization).
    pub redraw_every: u64,
}

/// What one host thread prepares per second, the inputs of the model's
/// host bound.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HostRates {
    /// Host weights generated and copied ([`host_weight_thread_rate`]).
    pub weights_per_s: f64,
    /// Lattice draws built ([`lattice_build_thread_rate`]); `None` for a
    /// fixed lattice, built once per run.
    pub lattice_builds_per_s: Option<f64>,
}

impl HostRates {
    /// Both rates of `sc` on this machine, about `seconds` each.
    pub fn measure(sc: &Scenario, seconds: f64) -> HostRates {
        HostRates {
            weights_per_s: host_weight_rate(sc, seconds),
            lattice_builds_per_s: lattice_build_thread_rate(sc, 1, seconds),
        }
    }
}

impl Profile {
    /// Mean of a counter per realization.
    pub fn mean(&self, f: impl Fn(&Counters) -> u64) -> f64 {
        f(&self.total) as f64 / self.realizations.max(1) as f64
    }
}

/// Runs the twin on realizations `0..n` of lattice 0 of `sc` under the
/// options `make` returns for the lattice.
pub fn profile(
    sc: &Scenario,
    n: u64,
    label: &str,
    make: impl Fn(&Lattice) -> TwinOptions,
    host: HostRates,
) -> Profile {
    let lattice = Lattice::build(sc, 0);
    let grid = Grid::new(sc);
    let crossings = Crossings::new(&lattice, &grid);
    let mark_words = grid.cells().div_ceil(32) as u64;
    let medium = Medium::new(sc);
    let opts = make(&lattice);
    let mut w = vec![0f32; lattice.bonds.len()];
    let mut total = Counters::default();
    for k in 0..n.max(1) {
        medium.fill_weights(k, &lattice.base_cost, &mut w);
        let mut run = solve(&lattice, &w, &opts);
        if run.flag.is_none() {
            super::count_raster(&mut run.counters, &run.steps, mark_words, |b| {
                u64::from(crossings.offsets[b as usize + 1] - crossings.offsets[b as usize])
            });
        }
        total.add(&run.counters);
    }
    Profile {
        label: label.to_owned(),
        options: opts,
        nodes: lattice.nodes() as u32,
        bonds: lattice.bonds.len() as u32,
        realizations: n.max(1),
        total,
        host,
        redraw_every: sc.redraw_every(),
    }
}

/// Lattice draws per second one host thread builds for `sc`, as the
/// ensemble's builders do (points, triangulation, bonds and their costs,
/// the crossing table; `engine::draw::prepare`), from draw `first` on for about
/// `seconds` (at least two draws); `None` when the scenario's lattice is
/// fixed (built once, whatever the number of realizations). Threads
/// running it at once measure the host's rate on all cores.
pub fn lattice_build_thread_rate(sc: &Scenario, first: u64, seconds: f64) -> Option<f64> {
    if Lattice::is_fixed(sc.lattice.kind) {
        return None;
    }
    let grid = Grid::new(sc);
    let start = std::time::Instant::now();
    let mut n = 0u64;
    while n < 2 || start.elapsed().as_secs_f64() < seconds {
        let lattice = Lattice::build(sc, first + n);
        std::hint::black_box(Crossings::new(&lattice, &grid));
        n += 1;
    }
    Some(n as f64 / start.elapsed().as_secs_f64())
}

/// Weights per second one host thread prepares for `sc`'s lattice 0
/// ([`host_weight_thread_rate`] from realization 0).
pub fn host_weight_rate(sc: &Scenario, seconds: f64) -> f64 {
    host_weight_thread_rate(&Lattice::build(sc, 0), &Medium::new(sc), 0, seconds)
}

/// Weights per second one thread of the GPU backend's host-weights path
/// prepares on `lattice` (measured for about `seconds`, at least four
/// realizations, from realization `first` on): `Medium::fill_weights` into
/// a scratch buffer, then a copy into a 64 MiB destination (larger than the
/// last-level caches of the machines in view, standing in for the fresh
/// staging memory `write_buffer` copies into). Threads running it at once
/// measure the host's rate on all cores.
pub fn host_weight_thread_rate(
    lattice: &Lattice,
    medium: &Medium,
    first: u64,
    seconds: f64,
) -> f64 {
    const DESTINATION_BYTES: usize = 64 << 20;
    let bonds = lattice.bonds.len();
    let mut w = vec![0f32; bonds];
    let slots = (DESTINATION_BYTES / (4 * bonds.max(1))).max(1);
    // Touched before the clock starts: staging memory comes from the
    // driver's allocator blocks, already mapped.
    let mut staging = vec![1f32; bonds * slots];
    let start = std::time::Instant::now();
    let mut n = 0u64;
    while n < 4 || start.elapsed().as_secs_f64() < seconds {
        medium.fill_weights(first + n, &lattice.base_cost, &mut w);
        let at = bonds * (n as usize % slots);
        staging[at..at + bonds].copy_from_slice(&w);
        n += 1;
    }
    std::hint::black_box(&staging);
    (n * bonds as u64) as f64 / start.elapsed().as_secs_f64()
}

/// One estimate: a device, a weights mode, a memory variant.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Estimate {
    /// Device name.
    pub device: &'static str,
    /// True for device-generated weights.
    pub device_weights: bool,
    /// True when distances and bitmaps live in workgroup memory.
    pub in_workgroup: bool,
    /// Workgroup memory per workgroup (bytes; 64 in the storage variant).
    pub workgroup_bytes: u64,
    /// Resident workgroups per SM.
    pub resident_per_sm: u32,
    /// Resident workgroups on the device.
    pub resident: u64,
    /// Cycles of one workgroup's critical path.
    pub critical_cycles: f64,
    /// The bounds, µs per realization.
    pub latency_us: f64,
    /// Issue bound.
    pub issue_us: f64,
    /// DRAM bound.
    pub dram_us: f64,
    /// Host link bound (host weights; 0 otherwise).
    pub link_us: f64,
    /// Host bound: the host threads' time per realization for the weights
    /// (generated and copied into staging; host weights only) and the
    /// lattice draws (a draw's build ÷ `redraw_every`; isotropic lattices
    /// only), which share the threads.
    pub host_us: f64,
    /// The lattice draws' part of `host_us` (µs per realization).
    pub build_us: f64,
    /// When the lattice draws bind: the smallest `lattice.redraw_every` at
    /// which the host's time per realization (weights plus draws) fits
    /// within the largest of the device's bounds (latency, issue, DRAM,
    /// host link), so that the host no longer binds; `None` when the draws
    /// do not bind, or when the host's weights alone exceed that bound.
    pub redraw_every_to_unbind: Option<u64>,
    /// Which bound binds.
    pub bound: &'static str,
    /// The estimate, µs per realization.
    pub us_per_realization: f64,
    /// The estimate, realizations per second.
    pub realizations_per_s: f64,
}

/// Workgroup memory of the arc queue of [`super::LaneWork::Arc`] with
/// `cap` entries of (arc offset, node, distance) and two counters
/// (shaders/lanes_arc.wgsl); the GPU plan counts the same bytes.
pub const fn arc_queue_bytes(cap: u32) -> u64 {
    12 * cap as u64 + 8
}

/// Workgroup bytes of the workgroup variant (the plan's rule: nodes rounded
/// up to 256 when that fits `limit`), or `None` when it does not fit.
fn workgroup_bytes(nodes: u32, limit: u64) -> Option<u64> {
    let bytes = |n: u32| 4 * (u64::from(n) + 2 * u64::from(bitmap_words(n))) + 64;
    let bucket = nodes.next_multiple_of(256);
    [bucket, nodes].into_iter().map(bytes).find(|&b| b <= limit)
}

/// Estimates of `p` on `dev`: host and device weights, the workgroup
/// variant where it fits and the storage variant.
pub fn estimates(p: &Profile, dev: &DeviceSpec) -> Vec<Estimate> {
    // The arc queue sits in workgroup memory beside the distances.
    let queue = if p.options.lanes == super::LaneWork::Arc {
        arc_queue_bytes(p.options.queue_cap)
    } else {
        0
    };
    let wg_fit = workgroup_bytes(p.nodes, dev.shared_per_workgroup.saturating_sub(queue));
    let mut out = Vec::new();
    for device_weights in [false, true] {
        for in_workgroup in [true, false] {
            if in_workgroup && wg_fit.is_none() {
                continue;
            }
            out.push(estimate(p, dev, device_weights, in_workgroup));
        }
    }
    out
}

/// The estimate of `p` on `dev` in one mode (see the module docs).
pub fn estimate(
    p: &Profile,
    dev: &DeviceSpec,
    device_weights: bool,
    in_workgroup: bool,
) -> Estimate {
    let k = &dev.cost;
    let wg = p.options.workgroup_size.max(1);
    let sms = if dev.sms == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get() as u32)
    } else {
        dev.sms
    };
    let host_threads = if dev.host_threads == 0 {
        sms
    } else {
        dev.host_threads
    };
    let spread = p.options.lanes == super::LaneWork::Arc;
    let queue = if spread {
        arc_queue_bytes(p.options.queue_cap)
    } else {
        0
    };
    let wg_bytes = if in_workgroup {
        workgroup_bytes(p.nodes, dev.shared_per_workgroup.saturating_sub(queue)).unwrap_or(u64::MAX)
    } else {
        64
    } + queue;
    let resident_per_sm = ((dev.shared_per_sm / wg_bytes.max(1)) as u32)
        .min(dev.threads_per_sm / wg)
        .min(dev.workgroups_per_sm)
        .max(1);
    let resident = u64::from(resident_per_sm) * u64::from(sms);
    let m = |f: fn(&Counters) -> u64| p.mean(f);
    let relax = m(|c| c.relaxations).max(1.0);
    // Latency of one dependent relaxation of a lane: the CSR entry (the
    // first of a row from L2, the rest from L1), the weight (a new sector
    // from L2/DRAM, else L1), the add, the distance atomic (shared or L2).
    let first_of_row = m(|c| c.nodes_relaxed) / relax;
    let scattered = m(|c| c.weight_reads_scattered)
        / (m(|c| c.weight_reads_scattered) + m(|c| c.weight_reads_contiguous)).max(1.0);
    let weight_miss = if device_weights {
        k.l2
    } else {
        0.5 * (k.l2 + k.dram)
    };
    let dist_atomic = if in_workgroup { k.shared_atomic } else { k.l2 };
    let relax_cycles = k.l1
        + first_of_row * (k.l2 - k.l1)
        + k.l1
        + scattered * (weight_miss - k.l1)
        + dist_atomic
        + 4.0;
    let words_cycles = m(|c| c.busiest_lane_words) * dist_atomic;
    let rounds = m(|c| c.rounds);
    let steps = m(|c| c.path_steps);
    let init = ((p.nodes as f64) / f64::from(wg)).ceil() * dist_atomic;
    let gen_cycles = if device_weights {
        // Philox4x32-10 with 16-bit-limb multiplies: ~300 instructions per
        // 4 bonds, plus a store per bond.
        (f64::from(p.bonds) / 4.0 / f64::from(wg)).ceil() * (300.0 + k.l2)
    } else {
        0.0
    };
    // Arcs dealt over lanes: a queue in workgroup memory, written by the
    // scanning lanes (pipelined stores, two shared atomics each), one more
    // barrier per round, and before each relaxation a binary search over
    // the round's queue (log2 of its mean length, dependent shared loads)
    // and the entry's loads.
    let queue_cycles = if spread {
        let queue_len = (m(|c| c.nodes_relaxed) / rounds.max(1.0)).max(2.0);
        let per_arc = (queue_len.log2().ceil() + 2.0) * k.shared_atomic;
        m(|c| c.busiest_lane_enqueued) * 10.0
            + rounds * (k.barrier + k.shared_atomic)
            + m(|c| c.busiest_lane) * per_arc
    } else {
        0.0
    };
    let critical = m(|c| c.busiest_lane) * relax_cycles
        + queue_cycles
        + words_cycles
        + rounds * (2.0 * k.barrier + 3.0 * k.shared_atomic + 20.0)
        + steps * (2.0 * k.barrier + k.l2 + dist_atomic + 3.0 * k.shared_atomic)
        + init
        + gen_cycles;
    let hz = dev.clock_ghz * 1e9;
    let latency = critical / hz / resident as f64;
    let warps = f64::from(wg.div_ceil(WARP));
    let issue_slots = m(|c| c.warp_relaxations) * k.instr_relax
        + rounds * warps * k.instr_round
        + if device_weights {
            f64::from(p.bonds) / 4.0 / 32.0 * 300.0
        } else {
            0.0
        };
    let issue = issue_slots / (f64::from(dev.lanes_per_sm) / f64::from(WARP)) / hz / f64::from(sms);
    let weight_bytes = 4.0 * f64::from(p.bonds);
    let dram_bytes = weight_bytes + m(|c| c.weight_sectors_unique) * SECTOR_BYTES as f64;
    let dram = dram_bytes / (dev.dram_gbs * 1e9);
    let threads = f64::from(host_threads);
    let build = p.host.lattice_builds_per_s.map_or(0.0, |r| {
        1.0 / (r.max(1e-9) * p.redraw_every.max(1) as f64 * threads)
    });
    let (link, weights) = if device_weights {
        (0.0, 0.0)
    } else {
        (
            weight_bytes / (dev.link_gbs * 1e9),
            f64::from(p.bonds) / (p.host.weights_per_s.max(1.0) * threads),
        )
    };
    let host = weights + build;
    let host_bound = if build > weights {
        "lattice builds"
    } else {
        "host generation"
    };
    let bounds = [
        ("latency", latency),
        ("issue", issue),
        ("dram", dram),
        ("host link", link),
        (host_bound, host),
    ];
    let (bound, t) = bounds
        .iter()
        .copied()
        .fold(("latency", 0.0), |a, b| if b.1 > a.1 { b } else { a });
    // weights + 1 / (rate · R · threads) <= the device's bound, solved for R,
    // then settled with the expression of `build` itself, so that R is the
    // smallest at which the host does not bind in this estimate.
    let device_bound = latency.max(issue).max(dram).max(link);
    let redraw_every_to_unbind = match p.host.lattice_builds_per_s {
        Some(r) if bound == "lattice builds" && device_bound > weights => {
            let binds =
                |every: u64| weights + 1.0 / (r.max(1e-9) * every as f64 * threads) > device_bound;
            let need = 1.0 / (r.max(1e-9) * threads * (device_bound - weights));
            // Beyond 2⁵³ no realization count reaches a second draw.
            if need.is_finite() && need < 9e15 {
                let current = p.redraw_every.max(1);
                let mut every = (need.ceil() as u64).max(current.saturating_add(1));
                while binds(every) {
                    every += 1;
                }
                while every - 1 > current && !binds(every - 1) {
                    every -= 1;
                }
                Some(every)
            } else {
                None
            }
        }
        _ => None,
    };
    Estimate {
        device: dev.name,
        device_weights,
        in_workgroup,
        workgroup_bytes: wg_bytes,
        resident_per_sm,
        resident,
        critical_cycles: critical,
        latency_us: latency * 1e6,
        issue_us: issue * 1e6,
        dram_us: dram * 1e6,
        link_us: link * 1e6,
        host_us: host * 1e6,
        build_us: build * 1e6,
        redraw_every_to_unbind,
        bound,
        us_per_realization: t * 1e6,
        realizations_per_s: 1.0 / t.max(1e-30),
    }
}

/// One scenario's model report: the kernel and its alternatives, each
/// with its estimates on the requested devices.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelReport {
    /// What was modelled (preset name or lattice and size).
    pub config: String,
    /// The profiles: `kernel` first, then the alternatives of docs/gpu.md
    /// §10.3 — (a) `arc-weights`, (b) `arc-lanes`, (c) other Δ factors —
    /// and other workgroup sizes.
    pub variants: Vec<ModelVariant>,
}

/// One profile and its estimates.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelVariant {
    /// The twin's work.
    pub profile: Profile,
    /// Per device: host/device weights × memory variants.
    pub estimates: Vec<Estimate>,
}

/// The variants [`model_report`] runs: a label, the Δ factor, the
/// workgroup size, the weight order and the lane work. `kernel` is what
/// the NVIDIA plan rule runs (`backend::gpu::rules`; a test there keeps
/// the two equal), the others are the alternatives of docs/gpu.md §10.3.
pub const VARIANTS: &[(&str, f64, u32, super::WeightOrder, super::LaneWork)] = {
    use super::LaneWork as L;
    use super::WeightOrder as W;
    &[
        ("kernel", 2.0, 256, W::Bond, L::Node),
        ("(a) arc-weights", 2.0, 256, W::Arc, L::Node),
        ("(b) arc-lanes", 2.0, 256, W::Bond, L::Arc),
        ("(c) delta 0.5", 0.5, 256, W::Bond, L::Node),
        ("(c) delta 1", 1.0, 256, W::Bond, L::Node),
        ("(c) delta 4", 4.0, 256, W::Bond, L::Node),
        ("wg 64", 2.0, 64, W::Bond, L::Node),
        ("wg 128", 2.0, 128, W::Bond, L::Node),
        ("(b)+wg 64", 2.0, 64, W::Bond, L::Arc),
    ]
};

/// Profiles `sc` over `n` realizations in every [`VARIANTS`] entry (only
/// the kernel when `all` is false) and estimates each on `devices`.
pub fn model_report(
    config: &str,
    sc: &Scenario,
    n: u64,
    devices: &[&DeviceSpec],
    all: bool,
) -> ModelReport {
    let rate = HostRates::measure(sc, 0.2);
    let take = if all { VARIANTS.len() } else { 1 };
    let variants = VARIANTS[..take]
        .iter()
        .map(|&(label, factor, wg, weights, lanes)| {
            let profile = profile(
                sc,
                n,
                label,
                |l| TwinOptions {
                    workgroup_size: wg,
                    weights,
                    lanes,
                    ..TwinOptions::kernel(l, factor)
                },
                rate,
            );
            let estimates = devices
                .iter()
                .flat_map(|d| estimates(&profile, d))
                .collect();
            ModelVariant { profile, estimates }
        })
        .collect();
    ModelReport {
        config: config.to_owned(),
        variants,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::LatticeKind;
    use crate::scenario::regular::lattice_scenario;

    fn square() -> Profile {
        let sc = lattice_scenario(LatticeKind::Square8, 32, 32).unwrap();
        profile(
            &sc,
            2,
            "kernel",
            |l| TwinOptions::kernel(l, 2.0),
            rates(None),
        )
    }

    fn rates(lattice_builds_per_s: Option<f64>) -> HostRates {
        HostRates {
            weights_per_s: 1e8,
            lattice_builds_per_s,
        }
    }

    #[test]
    fn every_device_is_named_and_found() {
        for d in DEVICES {
            assert_eq!(device(&d.name.to_uppercase()).unwrap().name, d.name);
        }
        assert!(device("gtx480").is_none());
    }

    #[test]
    fn the_estimate_is_the_largest_bound() {
        let p = square();
        for d in DEVICES {
            for e in estimates(&p, d) {
                let max = [e.latency_us, e.issue_us, e.dram_us, e.link_us, e.host_us]
                    .into_iter()
                    .fold(0.0, f64::max);
                assert_eq!(e.us_per_realization, max);
                assert!(e.realizations_per_s > 0.0 && e.resident >= 1);
            }
        }
    }

    #[test]
    fn host_weights_cost_the_link_and_a_faster_device_is_not_slower() {
        let p = square();
        let h100 = estimates(&p, device("h100").unwrap());
        let host = h100.iter().find(|e| !e.device_weights).unwrap();
        let dev = h100.iter().find(|e| e.device_weights).unwrap();
        assert!(host.link_us > 0.0 && dev.link_us == 0.0);
        let h200 = estimate(&p, device("h200").unwrap(), true, true);
        assert!(h200.us_per_realization <= dev.us_per_realization);
        // Workgroup memory limits occupancy: 32 KiB workgroups, 228 KiB SMs.
        let sc = Scenario::preset("refraction", &[]).unwrap();
        let paper = profile(
            &sc,
            1,
            "kernel",
            |l| TwinOptions::kernel(l, 2.0),
            rates(None),
        );
        let e = estimate(&paper, device("h100").unwrap(), true, true);
        assert_eq!(e.resident_per_sm, 7);
    }

    /// Lattice draws share the host threads with the weights: at
    /// `redraw_every` realizations per draw they cost a draw's build time ÷
    /// `redraw_every` per realization, and bind when that is the largest.
    #[test]
    fn lattice_builds_bound_the_host_by_draws_per_realization() {
        let sc = Scenario::preset("refraction", &[]).unwrap();
        let h100 = device("h100").unwrap();
        let kernel = |l: &Lattice| TwinOptions::kernel(l, 2.0);
        let none = profile(&sc, 1, "kernel", kernel, rates(None));
        let slow = profile(&sc, 1, "kernel", kernel, rates(Some(20.0)));
        assert_eq!(slow.redraw_every, 200);
        let (a, b) = (
            estimate(&none, h100, true, true),
            estimate(&slow, h100, true, true),
        );
        assert_eq!((a.build_us, a.host_us), (0.0, 0.0));
        // 20 draws/s on each of the H100 host's 16 threads, 200 per draw.
        let per = 1e6 / (20.0 * 200.0 * f64::from(h100.host_threads));
        assert!((b.build_us - per).abs() < 1e-9 * per, "{}", b.build_us);
        assert_eq!(
            (b.bound, b.us_per_realization),
            ("lattice builds", b.host_us)
        );
        // With host weights both share the threads.
        let hw = estimate(&slow, h100, false, true);
        let weights = 1e6 * f64::from(slow.bonds) / (1e8 * f64::from(h100.host_threads));
        assert!((hw.host_us - (weights + per)).abs() < 1e-6 * hw.host_us);
        // A fixed lattice is built once: the measure says so.
        let square = lattice_scenario(LatticeKind::Square8, 32, 32).unwrap();
        assert_eq!(lattice_build_thread_rate(&square, 0, 0.0), None);
        assert!(lattice_build_thread_rate(&sc, 1, 0.0).unwrap() > 0.0);
    }

    /// The `redraw_every` the model suggests when the draws bind is the
    /// smallest that unbinds them: there the device's bound binds, one less
    /// and the draws still do.
    #[test]
    fn the_suggested_redraw_every_is_the_smallest_that_unbinds_the_draws() {
        let sc = Scenario::preset("refraction", &[]).unwrap();
        let h100 = device("h100").unwrap();
        // Host weights fast enough to leave the host link the device's bound.
        let fast_weights = HostRates {
            weights_per_s: 1e10,
            lattice_builds_per_s: Some(20.0),
        };
        let slow = profile(
            &sc,
            1,
            "kernel",
            |l| TwinOptions::kernel(l, 2.0),
            fast_weights,
        );
        for device_weights in [true, false] {
            let e = estimate(&slow, h100, device_weights, true);
            assert_eq!(e.bound, "lattice builds");
            let r = e.redraw_every_to_unbind.expect("the draws bind");
            let with = |redraw_every| {
                let p = Profile {
                    redraw_every,
                    ..slow.clone()
                };
                estimate(&p, h100, device_weights, true)
            };
            assert_ne!(with(r).bound, "lattice builds", "{device_weights} {r}");
            assert_eq!(with(r).redraw_every_to_unbind, None);
            assert_eq!(with(r - 1).bound, "lattice builds", "{device_weights} {r}");
        }
        // Host weights that bind by themselves leave no such value.
        let starved = Profile {
            host: HostRates {
                weights_per_s: 1e5,
                lattice_builds_per_s: Some(1e-3),
            },
            ..slow.clone()
        };
        let e = estimate(&starved, h100, false, true);
        assert_eq!(
            (e.bound, e.redraw_every_to_unbind),
            ("lattice builds", None)
        );
    }
}
