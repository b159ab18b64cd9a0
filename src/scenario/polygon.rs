//! Plane polygons for `kind = "polygon"` layout regions: the point-in-polygon
//! rule the lattice and the raster paint with, the simplicity check of the
//! scenario's validation, and clipping to the cell for figures and areas.
//!
//! Points are (y, z) in cm. A polygon is its vertex list in order (either
//! orientation), closed implicitly: the last vertex joins the first.
//!
//! **The edge rule.** [`contains`] is the crossing-number test with a ray
//! toward +y and half-open edges (an edge spans z_a ≤ z < z_b, whichever end
//! is lower). It is deterministic, and a point exactly on the boundary counts
//! as inside iff the polygon lies on its +y side there (on a horizontal edge,
//! its +z side): left and bottom edges are inside, right and top edges
//! outside — the same convention as a layer's z_min ≤ z < z_max. Two
//! polygons that share an edge never both claim a point on it, and a plane
//! tiled by polygons gives every point to exactly one of them.

/// A point (y, z) in cm.
pub type Point = [f64; 2];

/// Whether `p` lies inside `poly` under the half-open edge rule of the
/// module documentation.
///
/// ```
/// use shearzone::scenario::polygon::contains;
///
/// let square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
/// assert!(contains(&square, [0.5, 0.5]));
/// assert!(contains(&square, [0.0, 0.5]) && !contains(&square, [1.0, 0.5])); // left in, right out
/// assert!(contains(&square, [0.5, 0.0]) && !contains(&square, [0.5, 1.0])); // bottom in, top out
/// ```
pub fn contains(poly: &[Point], p: Point) -> bool {
    let [y, z] = p;
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        // Half-open in z: the edge straddles the horizontal line through p.
        if (a[1] > z) != (b[1] > z) {
            // Count the edge iff p lies strictly on its −y side (y < y_cross),
            // written without a division and with the edge taken from its
            // lower end, so that an edge shared by two polygons gives both
            // bit-for-bit the same answer whatever their orientations.
            let (lo, hi) = if a[1] < b[1] { (a, b) } else { (b, a) };
            let t = (hi[0] - lo[0]) * (z - lo[1]) - (y - lo[0]) * (hi[1] - lo[1]);
            if t > 0.0 {
                inside = !inside;
            }
        }
    }
    inside
}

/// Twice the signed area (positive counter-clockwise in the (y, z) plane).
pub fn signed_area2(poly: &[Point]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// Sign of the orientation of (a, b, c): +1 counter-clockwise, −1
/// clockwise, 0 collinear.
fn orient(a: Point, b: Point, c: Point) -> i8 {
    let v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if v > 0.0 {
        1
    } else if v < 0.0 {
        -1
    } else {
        0
    }
}

/// c lies in the bounding box of the segment ab (for collinear points).
fn on_segment(a: Point, b: Point, c: Point) -> bool {
    c[0] >= a[0].min(b[0])
        && c[0] <= a[0].max(b[0])
        && c[1] >= a[1].min(b[1])
        && c[1] <= a[1].max(b[1])
}

/// Whether the closed segments ab and cd share a point.
fn segments_meet(a: Point, b: Point, c: Point, d: Point) -> bool {
    let (o1, o2, o3, o4) = (
        orient(a, b, c),
        orient(a, b, d),
        orient(c, d, a),
        orient(c, d, b),
    );
    if o1 != o2 && o3 != o4 {
        return true;
    }
    (o1 == 0 && on_segment(a, b, c))
        || (o2 == 0 && on_segment(a, b, d))
        || (o3 == 0 && on_segment(c, d, a))
        || (o4 == 0 && on_segment(c, d, b))
}

/// Why `poly` is not a simple polygon, or `None` when it is: fewer than
/// three vertices, a zero-length edge (a vertex repeated, or the first
/// written again at the end), two adjacent edges folding back over each
/// other, two other edges that touch or cross, or zero area. O(n²) in the
/// vertex count.
pub fn simplicity_error(poly: &[Point]) -> Option<String> {
    let n = poly.len();
    if n < 3 {
        return Some(format!("{n} vertices; a polygon needs at least 3"));
    }
    let edge = |i: usize| (poly[i], poly[(i + 1) % n]);
    for i in 0..n {
        let (a, b) = edge(i);
        if a == b {
            return Some(format!(
                "vertices {i} and {} coincide at {a:?} (do not repeat the first vertex at the end: \
                 the polygon closes itself)",
                (i + 1) % n
            ));
        }
    }
    for i in 0..n {
        // Adjacent edges share vertex i+1; they may meet only there, so
        // they must not be collinear and pointing back.
        let (a, b) = edge(i);
        let (_, c) = edge((i + 1) % n);
        if orient(a, b, c) == 0
            && (b[0] - a[0]) * (c[0] - b[0]) + (b[1] - a[1]) * (c[1] - b[1]) < 0.0
        {
            return Some(format!(
                "edges {i} and {} fold back over each other at vertex {}",
                (i + 1) % n,
                (i + 1) % n
            ));
        }
        for j in i + 2..n {
            if i == 0 && j == n - 1 {
                continue; // adjacent through vertex 0
            }
            let (c, d) = edge(j);
            if segments_meet(a, b, c, d) {
                return Some(format!(
                    "edges {i} ({:?} to {:?}) and {j} ({:?} to {:?}) touch or cross",
                    a, b, c, d
                ));
            }
        }
    }
    if signed_area2(poly) == 0.0 {
        return Some("zero area".into());
    }
    None
}

/// The polygon clipped to the rectangle [y0, y1] × [z0, z1]
/// (Sutherland–Hodgman; exact for a convex window, so its area is the area of
/// the polygon inside the rectangle).
pub fn clip_to_rect(poly: &[Point], y0: f64, y1: f64, z0: f64, z1: f64) -> Vec<Point> {
    let mut out: Vec<Point> = poly.to_vec();
    // Each window side as (axis, bound, keep the side where coordinate ≥ bound?).
    for (axis, bound, keep_above) in [(0, y0, true), (0, y1, false), (1, z0, true), (1, z1, false)]
    {
        let inside = |p: &Point| {
            if keep_above {
                p[axis] >= bound
            } else {
                p[axis] <= bound
            }
        };
        let input = std::mem::take(&mut out);
        let n = input.len();
        for i in 0..n {
            let (cur, next) = (input[i], input[(i + 1) % n]);
            let (ci, ni) = (inside(&cur), inside(&next));
            if ci {
                out.push(cur);
            }
            if ci != ni {
                let t = (bound - cur[axis]) / (next[axis] - cur[axis]);
                let mut p = [
                    cur[0] + t * (next[0] - cur[0]),
                    cur[1] + t * (next[1] - cur[1]),
                ];
                p[axis] = bound;
                out.push(p);
            }
        }
        if out.is_empty() {
            break;
        }
    }
    out
}

/// The part of segment ab inside the rectangle [y0, y1] × [z0, z1]
/// (Liang–Barsky), or `None` when less than 1e-12 of it is.
pub fn clip_segment(a: Point, b: Point, y0: f64, y1: f64, z0: f64, z1: f64) -> Option<[Point; 2]> {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (axis, lo, hi) in [(0, y0, y1), (1, z0, z1)] {
        if d[axis] == 0.0 {
            if a[axis] < lo || a[axis] > hi {
                return None;
            }
        } else {
            let (u, v) = ((lo - a[axis]) / d[axis], (hi - a[axis]) / d[axis]);
            t0 = t0.max(u.min(v));
            t1 = t1.min(u.max(v));
        }
    }
    let at = |t: f64| [a[0] + t * d[0], a[1] + t * d[1]];
    (t1 - t0 > 1e-12).then(|| [at(t0), at(t1)])
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: [Point; 4] = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];

    #[test]
    fn interior_exterior_and_the_half_open_edges() {
        for (p, want) in [
            ([0.5, 0.5], true),
            ([1.5, 0.5], false),
            ([-0.5, 0.5], false),
            ([0.5, 1.5], false),
            ([0.0, 0.5], true),  // left edge
            ([1.0, 0.5], false), // right edge
            ([0.5, 0.0], true),  // bottom edge
            ([0.5, 1.0], false), // top edge
            ([0.0, 0.0], true),  // lower-left corner
            ([1.0, 1.0], false), // upper-right corner
        ] {
            assert_eq!(contains(&SQUARE, p), want, "{p:?}");
            // Orientation never matters.
            let mut rev = SQUARE;
            rev.reverse();
            assert_eq!(contains(&rev, p), want, "reversed {p:?}");
        }
    }

    #[test]
    fn polygons_sharing_an_edge_split_its_points() {
        // Two triangles sharing the slanted diagonal, and a square beside
        // the first sharing a vertical edge: every probe on a shared edge or
        // vertex belongs to exactly one of the tiles covering the square [0,2]x[0,1].
        let tiles: [&[Point]; 3] = [
            &[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
            &[[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            &[[1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0]],
        ];
        // (The union's top edge z = 1 is outside every tile, so t > 0.)
        for k in 1..=40 {
            let t = f64::from(k) / 40.0;
            for p in [
                [t, 1.0 - t],
                [1.0, t * 0.999],
                [0.5 + t, 0.25],
                [t * 1.999, 0.0],
            ] {
                let n = tiles.iter().filter(|poly| contains(poly, p)).count();
                assert_eq!(n, 1, "{p:?} claimed by {n} tiles");
            }
        }
    }

    #[test]
    fn a_concave_polygon() {
        // A U shape: the notch is outside.
        let u = [
            [0.0, 0.0],
            [3.0, 0.0],
            [3.0, 3.0],
            [2.0, 3.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 3.0],
            [0.0, 3.0],
        ];
        assert!(simplicity_error(&u).is_none());
        assert!(contains(&u, [0.5, 2.0]) && contains(&u, [2.5, 2.0]) && contains(&u, [1.5, 0.5]));
        assert!(!contains(&u, [1.5, 2.0]));
        assert_eq!(signed_area2(&u), 2.0 * 7.0);
    }

    #[test]
    fn bad_polygons_are_named() {
        let cases: [(&[Point], &str); 7] = [
            (&[[0.0, 0.0], [1.0, 0.0]], "at least 3"),
            (
                &[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]],
                "coincide",
            ),
            (
                &[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]],
                "touch or cross",
            ),
            (
                &[[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
                "fold back",
            ),
            (&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]], "fold back"),
            // A figure eight pinched at one vertex written twice.
            (
                &[
                    [0.0, 0.0],
                    [2.0, 0.0],
                    [1.0, 1.0],
                    [2.0, 2.0],
                    [0.0, 2.0],
                    [1.0, 1.0],
                ],
                "touch or cross",
            ),
            // A vertex lying on a non-adjacent edge.
            (
                &[
                    [0.0, 0.0],
                    [2.0, 0.0],
                    [2.0, 2.0],
                    [1.0, 2.0],
                    [1.0, 0.0],
                    [0.0, 1.0],
                ],
                "touch or cross",
            ),
        ];
        for (poly, want) in cases {
            let e = simplicity_error(poly).unwrap_or_default();
            assert!(e.contains(want), "{poly:?}: {e:?}");
        }
        // Moving the pinch apart by 1e-4 makes it simple.
        let apart = [
            [0.0, 0.0],
            [2.0, 0.0],
            [1.0, 1.0],
            [2.0, 2.0],
            [0.0, 2.0],
            [0.9999, 1.0],
        ];
        assert!(simplicity_error(&apart).is_none());
    }

    #[test]
    fn clipping_keeps_the_area_inside_the_window() {
        // A diamond of area 2 centred on the corner of the window keeps a quarter.
        let diamond = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];
        let c = clip_to_rect(&diamond, 0.0, 5.0, 0.0, 5.0);
        assert!((signed_area2(&c).abs() / 2.0 - 0.5).abs() < 1e-15, "{c:?}");
        assert!(clip_to_rect(&diamond, 3.0, 4.0, 3.0, 4.0).is_empty());
        let s = clip_segment([-1.0, 0.5], [2.0, 0.5], 0.0, 1.0, 0.0, 1.0).unwrap();
        assert_eq!(s, [[0.0, 0.5], [1.0, 0.5]]);
        assert!(clip_segment([-1.0, 2.0], [2.0, 2.0], 0.0, 1.0, 0.0, 1.0).is_none());
    }
}
