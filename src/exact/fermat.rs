//! Fermat: the noise-free zone with both ends fixed — from the split
//! S = (y_s, 0) to a given exit E = (y_e, H) — the setting of the original
//! refraction study (Unger 2007), where the zone must reach a prescribed
//! point and so cannot choose where it leaves the surface.
//!
//! Input: a [`ContinuumCell`] (the free-exit problem of [`crate::exact::continuum`])
//! and the exit y_e. Output: a [`ContinuumSolution`] whose path ends at E.
//!
//! Uniform pressure (p = 1). Every path of interest is a polyline
//! S → X₁ → X₂ → E with X₁, X₂ on the interface line: straight legs in the
//! materials of S and E, and between X₁ and X₂ a ride along the interface
//! at the smaller friction (the infimum of paths hugging it from either
//! side). Its cost
//!
//! f(t₁, t₂) = μ_S |S − X(t₁)| + μ_min |t₁ − t₂| + μ_E |X(t₂) − E|
//!
//! is jointly convex in the positions t₁, t₂ along the line (a sum of norms
//! of affine maps), so the optimum is one of three structures, each found by
//! bisection on the sign of a monotone derivative (to machine precision,
//! not to the square root of it as a golden-section search would):
//! t₁ = t₂ (one crossing: Snell's law μ_S sin β = μ_E sin α with *both*
//! angles free — a pure Fermat problem), or a ride with t₁ < t₂ or t₁ > t₂,
//! where the problem separates into two one-dimensional ones (each leg meets
//! the interface at the critical angle, cos = μ_min/μ). When S and E lie on
//! the same side the straight segment S → E is the fourth candidate. The
//! cheapest valid candidate wins; positions are kept on the part of the
//! interface inside the cell.
//!
//! Hydrostatic pressure (p = H − z). The free surface carries no pressure,
//! so a path that reaches it may run along it to E at zero cost: the
//! infimum over paths to E is the free-exit optimum of [`continuum::solve`]
//! followed by a ride along z = H to E, and the fixed exit does not bind.
//! A lattice has no bonds along the top row, so its zone rides just below
//! the surface (at a cost of order μ a per unit length) and approaches this
//! infimum as a → 0. docs/model.md §4.8 discusses both cases.

use crate::exact::continuum::{
    self, ContinuumCell, ContinuumError, ContinuumSolution, Crossing, Interface, path_cost,
};

/// Bisection steps on a derivative's sign: enough to reach adjacent floats
/// on any interval of a cell of at most 10 m.
const BISECTIONS: usize = 200;
/// Relative tolerance (in units of H) for "on the interface".
const GEOM_EPS: f64 = 1e-9;

/// The interface line parametrised by arc length t from T = (y_t, H),
/// descending into the cell along d = (cos φ, −sin φ).
#[derive(Clone, Copy, Debug)]
struct Line {
    t0: [f64; 2],
    dir: [f64; 2],
    normal: [f64; 2],
    /// g(S)'s constant: g(y, z) = y sin φ + z cos φ − c.
    c: f64,
}

impl Line {
    fn new(i: Interface, h: f64) -> Line {
        let (sin, cos) = i.phi_deg.to_radians().sin_cos();
        Line {
            t0: [i.surface_y, h],
            dir: [cos, -sin],
            normal: [sin, cos],
            c: h * cos + i.surface_y * sin,
        }
    }

    fn at(&self, t: f64) -> [f64; 2] {
        [self.t0[0] + t * self.dir[0], self.t0[1] + t * self.dir[1]]
    }

    fn g(&self, p: [f64; 2]) -> f64 {
        p[0] * self.normal[0] + p[1] * self.normal[1] - self.c
    }

    /// The range of t whose points lie in the closed cell, if any.
    fn inside(&self, w: f64, h: f64) -> Option<(f64, f64)> {
        let (mut lo, mut hi) = (0.0, h / -self.dir[1]);
        if self.dir[0] > 1e-15 {
            lo = f64::max(lo, (-0.5 * w - self.t0[0]) / self.dir[0]);
            hi = f64::min(hi, (0.5 * w - self.t0[0]) / self.dir[0]);
        } else if self.t0[0].abs() > 0.5 * w {
            return None;
        }
        (lo <= hi).then_some((lo, hi))
    }
}

fn dist(p: [f64; 2], q: [f64; 2]) -> f64 {
    (q[0] - p[0]).hypot(q[1] - p[1])
}

/// d/dt of |X(t) − q| (0 where X(t) = q, inside the subgradient).
fn ddist(line: &Line, t: f64, q: [f64; 2]) -> f64 {
    let p = line.at(t);
    let r = dist(p, q);
    if r == 0.0 {
        0.0
    } else {
        ((p[0] - q[0]) * line.dir[0] + (p[1] - q[1]) * line.dir[1]) / r
    }
}

/// The minimiser of a convex function on [lo, hi] from its (non-decreasing)
/// derivative.
fn argmin_convex(lo: f64, hi: f64, deriv: impl Fn(f64) -> f64) -> f64 {
    if deriv(lo) >= 0.0 {
        return lo;
    }
    if deriv(hi) <= 0.0 {
        return hi;
    }
    let (mut a, mut b) = (lo, hi);
    for _ in 0..BISECTIONS {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        if deriv(m) < 0.0 { a = m } else { b = m }
    }
    0.5 * (a + b)
}

/// Angle (degrees, in [0°, 90°]) between the direction p → q and the
/// interface normal.
fn incidence(line: &Line, p: [f64; 2], q: [f64; 2]) -> f64 {
    let (dy, dz) = (q[0] - p[0], q[1] - p[1]);
    let c = ((dy * line.normal[0] + dz * line.normal[1]) / dy.hypot(dz)).abs();
    c.min(1.0).acos().to_degrees()
}

/// The noise-free zone from the split to the fixed exit `exit_y` at the free
/// surface (module docs for the method).
///
/// Errors: [`ContinuumError::InvalidInput`] for an invalid cell or an exit
/// outside it, [`ContinuumError::NoValidPath`] when the free-exit problem
/// has none (hydrostatic case).
///
/// ```
/// use shearzone::exact::continuum::{ContinuumCell, Interface};
/// use shearzone::exact::fermat::solve_fixed_exit;
///
/// // Glass (μ = 0.4) above a 60° interface, corundum (μ = 0.65) below,
/// // uniform pressure, the exit fixed 1 cm to the right of the split.
/// let cell = ContinuumCell {
///     width: 6.0, height: 4.0, split_y: 0.0, hydrostatic: false,
///     mu_below: 0.65, mu_above: 0.4,
///     interface: Some(Interface { phi_deg: 60.0, surface_y: -0.5 }),
/// };
/// let s = solve_fixed_exit(&cell, 1.0).unwrap();
/// let (a, b) = (s.alpha_deg.unwrap().to_radians(), s.beta_deg.unwrap().to_radians());
/// // Fermat: μ_split sin β = μ_exit sin α, both angles free.
/// assert!((0.65 * b.sin() - 0.4 * a.sin()).abs() < 1e-9);
/// assert_eq!(s.path.last(), Some(&[1.0, 4.0]));
/// ```
pub fn solve_fixed_exit(
    cell: &ContinuumCell,
    exit_y: f64,
) -> Result<ContinuumSolution, ContinuumError> {
    if !(exit_y.is_finite() && exit_y.abs() <= 0.5 * cell.width) {
        return Err(ContinuumError::InvalidInput(
            "exit_y must lie inside the cell",
        ));
    }
    if cell.hydrostatic {
        return surface_ride(cell, exit_y);
    }
    // The free-exit solver validates the rest of the cell.
    continuum::solve(cell).map(|_| ())?;
    let (h, w) = (cell.height, cell.width);
    let s = [cell.split_y, 0.0];
    let e = [exit_y, h];
    let straight = || {
        let path = vec![s, e];
        ContinuumSolution {
            top_cm: exit_y,
            alpha_deg: None,
            beta_deg: None,
            crossing_cm: None,
            cost: path_cost(cell, &path),
            crossing: Crossing::None,
            path,
        }
    };
    let Some(iface) = cell.interface else {
        return Ok(straight());
    };
    let line = Line::new(iface, h);
    let eps = GEOM_EPS * h;
    let side = |p: [f64; 2]| {
        if line.g(p) > eps {
            1
        } else if line.g(p) < -eps {
            -1
        } else {
            0
        }
    };
    let mu = |sd: i32| if sd > 0 { cell.mu_above } else { cell.mu_below };
    let (side_s, side_e) = (side(s), side(e));
    let mu_min = cell.mu_below.min(cell.mu_above);
    let mut cands = Vec::new();
    if side_s == side_e || side_s == 0 || side_e == 0 {
        cands.push(straight());
    }
    if let Some((lo, hi)) = line.inside(w, h) {
        let (mu_s, mu_e) = (mu(side_s), mu(side_e));
        let leg_s = |t: f64| mu_s * ddist(&line, t, s);
        let leg_e = |t: f64| mu_e * ddist(&line, t, e);
        let mut pairs = Vec::new();
        if side_s != side_e {
            // One crossing, both angles free.
            let t = argmin_convex(lo, hi, |t| leg_s(t) + leg_e(t));
            pairs.push((t, t));
        }
        // Rides along the interface, in either direction.
        for dir in [1.0, -1.0] {
            let t1 = argmin_convex(lo, hi, |t| leg_s(t) - dir * mu_min);
            let t2 = argmin_convex(lo, hi, |t| leg_e(t) + dir * mu_min);
            if dir * (t2 - t1) > 0.0 {
                pairs.push((t1, t2));
            }
        }
        for (t1, t2) in pairs {
            let (x1, x2) = (line.at(t1), line.at(t2));
            let mut path = vec![s, x1];
            if t2 != t1 {
                path.push(x2);
            }
            path.push(e);
            let crosses = side_s != side_e;
            cands.push(ContinuumSolution {
                top_cm: exit_y,
                alpha_deg: Some(if x2 == e {
                    90.0
                } else {
                    incidence(&line, x2, e)
                }),
                beta_deg: Some(if x1 == s {
                    90.0
                } else {
                    incidence(&line, s, x1)
                }),
                crossing_cm: crosses.then_some(x2),
                cost: path_cost(cell, &path),
                crossing: if crosses {
                    Crossing::Refracted
                } else {
                    Crossing::Deflected
                },
                path,
            });
        }
    }
    cands
        .into_iter()
        .filter(|c| c.cost.is_finite())
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .ok_or(ContinuumError::NoValidPath)
}

/// Hydrostatic pressure: the free-exit optimum, then along the free surface
/// (where p = 0) to the exit.
fn surface_ride(cell: &ContinuumCell, exit_y: f64) -> Result<ContinuumSolution, ContinuumError> {
    let mut sol = continuum::solve(cell)?;
    // The ride adds nothing to the cost (p = 0 along it).
    if sol.top_cm != exit_y {
        sol.path.push([exit_y, cell.height]);
        sol.top_cm = exit_y;
    }
    Ok(sol)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(phi: f64, yt: f64, below: f64, above: f64, grav: bool) -> ContinuumCell {
        ContinuumCell {
            width: 8.0,
            height: 4.0,
            split_y: 0.0,
            hydrostatic: grav,
            mu_below: below,
            mu_above: above,
            interface: Some(Interface {
                phi_deg: phi,
                surface_y: yt,
            }),
        }
    }

    /// The cheapest polyline S → X(t₁) → X(t₂) → E over a fine grid of
    /// (t₁, t₂), and the straight segment: an independent upper bound.
    fn brute_force(c: &ContinuumCell, exit: f64) -> f64 {
        let line = Line::new(c.interface.unwrap(), c.height);
        let (lo, hi) = line.inside(c.width, c.height).unwrap();
        let (s, e) = ([c.split_y, 0.0], [exit, c.height]);
        let n = 600;
        let ts: Vec<f64> = (0..=n)
            .map(|i| lo + (hi - lo) * i as f64 / n as f64)
            .collect();
        let mut best = path_cost(c, &[s, e]);
        for &t1 in &ts {
            for &t2 in &ts {
                best = best.min(path_cost(c, &[s, line.at(t1), line.at(t2), e]));
            }
        }
        best
    }

    #[test]
    fn homogeneous_cell_gives_the_straight_segment() {
        let c = ContinuumCell {
            interface: None,
            ..cell(60.0, 0.0, 0.5, 0.5, false)
        };
        let s = solve_fixed_exit(&c, 1.5).unwrap();
        assert_eq!(s.path, vec![[0.0, 0.0], [1.5, 4.0]]);
        assert!((s.cost - 0.5 * 1.5f64.hypot(4.0)).abs() < 1e-12);
        assert_eq!(s.crossing, Crossing::None);
    }

    #[test]
    fn refraction_obeys_fermat_with_both_angles_free() {
        // Split in corundum below, exit in glass above, and the other way round.
        for (below, above, yt, exit) in [
            (0.65, 0.40, -0.5, 1.0),
            (0.65, 0.40, -1.0, 2.0),
            (0.40, 0.65, -0.5, 1.0),
            (0.40, 0.65, -2.0, -1.0),
        ] {
            for phi in [45.0, 60.0, 74.0, 85.0] {
                let c = cell(phi, yt, below, above, false);
                let s = solve_fixed_exit(&c, exit).unwrap();
                assert_eq!(s.path.first(), Some(&[0.0, 0.0]));
                assert_eq!(s.path.last(), Some(&[exit, 4.0]));
                // Never worse than any polyline of the family.
                let bf = brute_force(&c, exit);
                assert!(s.cost <= bf + 1e-12, "{phi} {yt}: {} > {bf}", s.cost);
                assert!(s.cost >= bf - 1e-3 * bf, "{phi} {yt}: {} << {bf}", s.cost);
                if s.crossing == Crossing::Refracted && s.path.len() == 3 {
                    let (a, b) = (
                        s.alpha_deg.unwrap().to_radians(),
                        s.beta_deg.unwrap().to_radians(),
                    );
                    assert!(
                        (below * b.sin() - above * a.sin()).abs() < 1e-9,
                        "Snell at {phi}°: {below} sin {b} vs {above} sin {a}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_low_friction_side_is_ridden_when_it_pays() {
        // Split and exit both in corundum (μ = 1, the side above the
        // interface) beside a steep glass wedge (μ = 0.05) on the −y side:
        // riding the interface is cheaper than the straight segment, and each
        // leg meets it at the critical angle cos θ = μ_min / μ.
        let c = cell(80.0, -1.2, 0.05, 1.0, false);
        let s = solve_fixed_exit(&c, 1.0).unwrap();
        let straight = path_cost(&c, &[[0.0, 0.0], [1.0, 4.0]]);
        assert!(s.cost < straight, "{} vs {straight}", s.cost);
        assert!(s.cost <= brute_force(&c, 1.0) + 1e-12);
        assert_eq!(s.crossing, Crossing::Deflected);
        assert_eq!(s.path.len(), 4);
        // The exit's leg meets the interface at the critical angle; the
        // split's leg cannot (the foot of that angle lies below the bottom),
        // so it ends where the interface meets the bottom.
        let line = Line::new(c.interface.unwrap(), c.height);
        let (p, q) = (s.path[3], s.path[2]);
        let cos = ((q[0] - p[0]) * line.dir[0] + (q[1] - p[1]) * line.dir[1]).abs() / dist(p, q);
        assert!((cos - 0.05).abs() < 1e-9, "cos θ = {cos}");
        assert!(s.path[1][1].abs() < 1e-12, "{:?}", s.path[1]);
        // Raising the wedge's friction to the corundum's makes the straight
        // segment optimal again.
        let same = cell(80.0, -1.2, 1.0, 1.0, false);
        assert_eq!(
            solve_fixed_exit(&same, 1.0).unwrap().crossing,
            Crossing::None
        );
    }

    #[test]
    fn gravity_rides_the_free_surface_at_no_cost() {
        let c = cell(74.0, 0.0, 0.65, 0.40, true);
        let free = continuum::solve(&c).unwrap();
        let fixed = solve_fixed_exit(&c, 1.5).unwrap();
        assert_eq!(fixed.top_cm, 1.5);
        assert_eq!(fixed.cost, free.cost);
        let n = fixed.path.len();
        assert_eq!(path_cost(&c, &fixed.path[n - 2..]), 0.0);
        assert_eq!(fixed.path[..n - 1], free.path[..]);
        assert_eq!(fixed.crossing, free.crossing);
        assert_eq!(fixed.path.last(), Some(&[1.5, 4.0]));
    }

    #[test]
    fn an_exit_outside_the_cell_is_refused() {
        let c = cell(60.0, 0.0, 0.5, 0.4, false);
        assert!(matches!(
            solve_fixed_exit(&c, 5.0),
            Err(ContinuumError::InvalidInput(_))
        ));
        assert!(solve_fixed_exit(&c, f64::NAN).is_err());
    }
}
