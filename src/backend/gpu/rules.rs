//! Per-adapter plan rules: the tuned defaults of the plan, one row per
//! class of adapter, instead of constants.
//!
//! Input: the adapter wgpu opened (PCI vendor id, device type, name).
//! Output: the [`PlanRule`] of its class — workgroup size, Δ factor, lane
//! work, memory-variant preference and the automatic chunk size (device bytes per
//! slot, minimum and maximum realizations) — that the plan ([`GpuPlan`](super::GpuPlan)) uses
//! wherever [`GpuOptions`](super::GpuOptions) leaves a choice open
//! (`workgroup_size`, `delta_factor`, `lanes` or `batch` unset, memory
//! `Auto`). The
//! rule applied is reported in `summary.json`'s `backend_info.rule`.
//!
//! Where the values come from: each row says so in [`PlanRule::source`].
//! No row has been measured on its hardware yet; they are the defaults the
//! backend always had, with chunk sizes scaled to how many workgroups each
//! class keeps resident and how much memory it has. Where the device model
//! (`bench --model`, docs/gpu.md §10) predicts a better setting that no
//! measurement confirms, the row keeps the conservative value and its
//! source names the prediction. docs/gpu.md §11 says how a device-check
//! result (its ranked table's best row) updates a row.

use serde::Serialize;

use super::adapter::AdapterReport;
use super::options::LaneWork;

/// Δ ≈ this many mean bond costs: one to two is the sweet spot between
/// too many rounds (small Δ) and wasted relaxations (large Δ); docs/gpu.md
/// discusses the near–far kernel and the choice of Δ. Every plan rule
/// ([`RULES`]) uses it today; a rule is what the plan reads.
pub const DEFAULT_DELTA_FACTOR: f64 = 2.0;

/// PCI vendor ids the rules match.
const NVIDIA: u32 = 0x10de;
const AMD: u32 = 0x1002;
const INTEL: u32 = 0x8086;
const APPLE: u32 = 0x106b;

/// The class of adapter a rule applies to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AdapterClass {
    /// NVIDIA discrete GPUs (H100, H200, RTX 4090, ...).
    NvidiaDiscrete,
    /// AMD GPUs.
    Amd,
    /// Apple silicon (M-series, Metal).
    Apple,
    /// Intel integrated GPUs.
    IntelIntegrated,
    /// Software rasterizers on the CPU (Mesa llvmpipe / lavapipe).
    Software,
    /// Anything else.
    Other,
}

/// The defaults of the plan for one class of adapter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PlanRule {
    /// Short name, e.g. `nvidia-discrete`.
    pub name: &'static str,
    /// The class it applies to.
    pub class: AdapterClass,
    /// Invocations per workgroup when `GpuOptions::workgroup_size` is unset.
    pub workgroup_size: u32,
    /// Δ in mean bond costs when `GpuOptions::delta_factor` is unset.
    pub delta_factor: f64,
    /// Lane work when `GpuOptions::lanes` is unset.
    pub lanes: LaneWork,
    /// With memory `Auto`: true puts the distances in workgroup memory
    /// whenever the lattice fits, false always uses the storage variant.
    pub prefer_workgroup: bool,
    /// Automatic chunk size: about this many device bytes of weights,
    /// scratch and results per slot ...
    pub slot_budget_bytes: u64,
    /// ... but at least this many realizations (enough to fill the device),
    /// as long as a slot stays under `slot_max_bytes` ...
    pub min_batch: u64,
    /// ... (bytes).
    pub slot_max_bytes: u64,
    /// ... and at most this many.
    pub max_batch: u64,
    /// Device bytes per slot for the packed lattices of one chunk: with
    /// `redraw_every` realizations per draw, a chunk holds at most this
    /// many bytes' worth of draws (and always the largest one).
    pub graph_budget_bytes: u64,
    /// Where the values come from (measured, modelled or conservative).
    pub source: &'static str,
}

/// The rule table, matched in this order by [`rule_for`].
pub const RULES: &[PlanRule] = &[
    PlanRule {
        name: "nvidia-discrete",
        class: AdapterClass::NvidiaDiscrete,
        workgroup_size: 256,
        lanes: LaneWork::Node,
        delta_factor: DEFAULT_DELTA_FACTOR,
        prefer_workgroup: true,
        slot_budget_bytes: 1 << 30,
        // An H100 keeps ~1000 workgroups of 256 resident (132 SMs × 7 paper
        // lattices in 228 KiB): about 8 waves of them per dispatch (docs/gpu.md §11).
        min_batch: 8192,
        // ... within 3 GiB per slot, so that the slot is not what bounds the
        // paper lattice (71 247 bonds: 288 kB of weights, marks and results
        // each): its chunk is bounded by one storage binding of weights,
        // which wgpu caps at 2 GiB − 1 on Vulkan and DX12 — 7 489
        // realizations, 8 waves of the resident workgroups. At
        // redraw_every 200 they are 38 draws of 2.1 MB, and 256 MiB of
        // packed lattices holds 127.
        slot_max_bytes: 3 << 30,
        max_batch: 1 << 16,
        graph_budget_bytes: 256 << 20,
        source: "conservative, not measured: the model (bench --model, h100) predicts arcs \
                 over lanes in storage memory at 2.31 M/s and workgroup size 64 in storage \
                 memory at 2.09 M/s against 1.47 M/s for 256 lanes by node in workgroup memory \
                 with device weights, and Δ factor 4 within 2 % of 2; kept at 256, lanes by \
                 node, workgroup memory and 2 until a device check confirms",
    },
    PlanRule {
        name: "amd",
        class: AdapterClass::Amd,
        workgroup_size: 256,
        lanes: LaneWork::Node,
        delta_factor: DEFAULT_DELTA_FACTOR,
        prefer_workgroup: true,
        slot_budget_bytes: 512 << 20,
        min_batch: 4096,
        slot_max_bytes: 1 << 30,
        max_batch: 1 << 16,
        graph_budget_bytes: 128 << 20,
        source: "conservative, not measured: the backend's original defaults, chunks sized for \
                 a large discrete GPU (64 KiB LDS per workgroup)",
    },
    PlanRule {
        name: "apple",
        class: AdapterClass::Apple,
        workgroup_size: 256,
        lanes: LaneWork::Node,
        delta_factor: DEFAULT_DELTA_FACTOR,
        prefer_workgroup: true,
        slot_budget_bytes: 256 << 20,
        min_batch: 1024,
        slot_max_bytes: 512 << 20,
        max_batch: 1 << 15,
        graph_budget_bytes: 64 << 20,
        source: "conservative, not measured: original defaults; unified memory shared with the \
                 host, so smaller slots (32 KiB threadgroup memory holds the paper lattice \
                 only without its node bucket)",
    },
    PlanRule {
        name: "intel-integrated",
        class: AdapterClass::IntelIntegrated,
        workgroup_size: 256,
        lanes: LaneWork::Node,
        delta_factor: DEFAULT_DELTA_FACTOR,
        prefer_workgroup: true,
        slot_budget_bytes: 64 << 20,
        min_batch: 256,
        slot_max_bytes: 256 << 20,
        max_batch: 1 << 14,
        graph_budget_bytes: 64 << 20,
        source: "conservative, not measured: original defaults; few execution units and \
                 system memory, so small chunks",
    },
    PlanRule {
        name: "software",
        class: AdapterClass::Software,
        workgroup_size: 256,
        lanes: LaneWork::Node,
        delta_factor: DEFAULT_DELTA_FACTOR,
        prefer_workgroup: true,
        slot_budget_bytes: 256 << 20,
        min_batch: 2048,
        slot_max_bytes: 2 << 30,
        max_batch: 1 << 16,
        graph_budget_bytes: 64 << 20,
        source: "the backend's original defaults, the ones every lavapipe test and the \
                 lavapipe numbers of docs/gpu-workstation.md ran with (correctness, not speed)",
    },
    PlanRule {
        name: "other",
        class: AdapterClass::Other,
        workgroup_size: 256,
        lanes: LaneWork::Node,
        delta_factor: DEFAULT_DELTA_FACTOR,
        prefer_workgroup: true,
        slot_budget_bytes: 256 << 20,
        min_batch: 2048,
        slot_max_bytes: 2 << 30,
        max_batch: 1 << 16,
        graph_budget_bytes: 64 << 20,
        source: "the backend's original defaults",
    },
];

/// The class of an adapter from its PCI vendor id, device type (wgpu's
/// `DeviceType` as printed: `DiscreteGpu`, `IntegratedGpu`, `Cpu`, ...) and
/// name. Software rasterizers are recognised first (llvmpipe reports no
/// PCI vendor, lavapipe Mesa's 0x10005); Metal reports no PCI vendor, so
/// Apple is also recognised by name.
pub fn classify(vendor: u32, device_type: &str, name: &str) -> AdapterClass {
    let lower = name.to_ascii_lowercase();
    let software = device_type == "Cpu"
        || ["llvmpipe", "lavapipe", "swiftshader", "warp"]
            .iter()
            .any(|s| lower.contains(s));
    if software {
        AdapterClass::Software
    } else if vendor == NVIDIA || (vendor == 0 && lower.contains("nvidia")) {
        if device_type == "IntegratedGpu" {
            AdapterClass::Other
        } else {
            AdapterClass::NvidiaDiscrete
        }
    } else if vendor == AMD || lower.contains("radeon") || lower.starts_with("amd ") {
        AdapterClass::Amd
    } else if vendor == APPLE || lower.starts_with("apple ") {
        AdapterClass::Apple
    } else if vendor == INTEL && device_type == "IntegratedGpu" {
        AdapterClass::IntelIntegrated
    } else {
        AdapterClass::Other
    }
}

/// The rule of a class.
pub fn rule_of(class: AdapterClass) -> &'static PlanRule {
    RULES
        .iter()
        .find(|r| r.class == class)
        .unwrap_or(&RULES[RULES.len() - 1])
}

/// The rule for an adapter.
pub fn rule_for(adapter: &AdapterReport) -> &'static PlanRule {
    rule_of(classify(
        adapter.vendor,
        &adapter.device_type,
        &adapter.name,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_class_has_exactly_one_rule_and_valid_defaults() {
        for class in [
            AdapterClass::NvidiaDiscrete,
            AdapterClass::Amd,
            AdapterClass::Apple,
            AdapterClass::IntelIntegrated,
            AdapterClass::Software,
            AdapterClass::Other,
        ] {
            assert_eq!(RULES.iter().filter(|r| r.class == class).count(), 1);
            let r = rule_of(class);
            assert_eq!(r.class, class);
            let opts = super::super::GpuOptions {
                workgroup_size: Some(r.workgroup_size),
                delta_factor: Some(r.delta_factor),
                ..Default::default()
            };
            assert!(opts.validate().is_ok(), "{}", r.name);
            assert!(r.min_batch >= 1 && r.min_batch <= r.max_batch, "{}", r.name);
            assert!(r.slot_budget_bytes <= r.slot_max_bytes, "{}", r.name);
            assert!(!r.source.is_empty());
        }
    }

    /// The device model's `kernel` row models what the NVIDIA rule runs.
    #[test]
    fn the_models_kernel_row_is_the_nvidia_rule() {
        use crate::backend::twin::{WeightOrder, model::VARIANTS};
        let r = rule_of(AdapterClass::NvidiaDiscrete);
        let (label, factor, wg, order, lanes) = VARIANTS[0];
        assert_eq!(label, "kernel");
        assert_eq!(
            (factor, wg, lanes),
            (r.delta_factor, r.workgroup_size, r.lanes)
        );
        assert_eq!(
            order,
            WeightOrder::Bond,
            "the kernel reads weights in bond order"
        );
    }

    #[test]
    fn adapters_are_classified_by_vendor_type_and_name() {
        use AdapterClass::*;
        for (vendor, ty, name, want) in [
            (
                0x10de,
                "DiscreteGpu",
                "NVIDIA H100 80GB HBM3",
                NvidiaDiscrete,
            ),
            (0x10de, "DiscreteGpu", "NVIDIA H200", NvidiaDiscrete),
            (
                0x10de,
                "DiscreteGpu",
                "NVIDIA GeForce RTX 4090",
                NvidiaDiscrete,
            ),
            (
                0,
                "DiscreteGpu",
                "NVIDIA GeForce RTX 4090/PCIe/SSE2",
                NvidiaDiscrete,
            ),
            (0x1002, "DiscreteGpu", "AMD Radeon RX 7900 XTX", Amd),
            (0, "IntegratedGpu", "Apple M2 Max", Apple),
            (
                0x8086,
                "IntegratedGpu",
                "Intel(R) UHD Graphics 770",
                IntelIntegrated,
            ),
            (
                0x8086,
                "DiscreteGpu",
                "Intel(R) Arc(tm) A770 Graphics",
                Other,
            ),
            (0x10005, "Cpu", "llvmpipe (LLVM 15.0.6, 256 bits)", Software),
            (0, "Other", "llvmpipe (LLVM 15.0.6, 256 bits)", Software),
            (0x1af4, "VirtualGpu", "Virtio-GPU Venus", Other),
        ] {
            assert_eq!(classify(vendor, ty, name), want, "{name}");
        }
    }
}
