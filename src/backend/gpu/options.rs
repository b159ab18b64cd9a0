//! GPU options: every knob of the GPU backend in one value.
//!
//! Input: what the caller wants (adapter, memory variant, chunk size, Δ,
//! where the weights come from, host threads). Output: a [`GpuOptions`]
//! that [`GpuBackend::new`](super::GpuBackend::new) and
//! [`GpuBackend::reconfigure`](super::GpuBackend::reconfigure) check with
//! [`GpuOptions::validate`] before use, so that a bad value fails at once
//! instead of at the first run. None of them changes results: they choose
//! where and in which order the same integers are computed.

use serde::Serialize;

use super::error::GpuError;
pub use crate::backend::twin::LaneWork;

/// Where a realization's distances and active bitmaps live on the device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum MemoryVariant {
    /// Workgroup memory when the lattice fits the adapter's limit, else storage.
    #[default]
    Auto,
    /// Workgroup memory (an error if the lattice does not fit).
    Workgroup,
    /// A per-workgroup slice of a storage buffer.
    Storage,
}

/// How to set up the GPU backend. `GpuOptions::default()` is what the
/// `shearzone` binary uses without flags.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuOptions {
    /// Substring of the adapter name (case-insensitive), e.g. `llvmpipe`;
    /// `None` picks the best hardware adapter.
    pub adapter: Option<String>,
    /// Without `adapter`: take the best software adapter (lavapipe) when
    /// there is no hardware one, instead of failing. For tests and CI.
    pub software_fallback: bool,
    /// Memory variant of the solve kernel (`Auto`: the adapter's plan rule,
    /// [`PlanRule::prefer_workgroup`](super::PlanRule::prefer_workgroup)).
    pub memory: MemoryVariant,
    /// Host threads generating bond weights (0 = one per core).
    pub threads: usize,
    /// Realizations per GPU chunk; `None` sizes chunks from the device
    /// limits and the adapter's plan rule.
    pub batch: Option<u32>,
    /// Δ, the near bucket width, in mean bond costs (rounded to a power of
    /// two); `None`: the adapter's plan rule ([`super::PlanRule`]). A tuning
    /// knob: Δ changes the order of relaxations, never the results.
    pub delta_factor: Option<f64>,
    /// Generate the bond weights inside the kernel (the same Philox
    /// generator, bit-identical results, nothing uploaded per chunk)
    /// instead of on the host.
    pub device_weights: bool,
    /// Invocations per workgroup (the kernel's `WG_SIZE`): a power of two
    /// from 32 to 1024, at most the adapter's limit; `None`: the adapter's
    /// plan rule. A tuning knob like Δ.
    pub workgroup_size: Option<u32>,
    /// How a round's near nodes' arcs are dealt to the invocations
    /// (shaders/lanes_node.wgsl or shaders/lanes_arc.wgsl); `None`: the
    /// adapter's plan rule. A tuning knob like Δ.
    pub lanes: Option<LaneWork>,
    /// Lane work `Arc` only: entries of the workgroup arc queue, the near
    /// nodes of a round whose arcs are dealt over lanes (12 bytes of
    /// workgroup memory each; further nodes are relaxed by the lane that
    /// found them); `None`: [`crate::backend::twin::ARC_QUEUE_CAP`]. A tuning knob:
    /// memory against spreading, never a change of results.
    pub arc_queue: Option<u32>,
}

impl Default for GpuOptions {
    fn default() -> Self {
        GpuOptions {
            adapter: None,
            software_fallback: false,
            memory: MemoryVariant::Auto,
            threads: 0,
            batch: None,
            delta_factor: None,
            device_weights: false,
            workgroup_size: None,
            lanes: None,
            arc_queue: None,
        }
    }
}

impl GpuOptions {
    /// Checks the values that do not depend on the device or the lattice
    /// (those are checked when a lattice is planned).
    pub fn validate(&self) -> Result<(), GpuError> {
        if self.batch == Some(0) {
            return Err(GpuError::InvalidOption {
                option: "batch",
                value: "0".into(),
                allowed: "GPU batch size must be at least 1".into(),
            });
        }
        if let Some(d) = self.delta_factor
            && !(d.is_finite() && d > 0.0)
        {
            return Err(GpuError::InvalidOption {
                option: "delta_factor",
                value: d.to_string(),
                allowed: "a finite number of mean bond costs above 0".into(),
            });
        }
        if let Some(w) = self.workgroup_size
            && !(w.is_power_of_two() && (32..=1024).contains(&w))
        {
            return Err(GpuError::InvalidOption {
                option: "workgroup_size",
                value: w.to_string(),
                allowed: "a power of two from 32 to 1024".into(),
            });
        }
        if let Some(q) = self.arc_queue
            && !(1..=MAX_ARC_QUEUE).contains(&q)
        {
            return Err(GpuError::InvalidOption {
                option: "arc_queue",
                value: q.to_string(),
                allowed: format!("from 1 to {MAX_ARC_QUEUE} queue entries"),
            });
        }
        Ok(())
    }
}

/// The largest [`GpuOptions::arc_queue`]: the kernel packs a round's queue
/// length (11 bits) and arc offset (21 bits, at most this many entries of at
/// most [`crate::backend::twin::MAX_QUEUED_DEGREE`] arcs) into one word
/// (shaders/lanes_arc.wgsl); the plan checks the adapter's workgroup memory.
pub const MAX_ARC_QUEUE: u32 = crate::backend::twin::ARC_QUEUE_CAP;

// The packing holds for every allowed capacity.
const _: () = assert!(
    MAX_ARC_QUEUE < 1 << 11
        && (MAX_ARC_QUEUE as u64) * (crate::backend::twin::MAX_QUEUED_DEGREE as u64) < 1 << 21
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        assert!(GpuOptions::default().validate().is_ok());
        assert_eq!(GpuOptions::default().delta_factor, None, "the plan rule's");
        for (opts, field) in [
            (
                GpuOptions {
                    batch: Some(0),
                    ..Default::default()
                },
                "batch",
            ),
            (
                GpuOptions {
                    delta_factor: Some(f64::NAN),
                    ..Default::default()
                },
                "delta_factor",
            ),
            (
                GpuOptions {
                    delta_factor: Some(-1.0),
                    ..Default::default()
                },
                "delta_factor",
            ),
            (
                GpuOptions {
                    workgroup_size: Some(96),
                    ..Default::default()
                },
                "workgroup_size",
            ),
            (
                GpuOptions {
                    workgroup_size: Some(16),
                    ..Default::default()
                },
                "workgroup_size",
            ),
            (
                GpuOptions {
                    arc_queue: Some(0),
                    ..Default::default()
                },
                "arc_queue",
            ),
            (
                GpuOptions {
                    arc_queue: Some(MAX_ARC_QUEUE + 1),
                    ..Default::default()
                },
                "arc_queue",
            ),
        ] {
            match opts.validate() {
                Err(GpuError::InvalidOption { option, .. }) => assert_eq!(option, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
