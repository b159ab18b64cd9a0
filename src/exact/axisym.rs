//! The noise-free zone of the axisymmetric split-bottom (Couette) cell
//! (docs/model.md §4.10).
//!
//! A slip surface of revolution through the curve r(z) dissipates
//! ∝ ∫ μ p r² dl (stress μ p, slip velocity ∝ r, area ∝ r dl), so the
//! noise-free zone minimises
//!
//! F\[r\] = ∫₀^H μ p(z) (r / R_s)² √(1 + r′²) dz,  r(0) = R_s, 0 ≤ r ≤ R_out,
//!
//! over curves that are graphs r(z) (the zone rises from the split and never
//! turns down: p and r² both favour no detour). The bound r ≥ 0 is the axis:
//! a curve that reaches r = 0 at z_d < H continues along the axis for free
//! (r² = 0), which is the *dome* (the material under it rests). The same
//! functional therefore covers both regimes, and the optimiser decides
//! between them: the zone either meets the free surface at R_c = r(H) > 0,
//! or it is a dome of height z_d on the axis.
//!
//! Discretisation: M equal steps in z, the curve a polyline through
//! (r_i, z_i), each segment's ∫ p r² dl by Simpson's rule, exact for a linear
//! p and a linear r (a cubic in the segment parameter). The minimiser is a
//! bound-constrained damped Newton method (the Hessian is tridiagonal, the
//! Thomas algorithm solves it; Levenberg damping where it is not positive
//! definite; variables on a bound whose gradient pushes outward are held),
//! started from several straight curves (surface exits at R_c / R_s =
//! 1, 0.8, …, 0.2 and domes of height H/4, H/2, 3H/4); the cheapest converged
//! result is the answer. Each segment's cost uses the lattice's
//! normalisation (r / R_s)², so costs compare directly with lattice paths.

use serde::Serialize;

use crate::exact::continuum::{ContinuumSolution, Crossing};
use crate::scenario::{PressureLaw, Scenario};

/// Input of the axisymmetric noise-free solver. Lengths in cm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisymCell {
    /// Outer radius R_out: the curve stays in r ∈ [0, R_out].
    pub outer_radius: f64,
    /// Split radius R_s: the curve starts at (R_s, 0).
    pub split_radius: f64,
    /// Filling height H.
    pub height: f64,
    /// `true`: p = H − z; `false`: p = 1.
    pub hydrostatic: bool,
    /// Friction coefficient μ (homogeneous material).
    pub friction: f64,
}

/// The noise-free zone of an axisymmetric cell.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AxisymSolution {
    /// Where the zone meets the free surface, R_c (cm); `None` for a dome.
    pub surface_radius_cm: Option<f64>,
    /// Height of the dome on the axis, z_d (cm); `None` when the zone meets
    /// the free surface.
    pub dome_height_cm: Option<f64>,
    /// F = ∫ μ p (r / R_s)² dl along the path.
    pub cost: f64,
    /// The polyline [r, z] (cm) from the split to its end (the free surface,
    /// or the axis at the dome's top).
    pub path: Vec<[f64; 2]>,
}

/// A curve point closer to the axis than this fraction of R_s lies on it.
pub const AXIS_TOL: f64 = 1e-6;

/// Default number of z steps of [`solve`].
pub const DEFAULT_STEPS: usize = 400;

impl AxisymCell {
    fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(self.outer_radius)
            && ok(self.split_radius)
            && ok(self.height)
            && ok(self.friction)
            && self.split_radius < self.outer_radius)
        {
            return Err(format!(
                "invalid axisymmetric cell: need finite R_out > R_s > 0, H > 0 and μ > 0, got \
                 R_out = {}, R_s = {}, H = {}, μ = {}",
                self.outer_radius, self.split_radius, self.height, self.friction
            ));
        }
        Ok(())
    }

    fn pressure(&self, z: f64) -> f64 {
        if self.hydrostatic {
            (self.height - z).max(0.0)
        } else {
            1.0
        }
    }
}

/// ∫ μ p (r / R_s)² dl along the straight segment p → q ([r, z] in cm):
/// Simpson's rule, exact for the linear p and r of a segment.
pub fn segment_cost(cell: &AxisymCell, p: [f64; 2], q: [f64; 2]) -> f64 {
    let len = (q[0] - p[0]).hypot(q[1] - p[1]);
    let mid = [0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1])];
    let f = |x: [f64; 2]| cell.pressure(x[1]) * x[0] * x[0];
    let rs2 = cell.split_radius * cell.split_radius;
    cell.friction * len * (f(p) + 4.0 * f(mid) + f(q)) / (6.0 * rs2)
}

/// F of a polyline of [r, z] points (cm).
pub fn path_cost(cell: &AxisymCell, path: &[[f64; 2]]) -> f64 {
    path.windows(2)
        .map(|w| segment_cost(cell, w[0], w[1]))
        .sum()
}

/// The discretised problem: z_i = i·dz, r_0 = R_s fixed, r_1..r_M free.
struct Problem<'a> {
    cell: &'a AxisymCell,
    dz: f64,
    /// μ p at z_i and at the segment midpoints, over 6 R_s².
    p_node: Vec<f64>,
    p_mid: Vec<f64>,
}

impl Problem<'_> {
    fn new(cell: &AxisymCell, steps: usize) -> Problem<'_> {
        let dz = cell.height / steps as f64;
        let k = cell.friction / (6.0 * cell.split_radius * cell.split_radius);
        Problem {
            cell,
            dz,
            p_node: (0..=steps)
                .map(|i| k * cell.pressure(i as f64 * dz))
                .collect(),
            p_mid: (0..steps)
                .map(|i| k * cell.pressure((i as f64 + 0.5) * dz))
                .collect(),
        }
    }

    /// Cost, gradient and tridiagonal Hessian (diag, upper) of segment i
    /// between r_i = a and r_{i+1} = b: S = ℓ Q with
    /// Q = p_i a² + p_m (a + b)² + p_{i+1} b² (the 1/6 is in the p's).
    fn segment(&self, i: usize, a: f64, b: f64) -> (f64, [f64; 2], [f64; 3]) {
        let (p0, pm, p1) = (self.p_node[i], self.p_mid[i], self.p_node[i + 1]);
        let d = b - a;
        let l = self.dz.hypot(d);
        let q = p0 * a * a + pm * (a + b) * (a + b) + p1 * b * b;
        let (la, lb) = (-d / l, d / l);
        let l2 = self.dz * self.dz / (l * l * l);
        let (qa, qb) = (
            2.0 * p0 * a + 2.0 * pm * (a + b),
            2.0 * pm * (a + b) + 2.0 * p1 * b,
        );
        let (qaa, qbb, qab) = (2.0 * (p0 + pm), 2.0 * (pm + p1), 2.0 * pm);
        let s = l * q;
        let g = [la * q + l * qa, lb * q + l * qb];
        let h = [
            l2 * q + 2.0 * la * qa + l * qaa,
            l2 * q + 2.0 * lb * qb + l * qbb,
            -l2 * q + la * qb + lb * qa + l * qab,
        ];
        (s, g, h)
    }

    /// Cost of the curve r (len M + 1, r[0] = R_s).
    fn cost(&self, r: &[f64]) -> f64 {
        (0..r.len() - 1)
            .map(|i| self.segment(i, r[i], r[i + 1]).0)
            .sum()
    }

    /// Bound-constrained damped Newton from `r`; returns the cost.
    fn minimise(&self, r: &mut [f64]) -> f64 {
        let m = r.len() - 1;
        let hi = self.cell.outer_radius;
        let mut f = self.cost(r);
        let mut lambda = 1e-6;
        let (mut g, mut diag, mut off) = (vec![0.0; m + 1], vec![0.0; m + 1], vec![0.0; m + 1]);
        for _ in 0..2000 {
            g.iter_mut().for_each(|x| *x = 0.0);
            diag.iter_mut().for_each(|x| *x = 0.0);
            off.iter_mut().for_each(|x| *x = 0.0);
            for i in 0..m {
                let (_, gs, hs) = self.segment(i, r[i], r[i + 1]);
                g[i] += gs[0];
                g[i + 1] += gs[1];
                diag[i] += hs[0];
                diag[i + 1] += hs[1];
                off[i] += hs[2];
            }
            // Held: r_0, and variables on a bound pushed outward.
            let held: Vec<bool> = (0..=m)
                .map(|i| i == 0 || (r[i] <= 0.0 && g[i] > 0.0) || (r[i] >= hi && g[i] < 0.0))
                .collect();
            let gnorm = (1..=m)
                .filter(|&i| !held[i])
                .map(|i| g[i].abs())
                .fold(0.0, f64::max);
            if gnorm < 1e-13 * f.max(1e-300) / self.dz {
                break;
            }
            let mut improved = false;
            for _ in 0..60 {
                let Some(step) = thomas(&diag, &off, &g, &held, lambda) else {
                    lambda *= 10.0;
                    continue;
                };
                let trial: Vec<f64> = r
                    .iter()
                    .zip(&step)
                    .map(|(&x, &s)| (x - s).clamp(0.0, hi))
                    .collect();
                let ft = self.cost(&trial);
                if ft < f {
                    let rel = (f - ft) / f.max(1e-300);
                    r.copy_from_slice(&trial);
                    f = ft;
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = rel > 1e-15;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        f
    }
}

/// Solves (H + λ·diag(H)) s = g on the free variables (held ones get s = 0)
/// for a tridiagonal H; `None` when a pivot is not positive.
fn thomas(diag: &[f64], off: &[f64], g: &[f64], held: &[bool], lambda: f64) -> Option<Vec<f64>> {
    let n = diag.len();
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    let mut prev_c = 0.0;
    let mut prev_d = 0.0;
    for i in 0..n {
        if held[i] {
            c[i] = 0.0;
            d[i] = 0.0;
            prev_c = 0.0;
            prev_d = 0.0;
            continue;
        }
        let a = if i > 0 && !held[i - 1] {
            off[i - 1]
        } else {
            0.0
        };
        let b = diag[i] * (1.0 + lambda) + lambda * 1e-300;
        let up = if i + 1 < n && !held[i + 1] {
            off[i]
        } else {
            0.0
        };
        let piv = b - a * prev_c;
        if !(piv > 0.0 && piv.is_finite()) {
            return None;
        }
        c[i] = up / piv;
        d[i] = (g[i] - a * prev_d) / piv;
        prev_c = c[i];
        prev_d = d[i];
    }
    let mut s = vec![0.0; n];
    for i in (0..n).rev() {
        if held[i] {
            continue;
        }
        let next = if i + 1 < n { s[i + 1] } else { 0.0 };
        s[i] = d[i] - c[i] * next;
    }
    Some(s)
}

/// The noise-free zone with [`DEFAULT_STEPS`] z steps.
pub fn solve(cell: &AxisymCell) -> Result<AxisymSolution, String> {
    solve_with(cell, DEFAULT_STEPS)
}

/// The noise-free zone with `steps` z steps (at least 8).
pub fn solve_with(cell: &AxisymCell, steps: usize) -> Result<AxisymSolution, String> {
    cell.validate()?;
    let m = steps.max(8);
    let prob = Problem::new(cell, m);
    let (rs, h) = (cell.split_radius, cell.height);
    let mut starts: Vec<Vec<f64>> = Vec::new();
    for frac in [1.0, 0.8, 0.6, 0.4, 0.2] {
        starts.push(
            (0..=m)
                .map(|i| rs * (1.0 - (1.0 - frac) * i as f64 / m as f64))
                .collect(),
        );
    }
    for top in [0.25, 0.5, 0.75] {
        let k = ((top * m as f64).round() as usize).max(1);
        starts.push(
            (0..=m)
                .map(|i| (rs * (1.0 - i as f64 / k as f64)).max(0.0))
                .collect(),
        );
    }
    let mut best: Option<(f64, Vec<f64>)> = None;
    for mut r in starts {
        let f = prob.minimise(&mut r);
        if f.is_finite() && best.as_ref().is_none_or(|b| f < b.0) {
            best = Some((f, r));
        }
    }
    let (cost, mut r) = best.ok_or("no finite noise-free curve")?;
    let dz = h / m as f64;
    let z = |i: usize| if i == m { h } else { i as f64 * dz };
    // A dome: the curve reaches the axis below the top and stays there. Near
    // the axis the cost is ∝ r², so Newton approaches r = 0 without landing
    // on it: r below AXIS_TOL · R_s counts as on the axis.
    let tol = AXIS_TOL * rs;
    let first_axis = (1..=m).find(|&i| r[i..].iter().all(|&x| x < tol));
    if let Some(i) = first_axis {
        r[i..].iter_mut().for_each(|x| *x = 0.0);
    }
    let end = first_axis.unwrap_or(m);
    let path: Vec<[f64; 2]> = (0..=end).map(|i| [r[i], z(i)]).collect();
    Ok(match first_axis {
        Some(i) => AxisymSolution {
            surface_radius_cm: None,
            dome_height_cm: Some(z(i)),
            cost,
            path,
        },
        None => AxisymSolution {
            surface_radius_cm: Some(r[m]),
            dome_height_cm: None,
            cost,
            path,
        },
    })
}

/// The scenario's axisymmetric cell, when it is one with a homogeneous
/// layout (a base material and no regions).
pub fn axisym_cell(sc: &Scenario) -> Option<AxisymCell> {
    if !sc.cell.is_axisymmetric() || !sc.layout.regions.is_empty() {
        return None;
    }
    let friction = sc
        .resolved()
        .iter()
        .find(|m| m.name == sc.layout.base)?
        .friction;
    Some(AxisymCell {
        outer_radius: sc.cell.width_cm,
        split_radius: sc.cell.split_cm,
        height: sc.cell.height_cm,
        hydrostatic: sc.pressure.law == PressureLaw::Hydrostatic,
        friction,
    })
}

/// The noise-free zone of an axisymmetric scenario in the run's summary
/// form: `top_cm` is R_c, or 0 (the axis) for a dome, whose path ends on the
/// axis at the dome's top; no interface, so no angles and no crossing.
pub fn prediction(sc: &Scenario) -> Option<ContinuumSolution> {
    let sol = solve(&axisym_cell(sc)?).ok()?;
    Some(ContinuumSolution {
        top_cm: sol.surface_radius_cm.unwrap_or(0.0),
        alpha_deg: None,
        beta_deg: None,
        crossing_cm: None,
        cost: sol.cost,
        crossing: Crossing::None,
        path: sol.path,
    })
}

/// Why an axisymmetric scenario has no noise-free solution, or `None`.
pub fn unavailable(sc: &Scenario) -> Option<String> {
    if !sc.layout.regions.is_empty() {
        return Some(format!(
            "no noise-free solution for scenario `{}`: the axisymmetric solver knows a \
             homogeneous cell only (its layout has {} region(s)); summary.json has `null` for it",
            sc.name,
            sc.layout.regions.len()
        ));
    }
    let cell = axisym_cell(sc)?;
    solve(&cell)
        .err()
        .map(|e| format!("no noise-free solution for scenario `{}`: {e}", sc.name))
}

/// The Fenistein–van Hecke law for the surface position of the zone in a
/// split-bottom Couette cell: 1 − R_c / R_s = (H / R_s)^{5/2}.
pub fn fenistein_van_hecke(h_over_rs: f64) -> f64 {
    h_over_rs.powf(2.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(h_over_rs: f64) -> AxisymCell {
        AxisymCell {
            outer_radius: 14.0,
            split_radius: 8.5,
            height: h_over_rs * 8.5,
            hydrostatic: true,
            friction: 0.4,
        }
    }

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let c = cell(0.4);
        let p = Problem::new(&c, 10);
        let (a, b, e) = (6.3, 5.9, 1e-5);
        let (_, g, h) = p.segment(3, a, b);
        let s = |a: f64, b: f64| p.segment(3, a, b).0;
        let ga = (s(a + e, b) - s(a - e, b)) / (2.0 * e);
        let gb = (s(a, b + e) - s(a, b - e)) / (2.0 * e);
        assert!(
            (g[0] - ga).abs() < 1e-7 * ga.abs().max(1e-3),
            "{} {ga}",
            g[0]
        );
        assert!(
            (g[1] - gb).abs() < 1e-7 * gb.abs().max(1e-3),
            "{} {gb}",
            g[1]
        );
        let d = |i: usize, a: f64, b: f64| p.segment(3, a, b).1[i];
        let haa = (d(0, a + e, b) - d(0, a - e, b)) / (2.0 * e);
        let hbb = (d(1, a, b + e) - d(1, a, b - e)) / (2.0 * e);
        let hab = (d(0, a, b + e) - d(0, a, b - e)) / (2.0 * e);
        for (x, y) in [(h[0], haa), (h[1], hbb), (h[2], hab)] {
            assert!((x - y).abs() < 1e-5 * y.abs().max(1e-3), "{x} {y}");
        }
        // The discrete cost is the Simpson cost of the polyline.
        let (s0, _, _) = p.segment(3, a, b);
        let exact = segment_cost(&c, [a, 3.0 * p.dz], [b, 4.0 * p.dz]);
        assert!((s0 - exact).abs() < 1e-12 * exact);
    }

    #[test]
    fn simpson_segment_cost_is_exact_for_a_linear_segment() {
        // Fine midpoint rule of ∫ μ p (r/R_s)² dl along a sloping segment.
        let c = cell(0.5);
        let (p, q): ([f64; 2], [f64; 2]) = ([8.5, 0.0], [6.0, 3.0]);
        let n = 200_000;
        let len = (q[0] - p[0]).hypot(q[1] - p[1]);
        let mut sum = 0.0;
        for k in 0..n {
            let t = (k as f64 + 0.5) / n as f64;
            let (r, z) = (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]));
            sum += c.friction * (c.height - z) * (r / 8.5).powi(2) * len / n as f64;
        }
        let s = segment_cost(&c, p, q);
        assert!((s - sum).abs() < 1e-9 * sum, "{s} {sum}");
    }

    #[test]
    fn the_solution_beats_perturbed_curves() {
        // A direct check of optimality: random smooth perturbations of the
        // optimum (held to r >= 0) all cost more.
        let c = cell(0.5);
        let sol = solve_with(&c, 200).unwrap();
        let rc = sol.surface_radius_cm.expect("no dome at H/R_s = 0.5");
        assert!(rc < 8.5 && rc > 4.0, "{rc}");
        for k in 1..=6 {
            for amp in [-0.05, 0.05] {
                let p: Vec<[f64; 2]> = sol
                    .path
                    .iter()
                    .map(|&[r, z]| {
                        let t = z / c.height;
                        let bump = amp * (std::f64::consts::PI * k as f64 * t / 2.0).sin();
                        [(r + bump * (1.0 - (1.0 - t).powi(8))).max(0.0), z]
                    })
                    .collect();
                assert!(path_cost(&c, &p) > sol.cost, "k = {k}, amp = {amp}");
            }
        }
    }

    #[test]
    fn shallow_cells_keep_the_zone_above_the_split() {
        // H → 0: the zone rises vertically, 1 − R_c/R_s → 0, monotonically.
        let mut prev = 0.0;
        for hr in [0.02, 0.05, 0.1, 0.2] {
            let sol = solve(&cell(hr)).unwrap();
            let shift = 1.0 - sol.surface_radius_cm.unwrap() / 8.5;
            assert!(shift > prev, "H/R_s = {hr}: {shift} <= {prev}");
            prev = shift;
            if hr <= 0.05 {
                assert!(shift < 0.01, "H/R_s = {hr}: 1 − R_c/R_s = {shift}");
            }
        }
    }

    #[test]
    fn deep_cells_give_a_dome() {
        let sol = solve(&cell(1.6)).unwrap();
        let zd = sol.dome_height_cm.expect("a dome at H/R_s = 1.6");
        assert!(zd > 0.0 && zd < 1.6 * 8.5);
        assert_eq!(sol.path.last().unwrap()[0], 0.0);
        // Without gravity every depth gives a dome: the axis is free and the
        // free surface is not.
        let flat = AxisymCell {
            hydrostatic: false,
            ..cell(1.6)
        };
        assert!(solve(&flat).unwrap().dome_height_cm.is_some());
    }

    #[test]
    fn bad_cells_are_refused() {
        let bad = AxisymCell {
            split_radius: 20.0,
            ..cell(0.4)
        };
        assert!(solve(&bad).unwrap_err().contains("R_s = 20"));
    }
}
