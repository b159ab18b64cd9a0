//! Rasterizer: which evaluation-grid cells lie on the moving side of a path.
//!
//! A cell centre is right of the path when a ray from it toward −y crosses
//! the path an odd number of times. Along each row line z_j, the path's
//! crossings sorted by y therefore alternate: the first one starts the moving
//! side, the second ends it, the third starts it again. Each crossing becomes
//! one entry `diff[j][k] += ±1`, where k is the first cell whose centre lies
//! right of the crossing and the sign alternates +1, −1, +1 … in the sorted
//! order of the row; a prefix sum over k at the end turns the accumulated
//! differences into counts. Every realization adds 0 or 1 to every cell.
//!
//! The parity rule needs no orientation and holds for any path. For a simple
//! path (one that does not cross itself) it agrees with the signed rule
//! (upward +1, downward −1); a path on the isotropic lattice can cross itself
//! where two of its bonds cross (second-neighbour bonds cross Delaunay
//! edges), and there the signed rule would give −1 or 2 inside the loop.
//! Two crossings with the same k cancel, as they must: both lie between the
//! same two centres.
//!
//! A centre exactly on a crossing (common when the grid and a regular lattice
//! share the spacing: diagonal bonds cross row lines at cell centres) is
//! judged just above the row line, where the path has moved along the bond:
//! the centre is right of a bond leaning left and left of one leaning right.
//! The rule is mirror-symmetric and unbiased; only a vertical bond through a
//! centre falls back to "right of the path" in the unmirrored frame.
//!
//! The crossings of every bond with every row line are computed once per
//! lattice, in f64, into integer (row, k) pairs. A path is then rasterized with
//! integer operations only (a sort here, a bitmap of toggled cells in the
//! kernel, `shaders/solve.wgsl`), so the CPU and the GPU produce identical
//! counts.

use crate::engine::lattice::Lattice;
use crate::engine::path::Step;
use crate::scenario::Scenario;

/// The evaluation grid: ny × nz cells covering the cell, row 0 at the bottom.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    /// Cells across y.
    pub ny: usize,
    /// Cells along z.
    pub nz: usize,
    /// Cell width (cm).
    pub dy: f64,
    /// Cell height (cm).
    pub dz: f64,
    /// Left wall: y = −W/2 (planar), the axis r = 0 (axisymmetric).
    pub y0: f64,
}

impl Grid {
    /// The scenario's evaluation grid.
    pub fn new(sc: &Scenario) -> Self {
        let (ny, nz) = sc.grid_shape();
        Grid {
            ny,
            nz,
            dy: sc.cell.width_cm / ny as f64,
            dz: sc.cell.height_cm / nz as f64,
            y0: sc.cell.y_range().0,
        }
    }

    /// y of the centre of column c.
    pub fn y_center(&self, c: usize) -> f64 {
        self.y0 + (c as f64 + 0.5) * self.dy
    }

    /// z of the centre of row j.
    pub fn z_center(&self, j: usize) -> f64 {
        (j as f64 + 0.5) * self.dz
    }

    /// Exit-histogram bin of an exit at `y`: bins have the width of a column
    /// and are centred on the column boundaries y0 + c·dy, c = 0..=ny, where
    /// the top nodes sit whenever the lattice and the grid share the spacing,
    /// so that no exit falls on a bin edge by construction. An exit exactly on
    /// an edge goes to the bin nearer the cell's centre line y = 0 (a
    /// mirror-symmetric rule).
    pub fn exit_bin(&self, y: f64) -> usize {
        let t = (y - self.y0) / self.dy;
        let f = t.floor();
        let b = if (t - f - 0.5).abs() < TIE {
            if y > 0.0 { f } else { f + 1.0 }
        } else {
            t.round()
        };
        b.clamp(0.0, self.ny as f64) as usize
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.ny * self.nz
    }
}

/// Per-bond crossings with the row lines, in CSR form.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Crossings {
    /// Offsets into `cells` per bond (len = bonds + 1).
    pub offsets: Vec<u32>,
    /// Flat index `row * ny + k` of the first cell right of each crossing;
    /// crossings right of every centre (k = ny) are dropped (they come last
    /// in their row, so they change no other crossing's sign).
    pub cells: Vec<u32>,
    /// Per sink rank, the first row of the closure of a path that ends there:
    /// a path ending on the left wall below the top (an axis sink of the
    /// axisymmetric cell) is closed along the wall up to the free surface, an
    /// upward segment at y = y0 that crosses every row line z_j with
    /// z_exit <= z_j at k = 0. `nz` (no row) for top sinks.
    pub closure_start: Vec<u32>,
    /// Cells across y and along z of the grid the table was made for.
    pub ny: u32,
    /// Rows.
    pub nz: u32,
}

impl Crossings {
    /// Crossing table of `lattice` against `grid`.
    pub fn new(lattice: &Lattice, grid: &Grid) -> Self {
        let (offsets, cells) = SCRATCH.with(|scratch| match scratch.try_borrow_mut() {
            Ok(mut s) => crossing_cells(lattice, grid, &mut s),
            Err(_) => crossing_cells(lattice, grid, &mut Scratch::default()),
        });
        let closure_start = lattice
            .sinks
            .iter()
            .map(|&s| {
                let [y, z] = lattice.pos[s as usize];
                let start = if y == grid.y0 {
                    (0..grid.nz).find(|&j| grid.z_center(j) >= z)
                } else {
                    None
                };
                start.unwrap_or(grid.nz) as u32
            })
            .collect();
        Crossings {
            offsets,
            cells,
            closure_start,
            ny: grid.ny as u32,
            nz: grid.nz as u32,
        }
    }

    /// Adds the differences of the path `steps` that ends at sink `exit`:
    /// `add(cell, ±1)`, at most once per cell, signs alternating along each
    /// row from +1 (the module's parity rule). The path's crossings and its
    /// closure along the left wall (axis exits) are collected into `buf`
    /// (scratch, reused between calls) and sorted.
    pub fn rasterize(
        &self,
        lattice: &Lattice,
        steps: &[Step],
        exit: u32,
        buf: &mut Vec<u32>,
        mut add: impl FnMut(u32, i32),
    ) {
        buf.clear();
        for s in steps {
            let b = s.bond as usize;
            buf.extend_from_slice(
                &self.cells[self.offsets[b] as usize..self.offsets[b + 1] as usize],
            );
        }
        let start = self.closure_start[lattice.sink_rank[exit as usize] as usize];
        buf.extend((start..self.nz).map(|j| j * self.ny));
        buf.sort_unstable();
        let mut row = u32::MAX;
        let mut inside = false;
        for run in buf.chunk_by(|a, b| a == b) {
            // Crossings at the same k: only their number's parity counts.
            if run.len() % 2 == 0 {
                continue;
            }
            let c = run[0];
            if c / self.ny != row {
                row = c / self.ny;
                inside = false;
            }
            add(c, if inside { -1 } else { 1 });
            inside = !inside;
        }
    }
}

/// Crossing positions closer than this (in cell widths) to a cell centre are
/// ties: they come from grids aligned with the lattice, and rounding must not
/// decide them.
const TIE: f64 = 1e-9;

thread_local! {
    /// Each thread's working arrays while a table is built (the table keeps
    /// copies of the final length).
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// The working arrays of [`crossing_cells`], kept between tables.
#[derive(Default)]
struct Scratch {
    /// Per node, its first row line at or above it.
    rows: Vec<u32>,
    /// Per bond, the index of its first crossing.
    starts: Vec<u32>,
    /// Per crossing, its bond.
    owner: Vec<u32>,
    /// Per crossing, its cell, or [`DROPPED`].
    cells: Vec<u32>,
}

/// A crossing right of every cell centre (k = ny): not stored.
const DROPPED: u32 = u32::MAX;

/// The crossing table of `lattice` against `grid`: per bond offsets (len
/// bonds + 1) and the cells of its crossings, in bond order and along each
/// bond upward.
///
/// In flat passes, so that no loop has a branch that depends on the data:
/// a bond's crossings are few (0 to 3 on the paper lattice) and a loop per
/// bond mispredicts its exit about every other bond, which also throws away
/// the two divisions in flight per crossing. The passes: each node's first
/// row line, each bond's first crossing (a prefix sum of their counts),
/// each crossing's bond (a scan), then every crossing's cell (blocks of
/// [`BLOCK`] crossings gathered into small arrays and decided two at a time
/// by [`Lanes::cells`]), and last the dropped crossings squeezed out and the
/// offsets moved down by them.
fn crossing_cells(lattice: &Lattice, grid: &Grid, s: &mut Scratch) -> (Vec<u32>, Vec<u32>) {
    // Per node, the first row whose line z_j lies at or above it: a bond
    // from z1 to z2 > z1 crosses the rows [row(z1), row(z2)) — the lines
    // with z1 <= z_j < z2 (half-open), z_j increasing in j. Found once per
    // node (an estimate, then corrected by the exact comparisons) instead
    // of a search per bond.
    let row_at = |z: f64| -> usize {
        let mut j = (ceil(z / grid.dz - 0.5).max(0.0) as usize).min(grid.nz);
        while j > 0 && grid.z_center(j - 1) >= z {
            j -= 1;
        }
        while j < grid.nz && grid.z_center(j) < z {
            j += 1;
        }
        j
    };
    let (pos, bonds) = (&lattice.pos, &lattice.bonds);
    s.rows.clear();
    s.rows.extend(pos.iter().map(|p| row_at(p[1]) as u32));
    let rows = &s.rows;
    // Each bond's first crossing; `total` crossings in all.
    s.starts.clear();
    let mut total = 0u32;
    s.starts.extend(bonds.iter().map(|&[a, b]| {
        let first = total;
        total += rows[b as usize] - rows[a as usize];
        first
    }));
    let total = total as usize;
    // Each crossing's bond: the last bond that starts at or before it
    // (bonds without crossings share their start with the next bond, and
    // the count of bonds starting at or before a crossing, less one, skips
    // them).
    s.owner.clear();
    s.owner.resize(total + 1, 0);
    for &first in &s.starts {
        s.owner[first as usize] += 1;
    }
    let mut count = 0u32;
    for o in &mut s.owner {
        count += *o;
        *o = count.wrapping_sub(1);
    }
    // Every crossing's cell, a block at a time: the lookups of a block's
    // crossings (bond ends, row) into small arrays, then the arithmetic over
    // the block with selects only, two crossings per instruction. A block
    // stays in the first-level cache.
    s.cells.clear();
    s.cells.resize(total, 0);
    let mut lanes = Lanes::default();
    let mut outside = false;
    for (at, cells) in s.cells.chunks_mut(BLOCK).enumerate() {
        let first = at * BLOCK;
        for (l, i) in (first..first + cells.len()).enumerate() {
            let b = s.owner[i] as usize;
            let [a, c] = bonds[b];
            let (p, q) = (pos[a as usize], pos[c as usize]);
            let j = rows[a as usize] + (i as u32 - s.starts[b]);
            lanes.y1[l] = p[0];
            lanes.z1[l] = p[1];
            lanes.lean[l] = q[0] - p[0];
            lanes.rise[l] = q[1] - p[1];
            lanes.zj[l] = grid.z_center(j as usize);
            lanes.row[l] = j;
        }
        outside |= lanes.cells(grid, lattice.mirrored);
        cells.copy_from_slice(&lanes.cell[..cells.len()]);
    }
    if outside {
        // A crossing outside the range of the blocks' rounding (none on a
        // lattice inside its cell): the scalar rule for every crossing.
        let mirrored = lattice.mirrored;
        for (i, cell) in s.cells.iter_mut().enumerate() {
            let b = s.owner[i] as usize;
            let [a, c] = bonds[b];
            let (p, q) = (pos[a as usize], pos[c as usize]);
            let j = rows[a as usize] + (i as u32 - s.starts[b]);
            let zj = grid.z_center(j as usize);
            let y = p[0] + (zj - p[1]) * (q[0] - p[0]) / (q[1] - p[1]);
            let k = first_cell_right(grid, y, q[0] - p[0], mirrored);
            *cell = if k < grid.ny {
                (j as usize * grid.ny + k) as u32
            } else {
                DROPPED
            };
        }
    }
    // The dropped crossings squeezed out; each bond's offset moves down by
    // the number dropped before it.
    // (`owner` is done with and holds the counts.)
    let dropped_before = &mut s.owner;
    let mut dropped = 0u32;
    for (d, &c) in dropped_before.iter_mut().zip(&s.cells) {
        *d = dropped;
        dropped += u32::from(c == DROPPED);
    }
    dropped_before[total] = dropped;
    let mut cells = Vec::with_capacity(total - dropped as usize);
    cells.extend(s.cells.iter().copied().filter(|&c| c != DROPPED));
    let offsets = (s.starts.iter().copied())
        .chain([total as u32])
        .map(|f| f - dropped_before[f as usize])
        .collect();
    (offsets, cells)
}

/// Crossings per block of [`crossing_cells`].
const BLOCK: usize = 128;

/// One block of crossings of bonds (lower end p, upper end q) with row
/// lines j: p's y and z, the bond's lean q − p along y and rise along z,
/// z_j and j; and the cells found.
struct Lanes {
    y1: [f64; BLOCK],
    z1: [f64; BLOCK],
    lean: [f64; BLOCK],
    rise: [f64; BLOCK],
    zj: [f64; BLOCK],
    row: [u32; BLOCK],
    /// Per crossing t, then k (see [`Lanes::cells`]).
    k: [f64; BLOCK],
    cell: [u32; BLOCK],
}

impl Default for Lanes {
    /// A block of harmless crossings. The lanes past a short last block
    /// keep what they held: a crossing of an earlier block (decided again,
    /// the same way) or these defaults; their cells are not used.
    fn default() -> Self {
        Lanes {
            y1: [0.0; BLOCK],
            z1: [0.0; BLOCK],
            lean: [0.0; BLOCK],
            rise: [1.0; BLOCK],
            zj: [0.0; BLOCK],
            row: [0; BLOCK],
            k: [0.0; BLOCK],
            cell: [0; BLOCK],
        }
    }
}

impl Lanes {
    /// `cell[l]`, the flat index of the first cell right of crossing l (or
    /// [`DROPPED`]), as [`first_cell_right`] decides it: y = y1 + (z_j −
    /// z1) · lean / rise, then the cell coordinate t = (y − y0)/dy − 0.5,
    /// rounded by adding and subtracting 1.5 · 2⁵² (the nearest integer,
    /// ties to even, exact for |t| < 2⁵¹) instead of the library's calls: a
    /// tie lies within [`TIE`] of an integer, where the nearest integer is
    /// `round`'s; otherwise the cell is ⌈t⌉, the nearest integer or one
    /// more when that lies below t. Returns true, with the cells
    /// unspecified, when some t lies outside that range or is NaN.
    fn cells(&mut self, grid: &Grid, mirrored: bool) -> bool {
        const SHIFT: f64 = 6_755_399_441_055_744.0;
        const RANGE: f64 = 2_251_799_813_685_248.0;
        let (ny, y0, dy) = (grid.ny as f64, grid.y0, grid.dy);
        // Three loops, so that the first two hold f64 lanes only and the
        // compiler vectorises them: t, then k, then the integer cells.
        let t = &mut self.k;
        let mut outside = 0u64;
        let ends = self.y1.iter().zip(&self.z1);
        let bond = self.lean.iter().zip(&self.rise);
        for (((t, (&y1, &z1)), (&lean, &rise)), &zj) in
            t.iter_mut().zip(ends).zip(bond).zip(&self.zj)
        {
            let y = y1 + (zj - z1) * lean / rise;
            *t = (y - y0) / dy - 0.5;
            // NaN is outside too.
            let inside = t.abs() < RANGE;
            outside |= u64::from(!inside);
        }
        // The centre on a vertical bond's crossing: right of the path in
        // the unmirrored frame.
        let vertical = if mirrored { 1.0 } else { 0.0 };
        for (k, &lean) in t.iter_mut().zip(&self.lean) {
            let t = *k;
            let r = (t + SHIFT) - SHIFT;
            let ceil = r + if r < t { 1.0 } else { 0.0 };
            // Centre r on the crossing: judged just above the row line,
            // where it is right of a bond leaning left (k = r).
            let past = if lean < 0.0 {
                0.0
            } else if lean > 0.0 {
                1.0
            } else {
                vertical
            };
            let k_ = if (t - r).abs() < TIE { r + past } else { ceil };
            *k = if k_ < 0.0 {
                0.0
            } else if k_ < ny {
                k_
            } else {
                ny
            };
        }
        let width = grid.ny as u32;
        for ((cell, &k), &row) in self.cell.iter_mut().zip(t.iter()).zip(&self.row) {
            *cell = if k < ny {
                // As `(row * ny + k) as u32` (the grid's cells fit a u32).
                row.wrapping_mul(width).wrapping_add(k as u32)
            } else {
                DROPPED
            };
        }
        outside != 0
    }
}

/// `x.ceil()` without a library call (x86-64's baseline has no rounding
/// instruction): exact for |x| < 2⁵², where the truncation is exact; other
/// values go to `ceil`. Only the sign of a zero result may differ, and the
/// callers clamp it away.
#[inline]
fn ceil(x: f64) -> f64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        // Arithmetic on the comparison, not a branch: it is a coin toss.
        let t = x as i64 as f64;
        t + f64::from(u8::from(t < x))
    } else {
        x.ceil()
    }
}

/// `x.round()` (half away from zero) without a library call, as [`ceil`].
#[inline]
fn round(x: f64) -> f64 {
    if x.abs() < 4_503_599_627_370_496.0 {
        let t = x as i64 as f64;
        let d = x - t;
        t + f64::from(u8::from(d >= 0.5)) - f64::from(u8::from(d <= -0.5))
    } else {
        x.round()
    }
}

/// Index of the first cell whose centre lies right of a crossing at `y` of a
/// bond whose upper end is `lean` further along y than its lower end.
fn first_cell_right(grid: &Grid, y: f64, lean: f64, mirrored: bool) -> usize {
    let t = (y - grid.y0) / grid.dy - 0.5;
    let r = round(t);
    let k = if (t - r).abs() < TIE {
        // Centre r sits on the crossing: judge it just above the row line.
        let centre_right = if lean != 0.0 { lean < 0.0 } else { !mirrored };
        if centre_right { r } else { r + 1.0 }
    } else {
        ceil(t)
    };
    k.clamp(0.0, grid.ny as f64) as usize
}

/// Turns accumulated differences (row-major, ny per row) into counts of the
/// cells right of the path: a prefix sum along each row.
pub fn prefix_rows(diff: &[i64], ny: usize) -> Vec<u64> {
    let mut out = Vec::with_capacity(diff.len());
    prefix_rows_into(diff, ny, &mut out);
    out
}

/// [`prefix_rows`] appended to `out` (reserved by the caller).
pub fn prefix_rows_into(diff: &[i64], ny: usize, out: &mut Vec<u64>) {
    for row in diff.chunks(ny) {
        let mut acc = 0i64;
        for &d in row {
            acc += d;
            debug_assert!(acc >= 0);
            out.push(acc as u64);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{BLOCK, DROPPED, Grid, Lanes, ceil, first_cell_right, round};

    /// A block's vector arithmetic decides every crossing as
    /// `first_cell_right` does: random crossings, ties on cell centres with
    /// every lean (left, right, vertical, both frames), crossings left and
    /// right of the grid; and a crossing out of its range is reported.
    #[test]
    fn a_blocks_cells_are_first_cell_rights() {
        use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
        let grid = Grid {
            ny: 40,
            nz: 30,
            dy: 0.1,
            dz: 0.1,
            y0: -2.0,
        };
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        for pass in 0..200 {
            let mirrored = pass % 2 == 1;
            let mut lanes = Lanes::default();
            for l in 0..BLOCK {
                let j = rng.random_range(0..grid.nz as u32);
                let zj = grid.z_center(j as usize);
                let z1 = zj - rng.random_range(0.0..0.1);
                let rise = rng.random_range(1e-3..0.2);
                let lean = [0.0, 0.05, -0.05, rng.random_range(-0.2..0.2)][l % 4];
                // Half the crossings exactly on a centre (or off the grid).
                let y = if l % 8 < 4 {
                    grid.y_center(rng.random_range(0..grid.ny + 4)) - 0.2
                } else {
                    rng.random_range(-2.5..2.5)
                };
                // y1 such that the crossing lands at y (up to rounding, which
                // the comparison below sees either way).
                lanes.y1[l] = y - (zj - z1) * lean / rise;
                lanes.z1[l] = z1;
                lanes.lean[l] = lean;
                lanes.rise[l] = rise;
                lanes.zj[l] = zj;
                lanes.row[l] = j;
            }
            let want: Vec<u32> = (0..BLOCK)
                .map(|l| {
                    let y =
                        lanes.y1[l] + (lanes.zj[l] - lanes.z1[l]) * lanes.lean[l] / lanes.rise[l];
                    let k = first_cell_right(&grid, y, lanes.lean[l], mirrored);
                    if k < grid.ny {
                        (lanes.row[l] as usize * grid.ny + k) as u32
                    } else {
                        DROPPED
                    }
                })
                .collect();
            assert!(!lanes.cells(&grid, mirrored));
            assert_eq!(&lanes.cell[..], &want[..], "pass {pass}");
        }
        // t exactly halfway between two integers (a grid whose spacing is a
        // power of two): `round` and the nearest even integer differ there,
        // and both must give the ceiling.
        let grid = Grid {
            ny: 40,
            nz: 30,
            dy: 0.125,
            dz: 0.1,
            y0: -2.5,
        };
        for mirrored in [false, true] {
            let mut lanes = Lanes::default();
            for l in 0..BLOCK {
                // y on a cell boundary: t = (y - y0)/dy - 0.5 = c - 0.5.
                lanes.y1[l] = grid.y0 + (l % (grid.ny + 1)) as f64 * grid.dy;
                lanes.lean[l] = [0.0, 0.25, -0.25][l % 3];
                lanes.zj[l] = lanes.z1[l];
            }
            let want: Vec<u32> = (0..BLOCK)
                .map(|l| {
                    let k = first_cell_right(&grid, lanes.y1[l], lanes.lean[l], mirrored);
                    if k < grid.ny { k as u32 } else { DROPPED }
                })
                .collect();
            assert!(!lanes.cells(&grid, mirrored));
            assert_eq!(&lanes.cell[..], &want[..], "halfway, mirrored {mirrored}");
        }
        let mut lanes = Lanes::default();
        lanes.y1[7] = 1e300;
        assert!(lanes.cells(&grid, false), "out of range");
        lanes.y1[7] = f64::NAN;
        assert!(lanes.cells(&grid, false), "NaN");
    }

    #[test]
    fn ceil_and_round_agree_with_the_library() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4503599627370495.5,
            4503599627370496.0,
            1e300,
            -1e300,
            f64::INFINITY,
        ];
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            values.push((x >> 11) as f64 / (1u64 << 53) as f64 * 400.0 - 200.0);
            values.push(((x >> 40) as f64 - 8_388_608.0) * 0.5);
        }
        for v in values {
            // Equal as numbers (a zero's sign may differ, see `ceil`).
            assert_eq!(ceil(v), v.ceil(), "ceil {v:e}");
            assert_eq!(round(v), v.round(), "round {v:e}");
        }
        assert!(ceil(f64::NAN).is_nan() && round(f64::NAN).is_nan());
    }
}
