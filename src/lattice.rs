//! Lattice: the cell's cross-section as a graph. Nodes carry positions (cm),
//! bonds carry the noise-free cost c0 = μ · p · ℓ evaluated at the bond midpoint,
//! and the adjacency is stored as CSR. The solver never learns which family the
//! graph came from.
//!
//! Conventions every lattice obeys:
//! - the source is the split node (y = split, z = 0), placed exactly;
//! - the sinks are the nodes of the top row z = H, placed exactly, in
//!   increasing y of the unmirrored construction (the exit tie rule picks the
//!   lowest sink rank); with `cell.exit_cm` only the top node nearest to it;
//! - axisymmetric cell (y is r, the axis at r = 0): every axis node above
//!   the bottom is a sink as well (reaching the axis is a free continuation
//!   to the surface), ranked first in increasing z, then the top row in
//!   increasing r; bonds between two axis nodes are removed (they would cost
//!   nothing), so every bond keeps a positive cost
//!   c0 = μ p ℓ (r_mid / R_s)²;
//! - bonds between two top nodes are removed (p = 0 there under gravity, and
//!   they never change which side of the path a point lies on);
//! - every bottom node except the source loses all its bonds, so the slip line
//!   leaves the bottom only at the split;
//! - each bond is stored lower endpoint first (`z[a] <= z[b]`); the rasterizer
//!   uses that orientation for crossing signs.

use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

use crate::philox::lattice_key;
use crate::scenario::{LatticeKind, Scenario};

/// One CSR adjacency entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Adj {
    /// Neighbour node.
    pub node: u32,
    /// Bond joining the two nodes (index into [`Lattice::bonds`]).
    pub bond: u32,
}

/// A lattice with noise-free bond costs, ready for any solver.
#[derive(Clone, Debug)]
pub struct Lattice {
    /// Family it was built from.
    pub kind: LatticeKind,
    /// Nominal spacing a (cm).
    pub spacing: f64,
    /// Node positions (y, z) in cm.
    pub pos: Vec<[f64; 2]>,
    /// Bond endpoints, lower node first.
    pub bonds: Vec<[u32; 2]>,
    /// Noise-free bond cost c0 = μ p ℓ (f32, > 0).
    pub base_cost: Vec<f32>,
    /// CSR row offsets (len = nodes + 1).
    pub offsets: Vec<u32>,
    /// CSR entries, each row sorted by neighbour index.
    pub adj: Vec<Adj>,
    /// The split node.
    pub source: u32,
    /// Top-row nodes, in tie-break order.
    pub sinks: Vec<u32>,
    /// For each node its rank in `sinks`, or `u32::MAX`.
    pub sink_rank: Vec<u32>,
    /// True when the positions were reflected y → −y (a mirrored scenario).
    pub mirrored: bool,
}

/// Marks a node that is not a sink in [`Lattice::sink_rank`].
pub const NOT_SINK: u32 = u32::MAX;

impl Lattice {
    /// Builds point set `index` of the scenario's lattice (regular lattices
    /// ignore `index`: they are the same for every realization).
    pub fn build(sc: &Scenario, index: u64) -> Lattice {
        let a = sc.lattice.spacing_cm;
        let (ys, h) = (sc.cell.y_range(), sc.cell.height_cm);
        let split = sc.cell.split_cm;
        let points = match sc.lattice.kind {
            LatticeKind::Isotropic => isotropic(ys, h, split, a, sc.ensemble.seed, index),
            LatticeKind::Triangular12 => triangular12(ys, h, split, a),
            LatticeKind::Square8 => square(ys, h, split, a, 1),
            LatticeKind::Square16 => square(ys, h, split, a, 2),
            LatticeKind::Square32 => square(ys, h, split, a, 3),
        };
        assemble(sc, points)
    }

    /// Number of nodes.
    pub fn nodes(&self) -> usize {
        self.pos.len()
    }

    /// Neighbours of node `v`.
    #[inline]
    pub fn neighbours(&self, v: u32) -> &[Adj] {
        let (s, e) = (
            self.offsets[v as usize] as usize,
            self.offsets[v as usize + 1] as usize,
        );
        &self.adj[s..e]
    }

    /// True when the lattice is the same for every realization.
    pub(crate) fn is_fixed(kind: LatticeKind) -> bool {
        kind != LatticeKind::Isotropic
    }
}

/// Nodes and candidate bonds of one lattice family before assembly.
struct PointSet {
    pos: Vec<[f64; 2]>,
    bonds: Vec<[u32; 2]>,
    source: u32,
    /// Nodes at z = 0 (only the source keeps bonds).
    bottom: Vec<bool>,
    /// Nodes at z = H, in sink order.
    top: Vec<u32>,
}

fn assemble(sc: &Scenario, ps: PointSet) -> Lattice {
    let PointSet {
        mut pos,
        bonds: cand,
        source,
        bottom,
        top,
    } = ps;
    let n = pos.len();
    let mut is_top = vec![false; n];
    for &t in &top {
        is_top[t as usize] = true;
    }
    // Axisymmetric cell: the nodes on the axis r = 0 (snapped exactly onto
    // it); those above the bottom are sinks (docs/model.md §4.10).
    let mut is_axis = vec![false; n];
    let mut axis_sinks = Vec::new();
    if sc.cell.is_axisymmetric() {
        let tol = 1e-9 * sc.lattice.spacing_cm;
        for (i, p) in pos.iter_mut().enumerate() {
            if p[0].abs() < tol {
                p[0] = 0.0;
                is_axis[i] = true;
                if p[1] > 0.0 && !is_top[i] {
                    axis_sinks.push(i as u32);
                }
            }
        }
        // Up the axis in increasing z, then (below) along the free surface.
        axis_sinks.sort_by(|&u, &v| pos[u as usize][1].total_cmp(&pos[v as usize][1]));
    }
    let top = if axis_sinks.is_empty() {
        top
    } else {
        axis_sinks.extend(top);
        axis_sinks
    };
    // A fixed exit keeps one sink: the top node nearest to it (the first in
    // sink order on a tie), chosen in the unmirrored construction.
    let sinks = match sc.cell.exit_cm {
        None => top,
        Some(e) => {
            let dist = |t: u32| (pos[t as usize][0] - e).abs();
            let nearest = top
                .iter()
                .copied()
                .reduce(|best, t| if dist(t) < dist(best) { t } else { best });
            nearest.into_iter().collect()
        }
    };
    if sc.cell.mirror {
        for p in &mut pos {
            p[0] = -p[0];
        }
    }
    let mut bonds = Vec::with_capacity(cand.len());
    let mut base_cost = Vec::with_capacity(cand.len());
    for [u, v] in cand {
        let (ui, vi) = (u as usize, v as usize);
        if (is_top[ui] && is_top[vi])
            || (is_axis[ui] && is_axis[vi])
            || (bottom[ui] && u != source)
            || (bottom[vi] && v != source)
        {
            continue;
        }
        let (pu, pv) = (pos[ui], pos[vi]);
        let (my, mz) = (0.5 * (pu[0] + pv[0]), 0.5 * (pu[1] + pv[1]));
        let len = (pv[0] - pu[0]).hypot(pv[1] - pu[1]);
        let c0 =
            (sc.friction_at(my, mz) * sc.pressure_at(my, mz) * len * sc.cell.geometric_factor(my))
                as f32;
        debug_assert!(c0 > 0.0, "bond cost must be positive");
        let lower_first = if pu[1] <= pv[1] { [u, v] } else { [v, u] };
        bonds.push(lower_first);
        base_cost.push(c0);
    }
    let mut lattice = Lattice::from_graph(
        sc.lattice.kind,
        sc.lattice.spacing_cm,
        pos,
        bonds,
        base_cost,
        source,
        sinks,
    );
    lattice.mirrored = sc.cell.mirror;
    lattice
}

impl Lattice {
    /// Assembles a lattice from explicit parts: positions, bonds (lower endpoint
    /// first), noise-free costs, source and sinks in tie-break order. Builds
    /// the CSR adjacency with each row sorted by neighbour index, so that the
    /// predecessor rule's "first entry" is a property of the graph, not of the
    /// construction order.
    pub fn from_graph(
        kind: LatticeKind,
        spacing: f64,
        pos: Vec<[f64; 2]>,
        bonds: Vec<[u32; 2]>,
        base_cost: Vec<f32>,
        source: u32,
        sinks: Vec<u32>,
    ) -> Lattice {
        let n = pos.len();
        let mut degree = vec![0u32; n + 1];
        for b in &bonds {
            degree[b[0] as usize] += 1;
            degree[b[1] as usize] += 1;
        }
        let mut offsets = vec![0u32; n + 1];
        for i in 0..n {
            offsets[i + 1] = offsets[i] + degree[i];
        }
        let mut fill = offsets.clone();
        let mut adj = vec![Adj { node: 0, bond: 0 }; 2 * bonds.len()];
        for (bi, b) in bonds.iter().enumerate() {
            for (x, y) in [(b[0], b[1]), (b[1], b[0])] {
                adj[fill[x as usize] as usize] = Adj {
                    node: y,
                    bond: bi as u32,
                };
                fill[x as usize] += 1;
            }
        }
        for i in 0..n {
            adj[offsets[i] as usize..offsets[i + 1] as usize].sort_unstable_by_key(|e| e.node);
        }
        let mut sink_rank = vec![NOT_SINK; n];
        for (r, &t) in sinks.iter().enumerate() {
            sink_rank[t as usize] = r as u32;
        }
        Lattice {
            kind,
            spacing,
            pos,
            bonds,
            base_cost,
            offsets,
            adj,
            source,
            sinks,
            sink_rank,
            mirrored: false,
        }
    }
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
        bonds,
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
        bonds,
        source,
        bottom,
        top,
    }
}

#[derive(Clone, Copy)]
struct Vertex {
    p: Point2<f64>,
    id: u32,
}

impl HasPosition for Vertex {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.p
    }
}

/// Statistically isotropic lattice: uniform random points of density 1/a²,
/// plus exact rows of nodes (spacing a) along the bottom, the top and both
/// walls; bonds are the Delaunay edges and the second neighbours.
fn isotropic((lo, hi): (f64, f64), h: f64, split: f64, a: f64, seed: u64, index: u64) -> PointSet {
    let mut pos: Vec<[f64; 2]> = Vec::new();
    let mut bottom = Vec::new();
    let mut top = Vec::new();
    let w = hi - lo;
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
    let total = (w * h / (a * a)).round() as usize;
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
    let verts: Vec<Vertex> = pos
        .iter()
        .enumerate()
        .map(|(i, p)| Vertex {
            p: Point2::new(p[0], p[1]),
            id: i as u32,
        })
        .collect();
    let tri: DelaunayTriangulation<Vertex> =
        DelaunayTriangulation::bulk_load(verts).expect("finite, distinct points triangulate");
    let n = pos.len();
    let mut nbrs: Vec<Vec<u32>> = vec![Vec::new(); n];
    for e in tri.undirected_edges() {
        let [p, q] = e.vertices();
        let (u, v) = (p.data().id, q.data().id);
        nbrs[u as usize].push(v);
        nbrs[v as usize].push(u);
    }
    let mut bonds = Vec::new();
    let mut seen: Vec<u32> = Vec::new();
    for u in 0..n as u32 {
        seen.clear();
        for &v in &nbrs[u as usize] {
            seen.push(v);
            seen.extend(nbrs[v as usize].iter().copied());
        }
        seen.sort_unstable();
        seen.dedup();
        for &v in &seen {
            if v > u {
                bonds.push([u, v]);
            }
        }
    }
    debug_assert!(source != u32::MAX);
    PointSet {
        pos,
        bonds,
        source,
        bottom,
        top,
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(kind: &str, extra: &[&str]) -> Lattice {
        let mut o = vec![format!("lattice.kind={kind}")];
        o.extend(extra.iter().map(|s| s.to_string()));
        let sc = Scenario::preset("refraction", &o).unwrap();
        Lattice::build(&sc, 0)
    }

    #[test]
    fn every_lattice_obeys_the_conventions() {
        for kind in LatticeKind::ALL {
            let l = lattice(kind.name(), &[]);
            let h = 4.5;
            assert_eq!(l.pos[l.source as usize], [0.0, 0.0], "{kind:?}");
            assert!(l.sinks.iter().all(|&s| l.pos[s as usize][1] == h));
            assert!(
                l.sinks
                    .windows(2)
                    .all(|p| l.pos[p[0] as usize][0] < l.pos[p[1] as usize][0])
            );
            for (b, &[u, v]) in l.bonds.iter().enumerate() {
                let (pu, pv) = (l.pos[u as usize], l.pos[v as usize]);
                assert!(pu[1] <= pv[1]);
                assert!(!(pu[1] == h && pv[1] == h), "top-top bond");
                assert!(pu[1] > 0.0 || u == l.source, "bottom node keeps a bond");
                assert!(l.base_cost[b] > 0.0);
            }
            for v in 0..l.nodes() as u32 {
                assert!(l.neighbours(v).windows(2).all(|p| p[0].node < p[1].node));
            }
        }
    }

    #[test]
    fn neighbour_counts_match_the_stencils() {
        for (kind, deg) in [
            ("square8", 8),
            ("square16", 16),
            ("square32", 32),
            ("triangular12", 12),
        ] {
            let l = lattice(kind, &[]);
            // An interior node far from the boundary has the full stencil.
            let c = l
                .pos
                .iter()
                .position(|p| (p[0] - 0.0).abs() < 1e-9 && (p[1] - 2.25).abs() < 0.05)
                .unwrap() as u32;
            assert_eq!(l.neighbours(c).len(), deg, "{kind}");
        }
    }

    #[test]
    fn isotropic_lattice_has_paper_scale_size_and_is_reproducible() {
        let l = lattice("isotropic", &[]);
        assert!((7000..8200).contains(&l.nodes()), "{}", l.nodes());
        let per_node = l.bonds.len() as f64 / l.nodes() as f64;
        assert!((8.0..10.5).contains(&per_node), "{per_node}");
        let again = lattice("isotropic", &[]);
        assert_eq!(l.pos, again.pos);
        assert_eq!(l.bonds, again.bonds);
        let sc = Scenario::preset("refraction", &[]).unwrap();
        let other = Lattice::build(&sc, 1);
        assert_ne!(l.pos, other.pos, "point sets differ between draws");
    }

    #[test]
    fn base_cost_is_friction_times_pressure_times_length() {
        let l = lattice("square8", &["pressure.law=\"uniform\""]);
        let sc = Scenario::preset("refraction", &["pressure.law=\"uniform\"".into()]).unwrap();
        for (b, &[u, v]) in l.bonds.iter().enumerate().step_by(97) {
            let (pu, pv) = (l.pos[u as usize], l.pos[v as usize]);
            let len = (pv[0] - pu[0]).hypot(pv[1] - pu[1]);
            let mu = sc.friction_at(0.5 * (pu[0] + pv[0]), 0.5 * (pu[1] + pv[1]));
            assert_eq!(l.base_cost[b], (mu * len) as f32);
        }
    }
}

/// The lattices' bits, frozen: hashes of every array a solver, the kernel or
/// the rasterizer reads, for draws 0–7 of every preset with every lattice
/// kind (and the mirrored and fixed-exit variants). Any change of a builder
/// that moves one bit of one draw fails here, so that every documented
/// number and every stored result stays reproducible across versions; a
/// deliberate change is a crate version bump with these tables regenerated
/// (`SHEARZONE_PRINT_LATTICE_HASHES=1 cargo test --lib frozen -- --nocapture`).
#[cfg(test)]
mod frozen {
    use super::*;
    use crate::raster::{Crossings, Grid};

    /// FNV-1a, 64 bit, over little-endian bytes: stable across platforms
    /// and Rust versions (std's hashers promise neither).
    #[derive(Clone, Copy)]
    struct Fnv(u64);

    impl Fnv {
        fn new() -> Self {
            Fnv(0xcbf2_9ce4_8422_2325)
        }
        fn bytes(&mut self, b: &[u8]) {
            for &x in b {
                self.0 = (self.0 ^ u64::from(x)).wrapping_mul(0x0100_0000_01b3);
            }
        }
        fn u32s(&mut self, v: impl IntoIterator<Item = u32>) {
            let mut n = 0u64;
            for x in v {
                self.bytes(&x.to_le_bytes());
                n += 1;
            }
            self.bytes(&n.to_le_bytes());
        }
        fn u64s(&mut self, v: impl IntoIterator<Item = u64>) {
            let mut n = 0u64;
            for x in v {
                self.bytes(&x.to_le_bytes());
                n += 1;
            }
            self.bytes(&n.to_le_bytes());
        }
    }

    const FIELDS: [&str; 8] = [
        "pos",
        "bonds",
        "base_cost",
        "offsets",
        "adj",
        "sinks",
        "sink_rank",
        "crossings",
    ];

    /// Per field, one hash over draws 0–7.
    fn hashes(sc: &Scenario) -> [u64; 8] {
        let grid = Grid::new(sc);
        let mut h = [Fnv::new(); 8];
        for index in 0..8 {
            let l = Lattice::build(sc, index);
            let c = Crossings::new(&l, &grid);
            h[0].u64s(l.pos.iter().flat_map(|p| p.map(f64::to_bits)));
            h[1].u32s(l.bonds.iter().flatten().copied());
            h[2].u32s(l.base_cost.iter().map(|c| c.to_bits()));
            h[3].u32s(l.offsets.iter().copied());
            h[4].u32s(l.adj.iter().flat_map(|a| [a.node, a.bond]));
            h[5].u32s(
                l.sinks
                    .iter()
                    .copied()
                    .chain([l.source, u32::from(l.mirrored)]),
            );
            h[6].u32s(l.sink_rank.iter().copied());
            h[7].u32s(c.offsets.iter().copied());
            h[7].u32s(c.cells.iter().copied());
            h[7].u32s(c.closure_start.iter().copied().chain([c.ny, c.nz]));
        }
        h.map(|f| f.0)
    }

    /// The cases: every preset with every lattice kind, plus the variants
    /// whose branches no preset takes.
    fn cases() -> Vec<(String, Vec<String>)> {
        let mut v = Vec::new();
        for (preset, _, _) in crate::scenario::PRESETS {
            for kind in LatticeKind::ALL {
                v.push((
                    preset.to_string(),
                    vec![format!("lattice.kind=\"{}\"", kind.name())],
                ));
            }
        }
        for kind in ["isotropic", "square8", "triangular12"] {
            v.push((
                "refraction".into(),
                vec![
                    format!("lattice.kind=\"{kind}\""),
                    "cell.mirror=true".into(),
                ],
            ));
            v.push((
                "refraction".into(),
                vec![
                    format!("lattice.kind=\"{kind}\""),
                    "cell.exit_cm=-0.7".into(),
                ],
            ));
        }
        // Densities that differ: the overburden integral of the pressure.
        v.push((
            "deflection".into(),
            vec!["materials.corundum.density=1.6".into()],
        ));
        v.push(("lens".into(), vec!["cell.mirror=true".into()]));
        v
    }

    #[rustfmt::skip]
    const FROZEN: &[[u64; 8]] = &[
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x63078b18b4e58a65, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // refraction lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x5692fc3034694ac5, 0x348ab71987f949b5, 0x750c9207900f0025, 0x0264442fec4e6a35, 0xc02d0fe95a7e8175, 0x7e3fa96180954ac5], // refraction lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0x769f17349ae951f5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xc1d2845af7abd0f5], // refraction lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x92ef720b026ad1c5, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0x78de213654879365], // refraction lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0xc88f321cd12f36c5, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xd5ba5ed4a5ae44b5], // refraction lattice.kind="square32"
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x301ed789cf1a0810, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // deflection lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x840c7440a096c865, 0x348ab71987f949b5, 0x750c9207900f0025, 0x0264442fec4e6a35, 0xc02d0fe95a7e8175, 0x7e3fa96180954ac5], // deflection lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0xc958946393bcd2a5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xc1d2845af7abd0f5], // deflection lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x79c4af1af0069b35, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0x78de213654879365], // deflection lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0x9d6e0cc46be9dd85, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xd5ba5ed4a5ae44b5], // deflection lattice.kind="square32"
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x5e73ce897e78cc3e, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // homogeneous lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x4537ef9ea889c085, 0x348ab71987f949b5, 0x750c9207900f0025, 0x0264442fec4e6a35, 0xc02d0fe95a7e8175, 0x7e3fa96180954ac5], // homogeneous lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0xd8495baa50444745, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xc1d2845af7abd0f5], // homogeneous lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x06f2ec2930a53195, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0x78de213654879365], // homogeneous lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0x633a2bc0dc169145, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0xf6b7459f9de3c995, 0x57bd77f307f0f0b5, 0xd5ba5ed4a5ae44b5], // homogeneous lattice.kind="square32"
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0xd2be13a8e8522d91, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0x954ee5a7ea90bae5, 0xa64e693bb4baeea5, 0x9c70c785ecc27630], // fermat lattice.kind="isotropic"
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x4686361546c44dc5, 0x348ab71987f949b5, 0x750c9207900f0025, 0xa6226d7b14ece8f5, 0x6add34617b574ed5, 0xa6a2eb3f9efafc65], // fermat lattice.kind="triangular12"
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0x2b8fb60db8d8fb25, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0x100f548a4ce3c815, 0xfd39d1a9f582a715, 0xdb73fdaf175ab455], // fermat lattice.kind="square8"
        [0xae65b3229852c695, 0xa07d58a5cbb7b215, 0x8c5369bb78f58a95, 0x907e1fcaf8b8da35, 0x5422092c76c53d35, 0x100f548a4ce3c815, 0xfd39d1a9f582a715, 0x08f26b8a6cdc00e5], // fermat lattice.kind="square16"
        [0xae65b3229852c695, 0x6d48716a5008d9b5, 0x774dc4d212a5fe55, 0x066a1dfc7e7b94a5, 0x978d8e0c87f61cf5, 0x100f548a4ce3c815, 0xfd39d1a9f582a715, 0x6710c49910e29d35], // fermat lattice.kind="square32"
        [0xea019386aed3fbbf, 0xe56bb2c5028f0d6d, 0xa7d12c2ceb68352a, 0xfa4e0113af686317, 0x187f1716e0b4f47d, 0xd064a2c9fa5f3665, 0x82b9adf11b824405, 0xe66187965fa29fd0], // lens lattice.kind="isotropic"
        [0xe1f71819ae334ec5, 0xdd3662522eeb0d75, 0x2ffe8322fdbea3d5, 0x2f12c22f89e89dc5, 0xacbfcac77f375645, 0x355d5b505f93d925, 0x1fe7c077422e3415, 0x9de43a6ba9306585], // lens lattice.kind="triangular12"
        [0x454cbfc1eaae16d5, 0x33225f7fa2b58a95, 0xc274906029c33225, 0x9a3685af2e1307d5, 0xd4e9164fd2ea3445, 0xcddea2230ec543e5, 0x03a543a5aa1f8315, 0xf4e1cd171022aaa5], // lens lattice.kind="square8"
        [0x454cbfc1eaae16d5, 0x1ef44a9d59066925, 0x4cdc47180474bb65, 0x0da2adb847134b25, 0x43f0e6d4cb9dc125, 0xcddea2230ec543e5, 0x03a543a5aa1f8315, 0xb98b534616513db5], // lens lattice.kind="square16"
        [0x454cbfc1eaae16d5, 0xed380a0d51cfe4b5, 0xc24e6e884fbdb725, 0xb132fe5cd5ffa1e5, 0x03242bb446a07965, 0xcddea2230ec543e5, 0x03a543a5aa1f8315, 0xe3d17c6ad1c5f1e5], // lens lattice.kind="square32"
        [0x21e95ec05f9067a4, 0xa3838fc522c55913, 0x8fff1e70f0810ade, 0x9dbfaf2e39b9bce4, 0xc30299286dc99198, 0x476c677f83234a55, 0x7eea9b34a143b495, 0x1abcd797fd662ac8], // couette lattice.kind="isotropic"
        [0x0bdb643b83494aa5, 0x3ca1f64981287a55, 0x8bee85b07f013ea5, 0x273ef1e3bef565f5, 0x5a05f983c2ec4a55, 0xeb6045c45bc66bc5, 0xdda169b0e6a55325, 0x4c9e3fb0e1bde055], // couette lattice.kind="triangular12"
        [0x21a5120cd7698125, 0xf1770b931b8d7b75, 0x86002ca3ca82f745, 0xfe98ac54488c6855, 0xb9e7c43d2b986f65, 0xd6ebf43cb9f45d25, 0x1f11dbe965a0b2b5, 0x0ccd43617a59a335], // couette lattice.kind="square8"
        [0x21a5120cd7698125, 0x0fafc6e2d3d39f45, 0x7f878463f401d0d5, 0x9a4e0508b2198435, 0xdd91dcd9d1f752e5, 0xd6ebf43cb9f45d25, 0x1f11dbe965a0b2b5, 0x0a0ee6ac157b6855], // couette lattice.kind="square16"
        [0x21a5120cd7698125, 0xa0302b46ec150a15, 0xf5db52829d64f3c5, 0x8a65676123058385, 0xc3b21777d407dd55, 0xd6ebf43cb9f45d25, 0x1f11dbe965a0b2b5, 0x0e785362b5f99475], // couette lattice.kind="square32"
        [0x2e229e42b92dc79e, 0xe17083a21c5c4935, 0x63078b18b4e58a65, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xd0f32ded65230ca5, 0x3d7b746275f3cda5, 0x18bebd3f5e2cd17b], // refraction lattice.kind="isotropic" cell.mirror=true
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x63078b18b4e58a65, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0x9d48bf0342e82e65, 0x7909133b363846a5, 0x9c70c785ecc27630], // refraction lattice.kind="isotropic" cell.exit_cm=-0.7
        [0xbb6c94ba84e26995, 0xe2c7f021e4371985, 0x769f17349ae951f5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0x2948bead07ae1f65, 0x57bd77f307f0f0b5, 0x14ccb51f0e033125], // refraction lattice.kind="square8" cell.mirror=true
        [0xae65b3229852c695, 0xe2c7f021e4371985, 0x769f17349ae951f5, 0x6efeadb2459ccfc5, 0xbdb118fb6eae1e25, 0xa16195a76a86c8a5, 0x0e98090467f22d15, 0xdb73fdaf175ab455], // refraction lattice.kind="square8" cell.exit_cm=-0.7
        [0x38462350119c21c5, 0x8cf728d4faeeffc5, 0x5692fc3034694ac5, 0x348ab71987f949b5, 0x750c9207900f0025, 0xfd4cd26d03d1b925, 0xc02d0fe95a7e8175, 0x45cbfa829add9325], // refraction lattice.kind="triangular12" cell.mirror=true
        [0x17a38006aa8edcc5, 0x8cf728d4faeeffc5, 0x5692fc3034694ac5, 0x348ab71987f949b5, 0x750c9207900f0025, 0x4d7e8d78371070f5, 0x56633a5eeff95cd5, 0xa6a2eb3f9efafc65], // refraction lattice.kind="triangular12" cell.exit_cm=-0.7
        [0xab289cf0af84939e, 0xe17083a21c5c4935, 0x3ae45a475cef9000, 0xaeeceb752d62dd4c, 0x416f9356c41e363c, 0xb76dbae4315597e5, 0x3d7b746275f3cda5, 0x1a2576906eb15688], // deflection materials.corundum.density=1.6
        [0xb0e3868f47eb11bf, 0xe56bb2c5028f0d6d, 0xa7d12c2ceb68352a, 0xfa4e0113af686317, 0x187f1716e0b4f47d, 0x587f5c4e793489a5, 0x82b9adf11b824405, 0x7236bc49af2c0a2b], // lens cell.mirror=true
    ];

    #[test]
    fn every_lattice_keeps_its_bits() {
        let print = std::env::var_os("SHEARZONE_PRINT_LATTICE_HASHES").is_some();
        let cases = cases();
        let mut bad = Vec::new();
        for (i, (preset, o)) in cases.iter().enumerate() {
            let sc = Scenario::preset(preset, o).expect("valid case");
            let h = hashes(&sc);
            if print {
                let hex: Vec<String> = h.iter().map(|x| format!("0x{x:016x}")).collect();
                println!("        [{}], // {preset} {}", hex.join(", "), o.join(" "));
                continue;
            }
            let want = FROZEN
                .get(i)
                .unwrap_or_else(|| panic!("no frozen hashes for case {i}"));
            for (f, name) in FIELDS.iter().enumerate() {
                if h[f] != want[f] {
                    bad.push(format!("{preset} {}: {name}", o.join(" ")));
                }
            }
        }
        if print {
            return;
        }
        assert_eq!(FROZEN.len(), cases.len(), "one frozen row per case");
        assert!(bad.is_empty(), "lattice bits changed:\n{}", bad.join("\n"));
    }
}
