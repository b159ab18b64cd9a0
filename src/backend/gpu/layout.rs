//! Host mirrors of the solve kernel's WGSL structs, and the packing of one
//! lattice into the kernel's read-only `graph` buffer.
//!
//! Input: a [`Lattice`] and its [`Crossings`]. Output: a `GraphImage`
//! (the u32 words to upload once per lattice, plus the [`Params`] that locate
//! each section in them). Every struct here is `#[repr(C)]` + `Pod` and named
//! like its twin in `shaders/solve.wgsl`; the tests (and `tests/shaders.rs`,
//! against naga's own layout of the shader) pin sizes and offsets.

use bytemuck::{Pod, Zeroable};

use super::error::GpuError;
use crate::lattice::Lattice;
use crate::raster::Crossings;

/// Mirror of WGSL `Params` (uniform): sizes of one lattice and where each
/// of its sections starts in the `graph` buffer, plus the chunk's count.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Params {
    /// Nodes of the lattice.
    pub nodes: u32,
    /// Bonds of the lattice (weights per realization).
    pub bonds: u32,
    /// Sinks (top-row nodes).
    pub sinks: u32,
    /// Source node.
    pub source: u32,
    /// Words per active bitmap: ceil(nodes / 32) rounded up to a power of two.
    pub words: u32,
    /// Realizations in the current chunk.
    pub count: u32,
    /// Cells of the evaluation grid.
    pub cells: u32,
    /// Offset of the CSR row offsets (nodes + 1 words).
    pub off_offsets: u32,
    /// Offset of the CSR entries (node, bond) pairs.
    pub off_adj: u32,
    /// Offset of the lower endpoint of each bond.
    pub off_lower: u32,
    /// Offset of the sinks, in tie order.
    pub off_sinks: u32,
    /// Offset of the sink rank of each node (`u32::MAX` = not a sink).
    pub off_sink_rank: u32,
    /// Offset of the crossing table's per-bond offsets (bonds + 1 words).
    pub off_cross_offsets: u32,
    /// Offset of the crossing table's cell indices.
    pub off_cross_cells: u32,
    /// log2(words): node v is bit v >> word_shift of word v & (words − 1).
    pub word_shift: u32,
    /// Offset of the base cost of each bond (f32 bits; device weights).
    pub off_base_cost: u32,
    /// Philox key, low word (device weights).
    pub key0: u32,
    /// Philox key, high word.
    pub key1: u32,
    /// First realization of the chunk, low word (device weights).
    pub first_lo: u32,
    /// First realization of the chunk, high word.
    pub first_hi: u32,
    /// Noise amplitude Δ as f32 bits (device weights).
    pub delta_bits: u32,
    /// Always 0; the shader XORs with it to block FMA contraction.
    pub zero: u32,
    /// Padding to a 16-byte multiple (uniform layout).
    pub _pad1: u32,
    /// Padding.
    pub _pad2: u32,
}

/// Mirror of WGSL `RealizationResult`: what one workgroup reports.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct RealizationResult {
    /// Exit node, or `u32::MAX` when no sink was reached.
    pub exit: u32,
    /// One of the `FLAG_*` constants; 0 = never written.
    pub flag: u32,
    /// Relaxation rounds the solve took.
    pub rounds: u32,
    /// Path steps walked back from the exit.
    pub steps: u32,
}

/// `RealizationResult::flag` of a workgroup that never ran.
pub const FLAG_UNSET: u32 = 0;
/// Path traced; its crossings are in the chunk's differences.
pub const FLAG_OK: u32 = 1;
/// No sink reached.
pub const FLAG_NO_EXIT: u32 = 2;
/// A node on the way back had no strict predecessor.
pub const FLAG_NO_PREDECESSOR: u32 = 3;
/// The backtrack hit the step cap (= nodes).
pub const FLAG_STEP_CAP: u32 = 4;

/// Words per realization of the storage variant's scratch slice: distances
/// then two active bitmaps (see `shaders/memory_storage.wgsl`).
pub(crate) fn scratch_words(nodes: u32) -> u64 {
    u64::from(nodes) + 2 * u64::from(bitmap_words(nodes))
}

/// Words of one active bitmap: enough for `nodes` bits, a power of two so
/// that the kernel's interleaved node -> (word, bit) map is a mask and a shift.
pub(crate) fn bitmap_words(nodes: u32) -> u32 {
    nodes.div_ceil(32).max(1).next_power_of_two()
}

/// One lattice packed for the kernel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct GraphImage {
    /// The words of the `graph` storage buffer.
    pub words: Vec<u32>,
    /// Sizes and section offsets (`count` is set per chunk).
    pub params: Params,
}

impl GraphImage {
    /// Packs `lattice` and its crossing table (`cells` grid cells).
    /// Errors: [`GpuError::TooLarge`] when a count or the graph exceeds the
    /// kernel's u32 indexing.
    pub fn new(lattice: &Lattice, crossings: &Crossings, cells: usize) -> Result<Self, GpuError> {
        let too_big = |what: &str, n: usize| GpuError::TooLarge {
            what: format!("{what} = {n} in the kernel's u32 indices (4 bytes each)"),
            bytes: 4 * n as u64,
            limit: 4 * u64::from(u32::MAX),
        };
        let u = |what: &str, n: usize| u32::try_from(n).map_err(|_| too_big(what, n));
        let nodes = u("nodes", lattice.nodes())?;
        let bonds = u("bonds", lattice.bonds.len())?;
        let sinks = u("sinks", lattice.sinks.len())?;
        let cells = u("cells", cells)?;
        let total = lattice.offsets.len()
            + lattice.base_cost.len()
            + 2 * lattice.adj.len()
            + lattice.bonds.len()
            + lattice.sinks.len()
            + lattice.sink_rank.len()
            + crossings.offsets.len()
            + crossings.cells.len();
        u("graph words", total)?;
        let mut words = Vec::with_capacity(total);
        let section = |words: &mut Vec<u32>, data: &mut dyn Iterator<Item = u32>| {
            let at = words.len() as u32;
            words.extend(data);
            at
        };
        let off_offsets = section(&mut words, &mut lattice.offsets.iter().copied());
        let off_adj = section(
            &mut words,
            &mut lattice.adj.iter().flat_map(|a| [a.node, a.bond]),
        );
        let off_lower = section(&mut words, &mut lattice.bonds.iter().map(|b| b[0]));
        let off_sinks = section(&mut words, &mut lattice.sinks.iter().copied());
        let off_sink_rank = section(&mut words, &mut lattice.sink_rank.iter().copied());
        let off_cross_offsets = section(&mut words, &mut crossings.offsets.iter().copied());
        let off_cross_cells = section(&mut words, &mut crossings.cells.iter().copied());
        let off_base_cost = section(
            &mut words,
            &mut lattice.base_cost.iter().map(|c| c.to_bits()),
        );
        Ok(GraphImage {
            words,
            params: Params {
                nodes,
                bonds,
                sinks,
                source: lattice.source,
                words: bitmap_words(nodes),
                word_shift: bitmap_words(nodes).trailing_zeros(),
                off_base_cost,
                key0: 0,
                key1: 0,
                first_lo: 0,
                first_hi: 0,
                delta_bits: 0,
                zero: 0,
                _pad2: 0,
                count: 0,
                cells,
                off_offsets,
                off_adj,
                off_lower,
                off_sinks,
                off_sink_rank,
                off_cross_offsets,
                off_cross_cells,
                _pad1: 0,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn params_layout_matches_the_wgsl_struct() {
        assert_eq!(size_of::<Params>(), 96);
        assert_eq!(offset_of!(Params, nodes), 0);
        assert_eq!(offset_of!(Params, count), 20);
        assert_eq!(offset_of!(Params, off_offsets), 28);
        assert_eq!(offset_of!(Params, off_cross_cells), 52);
        assert_eq!(offset_of!(Params, word_shift), 56);
        assert_eq!(offset_of!(Params, off_base_cost), 60);
        assert_eq!(offset_of!(Params, zero), 84);
        assert_eq!(offset_of!(Params, _pad2), 92);
    }

    #[test]
    fn realization_result_layout_matches_the_wgsl_struct() {
        assert_eq!(size_of::<RealizationResult>(), 16);
        assert_eq!(offset_of!(RealizationResult, exit), 0);
        assert_eq!(offset_of!(RealizationResult, flag), 4);
        assert_eq!(offset_of!(RealizationResult, rounds), 8);
        assert_eq!(offset_of!(RealizationResult, steps), 12);
    }

    #[test]
    fn scratch_holds_distances_and_two_bitmaps() {
        assert_eq!(bitmap_words(1), 1);
        assert_eq!(bitmap_words(32), 1);
        assert_eq!(bitmap_words(33), 2);
        assert_eq!(bitmap_words(7560), 256);
        assert_eq!(bitmap_words(0), 1);
        assert_eq!(scratch_words(100), 100 + 2 * 4);
        // Every node has a distinct (word, bit) under the kernel's map.
        let n = 7560u32;
        let w = bitmap_words(n);
        let mut seen = vec![false; (32 * w) as usize];
        for v in 0..n {
            let (word, bit) = (v & (w - 1), v >> w.trailing_zeros());
            assert!(bit < 32);
            let slot = (word * 32 + bit) as usize;
            assert!(!seen[slot]);
            seen[slot] = true;
        }
    }
}
