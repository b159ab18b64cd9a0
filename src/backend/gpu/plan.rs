//! The plan for one lattice: every sizing decision of the GPU backend, as a
//! pure function of the adapter's limits, the lattice's sizes and the
//! options.
//!
//! Input: [`AdapterLimits`], [`Sizes`] (nodes, bonds, grid cells, graph
//! words, mean bond cost) and [`GpuOptions`]. Output: a [`GpuPlan`] — the
//! memory variant, the workgroup arrays and their bytes, the near bucket
//! width Δ, the realizations per chunk and the bytes each realization
//! takes on the device — or the limit the lattice exceeds. Nothing here
//! touches a device, so the rules are unit-tested without an adapter; the
//! backend then allocates exactly what the plan says.

use serde::Serialize;

use super::adapter::AdapterLimits;
use super::error::GpuError;
use super::layout::{GraphImage, bitmap_words, scratch_words};
use super::options::{GpuOptions, MemoryVariant};

/// Δ ≈ this many mean bond costs: one to two is the sweet spot between
/// too many rounds (small Δ) and wasted relaxations (large Δ); docs/gpu.md
/// discusses the near–far kernel and the choice of Δ.
pub const DEFAULT_DELTA_FACTOR: f64 = 2.0;
/// Automatic chunk size: about this many device bytes of weights and scratch
/// per slot (~900 realizations of the paper-scale lattice) ...
const SLOT_BUDGET_BYTES: u64 = 256 << 20;
/// ... but at least this many realizations, so that a chunk fills a large GPU
/// (an H100 holds ~1000 resident 256-invocation workgroups) ...
const MIN_AUTO_BATCH: u64 = 2048;
/// ... as long as a slot stays under this many bytes.
const SLOT_MAX_BYTES: u64 = 2 << 30;
/// Upper bound of the automatic chunk size.
const MAX_AUTO_BATCH: u64 = 1 << 16;
/// Workgroup arrays are sized in steps of this many nodes, so that random
/// lattices of similar size share one compiled pipeline.
const NODE_BUCKET: u32 = 256;
/// Workgroup bytes of the kernel besides the distances and bitmaps
/// (five atomic counters and a vec4), rounded up.
const WG_FIXED_BYTES: u64 = 64;
/// Bytes of one realization's result (`RealizationResult`), counted into
/// the automatic chunk size.
const RESULT_BYTES: u64 = 16;

/// What the backend chose for the current lattice.
///
/// Only the first six fields go into reports (`summary.json`'s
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
    /// Nodes of the lattice.
    pub nodes: u32,
    /// Bonds of the lattice.
    pub bonds: u32,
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
}

/// The sizes of one lattice that the plan depends on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Sizes {
    /// Nodes.
    pub nodes: u32,
    /// Bonds.
    pub bonds: u32,
    /// Cells of the evaluation grid.
    pub cells: u32,
    /// Words of the packed graph buffer.
    pub graph_words: u64,
    /// Mean noise-free bond cost.
    pub mean_bond_cost: f64,
}

impl Sizes {
    /// The sizes of a packed lattice with noise-free costs `base_cost`.
    pub fn of(image: &GraphImage, base_cost: &[f32]) -> Self {
        let p = &image.params;
        Sizes {
            nodes: p.nodes,
            bonds: p.bonds,
            cells: p.cells,
            graph_words: image.words.len() as u64,
            mean_bond_cost: mean_cost(base_cost),
        }
    }
}

/// Mean of the bond costs (0 for no bonds).
pub(crate) fn mean_cost(base_cost: &[f32]) -> f64 {
    base_cost.iter().map(|&c| f64::from(c)).sum::<f64>() / base_cost.len().max(1) as f64
}

/// Δ: a power of two near `factor` mean bond costs. Rounding keeps the
/// number of distinct pipelines small across random lattices; Δ changes
/// only the order of relaxations, never the converged distances.
pub(crate) fn near_width(mean_cost: f64, factor: f64) -> f32 {
    let target = (factor * mean_cost).max(f64::from(f32::MIN_POSITIVE));
    2f64.powi(target.log2().round() as i32) as f32
}

/// Workgroup bytes of the kernel when its arrays hold `nodes` nodes.
pub(crate) fn workgroup_bytes(nodes: u32) -> u64 {
    4 * (u64::from(nodes) + 2 * u64::from(bitmap_words(nodes))) + WG_FIXED_BYTES
}

/// Plans one lattice of `sizes` on an adapter with `limits` under `opts`.
/// Errors: [`GpuError::TooLarge`] when the lattice exceeds workgroup memory
/// (workgroup variant) or a storage binding, [`GpuError::BatchTooLarge`]
/// when `opts.batch` exceeds what fits, and the errors of
/// [`GpuOptions::validate`].
pub(crate) fn plan(
    limits: &AdapterLimits,
    sizes: &Sizes,
    opts: &GpuOptions,
) -> Result<GpuPlan, GpuError> {
    opts.validate()?;
    if opts.workgroup_size > limits.max_compute_invocations_per_workgroup {
        return Err(GpuError::InvalidOption {
            option: "workgroup_size",
            value: opts.workgroup_size.to_string(),
            allowed: format!(
                "at most {} (the adapter's max_compute_invocations_per_workgroup)",
                limits.max_compute_invocations_per_workgroup
            ),
        });
    }
    let nodes = sizes.nodes;

    // Memory variant: the workgroup arrays in buckets of nodes if that fits.
    let wg_limit = u64::from(limits.max_compute_workgroup_storage_size);
    let bucketed = nodes.next_multiple_of(NODE_BUCKET);
    let nodes_cap = if workgroup_bytes(bucketed) <= wg_limit {
        bucketed
    } else {
        nodes
    };
    let fits = workgroup_bytes(nodes_cap) <= wg_limit;
    let in_workgroup = match opts.memory {
        MemoryVariant::Auto => fits,
        MemoryVariant::Storage => false,
        MemoryVariant::Workgroup if fits => true,
        MemoryVariant::Workgroup => {
            return Err(GpuError::TooLarge {
                what: format!(
                    "the distances and active bitmaps of {nodes} nodes in workgroup memory \
                     (use the storage variant)"
                ),
                bytes: workgroup_bytes(nodes),
                limit: wg_limit,
            });
        }
    };
    let delta = near_width(sizes.mean_bond_cost, opts.delta_factor);

    // Chunk size from the device limits.
    let binding = limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size);
    let weights_bytes = 4 * u64::from(sizes.bonds);
    let scratch_bytes = if in_workgroup {
        0
    } else {
        4 * scratch_words(nodes)
    };
    for (what, bytes) in [
        ("one realization's bond weights", weights_bytes),
        ("one realization's distance scratch", scratch_bytes),
        ("the graph", 4 * sizes.graph_words),
        ("the grid differences", 4 * u64::from(sizes.cells)),
    ] {
        if bytes > binding {
            return Err(GpuError::TooLarge {
                what: format!("{what} (in one storage binding)"),
                bytes,
                limit: binding,
            });
        }
    }
    let dim = u64::from(limits.max_compute_workgroups_per_dimension.max(1));
    let mut cap = (binding / weights_bytes.max(1)).min(dim * dim);
    if let Some(c) = binding.checked_div(scratch_bytes) {
        cap = cap.min(c);
    }
    // Each path step adds ±1 to a cell at most once, so a chunk's
    // per-cell sum stays within i32 if batch · nodes does.
    cap = cap.min(i32::MAX as u64 / u64::from(nodes.max(1)));
    cap = cap.min(u64::from(u32::MAX));
    let batch = match opts.batch {
        Some(b) if u64::from(b) > cap => {
            return Err(GpuError::BatchTooLarge { batch: b, max: cap });
        }
        Some(b) => b,
        None => {
            let per = weights_bytes + scratch_bytes + RESULT_BYTES;
            (SLOT_BUDGET_BYTES / per)
                .max(MIN_AUTO_BATCH.min(SLOT_MAX_BYTES / per))
                .min(MAX_AUTO_BATCH)
                .min(cap)
                .max(1) as u32
        }
    };

    Ok(GpuPlan {
        in_workgroup,
        batch,
        delta,
        device_weights: opts.device_weights,
        nodes,
        bonds: sizes.bonds,
        workgroup_size: opts.workgroup_size,
        nodes_cap,
        act_cap: 2 * bitmap_words(nodes_cap),
        workgroup_bytes: if in_workgroup {
            workgroup_bytes(nodes_cap)
        } else {
            WG_FIXED_BYTES
        },
        weights_bytes,
        scratch_bytes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// The paper-scale isotropic lattice: 7560 nodes, ~45k bonds.
    fn paper() -> Sizes {
        Sizes {
            nodes: 7560,
            bonds: 45_000,
            cells: 60 * 50,
            graph_words: 250_000,
            mean_bond_cost: 0.04,
        }
    }

    #[test]
    fn near_width_is_a_power_of_two_near_the_target() {
        let d = near_width(mean_cost(&[0.1, 0.3]), 2.0);
        assert_eq!(d, 0.5);
        let d = near_width(mean_cost(&[0.02; 5]), 1.0);
        assert_eq!(d, 1.0 / 64.0);
        assert!(near_width(mean_cost(&[]), 2.0) > 0.0);
    }

    #[test]
    fn auto_takes_workgroup_memory_when_the_bucket_fits() {
        let p = plan(&limits(), &paper(), &GpuOptions::default()).unwrap();
        assert!(p.in_workgroup);
        assert_eq!(
            p.nodes_cap, 7680,
            "7560 nodes rounded up to a 256-node bucket"
        );
        assert_eq!(p.act_cap, 2 * 256);
        assert_eq!(p.workgroup_bytes, 4 * (7680 + 512) + WG_FIXED_BYTES);
        assert!(p.workgroup_bytes <= 48 << 10);
        assert_eq!(p.scratch_bytes, 0);
        assert_eq!(p.weights_bytes, 4 * 45_000);
        assert_eq!(p.delta, 0.0625, "2 · 0.04 rounds to 2^-4");
        assert!(!p.device_weights);
        // 256 MiB / 180 kB is ~1490, below the 2048 minimum that a 2 GiB slot allows.
        assert_eq!(p.batch, 2048);
    }

    #[test]
    fn the_bucket_shrinks_to_the_lattice_before_giving_up_workgroup_memory() {
        let mut l = limits();
        // Room for 7560 nodes but not for the 7680 of the bucket.
        l.max_compute_workgroup_storage_size = workgroup_bytes(7560) as u32;
        let p = plan(&l, &paper(), &GpuOptions::default()).unwrap();
        assert!(p.in_workgroup);
        assert_eq!(p.nodes_cap, 7560);
        // One byte less: storage.
        l.max_compute_workgroup_storage_size -= 1;
        let p = plan(&l, &paper(), &GpuOptions::default()).unwrap();
        assert!(!p.in_workgroup);
        assert_eq!(p.scratch_bytes, 4 * scratch_words(7560));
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
        match plan(&l, &paper(), &opts) {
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
        assert!(!plan(&l, &paper(), &storage).unwrap().in_workgroup);
    }

    #[test]
    fn a_binding_smaller_than_one_realization_is_too_large() {
        let mut l = limits();
        l.max_storage_buffer_binding_size = 100_000;
        match plan(&l, &paper(), &GpuOptions::default()) {
            Err(GpuError::TooLarge { what, bytes, limit }) => {
                assert!(what.contains("bond weights"), "{what}");
                assert_eq!((bytes, limit), (180_000, 100_000));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn batches_are_capped_by_bindings_dispatch_and_i32_sums() {
        let l = limits();
        let cap = (1u64 << 30) / 180_000;
        let opts = |batch| GpuOptions {
            batch: Some(batch),
            ..Default::default()
        };
        assert_eq!(
            plan(&l, &paper(), &opts(cap as u32)).unwrap().batch,
            cap as u32
        );
        match plan(&l, &paper(), &opts(cap as u32 + 1)) {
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
        // i32 per-cell sums are (batch · nodes ≤ i32::MAX).
        let tiny = Sizes {
            nodes: 16,
            bonds: 1,
            cells: 1,
            graph_words: 16,
            mean_bond_cost: 1.0,
        };
        match plan(&l, &tiny, &opts(u32::MAX)) {
            Err(GpuError::BatchTooLarge { max, .. }) => assert_eq!(max, i32::MAX as u64 / 16),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            plan(&l, &tiny, &GpuOptions::default()).unwrap().batch,
            MAX_AUTO_BATCH as u32
        );
        assert!(matches!(
            plan(&l, &tiny, &opts(0)),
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
            delta_factor: 0.5,
            ..Default::default()
        };
        let p = plan(&limits(), &paper(), &opts).unwrap();
        assert!(p.device_weights);
        assert_eq!(p.delta, 0.015625, "0.5 · 0.04 = 0.02 rounds to 2^-6");
    }

    #[test]
    fn reports_show_only_the_plan_fields_they_always_had() {
        let p = plan(&limits(), &paper(), &GpuOptions::default()).unwrap();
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
                "batch",
                "bonds",
                "delta",
                "device_weights",
                "in_workgroup",
                "nodes"
            ]
        );
    }
}
