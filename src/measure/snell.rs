//! Angles of incidence and the Snell ratio sin α / sin β measured from an
//! ensemble's centre line (docs/model.md §5; bare § below refer to it).
//!
//! Input: the centre line as (z, y_c) pairs, one per grid row, with y_c(z)
//! the first moment of ∂_y D in that row (§2.6, §5.1), and a
//! [`SnellGeometry`]: cell height, split position, the interface (φ, y_t) in
//! the coordinates of docs/model.md §1.2, the pressure law, the margin m and the
//! side of the interface that holds the split. Output: a [`SnellFit`] with
//! α (far side, where the zone exits), β (split side), the ratio
//! sin α / sin β, the method used and the number of rows used on each side.
//!
//! Row selection (§5.2): a row is used on a side when its signed distance to
//! the interface is beyond the margin on that side (|g| > m) and it is at
//! least [`EDGE_EXCLUSION_CM`] away from the bottom and from the top.
//! Without gravity both sides get straight least-squares fits y = a + b z
//! (§5.3); with gravity the split side gets the one-parameter inverted
//! catenary pinned at the split, y(z) = y_s ± A [arcosh(H/A) −
//! arcosh((H − z)/A)] (§4.3, §5.4; the sign is part of the fit, so the zone
//! may bend toward +y or −y), intersected with the interface at depth u_x,
//! where the catenary's tilt from the vertical is arcsin(A/u_x). An angle of
//! incidence is the angle between the fitted direction and the interface
//! normal (sin φ, cos φ), in [0°, 90°]; for a catenary bending toward +y
//! this is β = φ − arcsin(A/u_x) as in §5.4.

use crate::exact::continuum::density::Overhung;
use crate::exact::continuum::{Densities, Interface};
use serde::Serialize;
use std::fmt;

/// Rows closer than this (cm) to the bottom or the top are not used.
pub const EDGE_EXCLUSION_CM: f64 = 0.2;
/// Default margin m (cm) around the interface (docs/model.md §5.2): the
/// scenario's default for `snell.margin_cm`.
pub const DEFAULT_MARGIN_CM: f64 = crate::scenario::SnellSpec::DEFAULT_MARGIN_CM;
/// Fewest rows a side needs.
pub const MIN_POINTS: usize = 3;

/// Grid points of the coarse scan of the catenary parameter.
const SCAN_POINTS: usize = 801;

/// Which side of the interface holds the split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitSide {
    /// The split is in the material with g < 0.
    Below,
    /// The split is in the material with g > 0.
    Above,
}

/// Geometry of a measurement. Lengths in cm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnellGeometry {
    /// Filling height H (cm).
    pub height: f64,
    /// Split position y_s (cm) at the bottom.
    pub split_y: f64,
    /// The interface (φ in degrees, y_t in cm).
    pub interface: Interface,
    /// `true`: hydrostatic pressure, the split side is fitted by a catenary.
    pub hydrostatic: bool,
    /// Margin m (cm) around the interface; [`DEFAULT_MARGIN_CM`] by default.
    pub margin_cm: f64,
    /// The side of the interface that holds the split.
    pub split_side: SplitSide,
    /// The split-side fit: `None` chooses by the pressure law (catenary with
    /// gravity, straight without).
    pub method: Option<SnellMethod>,
    /// Bulk densities below and above the interface. With gravity, a split
    /// below and different densities, the catenary fit uses the rotated
    /// catenary of the tilted overburden (docs/model.md §4.11, §5.4).
    pub densities: Densities,
}

/// How the split side was fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SnellMethod {
    /// Straight least-squares fits on both sides (no gravity).
    Straight,
    /// Catenary pinned at the split on the split side, straight fit on the
    /// far side (gravity).
    Catenary,
}

// The fit a scenario's `snell.method` asks for; defined here rather than
// in the scenario, which names the choice but knows no fits.
impl crate::scenario::SnellChoice {
    /// The fit to use, or `None` to decide by the pressure law.
    pub fn method(self) -> Option<SnellMethod> {
        use crate::scenario::SnellChoice;
        match self {
            SnellChoice::Auto => None,
            SnellChoice::Catenary => Some(SnellMethod::Catenary),
            SnellChoice::Straight => Some(SnellMethod::Straight),
        }
    }
}

/// Measured angles of incidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SnellFit {
    /// Angle (degrees) between the zone and the interface normal on the far
    /// side (where the zone exits).
    pub alpha_deg: f64,
    /// Angle (degrees) between the zone and the interface normal on the
    /// split's side, at the interface.
    pub beta_deg: f64,
    /// sin α / sin β (= μ_split / μ_far for a zone obeying Snell's law).
    pub ratio: f64,
    /// Fit used on the split side.
    pub method: SnellMethod,
    /// Rows used on the split side.
    pub points_split_side: usize,
    /// Rows used on the far side.
    pub points_far_side: usize,
}

/// Why no angles could be measured.
#[derive(Debug, Clone, PartialEq)]
pub enum SnellError {
    /// A geometry value is non-finite or out of range; the text names it.
    InvalidInput(&'static str),
    /// Fewer than [`MIN_POINTS`] usable rows on a side.
    TooFewPoints {
        /// Rows on the split side.
        split_side: usize,
        /// Rows on the far side.
        far_side: usize,
    },
    /// A fit is degenerate (all rows at one height, or β = 0 so the ratio is
    /// undefined); the text says which.
    Degenerate(&'static str),
    /// The fitted catenary does not reach the interface.
    NoCatenaryCrossing,
}

impl fmt::Display for SnellError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidInput(what) => write!(f, "invalid Snell geometry: {what}"),
            Self::TooFewPoints {
                split_side,
                far_side,
            } => write!(
                f,
                "too few centre-line rows beyond the margin: {split_side} on the split side, \
                 {far_side} on the far side (need {MIN_POINTS})"
            ),
            Self::Degenerate(what) => write!(f, "degenerate Snell fit: {what}"),
            Self::NoCatenaryCrossing => {
                write!(f, "the fitted catenary does not reach the interface")
            }
        }
    }
}

impl std::error::Error for SnellError {}

/// Interface line: g(y, z) = y sin φ + z cos φ − D.
#[derive(Debug, Clone, Copy)]
struct Line {
    sin: f64,
    cos: f64,
    d: f64,
}

impl Line {
    fn g(&self, y: f64, z: f64) -> f64 {
        y * self.sin + z * self.cos - self.d
    }

    /// Angle (radians, in [0, π/2]) between direction (dy, dz) and the normal.
    fn incidence(&self, dy: f64, dz: f64) -> Option<f64> {
        let norm = dy.hypot(dz);
        if !norm.is_finite() || norm <= 0.0 {
            return None;
        }
        let c = ((dy * self.sin + dz * self.cos) / norm).abs().min(1.0);
        Some(c.acos())
    }
}

/// Least-squares slope b of y = a + b z (dy/dz).
fn straight_slope(pts: &[(f64, f64)]) -> Option<f64> {
    let n = pts.len() as f64;
    let (mz, my) = pts
        .iter()
        .fold((0.0, 0.0), |(sz, sy), &(z, y)| (sz + z / n, sy + y / n));
    let (szz, szy) = pts.iter().fold((0.0, 0.0), |(a, b), &(z, y)| {
        (a + (z - mz) * (z - mz), b + (z - mz) * (y - my))
    });
    let spread = pts.iter().map(|p| (p.0 - mz).abs()).fold(0.0, f64::max);
    if szz.is_nan() || szz <= 0.0 || spread <= 1e-12 * mz.abs().max(1.0) {
        return None;
    }
    let b = szy / szz;
    b.is_finite().then_some(b)
}

/// Horizontal offset of the inverted catenary of apex depth `a` from depth
/// `h` to depth `u` (a ≤ u ≤ h): a [arcosh(h/a) − arcosh(u/a)].
fn catenary_offset(a: f64, h: f64, u: f64) -> f64 {
    if a <= 0.0 {
        return 0.0;
    }
    let top = h + (h * h - a * a).max(0.0).sqrt();
    let bot = u + (u * u - a * a).max(0.0).sqrt();
    if bot <= 0.0 {
        return 0.0;
    }
    a * (top / bot).ln()
}

/// Signed catenary model: c = σ A, offset σ·h_A(u).
fn signed_offset(c: f64, h: f64, u: f64) -> f64 {
    c.signum() * catenary_offset(c.abs(), h, u)
}

/// Fit the signed catenary parameter c = ±A to the split-side rows.
fn fit_catenary(pts: &[(f64, f64)], h: f64, ys: f64) -> Option<f64> {
    let a_max = pts.iter().map(|p| h - p.0).fold(f64::INFINITY, f64::min);
    if !a_max.is_finite() || a_max <= 0.0 {
        return None;
    }
    let sse = |c: f64| -> f64 {
        pts.iter()
            .map(|&(z, y)| {
                let r = y - ys - signed_offset(c, h, h - z);
                r * r
            })
            .sum()
    };
    let step = 2.0 * a_max / (SCAN_POINTS - 1) as f64;
    let at = |k: usize| -a_max + step * k as f64;
    let mut best_k = 0;
    let mut best = f64::INFINITY;
    for k in 0..SCAN_POINTS {
        let e = sse(at(k));
        if e < best {
            best = e;
            best_k = k;
        }
    }
    // Golden-section refinement in the bracket around the best grid point.
    let mut lo = at(best_k.saturating_sub(1));
    let mut hi = at((best_k + 1).min(SCAN_POINTS - 1));
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - r * (hi - lo);
    let mut x2 = lo + r * (hi - lo);
    let (mut f1, mut f2) = (sse(x1), sse(x2));
    for _ in 0..200 {
        if hi - lo <= 1e-15 * a_max {
            break;
        }
        if f1 < f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - r * (hi - lo);
            f1 = sse(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + r * (hi - lo);
            f2 = sse(x2);
        }
    }
    let c = 0.5 * (lo + hi);
    let c = if sse(c) <= best { c } else { at(best_k) };
    c.is_finite().then_some(c)
}

/// Depth u_x where the catenary c from the split first meets the interface.
fn catenary_crossing(line: &Line, c: f64, h: f64, ys: f64) -> Option<f64> {
    first_crossing(c.abs(), h, |u: f64| {
        line.g(ys + signed_offset(c, h, u), h - u)
    })
}

/// The first depth u in [a, h], scanning up from u = h, where `g` changes
/// sign (bisected).
fn first_crossing(a: f64, h: f64, g: impl Fn(f64) -> f64) -> Option<f64> {
    let g_split = g(h);
    let n = 4000;
    let at = |k: usize| h - (h - a) * k as f64 / n as f64;
    let mut u0 = h;
    for k in 1..=n {
        let u1 = at(k);
        let g1 = g(u1);
        if g1 == 0.0 {
            return Some(u1);
        }
        if (g1 > 0.0) != (g_split > 0.0) {
            let (mut lo, mut hi) = (u1, u0);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if (g(mid) > 0.0) == (g_split > 0.0) {
                    hi = mid;
                } else {
                    lo = mid;
                }
                if hi - lo <= 1e-15 * h {
                    break;
                }
            }
            return Some(0.5 * (lo + hi));
        }
        u0 = u1;
    }
    None
}

fn check(ok: bool, what: &'static str) -> Result<(), SnellError> {
    if ok {
        Ok(())
    } else {
        Err(SnellError::InvalidInput(what))
    }
}

/// Measure α, β and sin α / sin β from a centre line of (z, y_c) pairs (cm),
/// one per grid row; non-finite pairs are skipped.
///
/// Errors: [`SnellError::InvalidInput`] for a bad geometry,
/// [`SnellError::TooFewPoints`] when a side has fewer than [`MIN_POINTS`]
/// usable rows, [`SnellError::Degenerate`] when a fit or the ratio is
/// undefined, [`SnellError::NoCatenaryCrossing`] when the fitted catenary
/// misses the interface.
pub fn measure(centre: &[(f64, f64)], geom: &SnellGeometry) -> Result<SnellFit, SnellError> {
    let h = geom.height;
    check(h.is_finite() && h > 0.0, "height must be > 0")?;
    check(geom.split_y.is_finite(), "split_y must be finite")?;
    check(
        geom.margin_cm.is_finite() && geom.margin_cm >= 0.0,
        "margin_cm must be ≥ 0",
    )?;
    let phi_deg = geom.interface.phi_deg;
    check(
        phi_deg.is_finite() && phi_deg > 0.0 && phi_deg <= 90.0,
        "phi_deg must be in (0, 90]",
    )?;
    check(
        geom.interface.surface_y.is_finite(),
        "surface_y must be finite",
    )?;
    let (sin, cos) = phi_deg.to_radians().sin_cos();
    let line = Line {
        sin,
        cos,
        d: h * cos + geom.interface.surface_y * sin,
    };
    let side = match geom.split_side {
        SplitSide::Below => -1.0,
        SplitSide::Above => 1.0,
    };
    let usable = |&&(z, y): &&(f64, f64)| {
        z.is_finite() && y.is_finite() && z >= EDGE_EXCLUSION_CM && z <= h - EDGE_EXCLUSION_CM
    };
    let near: Vec<(f64, f64)> = centre
        .iter()
        .filter(usable)
        .filter(|p| side * line.g(p.1, p.0) > geom.margin_cm)
        .copied()
        .collect();
    let far: Vec<(f64, f64)> = centre
        .iter()
        .filter(usable)
        .filter(|p| -side * line.g(p.1, p.0) > geom.margin_cm)
        .copied()
        .collect();
    if near.len() < MIN_POINTS || far.len() < MIN_POINTS {
        return Err(SnellError::TooFewPoints {
            split_side: near.len(),
            far_side: far.len(),
        });
    }
    let b_far =
        straight_slope(&far).ok_or(SnellError::Degenerate("far-side rows at one height"))?;
    let alpha = line
        .incidence(b_far, 1.0)
        .ok_or(SnellError::Degenerate("far-side direction"))?;
    let catenary = geom
        .method
        .map_or(geom.hydrostatic, |m| m == SnellMethod::Catenary);
    let rotated = geom.hydrostatic
        && geom.split_side == SplitSide::Below
        && geom.densities.below != geom.densities.above;
    let (beta, method) = if catenary && rotated {
        // The tilted overburden (docs/model.md §4.11): the same one-parameter
        // catenary pinned at the split, in the frame (s, t) whose depth s is
        // p / |∇p|.
        let ov = Overhung::of_interface(
            geom.densities.below,
            geom.densities.above,
            phi_deg,
            geom.interface.surface_y,
            h,
        );
        let (s_s, t_s) = ov.st([geom.split_y, 0.0]);
        let rows: Vec<(f64, f64)> = near
            .iter()
            .map(|&(z, y)| {
                let (s, t) = ov.st([y, z]);
                (s_s - s, t)
            })
            .collect();
        let c = fit_catenary(&rows, s_s, t_s).ok_or(SnellError::Degenerate("catenary fit"))?;
        let at = |s: f64| ov.point(s, t_s + signed_offset(c, s_s, s));
        let s_x = first_crossing(c.abs(), s_s, |s| {
            let p = at(s);
            line.g(p[0], p[1])
        })
        .ok_or(SnellError::NoCatenaryCrossing)?;
        let tilt = (c.abs() / s_x).min(1.0).asin();
        let (ts, tc) = (c.signum() * tilt.sin(), tilt.cos());
        let d = [
            ts * ov.e_perp[0] + tc * ov.e[0],
            ts * ov.e_perp[1] + tc * ov.e[1],
        ];
        let beta = line
            .incidence(d[0], d[1])
            .ok_or(SnellError::Degenerate("catenary direction"))?;
        (beta, SnellMethod::Catenary)
    } else if catenary {
        let c =
            fit_catenary(&near, h, geom.split_y).ok_or(SnellError::Degenerate("catenary fit"))?;
        let u_x =
            catenary_crossing(&line, c, h, geom.split_y).ok_or(SnellError::NoCatenaryCrossing)?;
        let tilt = (c.abs() / u_x).min(1.0).asin();
        let beta = line
            .incidence(c.signum() * tilt.sin(), tilt.cos())
            .ok_or(SnellError::Degenerate("catenary direction"))?;
        (beta, SnellMethod::Catenary)
    } else {
        let b_near =
            straight_slope(&near).ok_or(SnellError::Degenerate("split-side rows at one height"))?;
        let beta = line
            .incidence(b_near, 1.0)
            .ok_or(SnellError::Degenerate("split-side direction"))?;
        (beta, SnellMethod::Straight)
    };
    let ratio = alpha.sin() / beta.sin();
    if !ratio.is_finite() {
        return Err(SnellError::Degenerate("β = 0: the ratio is undefined"));
    }
    Ok(SnellFit {
        alpha_deg: alpha.to_degrees(),
        beta_deg: beta.to_degrees(),
        ratio,
        method,
        points_split_side: near.len(),
        points_far_side: far.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exact::continuum::{self, ContinuumCell, Crossing};

    const N: f64 = 1.63;

    /// Centre line sampled from a polyline ([y, z] points) at the row
    /// centres of a 0.05 cm grid, by linear interpolation.
    fn rows_from_path(path: &[[f64; 2]], h: f64) -> Vec<(f64, f64)> {
        let nz = (h / 0.05).round() as usize;
        (0..nz)
            .filter_map(|k| {
                let z = (k as f64 + 0.5) * 0.05;
                path.windows(2).find_map(|w| {
                    let (p, q) = (w[0], w[1]);
                    let (lo, hi) = (p[1].min(q[1]), p[1].max(q[1]));
                    if z < lo || z > hi || hi == lo {
                        return None;
                    }
                    let t = (z - p[1]) / (q[1] - p[1]);
                    Some((z, p[0] + t * (q[0] - p[0])))
                })
            })
            .collect()
    }

    fn geometry(phi: f64, yt: f64, grav: bool, side: SplitSide) -> SnellGeometry {
        SnellGeometry {
            height: 4.5,
            split_y: 0.0,
            interface: Interface {
                phi_deg: phi,
                surface_y: yt,
            },
            hydrostatic: grav,
            margin_cm: DEFAULT_MARGIN_CM,
            split_side: side,
            method: None,
            densities: Densities::default(),
        }
    }

    fn continuum_zone(
        phi: f64,
        yt: f64,
        grav: bool,
        mu_below: f64,
        mu_above: f64,
    ) -> continuum::ContinuumSolution {
        continuum::solve(&ContinuumCell {
            width: 8.0,
            height: 4.5,
            split_y: 0.0,
            hydrostatic: grav,
            mu_below,
            mu_above,
            interface: Some(Interface {
                phi_deg: phi,
                surface_y: yt,
            }),
        })
        .expect("solvable")
    }

    #[test]
    fn straight_snell_lines_are_recovered_exactly() {
        // Crossing heights that leave ≥ 10 rows beyond the 0.45 cm margin on
        // both sides (the vertical far side departs from a steep interface
        // at rate cos φ, so steep φ needs a low crossing).
        for (phi, z_c) in [
            (30.0, 2.25),
            (40.0, 2.25),
            (50.0, 2.25),
            (60.0, 2.25),
            (70.0, 1.5),
            (75.0, 1.2),
        ] {
            let yt = continuum::surface_y_for_crossing(4.5, 0.0, phi, N, z_c, false).expect("yt");
            let sol = continuum_zone(phi, yt, false, N, 1.0);
            assert_eq!(sol.crossing, Crossing::Refracted);
            let fit = measure(
                &rows_from_path(&sol.path, 4.5),
                &geometry(phi, yt, false, SplitSide::Below),
            )
            .expect("fit");
            assert_eq!(fit.method, SnellMethod::Straight);
            assert!((fit.ratio - N).abs() < 1e-9, "φ={phi}: {}", fit.ratio);
            assert!((fit.alpha_deg - phi).abs() < 1e-9);
            assert!((fit.beta_deg - (phi.to_radians().sin() / N).asin().to_degrees()).abs() < 1e-9);
            assert!(fit.points_split_side >= 10 && fit.points_far_side >= 10);
        }
    }

    /// With different densities the split side of a noise-free zone is a
    /// rotated catenary (docs/model.md §4.11): the density-aware fit
    /// recovers the friction ratio on it, while the vertical catenary of
    /// p = H − z (densities withheld from the fit) and the chord do not.
    #[test]
    fn rotated_catenary_zones_are_recovered() {
        let (mc, mg) = (33.2f64.to_radians().tan(), 21.9f64.to_radians().tan());
        for (phi, yt, rho) in [
            (74.0, 0.0, (1.6, 1.0)),
            (74.0, 0.0, (1.0, 1.1)),
            (60.0, 0.0, (1.6, 1.0)),
            (70.0, -0.2, (1.3, 1.0)),
        ] {
            let densities = Densities {
                below: rho.0,
                above: rho.1,
            };
            let cell = ContinuumCell {
                width: 4.2,
                height: 4.5,
                split_y: 0.0,
                hydrostatic: true,
                mu_below: mc,
                mu_above: mg,
                interface: Some(Interface {
                    phi_deg: phi,
                    surface_y: yt,
                }),
            };
            let sol = continuum::solve_with_densities(&cell, densities).expect("solvable");
            assert_eq!(sol.crossing, Crossing::Refracted);
            let rows = rows_from_path(&sol.path, 4.5);
            let geom = SnellGeometry {
                densities,
                ..geometry(phi, yt, true, SplitSide::Below)
            };
            let fit = measure(&rows, &geom).expect("fit");
            assert_eq!(fit.method, SnellMethod::Catenary);
            let expect = mc / mg;
            assert!(
                (fit.ratio - expect).abs() < 1e-4 * expect,
                "φ={phi} ρ={rho:?}: {} vs {expect}",
                fit.ratio
            );
            let plain = measure(&rows, &geometry(phi, yt, true, SplitSide::Below)).expect("fit");
            let chord = measure(
                &rows,
                &SnellGeometry {
                    method: Some(SnellMethod::Straight),
                    ..geom
                },
            )
            .expect("fit");
            eprintln!(
                "φ={phi} ρ={rho:?}: rotated {:.5}, vertical catenary {:.4}, chord {:.4} (true {expect:.4})",
                fit.ratio, plain.ratio, chord.ratio
            );
            assert!((plain.ratio / expect - 1.0).abs() > 1e-2, "{}", plain.ratio);
        }
    }

    #[test]
    fn catenary_zones_are_recovered() {
        // High friction below (bends toward +y) and the mirror case of a
        // low-friction split (bends toward −y, ratio 1/n).
        let mut cases = Vec::new();
        for (phi, z_c) in [
            (50.0, 1.5),
            (60.0, 1.5),
            (70.0, 1.5),
            (74.0, 1.2),
            (78.0, 0.9),
        ] {
            let yt = continuum::surface_y_for_crossing(4.5, 0.0, phi, N, z_c, true).expect("yt");
            cases.push((phi, yt, N, 1.0, N));
        }
        for (phi, z_c) in [(20.0, 2.0), (30.0, 2.0), (35.0, 2.0)] {
            let yt =
                continuum::surface_y_for_crossing(4.5, 0.0, phi, 1.0 / N, z_c, true).expect("yt");
            cases.push((phi, yt, 1.0, N, 1.0 / N));
        }
        for (phi, yt, mu_below, mu_above, expect) in cases {
            let sol = continuum_zone(phi, yt, true, mu_below, mu_above);
            assert_eq!(sol.crossing, Crossing::Refracted);
            let fit = measure(
                &rows_from_path(&sol.path, 4.5),
                &geometry(phi, yt, true, SplitSide::Below),
            )
            .expect("fit");
            assert_eq!(fit.method, SnellMethod::Catenary);
            // The rows are linear interpolations of the 257-point polyline:
            // ~1e-6 relative error, far inside the required 1e-3.
            assert!(
                (fit.ratio - expect).abs() < 1e-5 * expect,
                "φ={phi}: {} vs {expect}",
                fit.ratio
            );
            let beta = sol.beta_deg.expect("β");
            assert!(
                (fit.beta_deg - beta).abs() < 1e-3,
                "φ={phi}: β {} vs {beta}",
                fit.beta_deg
            );
        }
    }

    #[test]
    fn small_centre_line_noise_gives_a_small_error() {
        // ±0.01 cm deterministic jitter on every row (≈ the statistical error
        // of a 2000-realisation centre line, docs/model.md §2.5).
        let mut state = 0x1234_5678_9abc_def1_u64;
        let mut jitter = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            0.02 * ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
        };
        for (phi, grav, z_c) in [(60.0, false, 2.25), (60.0, true, 1.5), (74.0, true, 1.2)] {
            let yt = continuum::surface_y_for_crossing(4.5, 0.0, phi, N, z_c, grav).expect("yt");
            let sol = continuum_zone(phi, yt, grav, N, 1.0);
            let rows: Vec<(f64, f64)> = rows_from_path(&sol.path, 4.5)
                .into_iter()
                .map(|(z, y)| (z, y + jitter()))
                .collect();
            let fit = measure(&rows, &geometry(phi, yt, grav, SplitSide::Below)).expect("fit");
            assert!(
                (fit.ratio / N - 1.0).abs() < 0.02,
                "φ={phi} grav={grav}: {}",
                fit.ratio
            );
        }
    }

    #[test]
    fn straight_line_through_the_interface_gives_ratio_one() {
        // n = 1: one straight tilted line crosses the interface unbent.
        for (phi, slope) in [(60.0, 0.3), (45.0, -0.2), (30.0, 0.0), (70.0, 0.4)] {
            let pts: Vec<(f64, f64)> = (0..90)
                .map(|k| {
                    let z = (k as f64 + 0.5) * 0.05;
                    (z, 0.1 + slope * z)
                })
                .collect();
            // Interface through the line's point at z = 2.
            let p: f64 = f64::to_radians(phi);
            let yt = 0.1 + slope * 2.0 - 2.5 * p.cos() / p.sin();
            let fit = measure(&pts, &geometry(phi, yt, false, SplitSide::Below)).expect("fit");
            assert!((fit.ratio - 1.0).abs() < 1e-12, "φ={phi}: {}", fit.ratio);
            assert!((fit.alpha_deg - fit.beta_deg).abs() < 1e-9);
        }
    }

    #[test]
    fn split_above_uses_the_other_side() {
        // The same n = 1 line with the split declared above: sides swap.
        let pts: Vec<(f64, f64)> = (0..90)
            .map(|k| {
                let z = (k as f64 + 0.5) * 0.05;
                (z, 1.8 - 0.2 * z)
            })
            .collect();
        let below = measure(&pts, &geometry(60.0, 0.0, false, SplitSide::Below));
        let above = measure(&pts, &geometry(60.0, 0.0, false, SplitSide::Above)).expect("fit");
        let below = below.expect("fit");
        assert_eq!(below.points_split_side, above.points_far_side);
        assert_eq!(below.points_far_side, above.points_split_side);
        assert!((above.ratio - 1.0).abs() < 1e-12);
    }

    #[test]
    fn too_few_points_is_an_error() {
        // A vertical zone that never crosses the interface (deflection-like):
        // nothing on the far side.
        let pts: Vec<(f64, f64)> = (0..90).map(|k| ((k as f64 + 0.5) * 0.05, -1.5)).collect();
        let e = measure(&pts, &geometry(60.0, 0.0, false, SplitSide::Below)).expect_err("too few");
        assert!(
            matches!(e, SnellError::TooFewPoints { far_side: 0, .. }),
            "{e:?}"
        );
        assert!(matches!(
            measure(&pts[..2], &geometry(60.0, -3.0, true, SplitSide::Below)),
            Err(SnellError::TooFewPoints { .. })
        ));
        assert!(matches!(
            measure(&[], &geometry(60.0, 0.0, false, SplitSide::Below)),
            Err(SnellError::TooFewPoints {
                split_side: 0,
                far_side: 0
            })
        ));
        // Rows within the margin are excluded.
        let sol = continuum_zone(60.0, 0.0, false, N, 1.0);
        let rows = rows_from_path(&sol.path, 4.5);
        let mut g = geometry(60.0, 0.0, false, SplitSide::Below);
        g.margin_cm = 5.0;
        assert!(matches!(
            measure(&rows, &g),
            Err(SnellError::TooFewPoints { .. })
        ));
    }

    #[test]
    fn bad_input_does_not_panic() {
        let pts: Vec<(f64, f64)> = (0..90)
            .map(|k| ((k as f64 + 0.5) * 0.05, f64::NAN))
            .collect();
        assert!(measure(&pts, &geometry(60.0, 0.0, true, SplitSide::Below)).is_err());
        let mut g = geometry(60.0, 0.0, false, SplitSide::Below);
        g.interface.phi_deg = 0.0;
        assert!(matches!(measure(&[], &g), Err(SnellError::InvalidInput(_))));
        g = geometry(60.0, 0.0, false, SplitSide::Below);
        g.height = f64::INFINITY;
        assert!(matches!(measure(&[], &g), Err(SnellError::InvalidInput(_))));
        // Normal-incidence split side (β = 0): ratio undefined.
        let phi: f64 = 60.0;
        let slope = phi.to_radians().tan();
        let pts: Vec<(f64, f64)> = (0..90)
            .map(|k| {
                let z = (k as f64 + 0.5) * 0.05;
                (z, slope * z)
            })
            .collect();
        let r = measure(&pts, &geometry(phi, -0.5, false, SplitSide::Below));
        assert!(matches!(r, Err(SnellError::Degenerate(_))), "{r:?}");
        // Fuzz: arbitrary wiggly lines and geometries.
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for k in 0..200 {
            let pts: Vec<(f64, f64)> = (0..90)
                .map(|j| {
                    let z = (j as f64 + 0.5) * 0.05;
                    (z, 4.0 * (next() - 0.5) + z * (next() - 0.5))
                })
                .collect();
            let g = SnellGeometry {
                height: 0.5 + 5.0 * next(),
                split_y: 2.0 * (next() - 0.5),
                interface: Interface {
                    phi_deg: 0.1 + 89.9 * next(),
                    surface_y: 4.0 * (next() - 0.5),
                },
                hydrostatic: k % 2 == 0,
                method: None,
                densities: Densities {
                    below: 0.5 + next(),
                    above: 0.5 + next(),
                },
                margin_cm: next(),
                split_side: if k % 3 == 0 {
                    SplitSide::Above
                } else {
                    SplitSide::Below
                },
            };
            if let Ok(f) = measure(&pts, &g) {
                assert!(f.ratio.is_finite() && f.alpha_deg >= 0.0 && f.beta_deg <= 90.0);
            }
        }
    }

    #[test]
    fn json_keys() {
        let sol = continuum_zone(60.0, 0.0, false, N, 1.0);
        let fit = measure(
            &rows_from_path(&sol.path, 4.5),
            &geometry(60.0, 0.0, false, SplitSide::Below),
        )
        .expect("fit");
        let v = serde_json::to_value(fit).expect("json");
        assert_eq!(v["method"], "straight");
        for key in [
            "alpha_deg",
            "beta_deg",
            "ratio",
            "points_split_side",
            "points_far_side",
        ] {
            assert!(v.get(key).is_some(), "{key}");
        }
    }
}
