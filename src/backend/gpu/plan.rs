//! The plan for a family of lattices: every sizing decision of the GPU
//! backend, as a pure function of the adapter's limits, the lattices' sizes
//! and the options.
//!
//! Input: [`AdapterLimits`], the adapter's [`PlanRule`] (the tuned
//! defaults: workgroup size, Δ factor, memory preference, chunk sizing;
//! [`super::rules`]), [`Sizes`] (the largest nodes, bonds and graph
//! words of the lattices to run, grid cells, accumulator regions wanted,
//! mean bond cost) and [`GpuOptions`]. Output: a [`GpuPlan`] — the memory
//! variant, the workgroup arrays and their bytes, the near bucket width Δ,
//! the realizations per chunk, the bytes each realization takes on the
//! device, and the per-chunk capacities for packed lattices (graph words)
//! and accumulator regions — or the limit the lattice exceeds. Node and
//! bond counts are rounded up to buckets, so one plan serves many random
//! draws of the same scenario ([`GpuPlan::covers`]); a chunk then holds
//! realizations of as many draws as its capacities allow. Nothing here
//! touches a device, so the rules are unit-tested without an adapter; the
//! backend then allocates exactly what the plan says.

use serde::Serialize;

use super::adapter::AdapterLimits;
use super::error::GpuError;
use super::layout::{RealizationResult, WorkItem, mark_words, pack_words, scratch_words};
use super::options::{GpuOptions, LaneWork, MemoryVariant};
use super::rules::PlanRule;
use crate::backend::kernel::{bitmap_words, near_width};
use crate::backend::twin::ARC_QUEUE_CAP;
use crate::backend::twin::model::arc_queue_bytes;

/// Workgroup arrays are sized in steps of this many nodes, so that random
/// lattices of similar size share one compiled pipeline.
const NODE_BUCKET: u32 = 256;
/// Workgroup bytes of the kernel besides the distances, bitmaps and the arc
/// queue (six atomic counters and two vec4 control words: 56), rounded up.
const WG_FIXED_BYTES: u64 = 64;
/// Bytes of one realization's result (`RealizationResult`, 16) and job
/// table entry (`WorkItem`, 32), counted into the automatic chunk size.
const RESULT_BYTES: u64 = (size_of::<RealizationResult>() + size_of::<WorkItem>()) as u64;
/// Weights are sized for bond counts rounded up to this many bonds, so that
/// random draws with a few more bonds still fit.
const BOND_BUCKET: u32 = 1024;
/// Device bytes per slot for the accumulator regions of one chunk.
const DIFF_BUDGET_BYTES: u64 = 64 << 20;

/// What the backend chose for the current lattice.
///
/// Only the first nine fields go into reports (`summary.json`'s
/// `backend_info.plan`); the rest are the sizes the backend allocates by.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GpuPlan {
    /// True when distances live in workgroup memory.
    pub in_workgroup: bool,
    /// Realizations per chunk.
    pub batch: u32,
    /// Width of the near bucket.
    pub delta: f32,
    /// True when the kernel generates the bond weights itself.
    pub device_weights: bool,
    /// How a round's arcs are dealt to the invocations.
    pub lanes: LaneWork,
    /// Nodes of the lattice.
    pub nodes: u32,
    /// Bonds of the lattice.
    pub bonds: u32,
    /// Words of packed lattices one chunk may hold (headers included): as
    /// many draws as fit, at least the largest one.
    pub graph_words: u64,
    /// Accumulator regions of the largest grid's size one chunk may fill
    /// (every batch of every accumulator of the work list when they fit;
    /// smaller grids take fewer words).
    pub acc_slots: u32,
    /// Bonds one realization's weights have room for (bucketed).
    #[serde(skip)]
    pub bonds_cap: u32,
    /// Storage variant: scratch words per realization (bucketed nodes); 0
    /// in workgroup memory.
    #[serde(skip)]
    pub stride: u32,
    /// The accumulator regions asked for (`acc_slots` is this, or fewer
    /// when they do not fit).
    #[serde(skip)]
    pub acc_slots_wanted: u32,
    /// Invocations per workgroup (`WG_SIZE`).
    #[serde(skip)]
    pub workgroup_size: u32,
    /// Nodes the workgroup distance array holds (the kernel's `NODES_CAP`):
    /// `nodes` rounded up to a bucket when that still fits.
    #[serde(skip)]
    pub nodes_cap: u32,
    /// Words of the two workgroup active bitmaps (the kernel's `ACT_CAP`).
    #[serde(skip)]
    pub act_cap: u32,
    /// Workgroup memory one workgroup of the chosen variant uses (bytes).
    #[serde(skip)]
    pub workgroup_bytes: u64,
    /// Device bytes of one realization's bond weights.
    #[serde(skip)]
    pub weights_bytes: u64,
    /// Device bytes of one realization's storage scratch (0 in workgroup memory).
    #[serde(skip)]
    pub scratch_bytes: u64,
    /// Words of one realization's cell marks (one bit per cell of the
    /// largest grid: the rasterizer's toggles, both variants).
    #[serde(skip)]
    pub mark_words: u32,
    /// Entries of the arc queue (the kernel's `QUEUE_CAP`; used with lane
    /// work `Arc` only).
    #[serde(skip)]
    pub queue_cap: u32,
}

/// The sizes of the lattices that the plan depends on (the largest of
/// several draws).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Sizes {
    /// Nodes (the largest lattice's).
    pub nodes: u32,
    /// Bonds (the largest).
    pub bonds: u32,
    /// Cells of the evaluation grid.
    pub cells: u32,
    /// Words of the largest lattice's packed image ([`super::layout::image_words`]).
    pub graph_words: u64,
    /// Accumulator regions a chunk may want: the batches of the work
    /// list's accumulators, summed.
    pub acc_slots: u32,
    /// Mean noise-free bond cost (sets Δ).
    pub mean_bond_cost: f64,
}

impl Sizes {
    /// The larger of two lattices' sizes (Δ's mean cost from `self`).
    pub fn max(self, o: &Sizes) -> Sizes {
        Sizes {
            nodes: self.nodes.max(o.nodes),
            bonds: self.bonds.max(o.bonds),
            cells: self.cells.max(o.cells),
            graph_words: self.graph_words.max(o.graph_words),
            acc_slots: self.acc_slots.max(o.acc_slots),
            mean_bond_cost: self.mean_bond_cost,
        }
    }
}

impl GpuPlan {
    /// True when chunks of this plan can hold a lattice of `sizes` on a
    /// grid of at most `cells` cells (the planned grid) with at most the
    /// planned accumulator regions: no new plan, pipeline or buffers are
    /// needed for it. (Fewer regions or a smaller grid fit the planned
    /// `diff` buffer, so the points of a sweep share one plan.)
    pub(crate) fn covers(&self, sizes: &Sizes, cells: u32) -> bool {
        let nodes_fit = if self.in_workgroup {
            sizes.nodes <= self.nodes_cap && 2 * bitmap_words(sizes.nodes) <= self.act_cap
        } else {
            scratch_words(sizes.nodes) <= u64::from(self.stride)
        };
        nodes_fit
            && sizes.bonds <= self.bonds_cap
            && pack_words([sizes.graph_words]) <= self.graph_words
            && sizes.acc_slots.max(1) <= self.acc_slots_wanted
            && sizes.cells <= cells
            && u64::from(self.batch) * u64::from(sizes.nodes.max(1)) <= i32::MAX as u64
    }
}

/// Workgroup bytes of the kernel when its arrays hold `nodes` nodes.
pub(crate) fn workgroup_bytes(nodes: u32) -> u64 {
    4 * (u64::from(nodes) + 2 * u64::from(bitmap_words(nodes))) + WG_FIXED_BYTES
}

/// Storage buffers the kernel binds (its params are a uniform buffer):
/// graph, weights, results, differences, job table and cell marks, plus the
/// distance scratch in the storage variant (`shader.rs`'s layout entries).
pub(crate) const fn storage_buffers(in_workgroup: bool) -> u32 {
    if in_workgroup { 6 } else { 7 }
}

/// Plans one lattice of `sizes` on an adapter with `limits` under `opts`,
/// taking what `opts` leaves open from `rule`.
/// Errors: [`GpuError::TooLarge`] when the lattice exceeds workgroup memory
/// (workgroup variant, or `Auto` where the storage variant is not allowed), the arc queue of lane work `Arc` exceeds it on its
/// own, or a lattice part exceeds a storage binding, [`GpuError::BatchTooLarge`]
/// when `opts.batch` exceeds what fits, [`GpuError::InvalidOption`] for the
/// storage variant on an adapter that allows fewer storage buffers per
/// shader stage than it binds, [`GpuError::Other`] when the adapter allows
/// fewer than either variant binds, and the errors of
/// [`GpuOptions::validate`].
pub(crate) fn plan(
    limits: &AdapterLimits,
    rule: &PlanRule,
    sizes: &Sizes,
    opts: &GpuOptions,
) -> Result<GpuPlan, GpuError> {
    opts.validate()?;
    // The rule's workgroup size, halved until the adapter allows it; an
    // explicit one must fit as given.
    let workgroup_size = match opts.workgroup_size {
        Some(w) => w,
        None => {
            let mut w = rule.workgroup_size;
            while w > 32 && w > limits.max_compute_invocations_per_workgroup {
                w /= 2;
            }
            w
        }
    };
    if workgroup_size > limits.max_compute_invocations_per_workgroup {
        return Err(GpuError::InvalidOption {
            option: "workgroup_size",
            value: workgroup_size.to_string(),
            allowed: format!(
                "at most {} (the adapter's max_compute_invocations_per_workgroup)",
                limits.max_compute_invocations_per_workgroup
            ),
        });
    }
    let nodes = sizes.nodes;
    let lanes = opts.lanes.unwrap_or(rule.lanes);
    // Workgroup memory of the lane work (the arc queue), in both variants.
    let queue_cap = opts.arc_queue.unwrap_or(ARC_QUEUE_CAP);
    let lane_bytes = match lanes {
        LaneWork::Node => 0,
        LaneWork::Arc => arc_queue_bytes(queue_cap),
    };
    let wg_limit = u64::from(limits.max_compute_workgroup_storage_size);
    if WG_FIXED_BYTES + lane_bytes > wg_limit {
        return Err(GpuError::TooLarge {
            what: format!(
                "the arc queue of lane work `arc` ({queue_cap} entries) in workgroup memory \
                 (use a smaller arc_queue or lanes `node`)"
            ),
            bytes: WG_FIXED_BYTES + lane_bytes,
            limit: wg_limit,
        });
    }

    // Memory variant: the workgroup arrays in buckets of nodes if that fits.
    let bucketed = nodes.next_multiple_of(NODE_BUCKET);
    let nodes_cap = if workgroup_bytes(bucketed) + lane_bytes <= wg_limit {
        bucketed
    } else {
        nodes
    };
    let fits = workgroup_bytes(nodes_cap) + lane_bytes <= wg_limit;
    // Storage buffers per shader stage: the storage variant binds one more.
    let max_storage = limits.max_storage_buffers_per_shader_stage;
    if storage_buffers(true) > max_storage {
        return Err(GpuError::other(
            "planning",
            format!(
                "the adapter allows {max_storage} storage buffers per shader stage \
                 (max_storage_buffers_per_shader_stage); the kernel binds at least {}",
                storage_buffers(true)
            ),
        ));
    }
    let storage_allowed = storage_buffers(false) <= max_storage;
    let too_large = || GpuError::TooLarge {
        what: if storage_allowed {
            format!(
                "the distances and active bitmaps of {nodes} nodes in workgroup memory \
                 (use the storage variant)"
            )
        } else {
            format!(
                "the distances and active bitmaps of {nodes} nodes in workgroup memory \
                 (the storage variant binds {} storage buffers, the adapter allows {max_storage})",
                storage_buffers(false)
            )
        },
        bytes: workgroup_bytes(nodes) + lane_bytes,
        limit: wg_limit,
    };
    let in_workgroup = match opts.memory {
        MemoryVariant::Auto if fits => rule.prefer_workgroup || !storage_allowed,
        MemoryVariant::Auto if storage_allowed => false,
        MemoryVariant::Auto => return Err(too_large()),
        MemoryVariant::Storage if storage_allowed => false,
        MemoryVariant::Storage => {
            return Err(GpuError::InvalidOption {
                option: "memory",
                value: "storage".into(),
                allowed: format!(
                    "workgroup or auto on this adapter: the storage variant binds {} storage \
                     buffers and the adapter's max_storage_buffers_per_shader_stage is {max_storage}",
                    storage_buffers(false)
                ),
            });
        }
        MemoryVariant::Workgroup if fits => true,
        MemoryVariant::Workgroup => return Err(too_large()),
    };
    let delta = near_width(
        sizes.mean_bond_cost,
        opts.delta_factor.unwrap_or(rule.delta_factor),
    );

    // Chunk size from the device limits.
    let binding = limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size);
    let bonds_cap = sizes.bonds.max(1).next_multiple_of(BOND_BUCKET);
    let weights_bytes = 4 * u64::from(bonds_cap);
    let stride = if in_workgroup {
        0
    } else {
        scratch_words(bucketed).min(u64::from(u32::MAX))
    };
    let scratch_bytes = 4 * stride;
    let mark_words = mark_words(sizes.cells);
    let marks_bytes = 4 * u64::from(mark_words);
    let one_graph = pack_words([sizes.graph_words]);
    let region = 4 * u64::from(sizes.cells);
    for (what, bytes) in [
        ("one realization's bond weights", weights_bytes),
        ("one realization's distance scratch", scratch_bytes),
        ("one realization's cell marks", marks_bytes),
        ("the graph", 4 * one_graph),
        ("the grid differences", region),
    ] {
        if bytes > binding {
            return Err(GpuError::TooLarge {
                what: format!("{what} (in one storage binding)"),
                bytes,
                limit: binding,
            });
        }
    }
    // Packed lattices: a budget's worth (with room for a few more words per
    // draw), at least the largest lattice, within one binding.
    let graph_words = (rule.graph_budget_bytes / 4)
        .min(binding / 4)
        .max(pack_words([sizes.graph_words + sizes.graph_words / 16]).min(binding / 4))
        .max(one_graph);
    // Accumulator regions: every batch of the run if the budget allows.
    let acc_slots = u64::from(sizes.acc_slots.max(1))
        .min((DIFF_BUDGET_BYTES.min(binding) / region.max(1)).max(1))
        .min(u64::from(u32::MAX)) as u32;
    let dim = u64::from(limits.max_compute_workgroups_per_dimension.max(1));
    let mut cap = (binding / weights_bytes.max(1)).min(dim * dim);
    if let Some(c) = binding.checked_div(scratch_bytes) {
        cap = cap.min(c);
    }
    cap = cap.min(binding / marks_bytes);
    // A realization adds 0 or ±1 to a cell, so a chunk's per-cell sum
    // stays within i32 if batch · nodes does (a generous bound).
    cap = cap.min(i32::MAX as u64 / u64::from(nodes.max(1)));
    cap = cap.min(binding / RESULT_BYTES);
    cap = cap.min(u64::from(u32::MAX));
    let batch = match opts.batch {
        Some(b) if u64::from(b) > cap => {
            return Err(GpuError::BatchTooLarge { batch: b, max: cap });
        }
        Some(b) => b,
        None => {
            let per = weights_bytes + scratch_bytes + marks_bytes + RESULT_BYTES;
            (rule.slot_budget_bytes / per)
                .max(rule.min_batch.min(rule.slot_max_bytes / per))
                .min(rule.max_batch)
                .min(cap)
                .max(1) as u32
        }
    };

    Ok(GpuPlan {
        in_workgroup,
        batch,
        delta,
        device_weights: opts.device_weights,
        lanes,
        queue_cap,
        nodes,
        bonds: sizes.bonds,
        graph_words,
        acc_slots,
        bonds_cap,
        stride: stride as u32,
        acc_slots_wanted: sizes.acc_slots.max(1),
        workgroup_size,
        nodes_cap,
        act_cap: 2 * bitmap_words(nodes_cap),
        workgroup_bytes: if in_workgroup {
            workgroup_bytes(nodes_cap)
        } else {
            WG_FIXED_BYTES
        } + lane_bytes,
        weights_bytes,
        scratch_bytes,
        mark_words,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::gpu::rules::{self, AdapterClass, rule_of};

    /// The rule of unclassified adapters: the backend's original defaults.
    fn other() -> &'static PlanRule {
        rule_of(AdapterClass::Other)
    }

    /// Limits of a typical discrete GPU (the WebGPU defaults raised to what
    /// Vulkan drivers report).
    fn limits() -> AdapterLimits {
        AdapterLimits {
            max_compute_workgroup_storage_size: 48 << 10,
            max_storage_buffer_binding_size: 1 << 30,
            max_buffer_size: 1 << 30,
            max_compute_invocations_per_workgroup: 1024,
            max_compute_workgroups_per_dimension: 65535,
            max_storage_buffers_per_shader_stage: 8,
        }
    }

    /// A synthetic graph with the paper lattice's 7560 nodes (but fewer
    /// bonds and words than a real draw, see [`real_paper`]), for the tests
    /// of the plan's mechanics.
    fn paper() -> Sizes {
        Sizes {
            nodes: 7560,
            bonds: 45_000,
            cells: 60 * 50,
            graph_words: 250_000,
            acc_slots: 10,
            mean_bond_cost: 0.04,
        }
    }

    #[test]
    fn auto_takes_workgroup_memory_when_the_bucket_fits() {
        let p = plan(&limits(), other(), &paper(), &GpuOptions::default()).unwrap();
        assert!(p.in_workgroup);
        assert_eq!(
            p.nodes_cap, 7680,
            "7560 nodes rounded up to a 256-node bucket"
        );
        assert_eq!(p.act_cap, 2 * 256);
        assert_eq!(p.workgroup_bytes, 4 * (7680 + 512) + WG_FIXED_BYTES);
        assert!(p.workgroup_bytes <= 48 << 10);
        assert_eq!(p.scratch_bytes, 0);
        assert_eq!(
            p.weights_bytes,
            4 * 45_056,
            "45 000 bonds rounded up to 1024s"
        );
        assert_eq!(p.bonds_cap, 45_056);
        assert_eq!(p.delta, 0.0625, "2 · 0.04 rounds to 2^-4");
        assert!(!p.device_weights);
        // 256 MiB / 180 kB is ~1490, below the 2048 minimum that a 2 GiB slot allows.
        assert_eq!(p.batch, 2048);
    }

    /// An adapter with too few storage buffers per shader stage for the
    /// storage variant's seven: auto takes workgroup memory even under a
    /// rule that prefers storage, asking for storage names the limit, and a
    /// lattice too large for workgroup memory says why storage cannot help.
    #[test]
    fn the_storage_buffer_limit_decides_the_variant() {
        assert_eq!((storage_buffers(true), storage_buffers(false)), (6, 7));
        let mut l = limits();
        l.max_storage_buffers_per_shader_stage = 6;
        let prefers_storage = PlanRule {
            prefer_workgroup: false,
            ..*other()
        };
        let auto = GpuOptions::default();
        assert!(
            !plan(&limits(), &prefers_storage, &paper(), &auto)
                .unwrap()
                .in_workgroup
        );
        assert!(
            plan(&l, &prefers_storage, &paper(), &auto)
                .unwrap()
                .in_workgroup
        );
        let storage = GpuOptions {
            memory: MemoryVariant::Storage,
            ..GpuOptions::default()
        };
        match plan(&l, other(), &paper(), &storage) {
            Err(GpuError::InvalidOption {
                option, allowed, ..
            }) => {
                assert_eq!(option, "memory");
                assert!(
                    allowed.contains("max_storage_buffers_per_shader_stage is 6"),
                    "{allowed}"
                );
            }
            other => panic!("{other:?}"),
        }
        l.max_compute_workgroup_storage_size = 16 << 10;
        match plan(&l, other(), &paper(), &auto) {
            Err(GpuError::TooLarge { what, .. }) => {
                assert!(
                    what.contains("binds 7 storage buffers, the adapter allows 6"),
                    "{what}"
                );
            }
            other => panic!("{other:?}"),
        }
        l.max_storage_buffers_per_shader_stage = 5;
        let e = plan(&l, other(), &paper(), &auto).unwrap_err();
        assert!(e.to_string().contains("allows 5 storage buffers"), "{e}");
    }

    #[test]
    fn the_bucket_shrinks_to_the_lattice_before_giving_up_workgroup_memory() {
        let mut l = limits();
        // Room for 7560 nodes but not for the 7680 of the bucket.
        l.max_compute_workgroup_storage_size = workgroup_bytes(7560) as u32;
        let p = plan(&l, other(), &paper(), &GpuOptions::default()).unwrap();
        assert!(p.in_workgroup);
        assert_eq!(p.nodes_cap, 7560);
        // One byte less: storage.
        l.max_compute_workgroup_storage_size -= 1;
        let p = plan(&l, other(), &paper(), &GpuOptions::default()).unwrap();
        assert!(!p.in_workgroup);
        // Scratch slices are sized for the bucket, so larger draws fit too.
        assert_eq!(p.scratch_bytes, 4 * scratch_words(7680));
        assert_eq!(u64::from(p.stride), scratch_words(7680));
        assert_eq!(p.workgroup_bytes, WG_FIXED_BYTES);
    }

    #[test]
    fn forcing_workgroup_memory_on_a_small_adapter_is_too_large() {
        let mut l = limits();
        l.max_compute_workgroup_storage_size = 16 << 10;
        let opts = GpuOptions {
            memory: MemoryVariant::Workgroup,
            ..Default::default()
        };
        match plan(&l, other(), &paper(), &opts) {
            Err(e @ GpuError::TooLarge { bytes, limit, .. }) => {
                assert_eq!(bytes, workgroup_bytes(7560));
                assert_eq!(limit, 16 << 10);
                let msg = e.to_string();
                assert!(
                    msg.contains("workgroup memory") && msg.contains("16384"),
                    "{msg}"
                );
            }
            other => panic!("{other:?}"),
        }
        let storage = GpuOptions {
            memory: MemoryVariant::Storage,
            ..Default::default()
        };
        assert!(!plan(&l, other(), &paper(), &storage).unwrap().in_workgroup);
    }

    #[test]
    fn a_binding_smaller_than_one_realization_is_too_large() {
        let mut l = limits();
        l.max_storage_buffer_binding_size = 100_000;
        match plan(&l, other(), &paper(), &GpuOptions::default()) {
            Err(GpuError::TooLarge { what, bytes, limit }) => {
                assert!(what.contains("bond weights"), "{what}");
                assert_eq!((bytes, limit), (180_224, 100_000));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn batches_are_capped_by_bindings_dispatch_and_i32_sums() {
        let l = limits();
        let cap = (1u64 << 30) / 180_224;
        let opts = |batch| GpuOptions {
            batch: Some(batch),
            ..Default::default()
        };
        assert_eq!(
            plan(&l, other(), &paper(), &opts(cap as u32))
                .unwrap()
                .batch,
            cap as u32
        );
        match plan(&l, other(), &paper(), &opts(cap as u32 + 1)) {
            Err(e @ GpuError::BatchTooLarge { .. }) => {
                assert_eq!(
                    e,
                    GpuError::BatchTooLarge {
                        batch: cap as u32 + 1,
                        max: cap
                    }
                );
                assert!(e.to_string().contains("too large"), "{e}");
            }
            other => panic!("{other:?}"),
        }
        // Tiny lattices: the dispatch grid (65535²) is not the bound, the
        // weights binding is (one bond bucket per realization) ...
        let tiny = Sizes {
            nodes: 16,
            bonds: 1,
            cells: 1,
            graph_words: 16,
            acc_slots: 1,
            mean_bond_cost: 1.0,
        };
        match plan(&l, other(), &tiny, &opts(u32::MAX)) {
            Err(GpuError::BatchTooLarge { max, .. }) => {
                assert_eq!(max, (1 << 30) / (4 * u64::from(BOND_BUCKET)))
            }
            other => panic!("{other:?}"),
        }
        // ... and for many nodes in a large workgroup memory, the i32
        // per-cell sums are (batch · nodes ≤ i32::MAX).
        let mut big_wg = l.clone();
        big_wg.max_compute_workgroup_storage_size = u32::MAX;
        let wide = Sizes {
            nodes: 1 << 20,
            ..tiny
        };
        match plan(&big_wg, other(), &wide, &opts(u32::MAX)) {
            Err(GpuError::BatchTooLarge { max, .. }) => assert_eq!(max, i32::MAX as u64 >> 20),
            other => panic!("{other:?}"),
        }
        // The automatic size: 256 MiB of one bond bucket's weights, one word
        // of cell marks and the result and job entry per realization, just
        // under 2^16.
        assert_eq!(
            plan(&l, other(), &tiny, &GpuOptions::default())
                .unwrap()
                .batch,
            (256 << 20) / (4096 + 4 + 48)
        );
        assert!(matches!(
            plan(&l, other(), &tiny, &opts(0)),
            Err(GpuError::InvalidOption {
                option: "batch",
                ..
            })
        ));
    }

    #[test]
    fn device_weights_and_delta_factor_come_from_the_options() {
        let opts = GpuOptions {
            device_weights: true,
            delta_factor: Some(0.5),
            ..Default::default()
        };
        let p = plan(&limits(), other(), &paper(), &opts).unwrap();
        assert!(p.device_weights);
        assert_eq!(p.delta, 0.015625, "0.5 · 0.04 = 0.02 rounds to 2^-6");
    }

    #[test]
    fn reports_show_only_the_reported_plan_fields() {
        let p = plan(&limits(), other(), &paper(), &GpuOptions::default()).unwrap();
        let json = serde_json::to_value(&p).unwrap();
        let mut keys: Vec<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "acc_slots",
                "batch",
                "bonds",
                "delta",
                "device_weights",
                "graph_words",
                "in_workgroup",
                "lanes",
                "nodes"
            ]
        );
        assert_eq!(json["lanes"], "node");
    }

    /// A chunk's graph buffer holds many paper-scale draws (the budget), at
    /// least one lattice of any size, and never more than a binding.
    #[test]
    fn graph_words_hold_several_lattices_within_the_budget() {
        let p = plan(&limits(), other(), &paper(), &GpuOptions::default()).unwrap();
        assert_eq!(p.graph_words, other().graph_budget_bytes / 4);
        let per_draw = pack_words([paper().graph_words]);
        assert_eq!(per_draw, 250_020, "a lattice and its 20-word header");
        assert_eq!(p.graph_words / per_draw, 67, "draws per chunk");
        // A lattice larger than the budget: room for it (and its growth).
        let huge = Sizes {
            graph_words: 40 << 20,
            ..paper()
        };
        let mut l = limits();
        l.max_storage_buffer_binding_size = 1 << 32;
        l.max_buffer_size = 1 << 32;
        let h = plan(&l, other(), &huge, &GpuOptions::default()).unwrap();
        assert_eq!(h.graph_words, pack_words([(40 << 20) + (40 << 20) / 16]));
        // ... but never beyond one binding.
        let mut tight = limits();
        tight.max_storage_buffer_binding_size = 4 * pack_words([250_000]) + 8;
        let t = plan(&tight, other(), &paper(), &GpuOptions::default()).unwrap();
        assert_eq!(t.graph_words, tight.max_storage_buffer_binding_size / 4);
    }

    /// Every batch of the run gets a region of the chunk's differences
    /// while they fit the budget; fewer when the grid is huge.
    #[test]
    fn accumulator_regions_follow_the_batches_and_the_budget() {
        let p = plan(&limits(), other(), &paper(), &GpuOptions::default()).unwrap();
        assert_eq!(p.acc_slots, 10);
        let fine = Sizes {
            cells: 4 << 20,
            acc_slots: 100,
            ..paper()
        };
        let f = plan(&limits(), other(), &fine, &GpuOptions::default()).unwrap();
        assert_eq!(f.acc_slots, 4, "64 MiB / 16 MiB per region");
        assert_eq!(f.acc_slots_wanted, 100);
    }

    /// One plan serves the random draws of a scenario: a few more nodes or
    /// bonds stay within the buckets, and fewer accumulator regions or a
    /// smaller grid fit its buffers; a larger grid, more regions or a draw
    /// beyond a bucket needs a new plan.
    #[test]
    fn a_plan_covers_draws_within_its_buckets() {
        let p = plan(&limits(), other(), &paper(), &GpuOptions::default()).unwrap();
        let cells = paper().cells;
        assert!(p.covers(&paper(), cells));
        let near = Sizes {
            nodes: 7_600,
            bonds: 45_050,
            graph_words: 255_000,
            ..paper()
        };
        assert!(p.covers(&near, cells));
        for beyond in [
            Sizes {
                nodes: 7_681,
                ..paper()
            },
            Sizes {
                bonds: 45_057,
                ..paper()
            },
            Sizes {
                acc_slots: paper().acc_slots + 1,
                ..paper()
            },
            Sizes {
                cells: cells + 1,
                ..paper()
            },
        ] {
            assert!(!p.covers(&beyond, cells), "{beyond:?}");
        }
        for within in [
            Sizes {
                acc_slots: 3,
                ..paper()
            },
            Sizes {
                cells: cells - 1,
                ..paper()
            },
        ] {
            assert!(p.covers(&within, cells), "{within:?}");
        }
        // In storage the scratch stride is the bound.
        let st = plan(
            &limits(),
            other(),
            &paper(),
            &GpuOptions {
                memory: MemoryVariant::Storage,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(st.covers(&near, cells));
        assert!(!st.covers(
            &Sizes {
                nodes: 7_681,
                ..paper()
            },
            cells
        ));
    }

    /// The sizes of the real paper lattice (draw 0 of the `refraction`
    /// preset: 7560 nodes, 71 247 bonds), as the backend computes them.
    fn real_paper() -> Sizes {
        use crate::backend::gpu::layout::image_words;
        let sc = crate::scenario::Scenario::preset("refraction", &[]).unwrap();
        let grid = crate::engine::raster::Grid::new(&sc);
        let prep = crate::engine::draw::prepare(&sc, &grid, 0);
        Sizes {
            nodes: prep.lattice.nodes() as u32,
            bonds: prep.lattice.bonds.len() as u32,
            cells: grid.cells() as u32,
            graph_words: image_words(&prep.lattice, &prep.crossings),
            acc_slots: 10,
            mean_bond_cost: crate::backend::kernel::mean_cost(&prep.lattice.base_cost),
        }
    }

    /// Published limits (as wgpu 30 reports them through Vulkan or Metal)
    /// of the devices the rules target: each gets its rule and a plan for
    /// the real paper lattice that fits its memory and, on the large NVIDIA
    /// parts, a chunk of at least 8 waves of their resident workgroups.
    #[test]
    fn published_adapters_get_their_rule_and_a_sane_plan() {
        use crate::backend::gpu::rules::classify;
        let adapter = |wg_bytes: u32, binding: u64, buffer: u64| AdapterLimits {
            max_compute_workgroup_storage_size: wg_bytes,
            max_storage_buffer_binding_size: binding,
            max_buffer_size: buffer,
            max_compute_invocations_per_workgroup: 1024,
            max_compute_workgroups_per_dimension: 65535,
            max_storage_buffers_per_shader_stage: 8,
        };
        let sizes = real_paper();
        assert_eq!((sizes.nodes, sizes.bonds), (7560, 71_247));
        // Bytes of one realization in a slot: weights (bonds rounded up to
        // the bucket), cell marks, result and job table entry.
        let weights = 4 * u64::from(sizes.bonds.next_multiple_of(BOND_BUCKET));
        let per = weights + 4 * u64::from(mark_words(sizes.cells)) + RESULT_BYTES;
        assert_eq!((256 << 20) / per, 932);
        // wgpu-hal 30 caps a storage binding at 2 GiB − 1 on Vulkan (and
        // DX12), whatever the driver's maxStorageBufferRange.
        let vk_binding = (1u64 << 31) - 1;
        let nvidia_batch = (vk_binding / weights) as u32;
        assert_eq!(nvidia_batch, 7489);
        // (vendor, type, name, limits, device memory, rule, in workgroup,
        // nodes_cap, batch)
        for (vendor, ty, name, l, memory, rule, in_wg, cap, batch) in [
            (
                0x10de,
                "DiscreteGpu",
                "NVIDIA H100 80GB HBM3",
                adapter(48 << 10, vk_binding, 80 << 30),
                80u64 << 30,
                "nvidia-discrete",
                true,
                7680,
                nvidia_batch,
            ),
            (
                0x10de,
                "DiscreteGpu",
                "NVIDIA H200",
                adapter(48 << 10, vk_binding, 140 << 30),
                141 << 30,
                "nvidia-discrete",
                true,
                7680,
                nvidia_batch,
            ),
            (
                0x10de,
                "DiscreteGpu",
                "NVIDIA GeForce RTX 4090",
                adapter(48 << 10, vk_binding, 24 << 30),
                24 << 30,
                "nvidia-discrete",
                true,
                7680,
                nvidia_batch,
            ),
            // Metal: 32 KiB threadgroup memory holds 7560 nodes, not the
            // 7680 of the bucket; a 256 MiB slot budget of unified memory
            // (932 realizations) raised to the rule's minimum of 1024.
            (
                0,
                "IntegratedGpu",
                "Apple M2 Max",
                adapter(32 << 10, 1 << 34, 1 << 34),
                32 << 30,
                "apple",
                true,
                7560,
                1024,
            ),
            // lavapipe: a 128 MiB binding bounds the chunk (its weights slices).
            (
                0x10005,
                "Cpu",
                "llvmpipe (LLVM 15.0.6, 256 bits)",
                adapter(32 << 10, 128 << 20, 2047 << 20),
                8 << 30,
                "software",
                true,
                7560,
                ((128 << 20) / weights) as u32,
            ),
        ] {
            let r = rules::rule_of(classify(vendor, ty, name));
            assert_eq!(r.name, rule, "{name}");
            let p = plan(&l, r, &sizes, &GpuOptions::default()).unwrap();
            assert_eq!(
                (p.in_workgroup, p.nodes_cap, p.batch),
                (in_wg, cap, batch),
                "{name}"
            );
            assert_eq!(p.workgroup_size, r.workgroup_size, "{name}");
            assert_eq!(
                p.delta,
                near_width(sizes.mean_bond_cost, r.delta_factor),
                "{name}"
            );
            // Two slots of weights, scratch, marks and results take at
            // most a fifth of the device's memory, and on the NVIDIA parts
            // a chunk is at least 8 waves of an H100's resident workgroups
            // (132 SMs × 7 paper lattices in 228 KiB).
            let marks = 4 * u64::from(p.mark_words);
            let slot =
                u64::from(p.batch) * (p.weights_bytes + p.scratch_bytes + marks + RESULT_BYTES);
            assert!(2 * slot <= memory / 5, "{name}: {slot} bytes per slot");
            assert!(slot <= r.slot_max_bytes.max(r.slot_budget_bytes), "{name}");
            if r.name == "nvidia-discrete" {
                assert!(p.batch >= 8 * 132 * 7, "{name}: {}", p.batch);
            }
            // The packed-lattice room holds a full chunk of draws of
            // `redraw_every` = 200 realizations each.
            let draws = p.graph_words / pack_words([sizes.graph_words]);
            assert!(
                draws * 200 >= u64::from(p.batch),
                "{name}: {draws} draws for a chunk of {}",
                p.batch
            );
        }
    }

    /// Options override the rule; a rule's preferences apply only where
    /// the options leave the choice open, within the adapter's limits.
    #[test]
    fn options_override_the_rule_and_limits_bound_it() {
        let nv = rules::rule_of(AdapterClass::NvidiaDiscrete);
        let opts = GpuOptions {
            workgroup_size: Some(64),
            delta_factor: Some(4.0),
            batch: Some(100),
            memory: MemoryVariant::Storage,
            ..Default::default()
        };
        let p = plan(&limits(), nv, &paper(), &opts).unwrap();
        assert_eq!(
            (p.workgroup_size, p.batch, p.in_workgroup),
            (64, 100, false)
        );
        assert_eq!(p.delta, 0.125, "4 · 0.04 rounds to 2^-3");
        // A rule that prefers storage: Auto follows it, Workgroup does not.
        let storage_rule = PlanRule {
            prefer_workgroup: false,
            workgroup_size: 512,
            ..*nv
        };
        let p = plan(&limits(), &storage_rule, &paper(), &GpuOptions::default()).unwrap();
        assert!(!p.in_workgroup);
        let forced = GpuOptions {
            memory: MemoryVariant::Workgroup,
            ..Default::default()
        };
        assert!(
            plan(&limits(), &storage_rule, &paper(), &forced)
                .unwrap()
                .in_workgroup
        );
        // The rule's 512 halves to an adapter limit of 128; an explicit 512
        // is an error naming the limit.
        let mut small = limits();
        small.max_compute_invocations_per_workgroup = 128;
        let p = plan(&small, &storage_rule, &paper(), &GpuOptions::default()).unwrap();
        assert_eq!(p.workgroup_size, 128);
        let explicit = GpuOptions {
            workgroup_size: Some(512),
            ..Default::default()
        };
        assert!(matches!(
            plan(&small, &storage_rule, &paper(), &explicit),
            Err(GpuError::InvalidOption {
                option: "workgroup_size",
                ..
            })
        ));
    }
    /// Lane work `Arc` puts its queue (12 bytes per entry and two counters)
    /// in workgroup memory in both variants: the memory choice and the
    /// workgroup bytes count it, and a queue that cannot fit is an error
    /// naming it. Every rule keeps lanes by node until a device measures.
    #[test]
    fn arc_lanes_count_their_queue_in_workgroup_memory() {
        for r in rules::RULES {
            assert_eq!(r.lanes, LaneWork::Node, "{}", r.name);
        }
        let node = plan(&limits(), other(), &paper(), &GpuOptions::default()).unwrap();
        assert_eq!(node.lanes, LaneWork::Node);
        assert!(node.in_workgroup);
        let arc = |q: Option<u32>, memory| GpuOptions {
            lanes: Some(LaneWork::Arc),
            arc_queue: q,
            memory,
            ..Default::default()
        };
        // The default 1024 entries: 12 296 bytes beside the paper lattice's
        // 32 832 still fit 48 KiB.
        let p = plan(
            &limits(),
            other(),
            &paper(),
            &arc(None, MemoryVariant::Auto),
        )
        .unwrap();
        assert_eq!(
            (p.lanes, p.queue_cap, p.in_workgroup),
            (LaneWork::Arc, 1024, true)
        );
        assert_eq!(p.workgroup_bytes, node.workgroup_bytes + 12 * 1024 + 8);
        // In 32 KiB (lavapipe, Apple) they do not: Auto falls back to
        // storage, Workgroup fails; a smaller queue fits again.
        let mut small = limits();
        small.max_compute_workgroup_storage_size = 32 << 10;
        let p = plan(&small, other(), &paper(), &arc(None, MemoryVariant::Auto)).unwrap();
        assert!(!p.in_workgroup);
        assert_eq!(p.workgroup_bytes, WG_FIXED_BYTES + 12 * 1024 + 8);
        assert!(matches!(
            plan(
                &small,
                other(),
                &paper(),
                &arc(None, MemoryVariant::Workgroup)
            ),
            Err(GpuError::TooLarge { .. })
        ));
        let p = plan(
            &small,
            other(),
            &paper(),
            &arc(Some(32), MemoryVariant::Workgroup),
        )
        .unwrap();
        assert_eq!((p.in_workgroup, p.nodes_cap), (true, 7560));
        // A queue beyond the adapter's memory on its own names itself.
        small.max_compute_workgroup_storage_size = 8 << 10;
        match plan(
            &small,
            other(),
            &paper(),
            &arc(None, MemoryVariant::Storage),
        ) {
            Err(GpuError::TooLarge { what, .. }) => assert!(what.contains("arc queue"), "{what}"),
            other => panic!("{other:?}"),
        }
    }
}
