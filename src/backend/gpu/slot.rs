//! Chunk slots: the device buffers one chunk of realizations lives in, and
//! the bind group that hands them to the kernel.
//!
//! Input: a [`GpuPlan`] (realizations per chunk, bytes per realization,
//! packed-lattice words, accumulator regions, variant) and the grid's cell
//! count. Output: [`SLOTS`] [`Slot`]s, each with its params, packed graphs,
//! job table, weights, results, differences, scratch (storage variant),
//! cell marks, timestamp and readback buffers. Two slots let the host fill one while
//! the device solves the other. A slot serves every chunk of its plan,
//! whichever lattices the chunk packs.

use super::layout::{Params, RealizationResult, WorkItem};
use super::plan::GpuPlan;

/// Chunks in flight: one being solved while the next is generated.
pub(crate) const SLOTS: usize = 2;

/// A buffer of at least `size` bytes, rounded up to 16 (zero-sized bindings
/// are invalid; a word of padding costs nothing).
pub(crate) fn buffer(
    device: &wgpu::Device,
    label: &str,
    size: u64,
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: padded(size),
        usage,
        mapped_at_creation: false,
    })
}

fn padded(size: u64) -> u64 {
    size.max(16).next_multiple_of(16)
}

/// Bytes of each buffer of a slot for a plan (before padding).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct SlotSizes {
    pub graph: u64,
    pub jobs: u64,
    pub weights: u64,
    pub results: u64,
    pub diff: u64,
    pub scratch: Option<u64>,
    pub marks: u64,
    /// Byte offsets of the differences and timestamps in the readback buffer.
    pub diff_at: u64,
    pub stamps_at: u64,
    pub readback: u64,
}

impl SlotSizes {
    /// The sizes a slot needs for `plan` on a grid of `cells` cells.
    pub fn of(plan: &GpuPlan, cells: u32) -> Self {
        let n = u64::from(plan.batch);
        let results = n * size_of::<RealizationResult>() as u64;
        let diff = 4 * u64::from(cells) * u64::from(plan.acc_slots);
        let diff_at = results.next_multiple_of(16);
        let stamps_at = diff_at + diff.next_multiple_of(16);
        SlotSizes {
            graph: 4 * plan.graph_words,
            jobs: n * size_of::<WorkItem>() as u64,
            weights: n * plan.weights_bytes,
            results,
            diff,
            scratch: (!plan.in_workgroup).then_some(n * plan.scratch_bytes),
            marks: n * 4 * u64::from(plan.mark_words),
            diff_at,
            stamps_at,
            readback: stamps_at + 16,
        }
    }

    /// Device bytes of one slot of these sizes (timestamps included).
    pub fn total(&self) -> u64 {
        let scratch = self.scratch.map_or(0, padded);
        let fixed = [
            size_of::<Params>() as u64,
            self.graph,
            self.jobs,
            self.weights,
            self.results,
            self.diff,
            self.marks,
            16,
            self.readback,
        ];
        scratch + fixed.into_iter().map(padded).sum::<u64>()
    }
}

/// Device buffers of one chunk slot.
pub(crate) struct Slot {
    pub params: wgpu::Buffer,
    pub graph: wgpu::Buffer,
    pub jobs: wgpu::Buffer,
    pub weights: wgpu::Buffer,
    pub results: wgpu::Buffer,
    pub diff: wgpu::Buffer,
    pub scratch: Option<wgpu::Buffer>,
    pub marks: wgpu::Buffer,
    pub resolve: Option<wgpu::Buffer>,
    pub readback: wgpu::Buffer,
    pub bind_group: wgpu::BindGroup,
    /// Byte offsets of the differences and timestamps in `readback`.
    pub diff_at: u64,
    pub stamps_at: u64,
    /// The lattices packed in `graph` now (identities within one call of
    /// the backend), so that a chunk of the same lattices skips the upload.
    pub packed: Option<(u64, Vec<usize>)>,
    /// What the slot was sized for: variant, weights source, sizes.
    built_for: (bool, bool, SlotSizes),
}

impl Slot {
    /// Allocates a slot for `plan` (grid of `cells` cells);
    /// `timestamps`: with a buffer to resolve the pass timestamps into.
    pub fn new(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        plan: &GpuPlan,
        cells: u32,
        timestamps: bool,
    ) -> Self {
        use wgpu::BufferUsages as U;
        let sz = SlotSizes::of(plan, cells);
        let params = buffer(
            device,
            "shearzone params",
            size_of::<Params>() as u64,
            U::UNIFORM | U::COPY_DST,
        );
        let graph = buffer(
            device,
            "shearzone graph",
            sz.graph,
            U::STORAGE | U::COPY_DST,
        );
        let jobs = buffer(device, "shearzone jobs", sz.jobs, U::STORAGE | U::COPY_DST);
        let weights = buffer(
            device,
            "shearzone weights",
            sz.weights,
            // COPY_SRC: the tests read device-generated weights back.
            U::STORAGE | U::COPY_DST | U::COPY_SRC,
        );
        let results = buffer(
            device,
            "shearzone results",
            sz.results,
            U::STORAGE | U::COPY_SRC | U::COPY_DST,
        );
        let diff = buffer(
            device,
            "shearzone diff",
            sz.diff,
            U::STORAGE | U::COPY_SRC | U::COPY_DST,
        );
        let scratch = sz
            .scratch
            .map(|bytes| buffer(device, "shearzone scratch", bytes, U::STORAGE));
        // Cleared by each workgroup before it marks (no host upload).
        let marks = buffer(device, "shearzone marks", sz.marks, U::STORAGE);
        let resolve = timestamps.then(|| {
            buffer(
                device,
                "shearzone timestamps",
                16,
                U::QUERY_RESOLVE | U::COPY_SRC,
            )
        });
        let readback = buffer(
            device,
            "shearzone readback",
            sz.readback,
            U::MAP_READ | U::COPY_DST,
        );
        let bind_group = bind_group(
            device,
            layout,
            [&params, &graph, &weights, &results, &diff],
            scratch.as_ref(),
            &jobs,
            &marks,
        );
        Slot {
            params,
            graph,
            jobs,
            weights,
            results,
            diff,
            scratch,
            marks,
            resolve,
            readback,
            bind_group,
            diff_at: sz.diff_at,
            stamps_at: sz.stamps_at,
            packed: None,
            built_for: (plan.in_workgroup, plan.device_weights, sz),
        }
    }

    /// True when this slot can hold chunks of `plan` on a grid of `cells`
    /// cells: same variant, weights source and buffer sizes.
    pub fn serves(&self, plan: &GpuPlan, cells: u32) -> bool {
        self.built_for
            == (
                plan.in_workgroup,
                plan.device_weights,
                SlotSizes::of(plan, cells),
            )
    }

    /// Device bytes held by this slot's buffers.
    pub fn bytes(&self) -> u64 {
        let mut total = self.params.size() + self.weights.size() + self.results.size();
        total += self.graph.size() + self.jobs.size();
        total += self.diff.size() + self.readback.size();
        total += self.scratch.as_ref().map_or(0, |b| b.size());
        total += self.marks.size();
        total += self.resolve.as_ref().map_or(0, |b| b.size());
        total
    }
}

/// The solve bind group over a slot's buffers (params, graph, weights,
/// results, diff; scratch for the storage variant; the job table; the
/// cell marks).
fn bind_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    buffers: [&wgpu::Buffer; 5],
    scratch: Option<&wgpu::Buffer>,
    jobs: &wgpu::Buffer,
    marks: &wgpu::Buffer,
) -> wgpu::BindGroup {
    let mut entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
        .into_iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry {
            binding: i as u32,
            resource: b.as_entire_binding(),
        })
        .collect();
    if let Some(s) = scratch {
        entries.push(wgpu::BindGroupEntry {
            binding: 5,
            resource: s.as_entire_binding(),
        });
    }
    entries.push(wgpu::BindGroupEntry {
        binding: 6,
        resource: jobs.as_entire_binding(),
    });
    entries.push(wgpu::BindGroupEntry {
        binding: 7,
        resource: marks.as_entire_binding(),
    });
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("shearzone solve"),
        layout,
        entries: &entries,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(in_workgroup: bool, batch: u32) -> GpuPlan {
        GpuPlan {
            in_workgroup,
            batch,
            delta: 0.5,
            device_weights: false,
            nodes: 100,
            bonds: 300,
            graph_words: 5000,
            acc_slots: 3,
            bonds_cap: 300,
            stride: if in_workgroup { 0 } else { 108 },
            acc_slots_wanted: 3,
            workgroup_size: 256,
            lanes: crate::backend::twin::LaneWork::Node,
            queue_cap: 0,
            nodes_cap: 256,
            act_cap: 16,
            workgroup_bytes: 0,
            weights_bytes: 1200,
            scratch_bytes: if in_workgroup { 0 } else { 4 * 108 },
            mark_words: 1,
        }
    }

    #[test]
    fn readback_holds_results_then_differences_then_timestamps() {
        let s = SlotSizes::of(&plan(true, 7), 30);
        assert_eq!(s.weights, 7 * 1200);
        assert_eq!(s.results, 7 * 16);
        assert_eq!(
            s.diff,
            3 * 120,
            "one region of 30 cells per accumulator slot"
        );
        assert_eq!(s.graph, 4 * 5000);
        assert_eq!(s.jobs, 7 * 32);
        assert_eq!(s.scratch, None);
        assert_eq!(s.marks, 7 * 4, "30 cells: one word per realization");
        assert_eq!(s.diff_at, 112);
        assert_eq!(s.stamps_at, 112 + 368);
        assert_eq!(s.readback, s.stamps_at + 16);
        let st = SlotSizes::of(&plan(false, 7), 30);
        assert_eq!(st.scratch, Some(7 * 432));
        assert_eq!(st.total() - s.total(), 7 * 432);
    }
}
