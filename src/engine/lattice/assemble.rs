//! Assembly: a family's nodes and candidate bonds become the graph the
//! solvers read, in the conventions of the module above: the removed bonds
//! dropped, each bond lower endpoint first, bonds numbered in increasing
//! (lower index, higher index) order, CSR rows sorted by neighbour, and the
//! noise-free costs.
//!
//! A stencil's listed candidates are filtered in one pass and the CSR
//! follows from the kept bonds ([`csr`]). The Delaunay family's candidates
//! (first and second neighbours) are found without sorting: each node's
//! kept neighbours are collected unsorted with a marker array, and since
//! the relation is symmetric, scattering every row into the rows of its
//! entries (a transpose, visiting the nodes in increasing order) gives the
//! same rows sorted. The bond numbers follow in one more pass over the
//! upper half of each row ([`second_neighbours`]).

use super::families::{self, Candidates, PointSet, Scratch as FamilyScratch};
use super::{Adj, Lattice, NOT_SINK};
use crate::scenario::Scenario;

/// Node flags of one build.
const TOP: u8 = 1;
const AXIS: u8 = 2;
/// A bottom node other than the source: loses all its bonds.
const DEAD: u8 = 4;

/// Working arrays, kept between draws; the lattice's own arrays are made at
/// their final length, so that a lattice held ahead carries no spare
/// capacity.
#[derive(Default)]
pub(super) struct Scratch {
    flags: Vec<u8>,
    /// A stencil's kept bonds (copied out at their final number).
    bonds: Vec<[u32; 2]>,
    /// `mark[w] == u` while the neighbours of `u` are collected and `w` has
    /// been seen: a marker instead of sorting a list with repeats.
    mark: Vec<u32>,
    /// Each node's kept neighbours, unsorted (rows as in the CSR).
    rows: Vec<u32>,
    /// Per node, the next free entry of its lower (neighbour < node) part.
    low: Vec<u32>,
    /// Per bond its midpoint and length (see [`costs`]).
    bond_geometry: Geometry,
}

pub(super) fn assemble(
    sc: &Scenario,
    ps: PointSet,
    fam: &mut FamilyScratch,
    scratch: &mut Scratch,
) -> Lattice {
    let source = ps.source;
    let n = ps.pos.len();
    let flags = &mut scratch.flags;
    flags.clear();
    flags.extend(
        ps.bottom
            .iter()
            .enumerate()
            .map(|(i, &b)| if b && i as u32 != source { DEAD } else { 0 }),
    );
    for &t in &ps.top {
        flags[t as usize] |= TOP;
    }
    let mut pos = ps.pos;
    // Axisymmetric cell: the nodes on the axis r = 0 (snapped exactly onto
    // it); those above the bottom are sinks (docs/model.md §4.10).
    let mut axis_sinks = Vec::new();
    if sc.cell.is_axisymmetric() {
        let tol = 1e-9 * sc.lattice.spacing_cm;
        for (i, p) in pos.iter_mut().enumerate() {
            if p[0].abs() < tol {
                p[0] = 0.0;
                flags[i] |= AXIS;
                if p[1] > 0.0 && flags[i] & TOP == 0 {
                    axis_sinks.push(i as u32);
                }
            }
        }
        // Up the axis in increasing z, then (below) along the free surface.
        axis_sinks.sort_by(|&u, &v| pos[u as usize][1].total_cmp(&pos[v as usize][1]));
    }
    let top = if axis_sinks.is_empty() {
        ps.top
    } else {
        axis_sinks.extend(ps.top);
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
    let pos_ref = &pos;
    let (bonds, offsets, adj) = match ps.candidates {
        Candidates::Listed(list) => {
            let (flags, kept) = (&scratch.flags, &mut scratch.bonds);
            kept.clear();
            for [u, v] in list {
                let (fu, fv) = (flags[u as usize], flags[v as usize]);
                if fu & fv & (TOP | AXIS) != 0 || (fu | fv) & DEAD != 0 {
                    continue;
                }
                let (zu, zv) = (pos_ref[u as usize][1], pos_ref[v as usize][1]);
                kept.push(if zu <= zv { [u, v] } else { [v, u] });
            }
            let bonds = kept.to_vec();
            let (offsets, adj) = csr(n, &bonds);
            (bonds, offsets, adj)
        }
        Candidates::SecondNeighbours => second_neighbours(pos_ref, fam, scratch),
    };
    let mut base_cost = Vec::new();
    costs(
        sc,
        pos_ref,
        &bonds,
        &mut scratch.bond_geometry,
        &mut base_cost,
    );
    let sink_rank = sink_ranks(n, &sinks);
    Lattice {
        kind: sc.lattice.kind,
        spacing: sc.lattice.spacing_cm,
        pos,
        bonds,
        base_cost,
        offsets,
        adj,
        source,
        sinks,
        sink_rank,
        mirrored: sc.cell.mirror,
    }
}

/// The bonds and the CSR of the Delaunay family: every pair of nodes within
/// two Delaunay edges of each other, less the removed ones, numbered in
/// increasing (lower index, higher index) order; each bond lower end first.
fn second_neighbours(
    pos: &[[f64; 2]],
    fam: &FamilyScratch,
    scratch: &mut Scratch,
) -> (Vec<[u32; 2]>, Vec<u32>, Vec<Adj>) {
    let (d_off, d_nb) = families::delaunay_graph(fam);
    let n = pos.len();
    let nb = |v: u32| &d_nb[d_off[v as usize] as usize..d_off[v as usize + 1] as usize];
    let Scratch {
        flags,
        mark,
        rows,
        low,
        ..
    } = scratch;
    mark.clear();
    mark.resize(n, u32::MAX);
    // Room for every visit of step 1 (each kept once at most), zeroed only
    // when a draw needs more than any before it on this thread.
    let visits: usize = (0..n as u32).map(|v| nb(v).len() * (1 + nb(v).len())).sum();
    if rows.len() < visits {
        rows.resize(visits, 0);
    }
    // The rows' offsets are the CSR's: by symmetry a node keeps as many
    // neighbours as there are nodes that keep it.
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0);
    let mut len = 0;
    // 1. Each node's kept neighbours, unsorted. A dead node keeps none, but
    //    still joins its neighbours as second neighbours of each other.
    for u in 0..n as u32 {
        let fu = flags[u as usize];
        if fu & DEAD == 0 {
            // The marker keeps the first visit of each node, and the flags
            // drop the removed pairs, without a branch per visit (which
            // would mispredict about half the time).
            mark[u as usize] = u;
            let mut visit = |w: u32| {
                let fw = flags[w as usize];
                let m = &mut mark[w as usize];
                let keep = (*m != u) & ((fu & fw & (TOP | AXIS)) | (fw & DEAD) == 0);
                *m = u;
                rows[len] = w;
                len += usize::from(keep);
            };
            for &v in nb(u) {
                visit(v);
                for &w in nb(v) {
                    visit(w);
                }
            }
        }
        offsets.push(len as u32);
    }
    let rows = &rows[..len];
    // 2. The transpose: node u, visited in increasing order, is appended to
    //    the row of each of its neighbours. The relation is symmetric, so
    //    the rows keep their lengths and come out sorted.
    let mut adj = vec![Adj { node: 0, bond: 0 }; len];
    low.clear();
    low.extend_from_slice(&offsets[..n]);
    for u in 0..n {
        for &w in &rows[offsets[u] as usize..offsets[u + 1] as usize] {
            let at = &mut low[w as usize];
            adj[*at as usize].node = u as u32;
            *at += 1;
        }
    }
    debug_assert!(
        (0..n).all(|w| low[w] == offsets[w + 1]),
        "the kept-neighbour relation is symmetric, so every row is filled exactly"
    );
    // 3. Bond numbers, in increasing (u, w) order with u < w: visiting u
    //    in increasing order, the entries of row u below u have been
    //    numbered by then, and `low[u]` has come to its first entry above u.
    low.clear();
    low.extend_from_slice(&offsets[..n]);
    let mut bonds = Vec::with_capacity(len / 2);
    for u in 0..n {
        for j in low[u] as usize..offsets[u + 1] as usize {
            let w = adj[j].node;
            let b = bonds.len() as u32;
            adj[j].bond = b;
            let at = &mut low[w as usize];
            adj[*at as usize].bond = b;
            *at += 1;
            // Lower end first; a select, since either order is as likely.
            let up = pos[u][1] <= pos[w as usize][1];
            let u = u as u32;
            bonds.push([if up { u } else { w }, if up { w } else { u }]);
        }
    }
    (bonds, offsets, adj)
}

/// The noise-free costs of `bonds` into `out` (cleared first), each
/// c0 = μ p ℓ (× the axisymmetric factor) evaluated at the bond's midpoint,
/// in flat loops: each bond's midpoint and length (a square root and a
/// division, independent between bonds, which the processor overlaps only
/// in a short loop without unpredictable branches), then μ p and the
/// factor at all midpoints ([`Scenario::friction_pressure_at`], region by
/// region), then the product. The cost is symmetric in the bond's ends bit
/// for bit (IEEE addition commutes, `hypot` takes magnitudes), so the
/// stored orientation does not matter.
pub(super) fn costs(
    sc: &Scenario,
    pos: &[[f64; 2]],
    bonds: &[[u32; 2]],
    geometry: &mut Geometry,
    out: &mut Vec<f32>,
) {
    let Geometry {
        mid,
        dy,
        dz,
        len,
        ids,
        mu_p,
        factor,
    } = geometry;
    // Written in place (the arrays keep their length between draws).
    mid.resize(bonds.len(), [0.0; 2]);
    dy.resize(bonds.len(), 0.0);
    dz.resize(bonds.len(), 0.0);
    for (((&[a, b], mid), dy), dz) in bonds
        .iter()
        .zip(mid.iter_mut())
        .zip(dy.iter_mut())
        .zip(dz.iter_mut())
    {
        let (pu, pv) = (pos[a as usize], pos[b as usize]);
        *mid = [0.5 * (pu[0] + pv[0]), 0.5 * (pu[1] + pv[1])];
        *dy = pv[0] - pu[0];
        *dz = pv[1] - pu[1];
    }
    len.clear();
    len.resize(bonds.len(), 0.0);
    hypot_lanes(dy, dz, len);
    sc.friction_pressure_at(mid, ids, mu_p, factor);
    out.clear();
    out.extend(
        (mu_p.iter().zip(len.iter()).zip(factor.iter())).map(|((&mu_p, &len), &factor)| {
            let c0 = (mu_p * len * factor) as f32;
            debug_assert!(c0 > 0.0, "bond cost must be positive");
            c0
        }),
    );
}

/// The per-bond working arrays of [`costs`]: midpoints, the components of
/// each bond and its length, in separate arrays so that the lengths are
/// one loop over contiguous numbers.
#[derive(Default)]
pub(super) struct Geometry {
    mid: Vec<[f64; 2]>,
    dy: Vec<f64>,
    dz: Vec<f64>,
    len: Vec<f64>,
    /// The material at each midpoint, μ p there and the geometric factor
    /// ([`Scenario::friction_pressure_at`]).
    ids: Vec<usize>,
    mu_p: Vec<f64>,
    factor: Vec<f64>,
}

/// `out[i] = hypot(x[i], y[i])`, bit for bit, for whole arrays: [`hypot`]'s
/// arithmetic with its branches turned into selects, so that the compiler
/// computes two lanes per instruction (`sqrtpd`, `divpd`); the rare values
/// outside the kernel's range go to [`hypot`] afterwards.
fn hypot_lanes(x: &[f64], y: &[f64], out: &mut [f64]) {
    let mut outside = false;
    for ((o, &x), &y) in out.iter_mut().zip(x).zip(y) {
        let (x, y) = (x.abs(), y.abs());
        let (ax, ay) = if x < y { (y, x) } else { (x, y) };
        outside |= !(ax < 1e150 && (ay > 1e-150 || ay == 0.0));
        let h = (ax * ax + ay * ay).sqrt();
        let (da, db) = (h - ay, h - ax);
        let near = (ax * (2.0 * da - ax)) + ((da - 2.0 * (ax - ay)) * da);
        let far = (2.0 * db * (ax - 2.0 * ay)) + ((4.0 * db - ay) * ay + db * db);
        let t = if h <= 2.0 * ay { near } else { far };
        let r = h - t / (2.0 * h);
        *o = if ay <= ax * f64::EPSILON { ax + ay } else { r };
    }
    if outside {
        for ((o, &x), &y) in out.iter_mut().zip(x).zip(y) {
            *o = hypot(x, y);
        }
    }
}

/// The CSR adjacency of `bonds` over `n` nodes, each row sorted by
/// neighbour: entries are placed in bond order, which already sorts a row
/// when the bonds come in increasing (min, max) order; other rows are
/// sorted (the neighbours of a row are distinct, so the order is unique).
pub(super) fn csr(n: usize, bonds: &[[u32; 2]]) -> (Vec<u32>, Vec<Adj>) {
    let mut offsets = vec![0u32; n + 1];
    for b in bonds {
        offsets[b[0] as usize + 1] += 1;
        offsets[b[1] as usize + 1] += 1;
    }
    for i in 0..n {
        offsets[i + 1] += offsets[i];
    }
    let mut fill = offsets[..n].to_vec();
    let mut adj = vec![Adj { node: 0, bond: 0 }; 2 * bonds.len()];
    for (bi, &[a, b]) in bonds.iter().enumerate() {
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        for (x, y) in [(lo, hi), (hi, lo)] {
            adj[fill[x as usize] as usize] = Adj {
                node: y,
                bond: bi as u32,
            };
            fill[x as usize] += 1;
        }
    }
    for i in 0..n {
        let row = &mut adj[offsets[i] as usize..offsets[i + 1] as usize];
        if !row.is_sorted_by_key(|e| e.node) {
            row.sort_unstable_by_key(|e| e.node);
        }
    }
    (offsets, adj)
}

/// For each of `n` nodes its rank in `sinks`, or [`NOT_SINK`].
pub(super) fn sink_ranks(n: usize, sinks: &[u32]) -> Vec<u32> {
    let mut rank = vec![NOT_SINK; n];
    for (r, &t) in sinks.iter().enumerate() {
        rank[t as usize] = r as u32;
    }
    rank
}

/// √(x² + y²), computed as glibc (2.35 and later) computes `hypot` on
/// x86-64 — the square root of the rounded sum, then one correction step
/// from the exact residual (C. F. Borges, "An improved algorithm for
/// hypot(a, b)", 2019) — in plain IEEE arithmetic, inlined. It gives the
/// bits the system `hypot` gave the lattices before (checked against it on
/// 10⁸ random pairs and by the frozen lattice hashes), about twice as fast,
/// and the same bits on every platform, where a libm `hypot` may differ.
/// Values outside the range where the kernel cannot overflow or lose bits
/// to underflow, and non-finite ones, go to the system `hypot`.
#[inline]
pub(crate) fn hypot(x: f64, y: f64) -> f64 {
    let (mut ax, mut ay) = (x.abs(), y.abs());
    if ax < ay {
        std::mem::swap(&mut ax, &mut ay);
    }
    // ax is NaN-free here only if both are; the range test fails on NaN.
    if !(ax < 1e150 && (ay > 1e-150 || ay == 0.0)) {
        return x.hypot(y);
    }
    if ay <= ax * f64::EPSILON {
        return ax + ay;
    }
    let h = (ax * ax + ay * ay).sqrt();
    // Both corrections, then a select: which one applies is a coin toss
    // for bonds of every direction, and a branch would mispredict.
    let (da, db) = (h - ay, h - ax);
    let near = (ax * (2.0 * da - ax)) + ((da - 2.0 * (ax - ay)) * da);
    let far = (2.0 * db * (ax - 2.0 * ay)) + ((4.0 * db - ay) * ay + db * db);
    let t = if h <= 2.0 * ay { near } else { far };
    h - t / (2.0 * h)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The system hypot of glibc on x86-64 is the reference the lattices'
    /// bits were frozen with; elsewhere the frozen hashes are the check.
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu", target_arch = "x86_64"))]
    fn hypot_gives_glibc_bits() {
        use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        for i in 0..2_000_000u32 {
            let s = [1e-3, 0.05, 1.0, 30.0][i as usize % 4];
            let (x, y): (f64, f64) = (rng.random_range(-s..s), rng.random_range(-s..s));
            assert_eq!(hypot(x, y).to_bits(), x.hypot(y).to_bits(), "{x:e} {y:e}");
        }
    }

    #[test]
    fn hypot_lanes_give_hypots_bits() {
        use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for i in 0..200_000u32 {
            let s = [1e-3, 0.05, 1.0, 30.0][i as usize % 4];
            let (a, b): (f64, f64) = (rng.random_range(-s..s), rng.random_range(-s..s));
            // Equal, zero and very unequal components, and both signs.
            let (a, b) = match i % 7 {
                0 => (a, a),
                1 => (a, 0.0),
                2 => (0.0, -b),
                3 => (a, a * 1e-17),
                _ => (a, b),
            };
            x.push(a);
            y.push(b);
        }
        x.extend([0.0, -0.0, 3.0]);
        y.extend([0.0, 0.0, 4.0]);
        let mut out = vec![0.0; x.len()];
        hypot_lanes(&x, &y, &mut out);
        for i in 0..x.len() {
            assert_eq!(
                out[i].to_bits(),
                hypot(x[i], y[i]).to_bits(),
                "{:e} {:e}",
                x[i],
                y[i]
            );
        }
        // One value outside the kernel's range sends the array to `hypot`.
        let (x, y) = ([1e200, 3.0], [1e200, 4.0]);
        let mut out = [0.0; 2];
        hypot_lanes(&x, &y, &mut out);
        assert_eq!(out, [hypot(1e200, 1e200), 5.0]);
    }

    #[test]
    fn hypot_edge_cases() {
        assert_eq!(hypot(3.0, 4.0), 5.0);
        assert_eq!(hypot(-0.5, 0.0), 0.5);
        assert_eq!(hypot(0.0, 0.0), 0.0);
        assert_eq!(hypot(f64::INFINITY, f64::NAN), f64::INFINITY);
        assert!(hypot(f64::NAN, 1.0).is_nan());
        let big = hypot(1e300, 1e300) / 1e300;
        assert!((big - std::f64::consts::SQRT_2).abs() < 1e-15, "{big}");
    }

    #[test]
    fn csr_rows_are_sorted_whatever_the_bond_order() {
        let bonds = [[2, 0], [0, 1], [3, 0], [1, 2]];
        let (off, adj) = csr(4, &bonds);
        assert_eq!(off, [0, 3, 5, 7, 8]);
        let nodes: Vec<u32> = adj.iter().map(|a| a.node).collect();
        assert_eq!(nodes, [1, 2, 3, 0, 2, 0, 1, 0]);
        let b: Vec<u32> = adj.iter().map(|a| a.bond).collect();
        assert_eq!(b, [1, 0, 2, 1, 3, 0, 3, 2]);
    }
}
