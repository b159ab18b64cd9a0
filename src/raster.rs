//! Rasterizer: which evaluation-grid cells lie on the moving side of a path.
//!
//! A cell centre is right of the path when a ray from it toward −y crosses
//! the path an odd number of times. For a simple path from the bottom to the
//! top the signed crossing count (upward +1, downward −1) left of a point is
//! 0 or 1 and equals that parity. So each crossing of the row line z_j
//! contributes ±1 to every cell right of it: one entry `diff[j][k] += ±1` where
//! k is the first cell whose centre lies right of the crossing; a prefix sum
//! over k at the end turns the accumulated differences into counts.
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
//! integer additions only, so the CPU and the GPU produce identical counts.

use crate::lattice::Lattice;
use crate::path::Step;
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
    /// crossings right of every centre (k = ny) are dropped.
    pub cells: Vec<u32>,
    /// Offsets into `closure` per sink rank (len = sinks + 1).
    pub closure_offsets: Vec<u32>,
    /// The crossings (all +1) that close a path ending on the left wall below
    /// the top (an axis sink of the axisymmetric cell): the wall from the
    /// exit up to the free surface, an upward segment at y = y0 crossing
    /// every row line z_j with z_exit <= z_j, with k = 0. Empty for top sinks.
    pub closure: Vec<u32>,
}

impl Crossings {
    /// Crossing table of `lattice` against `grid`.
    pub fn new(lattice: &Lattice, grid: &Grid) -> Self {
        let mut offsets = Vec::with_capacity(lattice.bonds.len() + 1);
        let mut cells = Vec::new();
        offsets.push(0);
        for &[a, b] in &lattice.bonds {
            let (p, q) = (lattice.pos[a as usize], lattice.pos[b as usize]);
            let (z1, z2) = (p[1], q[1]);
            if z2 > z1 {
                // Rows whose line z_j satisfies z1 <= z_j < z2 (half-open).
                // Start one row early; the exact test below decides.
                let j0 = ((z1 / grid.dz - 0.5).ceil().max(1.0)) as usize - 1;
                let mut j = j0;
                while j < grid.nz {
                    let zj = grid.z_center(j);
                    if zj >= z2 {
                        break;
                    }
                    if zj >= z1 {
                        let y = p[0] + (zj - z1) * (q[0] - p[0]) / (z2 - z1);
                        let k = first_cell_right(grid, y, q[0] - p[0], lattice.mirrored);
                        if k < grid.ny {
                            cells.push((j * grid.ny + k) as u32);
                        }
                    }
                    j += 1;
                }
            }
            offsets.push(cells.len() as u32);
        }
        let mut closure_offsets = Vec::with_capacity(lattice.sinks.len() + 1);
        let mut closure = Vec::new();
        closure_offsets.push(0);
        for &s in &lattice.sinks {
            let [y, z] = lattice.pos[s as usize];
            if y == grid.y0 {
                for j in 0..grid.nz {
                    if grid.z_center(j) >= z {
                        closure.push((j * grid.ny) as u32);
                    }
                }
            }
            closure_offsets.push(closure.len() as u32);
        }
        Crossings {
            offsets,
            cells,
            closure_offsets,
            closure,
        }
    }

    /// Adds the closing crossings of a path that ends at sink `exit` (none
    /// unless the exit lies on the left wall below the top): `add(cell, +1)`.
    /// Every backend calls it on the host for each traced path, after the
    /// path's own crossings, so CPU and GPU counts stay identical.
    #[inline]
    pub fn close(&self, lattice: &Lattice, exit: u32, mut add: impl FnMut(u32, i32)) {
        let r = lattice.sink_rank[exit as usize] as usize;
        let (a, b) = (
            self.closure_offsets[r] as usize,
            self.closure_offsets[r + 1] as usize,
        );
        for &c in &self.closure[a..b] {
            add(c, 1);
        }
    }

    /// Adds the path's crossing differences: `add(cell, ±1)`.
    #[inline]
    pub fn rasterize(&self, steps: &[Step], mut add: impl FnMut(u32, i32)) {
        for s in steps {
            let b = s.bond as usize;
            let sign = if s.upward { 1 } else { -1 };
            for &c in &self.cells[self.offsets[b] as usize..self.offsets[b + 1] as usize] {
                add(c, sign);
            }
        }
    }
}

/// Crossing positions closer than this (in cell widths) to a cell centre are
/// ties: they come from grids aligned with the lattice, and rounding must not
/// decide them.
const TIE: f64 = 1e-9;

/// Index of the first cell whose centre lies right of a crossing at `y` of a
/// bond whose upper end is `lean` further along y than its lower end.
fn first_cell_right(grid: &Grid, y: f64, lean: f64, mirrored: bool) -> usize {
    let t = (y - grid.y0) / grid.dy - 0.5;
    let r = t.round();
    let k = if (t - r).abs() < TIE {
        // Centre r sits on the crossing: judge it just above the row line.
        let centre_right = if lean != 0.0 { lean < 0.0 } else { !mirrored };
        if centre_right { r } else { r + 1.0 }
    } else {
        t.ceil()
    };
    k.clamp(0.0, grid.ny as f64) as usize
}

/// Turns accumulated differences (row-major, ny per row) into counts of the
/// cells right of the path: a prefix sum along each row.
pub fn prefix_rows(diff: &[i64], ny: usize) -> Vec<u64> {
    let mut out = Vec::with_capacity(diff.len());
    for row in diff.chunks(ny) {
        let mut acc = 0i64;
        for &d in row {
            acc += d;
            debug_assert!(acc >= 0);
            out.push(acc as u64);
        }
    }
    out
}
