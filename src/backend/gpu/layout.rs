//! Host mirrors of the solve kernel's WGSL structs, and the packing of one
//! lattice into the kernel's read-only `graph` buffer.
//!
//! Input: a [`Lattice`] and its [`Crossings`]. Output: a `GraphImage`
//! (the u32 words to upload once per lattice, plus the [`Params`] that locate
//! each section in them). Every struct here is `#[repr(C)]` + `Pod` and named
//! like its twin in `shaders/solve.wgsl`; the tests (and `tests/it/shaders.rs`,
//! against naga's own layout of the shader) pin sizes and offsets.

use bytemuck::{Pod, Zeroable};

use super::error::GpuError;
use crate::backend::kernel::bitmap_words;
use crate::engine::lattice::Lattice;
use crate::engine::raster::Crossings;

/// Mirror of WGSL `Params` (uniform): what every workgroup of a chunk
/// shares. Per-lattice sizes are in the [`GraphHeader`]s; per-realization
/// addresses and the medium (a chunk may mix the points of a sweep) in the
/// [`WorkItem`] table.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct Params {
    /// Realizations in the current chunk (entries of the work table).
    pub count: u32,
    /// Storage variant: scratch words per realization (distances and two
    /// bitmaps of the largest lattice the plan admits).
    pub stride: u32,
    /// Lattices packed in the chunk's `graph` buffer.
    pub graphs: u32,
    /// Always 0; the shader XORs with it to block FMA contraction.
    pub zero: u32,
    /// Words per realization of the `marks` buffer: one bit per cell of the
    /// largest grid the plan admits, ⌈cells / 32⌉.
    pub marks: u32,
    /// Padding to 32 bytes.
    pub _pad0: u32,
    /// Padding.
    pub _pad1: u32,
    /// Padding.
    pub _pad2: u32,
}

/// Mirror of WGSL `GraphHeader`: one packed lattice's sizes and the
/// absolute word offsets of its sections in the `graph` buffer. The
/// headers of a chunk's lattices open the buffer, 20 words each.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct GraphHeader {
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
    /// log2(words): node v is bit v >> word_shift of word v & (words − 1).
    pub word_shift: u32,
    /// Offset of the CSR row offsets (nodes + 1 words).
    pub off_offsets: u32,
    /// Offset of the CSR entries (node, bond) pairs.
    pub off_adj: u32,
    /// Offset of the sinks, in tie order.
    pub off_sinks: u32,
    /// Offset of the sink rank of each node (`u32::MAX` = not a sink).
    pub off_sink_rank: u32,
    /// Offset of the crossing table's per-bond offsets (bonds + 1 words).
    pub off_cross_offsets: u32,
    /// Offset of the crossing table's cell indices.
    pub off_cross_cells: u32,
    /// Offset of the base cost of each bond (f32 bits; device weights).
    pub off_base_cost: u32,
    /// Offset of the first closure row of each sink rank
    /// ([`Crossings::closure_start`]).
    pub off_closure: u32,
    /// Cells across y of the grid the crossing table was made for.
    pub grid_ny: u32,
    /// Rows of that grid.
    pub grid_nz: u32,
    /// Padding to 20 words.
    pub _pad0: u32,
    /// Padding.
    pub _pad1: u32,
    /// Padding.
    pub _pad2: u32,
    /// Padding.
    pub _pad3: u32,
}

/// Words of one [`GraphHeader`] in the `graph` buffer.
pub(crate) const HEADER_WORDS: u32 = (size_of::<GraphHeader>() / 4) as u32;

/// Mirror of WGSL `WorkItem`: the job table entry of one workgroup.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct WorkItem {
    /// Realization index k, low word (the medium key of its weights).
    pub k_lo: u32,
    /// Realization index k, high word.
    pub k_hi: u32,
    /// Which packed lattice (index of its [`GraphHeader`]).
    pub graph: u32,
    /// Word offset in `diff` of the accumulator region its crossings go to
    /// (one (accumulator, batch) of the chunk; as many words as that
    /// accumulator's grid has cells).
    pub region: u32,
    /// Word offset of its bond weights in `weights`.
    pub wbase: u32,
    /// Philox key of its medium, low word (device weights).
    pub key0: u32,
    /// Philox key, high word.
    pub key1: u32,
    /// Noise amplitude Δ of its medium as f32 bits (device weights).
    pub delta_bits: u32,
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

/// Words of one realization's `marks` (one bit per cell of a grid of
/// `cells` cells): the cells its path's crossings toggled.
pub(crate) fn mark_words(cells: u32) -> u32 {
    cells.div_ceil(32).max(1)
}

/// One lattice packed for the kernel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct GraphImage {
    /// The lattice's words of the `graph` storage buffer.
    pub words: Vec<u32>,
    /// Sizes and section offsets, relative to the start of `words`.
    pub header: GraphHeader,
}

/// Words [`GraphImage::new`] packs for `lattice` and its crossings (no packing).
pub(crate) fn image_words(lattice: &Lattice, crossings: &Crossings) -> u64 {
    (lattice.offsets.len()
        + lattice.base_cost.len()
        + 2 * lattice.adj.len()
        + lattice.sinks.len()
        + lattice.sink_rank.len()
        + crossings.offsets.len()
        + crossings.cells.len()
        + crossings.closure_start.len()) as u64
}

impl GraphImage {
    /// Packs `lattice` and its crossing table.
    /// Errors: [`GpuError::TooLarge`] when a count or the graph exceeds the
    /// kernel's u32 indexing.
    pub fn new(lattice: &Lattice, crossings: &Crossings) -> Result<Self, GpuError> {
        let u = |what: &str, n: usize| u32_index(what, n as u64);
        let nodes = u("nodes", lattice.nodes())?;
        let bonds = u("bonds", lattice.bonds.len())?;
        let sinks = u("sinks", lattice.sinks.len())?;
        let total = image_words(lattice, crossings);
        u32_index("graph words", total)?;
        let mut words = Vec::with_capacity(total as usize);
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
        let off_sinks = section(&mut words, &mut lattice.sinks.iter().copied());
        let off_sink_rank = section(&mut words, &mut lattice.sink_rank.iter().copied());
        let off_cross_offsets = section(&mut words, &mut crossings.offsets.iter().copied());
        let off_cross_cells = section(&mut words, &mut crossings.cells.iter().copied());
        let off_base_cost = section(
            &mut words,
            &mut lattice.base_cost.iter().map(|c| c.to_bits()),
        );
        let off_closure = section(&mut words, &mut crossings.closure_start.iter().copied());
        Ok(GraphImage {
            words,
            header: GraphHeader {
                nodes,
                bonds,
                sinks,
                source: lattice.source,
                words: bitmap_words(nodes),
                word_shift: bitmap_words(nodes).trailing_zeros(),
                off_offsets,
                off_adj,
                off_sinks,
                off_sink_rank,
                off_cross_offsets,
                off_cross_cells,
                off_base_cost,
                off_closure,
                grid_ny: crossings.ny,
                grid_nz: crossings.nz,
                _pad0: 0,
                _pad1: 0,
                _pad2: 0,
                _pad3: 0,
            },
        })
    }
}

/// A count as a u32 kernel index, or [`GpuError::TooLarge`].
fn u32_index(what: &str, n: u64) -> Result<u32, GpuError> {
    u32::try_from(n).map_err(|_| GpuError::TooLarge {
        what: format!("{what} = {n} in the kernel's u32 indices (4 bytes each)"),
        bytes: 4 * n,
        limit: 4 * u64::from(u32::MAX),
    })
}

/// Words a pack of lattices with `image_words` words each takes: the
/// header table, then the lattices.
pub(crate) fn pack_words(image_words: impl IntoIterator<Item = u64>) -> u64 {
    image_words
        .into_iter()
        .map(|w| w + u64::from(HEADER_WORDS))
        .sum()
}

/// The layout of several lattices in one `graph` buffer: the
/// [`GraphHeader`] table (20 words per lattice, offsets made absolute),
/// then each lattice's words in order. Returns the table and the word at
/// which each lattice's words start; the lattices' words are written there
/// by the caller (each by its own thread, straight into the driver's
/// staging memory).
pub(crate) fn header_table(images: &[GraphImage]) -> Result<(Vec<u32>, Vec<u64>), GpuError> {
    let total = pack_words(images.iter().map(|i| i.words.len() as u64));
    u32_index("packed graph words", total)?;
    let mut table = Vec::with_capacity(images.len() * HEADER_WORDS as usize);
    let mut starts = Vec::with_capacity(images.len());
    let mut base = HEADER_WORDS * images.len() as u32;
    for img in images {
        let mut h = img.header;
        for off in [
            &mut h.off_offsets,
            &mut h.off_adj,
            &mut h.off_sinks,
            &mut h.off_sink_rank,
            &mut h.off_cross_offsets,
            &mut h.off_cross_cells,
            &mut h.off_base_cost,
            &mut h.off_closure,
        ] {
            *off += base;
        }
        table.extend_from_slice(bytemuck::cast_slice(std::slice::from_ref(&h)));
        starts.push(u64::from(base));
        base += img.words.len() as u32;
    }
    Ok((table, starts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn params_header_and_work_item_layouts_match_the_wgsl_structs() {
        assert_eq!(size_of::<Params>(), 32);
        assert_eq!(offset_of!(Params, count), 0);
        assert_eq!(offset_of!(Params, stride), 4);
        assert_eq!(offset_of!(Params, zero), 12);
        assert_eq!(offset_of!(Params, marks), 16);
        assert_eq!(size_of::<GraphHeader>(), 80);
        assert_eq!(HEADER_WORDS, 20);
        assert_eq!(offset_of!(GraphHeader, word_shift), 20);
        assert_eq!(offset_of!(GraphHeader, off_base_cost), 48);
        assert_eq!(offset_of!(GraphHeader, off_closure), 52);
        assert_eq!(offset_of!(GraphHeader, grid_nz), 60);
        assert_eq!(size_of::<WorkItem>(), 32);
        assert_eq!(offset_of!(WorkItem, region), 12);
        assert_eq!(offset_of!(WorkItem, wbase), 16);
        assert_eq!(offset_of!(WorkItem, delta_bits), 28);
    }

    /// Two lattices in one buffer: headers first, every section offset
    /// made absolute, so a header read from the pack finds the same words
    /// as the lattice's own image.
    #[test]
    fn a_pack_holds_each_lattice_behind_its_header() {
        use crate::engine::raster::Grid;
        let sc = crate::Scenario::preset(
            "refraction",
            &["cell.width_cm=1.2".into(), "cell.height_cm=1.0".into()],
        )
        .unwrap();
        let grid = Grid::new(&sc);
        let images: Vec<GraphImage> = [0, 1]
            .map(|i| {
                let l = Lattice::build(&sc, i);
                let c = Crossings::new(&l, &grid);
                let img = GraphImage::new(&l, &c).unwrap();
                assert_eq!(img.words.len() as u64, image_words(&l, &c));
                img
            })
            .into();
        assert_ne!(images[0], images[1]);
        // The buffer as the backend writes it: the table at 0, each
        // lattice's words at its start, nothing in between.
        let (table, starts) = header_table(&images).unwrap();
        assert_eq!(table.len(), images.len() * HEADER_WORDS as usize);
        let mut out = table.clone();
        for (img, &at) in images.iter().zip(&starts) {
            assert_eq!(at, out.len() as u64);
            out.extend_from_slice(&img.words);
        }
        let sizes = images.iter().map(|i| i.words.len() as u64);
        assert_eq!(out.len() as u64, pack_words(sizes));
        for (g, img) in images.iter().enumerate() {
            let at = g * HEADER_WORDS as usize;
            let h: GraphHeader = bytemuck::pod_read_unaligned(bytemuck::cast_slice(
                &out[at..at + HEADER_WORDS as usize],
            ));
            assert_eq!((h.nodes, h.bonds), (img.header.nodes, img.header.bonds));
            let n = h.nodes as usize;
            let rel = img.header;
            for (abs, rel, len) in [
                (h.off_offsets, rel.off_offsets, n + 1),
                (h.off_sink_rank, rel.off_sink_rank, n),
                (h.off_base_cost, rel.off_base_cost, h.bonds as usize),
                (h.off_closure, rel.off_closure, h.sinks as usize),
            ] {
                let (abs, rel) = (abs as usize, rel as usize);
                assert_eq!(out[abs..abs + len], img.words[rel..rel + len]);
            }
        }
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
