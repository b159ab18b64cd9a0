//! The noise-free zone when the two materials of a half-plane cell have
//! different bulk densities (docs/model.md §4.11).
//!
//! With hydrostatic pressure p(y, z) is the overburden ∫_z^H ρ dz' of the
//! column above the point. Above the interface (material "above", B) every
//! column is all B: p = ρ_B u. Below it (A), where the upper material
//! overhangs (y > y_t), p = ρ_A u − (ρ_A − ρ_B)(y − y_t) tan φ: *linear* in
//! (y, z), with gradient ∇p = (−k, −ρ_A), k = (ρ_A − ρ_B) tan φ; left of
//! y = y_t the column is all A and p = ρ_A u. p is continuous everywhere
//! (the interface is not a vertical line), so Snell's law keeps its form,
//! and the B segment of a refracted zone is still vertical (α = φ).
//!
//! In a region of linear pressure the optimal path is an inverted catenary
//! whose axis is −∇p instead of the vertical: in the rotated frame
//! s = p / |∇p| (a depth below the line p = 0, which passes through T) and
//! t along the level lines, the problem is the one of §4.3 with depth s.
//! This module builds the candidates of [`super::solve`] (vertical, refracted,
//! deflected with a ride along the interface) with these rotated arcs and
//! returns the cheapest. It refuses, with [`DensityError::Unsupported`] and
//! the reason, the layouts it does not solve exactly (see
//! [`solve_with_densities`]).

use super::{
    CATENARY_POINTS, Candidate, ContinuumCell, ContinuumError, ContinuumSolution, Crossing,
    GEOM_EPS, Line, Setup, arc_valid, bracket_roots, catenary_f, catenary_offset, solve, validate,
};
use std::fmt;

/// Bulk densities of the two materials of a [`ContinuumCell`] (relative
/// units; only their ratio changes a path).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Densities {
    /// Density of the material with g < 0 (the whole cell without an
    /// interface).
    pub below: f64,
    /// Density of the material with g > 0.
    pub above: f64,
}

impl Default for Densities {
    fn default() -> Self {
        Self {
            below: 1.0,
            above: 1.0,
        }
    }
}

/// Why [`solve_with_densities`] gave no solution.
#[derive(Debug, Clone, PartialEq)]
pub enum DensityError {
    /// The cell itself has no solution (as for [`solve`]).
    Continuum(ContinuumError),
    /// The densities make the problem one this solver does not solve
    /// exactly; the text says why.
    Unsupported(String),
}

impl fmt::Display for DensityError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Continuum(e) => e.fmt(f),
            Self::Unsupported(why) => write!(f, "{why}"),
        }
    }
}

impl std::error::Error for DensityError {}

impl From<ContinuumError> for DensityError {
    fn from(e: ContinuumError) -> Self {
        Self::Continuum(e)
    }
}

/// The noise-free zone of `cell` with bulk densities `rho`.
///
/// * Uniform pressure ignores densities: exactly [`solve`].
/// * Equal densities ρ (or no interface): [`solve`] with the cost times ρ
///   (the path is unchanged; for ρ = 1 the result is [`solve`]'s, bit for bit).
/// * A vertical interface (φ = 90°): no column crosses it, p = ρ u on each
///   side, and the problem is [`solve`]'s with μρ in place of μ.
/// * Split above the interface: every candidate lies in the split's material
///   or on the interface, where the column is the split's material, so the
///   result is [`solve`]'s with the cost times ρ_above, when the wedge below
///   is at least as dense (a denser wedge only raises the cost of paths
///   through it). A lighter wedge is refused.
/// * Split below, at or right of the point T where the interface meets the
///   surface: the rotated-catenary candidates of the module documentation.
///   Refused: a split left of T (the arc would cross the kink of p on the
///   vertical through T) and a ride along the interface where p falls away from it into the split's
///   material (ρ_above sin²φ > ρ_below: riding is then no extremal).
pub fn solve_with_densities(
    cell: &ContinuumCell,
    rho: Densities,
) -> Result<ContinuumSolution, DensityError> {
    validate(cell)?;
    for (ok, what) in [
        (
            rho.below.is_finite() && rho.below > 0.0,
            "density below must be > 0",
        ),
        (
            rho.above.is_finite() && rho.above > 0.0,
            "density above must be > 0",
        ),
    ] {
        if !ok {
            return Err(ContinuumError::InvalidInput(what).into());
        }
    }
    let scaled = |factor: f64| -> Result<ContinuumSolution, DensityError> {
        let mut s = solve(cell)?;
        s.cost *= factor;
        Ok(s)
    };
    if !cell.hydrostatic {
        return scaled(1.0);
    }
    let Some(iface) = cell.interface else {
        return scaled(rho.below);
    };
    if rho.below == rho.above {
        return scaled(rho.below);
    }
    let h = cell.height;
    let line = Line::new(iface, h);
    if line.cos <= 1e-12 {
        let weighted = ContinuumCell {
            mu_below: cell.mu_below * rho.below,
            mu_above: cell.mu_above * rho.above,
            ..*cell
        };
        return Ok(solve(&weighted)?);
    }
    let eps = GEOM_EPS * h;
    let g_split = line.g(cell.split_y, 0.0);
    if g_split.abs() <= eps {
        return Err(DensityError::Unsupported(
            "the split lies on the interface; with different densities the noise-free \
             solver needs it strictly on one side"
                .into(),
        ));
    }
    if g_split > 0.0 {
        if rho.below >= rho.above {
            return scaled(rho.above);
        }
        return Err(DensityError::Unsupported(format!(
            "the split lies above the interface and the wedge below it is lighter \
             (density {} < {}): paths through the lighter wedge are not among the \
             noise-free solver's candidates",
            rho.below, rho.above
        )));
    }
    if cell.split_y < line.yt - eps {
        return Err(DensityError::Unsupported(format!(
            "the split (y = {} cm) lies left of where the interface meets the surface \
             (y = {} cm): with different densities the pressure below the interface has \
             a kink on the vertical through that point, which the noise-free solver does \
             not cross",
            cell.split_y, line.yt
        )));
    }
    split_below(cell, rho, line)
}

/// The overhung part of the split's material: p linear, in rotated
/// coordinates (s, t) with p = G s (also used by the Snell fit).
pub(crate) struct Overhung {
    /// |∇p|.
    g: f64,
    /// −∇p / G: the direction of decreasing pressure (the arcs' axis).
    pub(crate) e: [f64; 2],
    /// e rotated by −90°: along the level lines, toward +y.
    pub(crate) e_perp: [f64; 2],
    /// Tilt of `e` from the vertical toward +y (rad).
    psi: f64,
    /// T = (y_t, H), where p = 0.
    t0: [f64; 2],
}

impl Overhung {
    /// The frame of a split below an interface of inclination `phi_deg`
    /// meeting the surface at `yt`, densities `rho_a` below and `rho_b`
    /// above, height `h`.
    pub(crate) fn of_interface(rho_a: f64, rho_b: f64, phi_deg: f64, yt: f64, h: f64) -> Self {
        let line = Line::new(
            super::Interface {
                phi_deg,
                surface_y: yt,
            },
            h,
        );
        Self::new(rho_a, rho_b, &line, h)
    }

    fn new(rho_a: f64, rho_b: f64, line: &Line, h: f64) -> Self {
        let k = (rho_a - rho_b) * line.sin / line.cos;
        let g = k.hypot(rho_a);
        Self {
            g,
            e: [k / g, rho_a / g],
            e_perp: [rho_a / g, -k / g],
            psi: k.atan2(rho_a),
            t0: [line.yt, h],
        }
    }

    /// (s, t) of a point.
    pub(crate) fn st(&self, x: [f64; 2]) -> (f64, f64) {
        let d = [x[0] - self.t0[0], x[1] - self.t0[1]];
        (
            -(self.e[0] * d[0] + self.e[1] * d[1]),
            self.e_perp[0] * d[0] + self.e_perp[1] * d[1],
        )
    }

    /// The point with rotated coordinates (s, t).
    pub(crate) fn point(&self, s: f64, t: f64) -> [f64; 2] {
        [
            self.t0[0] + t * self.e_perp[0] - s * self.e[0],
            self.t0[1] + t * self.e_perp[1] - s * self.e[1],
        ]
    }
}

/// How a rotated catenary arc runs between the split and its end point X,
/// in the depth s = p/G: toward lower pressure all the way (`Falling`), away
/// from its apex all the way (`Rising`, S between the apex and X), or down
/// to the apex and up again (`Through`).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Branch {
    Falling,
    Rising,
    Through,
}

/// A rotated catenary arc from the split S to the interface point X at
/// depth `u`, arriving with tilt `theta_c` from the vertical (toward +y
/// when positive), on `branch`.
#[derive(Debug, Clone, Copy)]
struct Arc {
    /// Apex depth (in s): s sin θ' = a along the arc.
    a: f64,
    /// +1 when t grows along the arc.
    sigma: f64,
    s_s: f64,
    s_x: f64,
    branch: Branch,
}

impl Arc {
    fn new(
        ov: &Overhung,
        line: &Line,
        sp: [f64; 2],
        theta_c: f64,
        u: f64,
        branch: Branch,
    ) -> Option<Self> {
        // Tilt from the arc's axis e at X; |θ'| < 90° means s falls there.
        let th = theta_c - ov.psi;
        let falling = th.abs() < std::f64::consts::FRAC_PI_2;
        if falling != (branch == Branch::Falling) {
            return None;
        }
        let x = [line.yt + u * line.cos / line.sin, ov.t0[1] - u];
        let (s_s, s_x) = (ov.st(sp).0, ov.st(x).0);
        let a = s_x * th.sin().abs();
        let ok = s_x > 0.0
            && match branch {
                Branch::Falling => s_x <= s_s,
                Branch::Rising => a <= s_s && s_s <= s_x,
                Branch::Through => a <= s_s,
            };
        ok.then_some(Self {
            a,
            sigma: if th.sin() < 0.0 { -1.0 } else { 1.0 },
            s_s,
            s_x,
            branch,
        })
    }

    /// |t(X) − t(S)|.
    fn offset(&self) -> f64 {
        let a = self.a;
        match self.branch {
            Branch::Falling => catenary_offset(a, self.s_s, self.s_x),
            Branch::Rising => catenary_offset(a, self.s_x, self.s_s),
            Branch::Through => catenary_offset(a, self.s_s, a) + catenary_offset(a, self.s_x, a),
        }
    }

    /// ∫ s dl along the arc (the cost is μ G times it).
    fn weight(&self) -> f64 {
        let f = |s: f64| catenary_f(self.a, s);
        match self.branch {
            Branch::Falling => f(self.s_s) - f(self.s_x),
            Branch::Rising => f(self.s_x) - f(self.s_s),
            Branch::Through => f(self.s_s) + f(self.s_x),
        }
    }

    /// The arc as a polyline from S to X.
    fn points(&self, ov: &Overhung, t_s: f64) -> Vec<[f64; 2]> {
        let a = self.a;
        let n = CATENARY_POINTS;
        let lerp = |s0: f64, s1: f64, j: usize, m: usize| {
            if j + 1 == m {
                s1
            } else {
                s0 + (s1 - s0) * j as f64 / (m - 1) as f64
            }
        };
        let at = |s: f64, off: f64| ov.point(s, t_s + self.sigma * off);
        match self.branch {
            Branch::Falling => (0..n)
                .map(|j| {
                    let s = lerp(self.s_s, self.s_x, j, n);
                    at(s, catenary_offset(a, self.s_s, s))
                })
                .collect(),
            Branch::Rising => (0..n)
                .map(|j| {
                    let s = lerp(self.s_s, self.s_x, j, n);
                    at(s, catenary_offset(a, s, self.s_s))
                })
                .collect(),
            Branch::Through => {
                let down = catenary_offset(a, self.s_s, a);
                let mut pts: Vec<[f64; 2]> = (0..n)
                    .map(|j| {
                        let s = lerp(self.s_s, a, j, n);
                        at(s, catenary_offset(a, self.s_s, s))
                    })
                    .collect();
                pts.extend((1..n).map(|j| {
                    let s = lerp(a, self.s_x, j, n);
                    at(s, down + catenary_offset(a, s, a))
                }));
                pts
            }
        }
    }
}

/// The split below the interface, at or right of T (checked by the caller).
fn split_below(
    cell: &ContinuumCell,
    rho: Densities,
    line: Line,
) -> Result<ContinuumSolution, DensityError> {
    let (h, ys) = (cell.height, cell.split_y);
    let (rho_a, rho_b) = (rho.below, rho.above);
    let st = Setup {
        w: cell.width,
        h,
        ys,
        grav: true,
        mu_a: cell.mu_below,
        mu_b: cell.mu_above,
        line,
        side_a: -1.0,
    };
    let ov = Overhung::new(rho_a, rho_b, &line, h);
    let sp = [ys, 0.0];
    let (_, t_s) = ov.st(sp);
    let tol = 1e3 * GEOM_EPS * h.max(1.0);
    let mut cands = Vec::new();
    // Every arc arriving at the interface with tilt theta_c, on every
    // branch, that stays in the cell, in A and in its overhung part (y ≥
    // y_t). An arc that enters y < y_t from the right never comes back: there
    // p = ρ_A u, the first integral μ ρ_A u sin θ is conserved with the sign
    // of the arc's horizontal motion, so y stays monotone and the arc can
    // reach neither the interface (which lies at y ≥ y_t) nor, with
    // sin θ ≠ 0, the free surface (§4.1). Such arcs are no candidates.
    let arcs = |theta_c: f64| {
        let mut out = Vec::new();
        for branch in [Branch::Falling, Branch::Rising, Branch::Through] {
            let f = |u: f64| match Arc::new(&ov, &line, sp, theta_c, u, branch) {
                Some(arc) => {
                    let x = [line.yt + u * line.cos / line.sin, h - u];
                    t_s + arc.sigma * arc.offset() - ov.st(x).1
                }
                None => f64::NAN,
            };
            for u in bracket_roots(h, f) {
                let Some(arc) = Arc::new(&ov, &line, sp, theta_c, u, branch) else {
                    continue;
                };
                let mut path = arc.points(&ov, t_s);
                // The rotation round-trips S only to rounding.
                path[0] = sp;
                if !arc_valid(&st, &path)
                    || path.iter().any(|p| p[0] < line.yt - tol || p[1] < -tol)
                {
                    continue;
                }
                let Some(&c) = path.last() else { continue };
                if !st.strictly_inside_height(c[1]) {
                    continue;
                }
                out.push((path, u, arc.weight()));
            }
        }
        out
    };
    if line.g(ys, h) <= GEOM_EPS * h {
        // The vertical from S stays in A, in a column of A only.
        cands.push(Candidate {
            path: vec![[ys, 0.0], [ys, h]],
            cost: st.mu_a * rho_a * 0.5 * h * h,
            crossing: Crossing::None,
            crossing_pt: None,
            alpha: None,
            beta: None,
        });
    } else if st.mu_a <= st.mu_b && line.sin > 0.0 {
        // Deflected: an arc tangent to the interface, then the ride along it
        // at p = ρ_B u. The ride is an extremal only where p grows into A
        // away from the interface: ρ_B sin²φ ≤ ρ_A (docs/model.md §4.11).
        if rho_b * line.sin * line.sin > rho_a {
            return Err(DensityError::Unsupported(format!(
                "riding along the interface is not an extremal here: the material above \
                 is so much denser (density {rho_b} against {rho_a}, ρ_above sin²φ > \
                 ρ_below) that the pressure falls away from the interface into the split's \
                 material"
            )));
        }
        let t = [line.yt, h];
        if st.inside_walls(t[0]) {
            for (mut path, u, weight) in arcs(line.phi - std::f64::consts::FRAC_PI_2) {
                path.push(t);
                cands.push(Candidate {
                    path,
                    cost: st.mu_a * ov.g * weight + st.mu_a * rho_b * 0.5 * u * u / line.sin,
                    crossing: Crossing::Deflected,
                    crossing_pt: None,
                    alpha: None,
                    beta: None,
                });
            }
        }
    }
    // Refracted: Snell at the interface (p continuous), vertical in B.
    let sin_beta = line.sin * st.mu_b / st.mu_a;
    if sin_beta <= 1.0 {
        let beta = sin_beta.asin();
        for (mut path, u, weight) in arcs(line.phi - beta) {
            let c = *path.last().expect("an arc has points");
            path.push([c[0], h]);
            cands.push(Candidate {
                path,
                cost: st.mu_a * ov.g * weight + st.mu_b * rho_b * 0.5 * u * u,
                crossing: Crossing::Refracted,
                crossing_pt: Some(c),
                alpha: Some(line.phi.to_degrees()),
                beta: Some(beta.to_degrees()),
            });
        }
    }
    let best = cands
        .into_iter()
        .filter(|c| {
            c.cost.is_finite() && c.path.iter().all(|p| p[0].is_finite() && p[1].is_finite())
        })
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .ok_or(ContinuumError::NoValidPath)?;
    Ok(ContinuumSolution {
        top_cm: best.path.last().map_or(ys, |p| p[0]),
        alpha_deg: best.alpha,
        beta_deg: best.beta,
        crossing_cm: best.crossing_pt,
        cost: best.cost,
        crossing: best.crossing,
        path: best.path,
    })
}

/// The overburden p(y, z) = ∫_z^H ρ dz' (hydrostatic; 1 for uniform
/// pressure) of a half-plane cell with densities `rho`: ρ_above (H − z) above
/// the interface, ρ_below (H − z) below it where the column holds no other
/// material (y ≤ y_t), and ρ_below (z_I − z) + ρ_above (H − z_I) where the
/// upper material overhangs (z_I(y) the interface height).
pub fn pressure_with_densities(cell: &ContinuumCell, rho: Densities, y: f64, z: f64) -> f64 {
    if !cell.hydrostatic {
        return 1.0;
    }
    let h = cell.height;
    let Some(iface) = cell.interface else {
        return rho.below * (h - z);
    };
    let line = Line::new(iface, h);
    if line.g(y, z) > 0.0 {
        return rho.above * (h - z);
    }
    if line.cos <= 1e-12 || y <= line.yt {
        return rho.below * (h - z);
    }
    let z_i = h - (y - line.yt) * line.sin / line.cos;
    rho.below * (z_i - z) + rho.above * (h - z_i)
}

/// ∫ μ p dl along the straight segment `p` → `q` with densities `rho`: the
/// segment is cut where it crosses the interface and the vertical through
/// T (where p has a kink), and each piece uses its midpoint friction and
/// pressure, exact as p is linear on each piece. On the interface the
/// friction is the smaller one, as in [`super::segment_cost`].
pub fn segment_cost_with_densities(
    cell: &ContinuumCell,
    rho: Densities,
    p: [f64; 2],
    q: [f64; 2],
) -> f64 {
    let mut cuts = vec![0.0, 1.0];
    if let Some(i) = cell.interface {
        let line = Line::new(i, cell.height);
        let (gp, gq) = (line.g(p[0], p[1]), line.g(q[0], q[1]));
        if gp * gq < 0.0 {
            cuts.push(gp / (gp - gq));
        }
        let (dp, dq) = (p[0] - line.yt, q[0] - line.yt);
        if dp * dq < 0.0 {
            cuts.push(dp / (dp - dq));
        }
    }
    cuts.sort_by(f64::total_cmp);
    let len = (q[0] - p[0]).hypot(q[1] - p[1]);
    cuts.windows(2)
        .map(|win| {
            let tm = 0.5 * (win[0] + win[1]);
            let (ym, zm) = (p[0] + tm * (q[0] - p[0]), p[1] + tm * (q[1] - p[1]));
            super::mu_at(cell, ym, zm)
                * pressure_with_densities(cell, rho, ym, zm)
                * len
                * (win[1] - win[0])
        })
        .sum()
}

/// ∫ μ p dl along a polyline with densities `rho`, by
/// [`segment_cost_with_densities`].
pub fn path_cost_with_densities(cell: &ContinuumCell, rho: Densities, path: &[[f64; 2]]) -> f64 {
    path.windows(2)
        .map(|w| segment_cost_with_densities(cell, rho, w[0], w[1]))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::super::Interface;
    use super::*;

    fn mu(repose_deg: f64) -> f64 {
        repose_deg.to_radians().tan()
    }

    fn cell(phi: f64, yt: f64, mu_below: f64, mu_above: f64) -> ContinuumCell {
        ContinuumCell {
            width: 4.2,
            height: 4.5,
            split_y: 0.0,
            hydrostatic: true,
            mu_below,
            mu_above,
            interface: Some(Interface {
                phi_deg: phi,
                surface_y: yt,
            }),
        }
    }

    /// The paper's refraction cell: corundum below, glass above.
    fn refraction() -> ContinuumCell {
        cell(74.0, 0.0, mu(33.2), mu(21.9))
    }

    fn rho(below: f64, above: f64) -> Densities {
        Densities { below, above }
    }

    fn solved(c: &ContinuumCell, r: Densities) -> ContinuumSolution {
        let s = solve_with_densities(c, r).expect("solvable");
        let q = path_cost_with_densities(c, r, &s.path);
        assert!(
            ((q - s.cost) / s.cost).abs() < 1e-5,
            "cost {} vs quadrature {q} along the path",
            s.cost
        );
        assert_eq!(s.path[0], [c.split_y, 0.0]);
        assert_eq!(s.path.last().map(|p| p[1]), Some(c.height));
        s
    }

    /// (a) The rotated-catenary code with equal densities ρ is the
    /// solver of §4.3/§4.4 with the cost times ρ, to rounding.
    #[test]
    fn equal_densities_reproduce_the_density_free_solution() {
        let cases = [
            refraction(),
            cell(50.0, 0.0, 1.63, 1.0),
            cell(60.0, 0.3, 1.63, 1.0),
            cell(85.0, 0.0, 1.63, 1.0),
            cell(59.0, -1.15, mu(21.9), mu(33.2)),
            cell(45.0, -1.13, 1.0, 1.63),
            cell(30.0, -1.15, 1.0, 1.63),
        ];
        for c in cases {
            let line = Line::new(c.interface.unwrap(), c.height);
            let old = solve(&c).unwrap();
            for r in [1.0, 1.6, 0.37] {
                let new = split_below(&c, rho(r, r), line).unwrap();
                assert_eq!(new.crossing, old.crossing, "{c:?}");
                assert!(
                    (new.cost / (r * old.cost) - 1.0).abs() < 1e-12,
                    "{c:?} ρ = {r}"
                );
                assert!((new.top_cm - old.top_cm).abs() < 1e-12, "{c:?} ρ = {r}");
                if let (Some(a), Some(b)) = (new.crossing_cm, old.crossing_cm) {
                    assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
                }
                assert_eq!(new.beta_deg, old.beta_deg);
                // Through the public entry point, the old solver itself.
                let public = solve_with_densities(&c, rho(r, r)).unwrap();
                assert_eq!(public.path, old.path);
                assert_eq!(public.cost, r * old.cost);
            }
        }
    }

    /// The ray of the linear-pressure field leaving S at tilt `theta0`
    /// (from the vertical, toward +y), integrated directly from the
    /// Euler–Lagrange equation d(p t̂)/dl = ∇p (no catenary formula): with
    /// ∇p constant, p t̂ = q0 + ∇p l exactly and x = ∫ q/|q| dl (midpoint
    /// rule, step 1e-4 cm). Stops at the interface: Some((cost ∫ μ_A p dl,
    /// crossing point, arrival tilt)), or None if it leaves the overhung
    /// part or the cell first.
    fn ray(c: &ContinuumCell, r: Densities, theta0: f64) -> Option<(f64, [f64; 2], f64)> {
        let line = Line::new(c.interface.unwrap(), c.height);
        let k = (r.below - r.above) * line.sin / line.cos;
        let grad = [-k, -r.below];
        let p0 = pressure_with_densities(c, r, c.split_y, 0.0);
        let q0 = [p0 * theta0.sin(), p0 * theta0.cos()];
        let q = |l: f64| [q0[0] + grad[0] * l, q0[1] + grad[1] * l];
        let dl = 1e-4;
        let (mut x, mut cost, mut l) = ([c.split_y, 0.0], 0.0, 0.0);
        for _ in 0..200_000 {
            let qm = q(l + 0.5 * dl);
            let n = qm[0].hypot(qm[1]);
            let next = [x[0] + dl * qm[0] / n, x[1] + dl * qm[1] / n];
            let (g0, g1) = (line.g(x[0], x[1]), line.g(next[0], next[1]));
            if g1 >= 0.0 {
                let f = g0 / (g0 - g1);
                let hit = [x[0] + f * (next[0] - x[0]), x[1] + f * (next[1] - x[1])];
                cost += c.mu_below * n * f * dl;
                let qa = q(l + f * dl);
                return Some((cost, hit, qa[0].atan2(qa[1])));
            }
            if next[0] < line.yt - 1e-9 || next[1] < 0.0 || next[0].abs() > 0.5 * c.width {
                return None;
            }
            cost += c.mu_below * n * dl;
            x = next;
            l += dl;
        }
        None
    }

    /// (b) Direct minimisation over the one-parameter family of extremals
    /// leaving S (rays of any take-off tilt, no Snell law imposed): total
    /// cost = ray to the interface + vertical through the upper material at
    /// p = ρ_above u. Scan of 600 take-off angles, then golden section.
    /// Returns (cost, exit y, arrival tilt).
    fn direct_min(c: &ContinuumCell, r: Densities) -> (f64, f64, f64) {
        let total = |t0: f64| match ray(c, r, t0) {
            Some((e, x, tilt)) => {
                let u = c.height - x[1];
                (e + c.mu_above * r.above * 0.5 * u * u, x[0], tilt)
            }
            None => (f64::INFINITY, f64::NAN, f64::NAN),
        };
        let (lo, hi) = (-1.5, 1.5);
        let n = 600;
        let step = (hi - lo) / n as f64;
        let (mut best, mut bt) = (f64::INFINITY, 0.0);
        for i in 0..=n {
            let t0 = lo + step * i as f64;
            let e = total(t0).0;
            if e < best {
                best = e;
                bt = t0;
            }
        }
        let (mut a, mut b) = (bt - step, bt + step);
        let g = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..60 {
            let (x1, x2) = (b - g * (b - a), a + g * (b - a));
            if total(x1).0 < total(x2).0 {
                b = x2;
            } else {
                a = x1;
            }
        }
        total(0.5 * (a + b))
    }

    /// (b) and the Snell check: for ρ_below ≠ ρ_above in both stacking
    /// orders the analytic refracted zone is the minimum of the direct
    /// search, and its arrival tilt obeys μ_A sin β = μ_B sin α with α = φ.
    #[test]
    fn rotated_catenary_agrees_with_direct_minimisation() {
        for (c, r) in [
            (refraction(), rho(1.6, 1.0)),
            (refraction(), rho(1.0, 1.1)),
            (refraction(), rho(2.5, 1.0)),
            (cell(60.0, 0.0, 1.63, 1.0), rho(1.0, 1.05)),
            (cell(60.0, 0.0, 1.63, 1.0), rho(1.6, 1.0)),
            (cell(70.0, -0.2, 1.63, 1.0), rho(1.3, 1.0)),
        ] {
            let s = solved(&c, r);
            assert_eq!(s.crossing, Crossing::Refracted, "{c:?} {r:?}");
            let (e, y, tilt) = direct_min(&c, r);
            eprintln!(
                "φ = {} ρ = {r:?}: solver top {:.6} cost {:.8}; direct top {y:.6} cost {e:.8}",
                c.interface.unwrap().phi_deg,
                s.top_cm,
                s.cost
            );
            assert!((e / s.cost - 1.0).abs() < 1e-7, "cost {e} vs {}", s.cost);
            assert!((y - s.top_cm).abs() < 2e-4, "top {y} vs {}", s.top_cm);
            // Snell at the crossing: the direct optimum's arrival angle to
            // the normal, and the solver's reported β.
            let phi = c.interface.unwrap().phi_deg.to_radians();
            let beta = phi - tilt;
            let snell = c.mu_below * beta.sin() / (c.mu_above * phi.sin());
            assert!(
                (snell - 1.0).abs() < 1e-3,
                "μ_A sin β / μ_B sin α = {snell}"
            );
            let b = s.beta_deg.unwrap().to_radians();
            assert!((c.mu_below * b.sin() - c.mu_above * phi.sin()).abs() < 1e-12);
            // The solver's own polyline arrives with that angle too, to
            // the turn of the arc over its last segment (a chord of 1/256
            // of the arc's depth range).
            let n = s.path.len();
            let (p, q) = (s.path[n - 3], s.path[n - 2]);
            let tilt_path = (q[0] - p[0]).atan2(q[1] - p[1]);
            assert!(
                (phi - tilt_path - b).abs() < 5e-3,
                "{tilt_path} vs {}",
                phi - b
            );
        }
    }

    /// A lighter lower material or a denser upper one drives the zone back
    /// toward the vertical above the split; a denser lower one pushes it
    /// out under the overhang (docs/model.md §4.11: in the split's material
    /// ∂p/∂y = −(ρ_below − ρ_above) tan φ).
    #[test]
    fn a_density_contrast_moves_the_zone_the_predicted_way() {
        let c = refraction();
        let top = |r: Densities| solved(&c, r).top_cm;
        let equal = top(rho(1.0, 1.0));
        let mut last = equal;
        for rb in [1.2, 1.6, 2.5] {
            let t = top(rho(rb, 1.0));
            assert!(t > last + 0.01, "denser corundum {rb}: {t} vs {last}");
            last = t;
        }
        let mut last = equal;
        for ra in [1.05, 1.1, 1.15] {
            let t = top(rho(1.0, ra));
            assert!(t < last - 0.01, "denser glass {ra}: {t} vs {last}");
            last = t;
        }
        // Denser still, the vertical above the split wins outright.
        let s = solved(&c, rho(1.0, 1.6));
        assert_eq!(s.crossing, Crossing::None);
        assert_eq!(s.top_cm, 0.0);
        assert!(direct_min(&c, rho(1.0, 1.6)).0 > s.cost);
    }

    /// (c) A noise-free fine-grid Dijkstra (every grid path is admissible,
    /// so it can only cost more, by at most the stencil's 0.49 % length
    /// error, docs/model.md §4.7) finds the same zone, for both stacking
    /// orders and for the vertical that wins at a strong contrast.
    #[test]
    fn fine_grid_dijkstra_agrees_with_densities() {
        for r in [rho(1.6, 1.0), rho(1.0, 1.1), rho(1.0, 1.6)] {
            let c = refraction();
            let s = solved(&c, r);
            let (cost, top) = crate::exact::continuum::grid_dijkstra(&c, 0.05, 5, |p, q| {
                segment_cost_with_densities(&c, r, p, q)
            });
            let excess = cost / s.cost - 1.0;
            eprintln!(
                "ρ = {r:?}: continuum top {:.4} cost {:.5}; dijkstra top {top:.3} cost {cost:.5} (+{:.3} %)",
                s.top_cm,
                s.cost,
                100.0 * excess
            );
            assert!(excess > -1e-9, "grid path cheaper than the optimum");
            assert!(excess < 6e-3, "excess {excess}");
            assert!((top - s.top_cm).abs() < 0.06, "top {top} vs {}", s.top_cm);
        }
    }

    #[test]
    fn overburden_of_an_inclined_interface_by_hand() {
        let c = refraction();
        let r = rho(1.6, 1.0);
        // Above the interface: glass only.
        assert_eq!(pressure_with_densities(&c, r, 1.0, 4.0), 0.5);
        // Left of T: corundum only.
        assert!((pressure_with_densities(&c, r, -0.5, 1.0) - 1.6 * 3.5).abs() < 1e-12);
        // y = 0.5: the interface is at z_I = 4.5 − 0.5 tan 74° = 2.75632...
        let zi = 4.5 - 0.5 * 74f64.to_radians().tan();
        let want = 1.6 * (zi - 1.0) + (4.5 - zi);
        assert!((pressure_with_densities(&c, r, 0.5, 1.0) - want).abs() < 1e-12);
        // Uniform pressure ignores densities.
        let u = ContinuumCell {
            hydrostatic: false,
            ..c
        };
        assert_eq!(pressure_with_densities(&u, r, 0.5, 1.0), 1.0);
    }

    #[test]
    fn unsupported_layouts_say_why() {
        let e = |c: ContinuumCell, r: Densities| match solve_with_densities(&c, r) {
            Err(DensityError::Unsupported(why)) => why,
            other => panic!("expected a refusal, got {other:?}"),
        };
        // Split left of T.
        let why = e(cell(74.0, 0.5, mu(33.2), mu(21.9)), rho(1.6, 1.0));
        assert!(why.contains("left of where the interface meets"), "{why}");
        // Riding where p falls away from the interface.
        let why = e(cell(59.0, -1.15, mu(21.9), mu(33.2)), rho(1.0, 1.6));
        assert!(why.contains("not an extremal"), "{why}");
        // Split above a lighter wedge.
        let above = ContinuumCell {
            split_y: 0.2,
            ..cell(70.0, -1.5, 1.0, 1.63)
        };
        let why = e(above, rho(0.5, 1.0));
        assert!(why.contains("lighter"), "{why}");
        // ... but a denser wedge only scales the cost.
        let s = solve_with_densities(&above, rho(2.0, 1.0)).unwrap();
        assert_eq!(s.path, solve(&above).unwrap().path);
        // Bad densities are input errors.
        assert!(matches!(
            solve_with_densities(&refraction(), rho(0.0, 1.0)),
            Err(DensityError::Continuum(ContinuumError::InvalidInput(_)))
        ));
    }
}
