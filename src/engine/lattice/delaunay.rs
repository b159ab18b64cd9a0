//! The Delaunay graph of the isotropic family's points, certified exact.
//!
//! The lattice bits are frozen against the graph that spade's exact
//! triangulation gives (exact orientation and in-circle predicates), which
//! for points without four on one empty circle is *the* Delaunay graph: it
//! does not depend on the algorithm. delaunator builds a triangulation about
//! twice as fast, with an exact orientation test but a floating-point
//! in-circle test, so its answer is checked before it is used: every
//! triangle strictly positively oriented, every point a vertex, the
//! boundary convex and Euler's count of triangles, and every interior edge
//! *strictly* locally Delaunay by the exact in-circle predicate of the
//! `robust` crate. A triangulation of the hull whose edges are all strictly
//! locally Delaunay has no point on or inside any triangle's circumcircle,
//! and such triangles belong to every Delaunay triangulation: the graph is
//! the one spade gives, edge for edge. Anything the check does not accept
//! (a near-degenerate draw, four co-circular points) goes to spade, so the
//! result is spade's graph always; the fast path only decides how long it
//! takes.

use robust::{Coord, incircle, orient2d};
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

/// Undirected Delaunay edges of `pos` into `edges` (any order; each edge
/// once). Returns true when delaunator's triangulation was certified, false
/// when spade built it.
pub(super) fn edges(
    pos: &[[f64; 2]],
    edges: &mut Vec<[u32; 2]>,
    points: &mut Vec<delaunator::Point>,
) -> bool {
    edges.clear();
    if certified(pos, edges, points) {
        return true;
    }
    edges.clear();
    by_spade(pos, edges);
    false
}

fn coord(p: [f64; 2]) -> Coord<f64> {
    Coord { x: p[0], y: p[1] }
}

/// delaunator's triangulation of `pos`, its edges pushed to `edges`, if it
/// passes the checks of the module comment.
fn certified(
    pos: &[[f64; 2]],
    edges: &mut Vec<[u32; 2]>,
    points: &mut Vec<delaunator::Point>,
) -> bool {
    use delaunator::{EMPTY, next_halfedge};
    let n = pos.len();
    points.clear();
    points.extend(pos.iter().map(|p| delaunator::Point { x: p[0], y: p[1] }));
    let t = delaunator::triangulate(points);
    let (tri, half) = (&t.triangles, &t.halfedges);
    let h = t.hull.len();
    // Euler: a triangulation of n points of which h lie on the boundary
    // (collinear boundary points included) has 2n − 2 − h triangles; every
    // hull edge is one boundary half-edge.
    if n < 3 || h < 3 || tri.len() != 3 * (2 * n - 2 - h) {
        return false;
    }
    if half.iter().filter(|&&o| o == EMPTY).count() != h {
        return false;
    }
    let p = |i: usize| coord(pos[i]);
    // Every point a vertex, every triangle strictly oriented as the first
    // (delaunator's "counter-clockwise" is robust's clockwise: its y axis
    // points down).
    let s = orient2d(p(tri[0]), p(tri[1]), p(tri[2])).signum();
    let mut seen = vec![false; n];
    for abc in tri.chunks_exact(3) {
        if s * orient2d(p(abc[0]), p(abc[1]), p(abc[2])) <= 0.0 {
            return false;
        }
        abc.iter().for_each(|&v| seen[v] = true);
    }
    if !seen.iter().all(|&s| s) {
        return false;
    }
    // The boundary, in the triangles' sense, turns their way or goes
    // straight at every hull vertex: it is the convex hull.
    for i in 0..h {
        let (a, b, c) = (t.hull[i], t.hull[(i + 1) % h], t.hull[(i + 2) % h]);
        if s * orient2d(p(a), p(b), p(c)) < 0.0 {
            return false;
        }
    }
    for e in 0..tri.len() {
        let o = half[e];
        let (a, b) = (tri[e], tri[next_halfedge(e)]);
        if o == EMPTY {
            edges.push([a as u32, b as u32]);
            continue;
        }
        if o < e {
            continue;
        }
        // The twin runs b → a; each triangle's third vertex must lie
        // strictly outside the other's circumcircle.
        if half[o] != e || tri[o] != b || tri[next_halfedge(o)] != a {
            return false;
        }
        let c = tri[next_halfedge(next_halfedge(e))];
        let d = tri[next_halfedge(next_halfedge(o))];
        if s * incircle(p(a), p(b), p(c), p(d)) >= 0.0 {
            return false;
        }
        edges.push([a as u32, b as u32]);
    }
    true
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

/// spade's exact triangulation: the reference the lattice bits were frozen
/// with, and the path for every draw the certificate does not accept.
fn by_spade(pos: &[[f64; 2]], edges: &mut Vec<[u32; 2]>) {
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
    edges.extend(tri.undirected_edges().map(|e| {
        let [p, q] = e.vertices();
        [p.data().id, q.data().id]
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted(mut e: Vec<[u32; 2]>) -> Vec<[u32; 2]> {
        for x in &mut e {
            x.sort_unstable();
        }
        e.sort_unstable();
        e
    }

    fn both(pos: &[[f64; 2]]) -> (bool, Vec<[u32; 2]>, Vec<[u32; 2]>) {
        let (mut e, mut p) = (Vec::new(), Vec::new());
        let fast = edges(pos, &mut e, &mut p);
        let mut s = Vec::new();
        by_spade(pos, &mut s);
        (fast, sorted(e), sorted(s))
    }

    #[test]
    fn random_points_take_the_fast_path_and_give_spades_graph() {
        use rand::{RngExt, SeedableRng, rngs::Xoshiro256PlusPlus};
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        for _ in 0..50 {
            let mut pos: Vec<[f64; 2]> = (0..=20).map(|i| [i as f64 * 0.1, 0.0]).collect();
            pos.extend((0..500).map(|_| [rng.random_range(0.0..2.0), rng.random_range(0.0..1.0)]));
            let (fast, e, s) = both(&pos);
            assert!(fast, "the certificate accepts random points");
            assert_eq!(e, s);
        }
    }

    /// The paper lattices (planar, axisymmetric, the lens) take the fast
    /// path: if the certificate failed on them, the builds would be spade's
    /// again, right but slower, and nothing else would notice.
    #[test]
    fn paper_draws_are_certified() {
        use crate::scenario::Scenario;
        let mut fam = super::super::families::Scratch::default();
        for preset in ["refraction", "couette", "lens"] {
            let sc = Scenario::preset(preset, &["lattice.kind=\"isotropic\"".into()]).unwrap();
            for index in 0..6 {
                let ps = super::super::families::points(&sc, index, &mut fam);
                let (fast, e, s) = both(&ps.pos);
                assert!(fast, "{preset} draw {index}");
                assert_eq!(e, s, "{preset} draw {index}");
            }
        }
    }

    #[test]
    fn cocircular_points_go_to_spade() {
        // A square grid: every cell's four corners lie on one circle, so
        // each cell has two Delaunay triangulations and the certificate
        // must refuse delaunator's choice.
        let pos: Vec<[f64; 2]> = (0..36).map(|i| [(i % 6) as f64, (i / 6) as f64]).collect();
        let (fast, e, s) = both(&pos);
        assert!(!fast, "co-circular points are not certified");
        assert_eq!(e, s);
    }
}
