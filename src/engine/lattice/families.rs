//! The lattice families: where the nodes are, and which pairs of nodes are
//! candidate bonds. The regular families (square stencils, triangular-12)
//! list their candidates; the isotropic family hands over its Delaunay graph,
//! whose first and second neighbours are the candidates.
//! [`super::assemble`] decides which candidates stay and what they cost.

use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};

use crate::engine::philox::lattice_key;
use crate::scenario::{LatticeKind, Scenario};

/// Nodes and candidate bonds of one lattice family before assembly.
pub(super) struct PointSet {
    pub pos: Vec<[f64; 2]>,
    pub candidates: Candidates,
    pub source: u32,
    /// Nodes at z = 0 (only the source keeps bonds).
    pub bottom: Vec<bool>,
    /// Nodes at z = H, in sink order.
    pub top: Vec<u32>,
}

/// Where a point set's candidate bonds come from.
pub(super) enum Candidates {
    /// A stencil's list, in construction order.
    Listed(Vec<[u32; 2]>),
    /// The Delaunay graph held in [`Scratch`] ([`delaunay_graph`]): every
    /// pair of nodes within two Delaunay edges of each other.
    SecondNeighbours,
}

/// The isotropic family's working arrays, kept between draws.
#[derive(Default)]
pub(super) struct Scratch {
    /// Delaunay edges as the triangulation lists them.
    edges: Vec<[u32; 2]>,
    /// The points as delaunator reads them.
    points: Vec<delaunator::Point>,
    /// The Delaunay graph as CSR (rows unsorted).
    offsets: Vec<u32>,
    neighbours: Vec<u32>,
}

/// Point set `index` of the scenario's lattice family.
pub(super) fn points(sc: &Scenario, index: u64, scratch: &mut Scratch) -> PointSet {
    let a = sc.lattice.spacing_cm;
    let (ys, h) = (sc.cell.y_range(), sc.cell.height_cm);
    let split = sc.cell.split_cm;
    match sc.lattice.kind {
        LatticeKind::Isotropic => isotropic(ys, h, split, a, sc.ensemble.seed, index, scratch),
        LatticeKind::Triangular12 => triangular12(ys, h, split, a),
        LatticeKind::Square8 => square(ys, h, split, a, 1),
        LatticeKind::Square16 => square(ys, h, split, a, 2),
        LatticeKind::Square32 => square(ys, h, split, a, 3),
    }
}

/// The Delaunay graph of the last isotropic point set: CSR offsets and
/// neighbours, rows unsorted.
pub(super) fn delaunay_graph(scratch: &Scratch) -> (&[u32], &[u32]) {
    (&scratch.offsets, &scratch.neighbours)
}

/// y positions split + i·a inside [lo, hi] (with a tolerance for rounding).
fn row_positions(split: f64, a: f64, lo: f64, hi: f64) -> Vec<f64> {
    let eps = 1e-9 * (hi - lo);
    let i0 = ((lo - split) / a - 1e-9).ceil() as i64;
    let i1 = ((hi - split) / a + 1e-9).floor() as i64;
    (i0..=i1)
        .map(|i| split + i as f64 * a)
        .filter(|&y| y >= lo - eps && y <= hi + eps)
        .map(|y| y.clamp(lo, hi))
        .collect()
}

/// Square lattice with all primitive steps of max-norm <= r (8, 16, 32 neighbours).
fn square((lo, hi): (f64, f64), h: f64, split: f64, a: f64, r: i64) -> PointSet {
    let ys = row_positions(split, a, lo, hi);
    let rows = (h / a).round().max(1.0) as usize;
    let dz = h / rows as f64;
    let nx = ys.len();
    let idx = |i: usize, j: usize| (j * nx + i) as u32;
    let mut pos = Vec::with_capacity(nx * (rows + 1));
    for j in 0..=rows {
        let z = if j == rows { h } else { j as f64 * dz };
        for &y in &ys {
            pos.push([y, z]);
        }
    }
    let mut steps = Vec::new();
    for dy in 0..=r {
        for dx in -r..=r {
            if (dy > 0 || dx > 0) && gcd(dx.unsigned_abs(), dy.unsigned_abs()) == 1 {
                steps.push((dx, dy));
            }
        }
    }
    let mut bonds = Vec::new();
    for j in 0..=rows as i64 {
        for i in 0..nx as i64 {
            for &(dx, dy) in &steps {
                let (i2, j2) = (i + dx, j + dy);
                if i2 >= 0 && i2 < nx as i64 && j2 <= rows as i64 {
                    bonds.push([idx(i as usize, j as usize), idx(i2 as usize, j2 as usize)]);
                }
            }
        }
    }
    let src_col = nearest(&ys, split);
    let mut bottom = vec![false; pos.len()];
    bottom[..nx].iter_mut().for_each(|b| *b = true);
    PointSet {
        pos,
        candidates: Candidates::Listed(bonds),
        source: idx(src_col, 0),
        bottom,
        top: (0..nx).map(|i| idx(i, rows)).collect(),
    }
}

/// Triangular lattice, horizontal rows, 6 first plus 6 second neighbours.
fn triangular12((y_lo, y_hi): (f64, f64), h: f64, split: f64, a: f64) -> PointSet {
    let rows = (h / (a * 3f64.sqrt() / 2.0)).round().max(1.0) as i64;
    let dz = h / rows as f64;
    // Doubled column coordinate: y = split + ix · a/2, ix ≡ row (mod 2).
    let half = a / 2.0;
    let lo = ((y_lo - split) / half - 1e-9).ceil() as i64;
    let hi = ((y_hi - split) / half + 1e-9).floor() as i64;
    let width = (hi - lo + 1) as usize;
    let mut grid = vec![u32::MAX; width * (rows as usize + 1)];
    let mut pos = Vec::new();
    let mut bottom = Vec::new();
    let mut top = Vec::new();
    for j in 0..=rows {
        let z = if j == rows { h } else { j as f64 * dz };
        for ix in lo..=hi {
            if (ix - j).rem_euclid(2) != 0 {
                continue;
            }
            let y = (split + ix as f64 * half).clamp(y_lo, y_hi);
            let id = pos.len() as u32;
            grid[j as usize * width + (ix - lo) as usize] = id;
            pos.push([y, z]);
            bottom.push(j == 0);
            if j == rows {
                top.push(id);
            }
        }
    }
    let at = |ix: i64, j: i64| -> Option<u32> {
        (ix >= lo && ix <= hi && (0..=rows).contains(&j))
            .then(|| grid[j as usize * width + (ix - lo) as usize])
            .filter(|&v| v != u32::MAX)
    };
    let steps = [(2, 0), (1, 1), (-1, 1), (0, 2), (3, 1), (-3, 1)];
    let mut bonds = Vec::new();
    for j in 0..=rows {
        for ix in lo..=hi {
            if let Some(u) = at(ix, j) {
                for &(dx, dy) in &steps {
                    if let Some(v) = at(ix + dx, j + dy) {
                        bonds.push([u, v]);
                    }
                }
            }
        }
    }
    let source = at(0, 0).expect("the split is a lattice node of row 0");
    PointSet {
        pos,
        candidates: Candidates::Listed(bonds),
        source,
        bottom,
        top,
    }
}

/// Statistically isotropic lattice: uniform random points of density 1/a²,
/// plus exact rows of nodes (spacing a) along the bottom, the top and both
/// walls; bonds are the Delaunay edges and the second neighbours.
fn isotropic(
    (lo, hi): (f64, f64),
    h: f64,
    split: f64,
    a: f64,
    seed: u64,
    index: u64,
    scratch: &mut Scratch,
) -> PointSet {
    let w = hi - lo;
    let total = (w * h / (a * a)).round() as usize;
    let mut pos: Vec<[f64; 2]> = Vec::with_capacity(total);
    let mut bottom = Vec::with_capacity(total);
    let mut top = Vec::new();
    let inner = |y: f64| y > lo + 0.5 * a && y < hi - 0.5 * a;
    // Bottom and top rows through the split, walls at spacing ≈ a.
    let rows: Vec<f64> = row_positions(split, a, lo, hi)
        .into_iter()
        .filter(|&y| inner(y))
        .collect();
    let wall_n = (h / a).round().max(1.0) as usize;
    let mut source = u32::MAX;
    for &y in &rows {
        if (y - split).abs() < 1e-9 * w {
            source = pos.len() as u32;
        }
        pos.push([y, 0.0]);
        bottom.push(true);
    }
    // Top row, including the two corners, in increasing y.
    let mut top_ys = vec![lo];
    top_ys.extend(rows.iter().copied());
    top_ys.push(hi);
    for &y in &top_ys {
        top.push(pos.len() as u32);
        pos.push([y, h]);
        bottom.push(false);
    }
    for j in 0..wall_n {
        let z = j as f64 * h / wall_n as f64;
        for y in [lo, hi] {
            pos.push([y, z]);
            bottom.push(j == 0);
        }
    }
    // Interior points: total density 1/a² over the cell. They keep half a
    // spacing below the free surface: under gravity p → 0 there, and a bond
    // between two points a hair below the surface would cost less than half an
    // ulp of the path cost it is added to (f32 absorption, docs/gpu.md §5.2), which
    // leaves its far end without a strict predecessor.
    let interior = total.saturating_sub(pos.len());
    let z_max = h - 0.5 * a;
    let [k0, k1] = lattice_key(seed, index);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64((u64::from(k1) << 32) | u64::from(k0));
    for _ in 0..interior {
        let y = rng.random_range(lo..hi);
        let z = rng.random_range(0.0..z_max);
        if z > 0.0 && y > lo {
            pos.push([y, z]);
            bottom.push(false);
        }
    }
    delaunay(&pos, scratch);
    debug_assert!(source != u32::MAX);
    PointSet {
        pos,
        candidates: Candidates::SecondNeighbours,
        source,
        bottom,
        top,
    }
}

/// The Delaunay graph of `pos` into the scratch CSR (the unique Delaunay
/// graph: uniform random points are in general position with probability
/// one, and [`super::delaunay`] gives spade's graph where they are not).
fn delaunay(pos: &[[f64; 2]], scratch: &mut Scratch) {
    let Scratch {
        edges,
        points,
        offsets,
        neighbours,
        ..
    } = scratch;
    super::delaunay::edges(pos, edges, points);
    let n = pos.len();
    offsets.clear();
    offsets.resize(n + 1, 0);
    for &[u, v] in edges.iter() {
        offsets[u as usize + 1] += 1;
        offsets[v as usize + 1] += 1;
    }
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    neighbours.clear();
    neighbours.resize(2 * edges.len(), 0);
    // Fill each row from its end: offsets[u] counts down to the row start.
    let mut fill = std::mem::take(offsets);
    fill.copy_within(1.., 0);
    for &[u, v] in edges.iter() {
        for (x, y) in [(u, v), (v, u)] {
            fill[x as usize] -= 1;
            neighbours[fill[x as usize] as usize] = y;
        }
    }
    // fill[i] is now the start of row i; the last entry is the total.
    fill[n] = 2 * edges.len() as u32;
    *offsets = fill;
}

fn nearest(ys: &[f64], y: f64) -> usize {
    ys.iter()
        .enumerate()
        .min_by(|a, b| (a.1 - y).abs().total_cmp(&(b.1 - y).abs()))
        .map(|(i, _)| i)
        .expect("a row has at least one node")
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 { a } else { gcd(b, a % b) }
}
