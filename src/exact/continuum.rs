//! Noise-free (continuum) shear zone: the path from the split to the free
//! surface that minimises ∫ μ p dl (docs/model.md §2.1, §4; bare § below refer to it).
//!
//! Input: a [`ContinuumCell`] — cell size, split position, pressure law
//! (uniform p = 1 or hydrostatic p = H − z, §2.2), the friction on each side
//! of an optional straight interface (coordinates of docs/model.md §1.2: the
//! interface passes through T = (y_t, H) with inclination φ and descends
//! toward +y; g(y, z) = y sin φ + z cos φ − (H cos φ + y_t sin φ), g > 0 is
//! "above"). Output: a [`ContinuumSolution`] — exit position, angles of
//! incidence, crossing point, cost and the optimal polyline.
//!
//! Method (all candidates are exact extremals; the cheapest valid one wins):
//!
//! * homogeneous cell: the vertical line (§4.1);
//! * split "below" the interface (the other material B overhangs it):
//!   the vertical in A when it never meets the interface; the refracted
//!   path — straight (§4.2) or inverted catenary (§4.3) in A, Snell's law
//!   μ_A sin β = μ_B sin α at the interface, vertical in B (transversality,
//!   α = φ); the deflected path that stays in A and exits at T (§4.4: the
//!   segment S → T without gravity; with gravity a catenary tangent to the
//!   interface followed by a ride along the interface up to T);
//! * split "above" the interface (B is the wedge on the −y side): the
//!   vertical in A, or, when μ_B < μ_A, a "head-wave" path that meets the
//!   interface at the critical angle sin β = μ_B/μ_A and rides it on the B
//!   side up to T (reported as `deflected`).
//!
//! The gravity refracted and tangent paths come from a bracketing root
//! search of the 1-D crossing equation on u_c ∈ (0, H) (§4.3); every root is
//! a candidate. Candidates must stay inside the cell (|y| ≤ W/2) and cross
//! the interface strictly between bottom and top. On the interface itself the
//! cost density is min(μ_below, μ_above) (the infimum over paths hugging it
//! from either side), which is also what [`path_cost`] uses.
//!
//! Note on the gravity deflected path (docs/model.md §4.4): the criterion
//! (deflected iff μ_high sin φ > μ_low) follows from a contact point; the optimal
//! deflected path does not go vertically up to the interface but follows a
//! catenary that touches it tangentially (tilt 90° − φ) higher up, then rides
//! it to T. For the paper's deflection cell this is 1.2 % cheaper than
//! "vertical, then ride"; the exit is T either way. At φ_c the exit jumps
//! from the tangent point to T while the cost stays continuous.
//!
//! Paths clamped to a side wall or running along the bottom are not
//! considered; when no candidate is valid [`solve`] returns
//! [`ContinuumError::NoValidPath`].

use serde::Serialize;
use std::fmt;

pub(crate) mod density;
pub use density::{
    Densities, DensityError, path_cost_with_densities, pressure_with_densities,
    segment_cost_with_densities, solve_with_densities,
};

/// Number of polyline points used for a catenary arc.
const CATENARY_POINTS: usize = 257;
/// Number of sample intervals of the crossing-equation root bracketing.
const ROOT_SAMPLES: usize = 4000;
/// Relative tolerance (in units of H) for "on the interface" and geometric
/// validity checks.
const GEOM_EPS: f64 = 1e-9;

/// A straight interface between the two materials (docs/model.md §1.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interface {
    /// Inclination φ to the horizontal in degrees, 0 < φ ≤ 90; the interface
    /// descends toward +y.
    pub phi_deg: f64,
    /// y_t (cm): where the interface meets the free surface z = H.
    pub surface_y: f64,
}

/// Input of the continuum solver. Lengths in cm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuumCell {
    /// Cell width W (cm); the cell spans y ∈ [−W/2, W/2].
    pub width: f64,
    /// Filling height H (cm); z ∈ [0, H], z = H is the free surface.
    pub height: f64,
    /// Split position y_s (cm) at the bottom, |y_s| ≤ W/2.
    pub split_y: f64,
    /// `true`: hydrostatic pressure p = H − z; `false`: uniform p = 1.
    pub hydrostatic: bool,
    /// Friction coefficient of the material with g < 0 (the whole cell when
    /// `interface` is `None`).
    pub mu_below: f64,
    /// Friction coefficient of the material with g > 0.
    pub mu_above: f64,
    /// The interface; `None` for a homogeneous cell.
    pub interface: Option<Interface>,
}

/// How the optimal zone relates to the interface.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Crossing {
    /// The zone crosses the interface and obeys Snell's law there.
    Refracted,
    /// The zone follows the interface and exits exactly at T = (y_t, H).
    Deflected,
    /// The zone never meets the interface (or there is none).
    None,
}

/// The noise-free optimal zone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContinuumSolution {
    /// Exit position y at the free surface (cm).
    pub top_cm: f64,
    /// Angle (degrees) between the zone and the interface normal on the side
    /// the zone exits (for a refracted zone α = φ). For the head-wave path of
    /// a split above the interface α = 90° (the zone runs along it). `None`
    /// without a crossing.
    pub alpha_deg: Option<f64>,
    /// Angle (degrees) between the zone and the interface normal on the
    /// split's side, where the zone meets the interface (Snell:
    /// μ_split sin β = μ_far sin α). `None` without a crossing.
    pub beta_deg: Option<f64>,
    /// Point [y, z] (cm) where the zone enters the far material; `None` if it
    /// never does.
    pub crossing_cm: Option<[f64; 2]>,
    /// ∫ μ p dl along the path (cm with p = 1; cm² with p = H − z).
    pub cost: f64,
    /// Classification of the zone.
    pub crossing: Crossing,
    /// The polyline, [y, z] points (cm) from the split to the free surface.
    pub path: Vec<[f64; 2]>,
}

/// Why [`solve`] produced no solution.
#[derive(Debug, Clone, PartialEq)]
pub enum ContinuumError {
    /// An input is non-finite or out of range; the text names it.
    InvalidInput(&'static str),
    /// No candidate path stays inside the cell (e.g. the zone would have to
    /// run along a side wall).
    NoValidPath,
}

impl fmt::Display for ContinuumError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidInput(what) => write!(f, "invalid continuum cell: {what}"),
            Self::NoValidPath => write!(f, "no valid noise-free path inside the cell"),
        }
    }
}

impl std::error::Error for ContinuumError {}

/// The interface line in the cell frame.
#[derive(Debug, Clone, Copy)]
struct Line {
    sin: f64,
    cos: f64,
    /// D = H cos φ + y_t sin φ.
    d: f64,
    /// T = (y_t, H).
    yt: f64,
    phi: f64,
}

impl Line {
    fn new(iface: Interface, h: f64) -> Self {
        let phi = iface.phi_deg.to_radians();
        let (sin, cos) = phi.sin_cos();
        Self {
            sin,
            cos,
            d: h * cos + iface.surface_y * sin,
            yt: iface.surface_y,
            phi,
        }
    }

    /// Signed distance g(y, z) (cm), positive above.
    fn g(&self, y: f64, z: f64) -> f64 {
        y * self.sin + z * self.cos - self.d
    }
}

/// Validated problem with the split's material called A.
#[derive(Debug, Clone, Copy)]
struct Setup {
    w: f64,
    h: f64,
    ys: f64,
    grav: bool,
    /// Friction of the split's material.
    mu_a: f64,
    /// Friction of the other material.
    mu_b: f64,
    line: Line,
    /// Sign of g in A: −1 when the split is below, +1 when above.
    side_a: f64,
}

impl Setup {
    /// ∫ p dz along a vertical from depth `u1` up to depth `u2` (u1 ≥ u2).
    fn vertical_weight(&self, u1: f64, u2: f64) -> f64 {
        if self.grav {
            0.5 * (u1 * u1 - u2 * u2)
        } else {
            u1 - u2
        }
    }

    /// ∫ p dl along a straight segment.
    fn segment_weight(&self, p: [f64; 2], q: [f64; 2]) -> f64 {
        let len = (q[0] - p[0]).hypot(q[1] - p[1]);
        len * pressure(self.grav, self.h, 0.5 * (p[1] + q[1]))
    }

    fn inside_walls(&self, y: f64) -> bool {
        y.abs() <= 0.5 * self.w * (1.0 + GEOM_EPS)
    }

    fn strictly_inside_height(&self, z: f64) -> bool {
        z > GEOM_EPS * self.h && z < self.h * (1.0 - GEOM_EPS)
    }
}

/// A candidate extremal.
#[derive(Debug, Clone)]
struct Candidate {
    path: Vec<[f64; 2]>,
    cost: f64,
    crossing: Crossing,
    crossing_pt: Option<[f64; 2]>,
    alpha: Option<f64>,
    beta: Option<f64>,
}

fn pressure(grav: bool, h: f64, z: f64) -> f64 {
    if grav { h - z } else { 1.0 }
}

/// Horizontal offset of an inverted catenary with apex depth `a` between
/// depth `h` (the bottom) and depth `u`: a [arcosh(h/a) − arcosh(u/a)]
/// (zero for a = 0, the vertical). Requires a ≤ u ≤ h.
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

/// F(u) = ½ u √(u² − a²) + ½ a² arcosh(u/a): ∫ u dl = F(u1) − F(u2) along a
/// catenary arc of apex depth `a` (docs/model.md §4.3).
fn catenary_f(a: f64, u: f64) -> f64 {
    let root = (u * u - a * a).max(0.0).sqrt();
    if a <= 0.0 {
        return 0.5 * u * u;
    }
    0.5 * u * root + 0.5 * a * a * ((u + root) / a).ln()
}

/// Root search for the family of catenaries from S whose tilt from the
/// vertical at the interface has sine `s` toward `sigma` (±1): apex depth
/// a = u s, the arc meets the interface at depth u. Returns every root
/// u ∈ (0, H).
fn family_roots(st: &Setup, s: f64, sigma: f64) -> Vec<f64> {
    let h = st.h;
    let f = |u: f64| {
        let y = st.ys + sigma * catenary_offset(u * s, h, u);
        st.line.g(y, h - u)
    };
    bracket_roots(h, f)
}

/// Every root of `f` on u ∈ (0, h): [`ROOT_SAMPLES`] quadratically spaced
/// samples (dense near u = 0), each sign change bisected.
fn bracket_roots(h: f64, f: impl Fn(f64) -> f64) -> Vec<f64> {
    let mut roots = Vec::new();
    let at = |k: usize| {
        let t = k as f64 / ROOT_SAMPLES as f64;
        (h * t * t).max(h * 1e-12)
    };
    let mut u0 = at(0);
    let mut f0 = f(u0);
    for k in 1..=ROOT_SAMPLES {
        let u1 = at(k);
        let f1 = f(u1);
        if f0 == 0.0 {
            roots.push(u0);
        } else if f0 * f1 < 0.0 {
            let (mut lo, mut hi, mut flo) = (u0, u1, f0);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                let fm = f(mid);
                if fm == 0.0 {
                    lo = mid;
                    hi = mid;
                    break;
                }
                if (fm < 0.0) == (flo < 0.0) {
                    lo = mid;
                    flo = fm;
                } else {
                    hi = mid;
                }
                if hi - lo <= 1e-15 * h {
                    break;
                }
            }
            roots.push(0.5 * (lo + hi));
        }
        u0 = u1;
        f0 = f1;
    }
    // The endpoint u = H is the split itself, never a crossing.
    roots.retain(|&u| u > 0.0 && u < h);
    roots
}

/// Polyline of the catenary arc from S (depth H) up to depth `u_end`.
fn catenary_points(st: &Setup, a: f64, sigma: f64, u_end: f64) -> Vec<[f64; 2]> {
    let n = CATENARY_POINTS;
    (0..n)
        .map(|j| {
            let u = if j + 1 == n {
                u_end
            } else {
                st.h + (u_end - st.h) * j as f64 / (n - 1) as f64
            };
            [st.ys + sigma * catenary_offset(a, st.h, u), st.h - u]
        })
        .collect()
}

/// Does the arc stay strictly on A's side of the interface before its last
/// point (which lies on the interface)? Also checks the side walls.
fn arc_valid(st: &Setup, pts: &[[f64; 2]]) -> bool {
    let tol = 1e3 * GEOM_EPS * st.h.max(1.0);
    let n = pts.len();
    pts.iter().all(|p| st.inside_walls(p[0]))
        && pts
            .iter()
            .take(n.saturating_sub(1))
            .all(|p| st.side_a * st.line.g(p[0], p[1]) >= -tol)
}

fn vertical_candidate(st: &Setup) -> Candidate {
    Candidate {
        path: vec![[st.ys, 0.0], [st.ys, st.h]],
        cost: st.mu_a * st.vertical_weight(st.h, 0.0),
        crossing: Crossing::None,
        crossing_pt: None,
        alpha: None,
        beta: None,
    }
}

/// Split below: refracted candidates (straight or catenary in A, Snell,
/// vertical in B).
fn refracted_candidates(st: &Setup, out: &mut Vec<Candidate>) {
    let l = st.line;
    let sin_beta = l.sin * st.mu_b / st.mu_a;
    if sin_beta.is_nan() || sin_beta > 1.0 {
        return;
    }
    let beta = sin_beta.asin();
    // Tilt of the A segment at the interface, from the vertical, toward +y.
    let theta = l.phi - beta;
    let (alpha_deg, beta_deg) = (Some(l.phi.to_degrees()), Some(beta.to_degrees()));
    if !st.grav {
        let dist = -l.g(st.ys, 0.0);
        if dist <= 0.0 || beta.cos() <= 0.0 {
            return;
        }
        let len = dist / beta.cos();
        let c = [st.ys + len * theta.sin(), len * theta.cos()];
        if !st.strictly_inside_height(c[1]) || !st.inside_walls(c[0]) {
            return;
        }
        out.push(Candidate {
            path: vec![[st.ys, 0.0], c, [c[0], st.h]],
            cost: st.mu_a * len + st.mu_b * (st.h - c[1]),
            crossing: Crossing::Refracted,
            crossing_pt: Some(c),
            alpha: alpha_deg,
            beta: beta_deg,
        });
        return;
    }
    let s = theta.sin().abs();
    let sigma = if theta < 0.0 { -1.0 } else { 1.0 };
    for u in family_roots(st, s, sigma) {
        let a = u * s;
        let mut path = catenary_points(st, a, sigma, u);
        if !arc_valid(st, &path) {
            continue;
        }
        let Some(&c) = path.last() else { continue };
        if !st.strictly_inside_height(c[1]) {
            continue;
        }
        path.push([c[0], st.h]);
        out.push(Candidate {
            path,
            cost: st.mu_a * (catenary_f(a, st.h) - catenary_f(a, u)) + st.mu_b * 0.5 * u * u,
            crossing: Crossing::Refracted,
            crossing_pt: Some(c),
            alpha: alpha_deg,
            beta: beta_deg,
        });
    }
}

/// Split below and the vertical from S meets the interface: the path that
/// stays in A and exits at T (docs/model.md §4.4).
fn deflected_candidates(st: &Setup, out: &mut Vec<Candidate>) {
    let l = st.line;
    let t = [l.yt, st.h];
    if !st.inside_walls(t[0]) {
        return;
    }
    if !st.grav {
        let s = [st.ys, 0.0];
        out.push(Candidate {
            path: vec![s, t],
            cost: st.mu_a * st.segment_weight(s, t),
            crossing: Crossing::Deflected,
            crossing_pt: None,
            alpha: None,
            beta: None,
        });
        return;
    }
    // The ride along the interface is costed with μ_A; only meaningful (and
    // only optimal) when A is the low-friction side.
    if st.mu_a > st.mu_b || l.sin <= 0.0 {
        return;
    }
    // Catenary tangent to the interface: tilt 90° − φ toward −y, sin = cos φ.
    let s = l.cos;
    for u in family_roots(st, s, -1.0) {
        let a = u * s;
        let mut path = catenary_points(st, a, -1.0, u);
        if !arc_valid(st, &path) {
            continue;
        }
        let Some(&p) = path.last() else { continue };
        if !st.strictly_inside_height(p[1]) {
            continue;
        }
        path.push(t);
        out.push(Candidate {
            path,
            cost: st.mu_a * (catenary_f(a, st.h) - catenary_f(a, u))
                + st.mu_a * 0.5 * u * u / l.sin,
            crossing: Crossing::Deflected,
            crossing_pt: None,
            alpha: None,
            beta: None,
        });
    }
}

/// Split above and μ_B < μ_A: reach the interface at the critical angle and
/// ride it on the B side up to T.
fn head_wave_candidates(st: &Setup, out: &mut Vec<Candidate>) {
    let l = st.line;
    if st.mu_b >= st.mu_a || l.sin <= 0.0 {
        return;
    }
    let t = [l.yt, st.h];
    if !st.inside_walls(t[0]) {
        return;
    }
    let beta_c = (st.mu_b / st.mu_a).asin();
    // Tilt from the vertical toward −y at the interface.
    let theta = std::f64::consts::PI - l.phi - beta_c;
    if !(theta > 0.0 && theta < std::f64::consts::FRAC_PI_2) {
        return;
    }
    let (alpha, beta) = (Some(90.0), Some(beta_c.to_degrees()));
    if !st.grav {
        let dist = l.g(st.ys, 0.0);
        if dist <= 0.0 {
            return;
        }
        let len = dist / beta_c.cos();
        let c = [st.ys - len * theta.sin(), len * theta.cos()];
        if !st.strictly_inside_height(c[1]) || !st.inside_walls(c[0]) {
            return;
        }
        out.push(Candidate {
            path: vec![[st.ys, 0.0], c, t],
            cost: st.mu_a * len + st.mu_b * (st.h - c[1]) / l.sin,
            crossing: Crossing::Deflected,
            crossing_pt: Some(c),
            alpha,
            beta,
        });
        return;
    }
    let s = theta.sin();
    for u in family_roots(st, s, -1.0) {
        let a = u * s;
        let mut path = catenary_points(st, a, -1.0, u);
        if !arc_valid(st, &path) {
            continue;
        }
        let Some(&c) = path.last() else { continue };
        if !st.strictly_inside_height(c[1]) {
            continue;
        }
        path.push(t);
        out.push(Candidate {
            path,
            cost: st.mu_a * (catenary_f(a, st.h) - catenary_f(a, u))
                + st.mu_b * 0.5 * u * u / l.sin,
            crossing: Crossing::Deflected,
            crossing_pt: Some(c),
            alpha,
            beta,
        });
    }
}

fn check(ok: bool, what: &'static str) -> Result<(), ContinuumError> {
    if ok {
        Ok(())
    } else {
        Err(ContinuumError::InvalidInput(what))
    }
}

fn validate(cell: &ContinuumCell) -> Result<(), ContinuumError> {
    check(
        cell.width.is_finite() && cell.width > 0.0,
        "width must be > 0",
    )?;
    check(
        cell.height.is_finite() && cell.height > 0.0,
        "height must be > 0",
    )?;
    check(
        cell.split_y.is_finite() && cell.split_y.abs() <= 0.5 * cell.width,
        "split_y must lie inside the cell",
    )?;
    check(
        cell.mu_below.is_finite() && cell.mu_below > 0.0,
        "mu_below must be > 0",
    )?;
    check(
        cell.mu_above.is_finite() && cell.mu_above > 0.0,
        "mu_above must be > 0",
    )?;
    if let Some(i) = cell.interface {
        check(
            i.phi_deg.is_finite() && i.phi_deg > 0.0 && i.phi_deg <= 90.0,
            "phi_deg must be in (0, 90]",
        )?;
        check(i.surface_y.is_finite(), "surface_y must be finite")?;
    }
    Ok(())
}

/// Solve the noise-free problem: the path from the split (y_s, 0) to any
/// point of the free surface z = H that minimises ∫ μ p dl.
///
/// Errors: [`ContinuumError::InvalidInput`] for non-finite or out-of-range
/// inputs, [`ContinuumError::NoValidPath`] when every candidate leaves the
/// cell.
pub fn solve(cell: &ContinuumCell) -> Result<ContinuumSolution, ContinuumError> {
    validate(cell)?;
    let (h, w, ys, grav) = (cell.height, cell.width, cell.split_y, cell.hydrostatic);
    let mut cands = Vec::new();
    match cell.interface {
        None => {
            // Placeholder line: only the vertical candidate is built, and it
            // never looks at the interface.
            let line = Line::new(
                Interface {
                    phi_deg: 90.0,
                    surface_y: 0.5 * w,
                },
                h,
            );
            let st = Setup {
                w,
                h,
                ys,
                grav,
                mu_a: cell.mu_below,
                mu_b: cell.mu_below,
                line,
                side_a: -1.0,
            };
            cands.push(vertical_candidate(&st));
        }
        Some(iface) => {
            let line = Line::new(iface, h);
            let g_split = line.g(ys, 0.0);
            let eps = GEOM_EPS * h;
            if g_split <= eps {
                // Split below (A = below, B = above, B overhangs).
                let st = Setup {
                    w,
                    h,
                    ys,
                    grav,
                    mu_a: cell.mu_below,
                    mu_b: cell.mu_above,
                    line,
                    side_a: -1.0,
                };
                // The vertical from S stays in A iff it reaches the surface
                // at or left of T.
                if line.g(ys, h) <= eps {
                    cands.push(vertical_candidate(&st));
                } else {
                    deflected_candidates(&st, &mut cands);
                }
                refracted_candidates(&st, &mut cands);
            }
            if g_split >= -eps {
                // Split above (A = above, B = the wedge on the −y side).
                let st = Setup {
                    w,
                    h,
                    ys,
                    grav,
                    mu_a: cell.mu_above,
                    mu_b: cell.mu_below,
                    line,
                    side_a: 1.0,
                };
                cands.push(vertical_candidate(&st));
                head_wave_candidates(&st, &mut cands);
            }
        }
    }
    let best = cands
        .into_iter()
        .filter(|c| {
            c.cost.is_finite() && c.path.iter().all(|p| p[0].is_finite() && p[1].is_finite())
        })
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .ok_or(ContinuumError::NoValidPath)?;
    let top_cm = best.path.last().map_or(ys, |p| p[0]);
    Ok(ContinuumSolution {
        top_cm,
        alpha_deg: best.alpha,
        beta_deg: best.beta,
        crossing_cm: best.crossing_pt,
        cost: best.cost,
        crossing: best.crossing,
        path: best.path,
    })
}

/// Friction at (y, z); exactly on the interface the smaller of the two.
fn mu_at(cell: &ContinuumCell, y: f64, z: f64) -> f64 {
    match cell.interface {
        None => cell.mu_below,
        Some(i) => {
            let g = Line::new(i, cell.height).g(y, z);
            let eps = GEOM_EPS * cell.height.max(1.0);
            if g < -eps {
                cell.mu_below
            } else if g > eps {
                cell.mu_above
            } else {
                cell.mu_below.min(cell.mu_above)
            }
        }
    }
}

/// Exact ∫ μ p dl along the straight segment `p` → `q` ([y, z] in cm): the
/// segment is split where it crosses the interface and each piece uses its
/// midpoint friction and pressure (exact, as p is linear along a segment).
pub fn segment_cost(cell: &ContinuumCell, p: [f64; 2], q: [f64; 2]) -> f64 {
    let mut cuts = vec![0.0, 1.0];
    if let Some(i) = cell.interface {
        let line = Line::new(i, cell.height);
        let (gp, gq) = (line.g(p[0], p[1]), line.g(q[0], q[1]));
        if gp * gq < 0.0 {
            cuts.insert(1, gp / (gp - gq));
        }
    }
    let len = (q[0] - p[0]).hypot(q[1] - p[1]);
    cuts.windows(2)
        .map(|win| {
            let (t0, t1) = (win[0], win[1]);
            let tm = 0.5 * (t0 + t1);
            let (ym, zm) = (p[0] + tm * (q[0] - p[0]), p[1] + tm * (q[1] - p[1]));
            mu_at(cell, ym, zm) * pressure(cell.hydrostatic, cell.height, zm) * len * (t1 - t0)
        })
        .sum()
}

/// ∫ μ p dl along a polyline of [y, z] points (cm), by [`segment_cost`].
pub fn path_cost(cell: &ContinuumCell, path: &[[f64; 2]]) -> f64 {
    path.windows(2)
        .map(|w| segment_cost(cell, w[0], w[1]))
        .sum()
}

/// Inverse problem for choosing geometries (docs/model.md §4.2, §4.3, §5.7):
/// the interface offset y_t (cm) for which the refracted zone of a split at
/// `split_y`, below an interface of inclination `phi_deg`, crosses it at
/// height `crossing_z` (cm), with index `n` = μ_split / μ_far. `None` when
/// no refracted zone exists (sin φ / n > 1) or an input is out of range.
/// Whether that zone is the global optimum must be checked with [`solve`].
pub fn surface_y_for_crossing(
    height: f64,
    split_y: f64,
    phi_deg: f64,
    n: f64,
    crossing_z: f64,
    hydrostatic: bool,
) -> Option<f64> {
    let finite = [height, split_y, phi_deg, n, crossing_z]
        .iter()
        .all(|v| v.is_finite());
    if !finite || height <= 0.0 || n <= 0.0 || !(phi_deg > 0.0 && phi_deg <= 90.0) {
        return None;
    }
    if !(crossing_z > 0.0 && crossing_z < height) {
        return None;
    }
    let phi = phi_deg.to_radians();
    let sin_beta = phi.sin() / n;
    if sin_beta > 1.0 {
        return None;
    }
    let theta = phi - sin_beta.asin();
    let u_c = height - crossing_z;
    let y_c = if hydrostatic {
        let a = u_c * theta.sin().abs();
        split_y + theta.signum() * catenary_offset(a, height, u_c)
    } else {
        split_y + crossing_z * theta.tan()
    };
    Some(y_c - u_c * phi.cos() / phi.sin())
}

/// Test oracle: Dijkstra on a square grid of spacing `h` over the cell,
/// every primitive step with |Δi|, |Δj| ≤ `reach`, each bond costing
/// `cost(from, to)` (integrated exactly by the caller's segment cost), from
/// the node at the split to the cheapest top node. Returns (cost, top y).
/// Every grid path is an admissible path, so its optimum can only lie above
/// the continuum optimum, by at most the stencil's anisotropy (docs/model.md
/// §4.7, §6.1).
#[cfg(test)]
pub(crate) fn grid_dijkstra(
    c: &ContinuumCell,
    h: f64,
    reach: i64,
    cost: impl Fn([f64; 2], [f64; 2]) -> f64,
) -> (f64, f64) {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    fn gcd(a: i64, b: i64) -> i64 {
        if b == 0 { a.abs() } else { gcd(b, a % b) }
    }
    let ny = (c.width / h).round() as i64 + 1;
    let nz = (c.height / h).round() as i64 + 1;
    let pos = |i: i64, j: i64| [-0.5 * c.width + i as f64 * h, j as f64 * h];
    let idx = |i: i64, j: i64| (j * ny + i) as usize;
    let mut stencil = Vec::new();
    for a in -reach..=reach {
        for b in -reach..=reach {
            if (a, b) != (0, 0) && gcd(a, b) == 1 {
                stencil.push((a, b));
            }
        }
    }
    let mut dist = vec![f64::INFINITY; (ny * nz) as usize];
    let si = ((c.split_y + 0.5 * c.width) / h).round() as i64;
    dist[idx(si, 0)] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push((Reverse(0u64), si, 0i64));
    while let Some((Reverse(dbits), i, j)) = heap.pop() {
        let d = f64::from_bits(dbits);
        if d > dist[idx(i, j)] || j == nz - 1 {
            continue;
        }
        for &(a, b) in &stencil {
            let (i2, j2) = (i + a, j + b);
            if i2 < 0 || i2 >= ny || j2 < 0 || j2 >= nz || (j == 0 && j2 == 0) {
                continue;
            }
            let nd = d + cost(pos(i, j), pos(i2, j2));
            if nd < dist[idx(i2, j2)] {
                dist[idx(i2, j2)] = nd;
                heap.push((Reverse(nd.to_bits()), i2, j2));
            }
        }
    }
    let (mut best, mut top) = (f64::INFINITY, f64::NAN);
    for i in 0..ny {
        if dist[idx(i, nz - 1)] < best {
            best = dist[idx(i, nz - 1)];
            top = pos(i, nz - 1)[0];
        }
    }
    (best, top)
}

#[cfg(test)]
mod tests {
    use super::*;

    const N: f64 = 1.63;

    fn cell(h: f64, phi: f64, yt: f64, grav: bool, mu_below: f64, mu_above: f64) -> ContinuumCell {
        ContinuumCell {
            width: 4.2,
            height: h,
            split_y: 0.0,
            hydrostatic: grav,
            mu_below,
            mu_above,
            interface: Some(Interface {
                phi_deg: phi,
                surface_y: yt,
            }),
        }
    }

    /// Refraction cell of the tables: split in the high-friction material
    /// below (μ = n), μ = 1 above.
    fn refr(h: f64, phi: f64, yt: f64, grav: bool) -> ContinuumCell {
        cell(h, phi, yt, grav, N, 1.0)
    }

    /// Deflection cell: split in the low-friction material below.
    fn defl(h: f64, phi: f64, yt: f64, grav: bool) -> ContinuumCell {
        cell(h, phi, yt, grav, 1.0, N)
    }

    fn solved(c: &ContinuumCell) -> ContinuumSolution {
        let s = solve(c).expect("solvable");
        check_invariants(c, &s);
        s
    }

    /// Path starts at the split, ends on the top, stays in the cell, and the
    /// reported cost equals the quadrature along the reported path.
    fn check_invariants(c: &ContinuumCell, s: &ContinuumSolution) {
        let first = s.path.first().expect("non-empty");
        let last = s.path.last().expect("non-empty");
        assert_eq!(*first, [c.split_y, 0.0]);
        assert!((last[1] - c.height).abs() < 1e-12);
        assert_eq!(last[0], s.top_cm);
        for p in &s.path {
            assert!(p[0].abs() <= 0.5 * c.width + 1e-9, "{p:?}");
            assert!(p[1] >= -1e-12 && p[1] <= c.height + 1e-12, "{p:?}");
        }
        let q = path_cost(c, &s.path);
        assert!(
            ((q - s.cost) / s.cost).abs() < 1e-3,
            "cost {} vs quadrature {q}",
            s.cost
        );
        // The polyline is fine enough for a much tighter agreement.
        assert!(
            ((q - s.cost) / s.cost).abs() < 1e-5,
            "cost {} vs {q}",
            s.cost
        );
    }

    #[test]
    fn homogeneous_is_vertical_for_both_pressure_laws() {
        for grav in [false, true] {
            let c = ContinuumCell {
                width: 4.2,
                height: 4.5,
                split_y: 0.3,
                hydrostatic: grav,
                mu_below: 0.5,
                mu_above: 0.9,
                interface: None,
            };
            let s = solved(&c);
            assert_eq!(s.top_cm, 0.3);
            assert_eq!(s.crossing, Crossing::None);
            assert_eq!(s.alpha_deg, None);
            let expect = if grav {
                0.5 * 4.5 * 4.5 * 0.5
            } else {
                0.5 * 4.5
            };
            assert!((s.cost - expect).abs() < 1e-12);
        }
    }

    /// docs/model.md Table 4.2: (φ, β, y_top H = 4.5, y_top H = 4.2).
    const TABLE_4_2: [(f64, f64, f64, f64); 7] = [
        (40.0, 23.23, 1.0826, 1.0105),
        (50.0, 28.03, 1.2259, 1.1442),
        (60.0, 32.09, 1.2430, 1.1602),
        (70.0, 35.20, 1.0749, 1.0032),
        (74.0, 36.14, 0.9427, 0.8798),
        (80.0, 37.17, 0.6667, 0.6222),
        (85.0, 37.67, 0.3643, 0.3400),
    ];

    #[test]
    fn table_4_2_no_gravity() {
        for (phi, beta, top45, top42) in TABLE_4_2 {
            for (h, top) in [(4.5, top45), (4.2, top42)] {
                let s = solved(&refr(h, phi, 0.0, false));
                assert_eq!(s.crossing, Crossing::Refracted, "φ = {phi}");
                assert!((s.top_cm - top).abs() < 1e-4, "φ={phi} H={h}: {}", s.top_cm);
                assert!((s.beta_deg.expect("β") - beta).abs() < 0.006);
                assert!((s.alpha_deg.expect("α") - phi).abs() < 1e-12);
                // Snell at the crossing: n sin β = sin α.
                let (a, b) = (s.alpha_deg.expect("α"), s.beta_deg.expect("β"));
                assert!((a.to_radians().sin() / b.to_radians().sin() - N).abs() < 1e-12);
                // Closed form y_top = D (sin φ − cos φ tan β).
                let p = phi.to_radians();
                let d = h * p.cos();
                let closed = d * (p.sin() - p.cos() * b.to_radians().tan());
                assert!((s.top_cm - closed).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn table_4_2_extra_checks() {
        for (phi, yt, top) in [
            (74.0, -0.5, 0.5774),
            (74.0, 0.5, 1.3079),
            (60.0, -0.5, 1.0038),
            (60.0, 0.5, 1.4822),
            (30.0, 0.0, 0.8608),
        ] {
            let s = solved(&refr(4.5, phi, yt, false));
            assert_eq!(s.crossing, Crossing::Refracted);
            assert!(
                (s.top_cm - top).abs() < 1e-4,
                "φ={phi} y_t={yt}: {}",
                s.top_cm
            );
        }
    }

    /// docs/model.md §4.6 near-degenerate case: φ = 80°, y_t = +1.69 (no gravity):
    /// all-vertical 7.34 vs refracted 7.25.
    #[test]
    fn near_degenerate_case_costs() {
        let c = refr(4.5, 80.0, 1.69, false);
        let s = solved(&c);
        assert_eq!(s.crossing, Crossing::Refracted);
        assert!((s.cost - 7.25).abs() < 0.005, "{}", s.cost);
        assert!((N * 4.5 - 7.335).abs() < 1e-9);
    }

    /// docs/model.md Table 4.3 (H = 4.5): φ, y_top, z_c, θ0, θc, chord angle,
    /// sin φ / sin(φ − chord), y_top at H = 4.2.
    /// (φ, y_top, z_c, θ0, θc, chord, chord ratio, y_top at H = 4.2).
    type Row43 = (f64, f64, f64, f64, f64, f64, f64, f64);

    const TABLE_4_3: [Row43; 6] = [
        (50.0, 0.4157, 4.005, 2.36, 21.97, 5.93, 1.101, 0.3880),
        (60.0, 0.7992, 3.116, 8.28, 27.91, 14.39, 1.212, 0.7459),
        (70.0, 0.9251, 1.958, 18.80, 34.80, 25.29, 1.336, 0.8635),
        (74.0, 0.8640, 1.487, 24.26, 37.86, 30.16, 1.388, 0.8064),
        (80.0, 0.6471, 0.830, 33.67, 42.83, 37.94, 1.470, 0.6040),
        (85.0, 0.3619, 0.364, 42.52, 47.33, 44.85, 1.545, 0.3378),
    ];

    #[test]
    fn table_4_3_gravity() {
        for (phi, top, zc, th0, thc, chord, chord_ratio, top42) in TABLE_4_3 {
            let s = solved(&refr(4.5, phi, 0.0, true));
            assert_eq!(s.crossing, Crossing::Refracted, "φ = {phi}");
            assert!((s.top_cm - top).abs() < 1e-4, "φ={phi}: {}", s.top_cm);
            let c = s.crossing_cm.expect("crossing");
            assert!((c[1] - zc).abs() < 6e-4, "φ={phi}: z_c {}", c[1]);
            assert!((c[0] - s.top_cm).abs() < 1e-12);
            let beta = s.beta_deg.expect("β");
            let theta_c = phi - beta;
            assert!((theta_c - thc).abs() < 0.006, "φ={phi}: θc {theta_c}");
            let u_c = 4.5 - c[1];
            let a = u_c * theta_c.to_radians().sin();
            let theta0 = (a / 4.5).asin().to_degrees();
            assert!((theta0 - th0).abs() < 0.006, "φ={phi}: θ0 {theta0}");
            // Take-off angle from the polyline's first segment.
            let p1 = s.path[1];
            let th0_path = p1[0].atan2(p1[1]).to_degrees();
            assert!((th0_path - th0).abs() < 0.05, "φ={phi}: θ0 path {th0_path}");
            let chord_deg = c[0].atan2(c[1]).to_degrees();
            assert!(
                (chord_deg - chord).abs() < 0.006,
                "φ={phi}: chord {chord_deg}"
            );
            let r = phi.to_radians().sin() / (phi - chord_deg).to_radians().sin();
            assert!((r - chord_ratio).abs() < 6e-4, "φ={phi}: chord ratio {r}");

            let s42 = solved(&refr(4.2, phi, 0.0, true));
            assert!(
                (s42.top_cm - top42).abs() < 1e-4,
                "φ={phi} H=4.2: {}",
                s42.top_cm
            );
        }
    }

    #[test]
    fn gravity_crossing_at_one_third_height() {
        // docs/model.md §4.3: φ → (y_t, y_top) for z_c = H/3.
        for (phi, yt, top) in [
            (50.0, -2.039, 0.4787),
            (60.0, -1.114, 0.6179),
            (70.0, -0.303, 0.7889),
            (74.0, 0.009, 0.8689),
            (80.0, 0.476, 1.0049),
        ] {
            let y = surface_y_for_crossing(4.5, 0.0, phi, N, 1.5, true).expect("exists");
            assert!((y - yt).abs() < 6e-4, "φ={phi}: y_t {y}");
            let mut c = refr(4.5, phi, y, true);
            c.width = 8.0;
            let s = solved(&c);
            assert_eq!(s.crossing, Crossing::Refracted);
            let cz = s.crossing_cm.expect("crossing")[1];
            assert!((cz - 1.5).abs() < 1e-9, "φ={phi}: z_c {cz}");
            assert!((s.top_cm - top).abs() < 1e-4, "φ={phi}: y_top {}", s.top_cm);
        }
    }

    #[test]
    fn no_gravity_inverse_puts_crossing_at_mid_height() {
        for phi in [40.0, 50.0, 60.0, 70.0] {
            let y = surface_y_for_crossing(4.5, 0.0, phi, N, 2.25, false).expect("exists");
            let mut c = refr(4.5, phi, y, false);
            c.width = 8.0;
            let s = solved(&c);
            assert_eq!(s.crossing, Crossing::Refracted);
            assert!((s.crossing_cm.expect("crossing")[1] - 2.25).abs() < 1e-9);
        }
    }

    #[test]
    fn gravity_deflection_threshold() {
        let phi_c = (1.0 / N).asin().to_degrees();
        assert!((phi_c - 37.84).abs() < 0.005);
        for yt in [-1.13, -1.15] {
            let s37 = solved(&defl(4.5, 37.0, yt, true));
            assert_eq!(s37.crossing, Crossing::Refracted, "y_t={yt}");
            let b = s37.beta_deg.expect("β").to_radians().sin();
            assert!((b - N * 37f64.to_radians().sin()).abs() < 1e-12);
            for phi in [39.0, 45.0, 59.0, 74.0] {
                let s = solved(&defl(4.5, phi, yt, true));
                assert_eq!(s.crossing, Crossing::Deflected, "φ={phi} y_t={yt}");
                assert_eq!(s.top_cm, yt);
                assert_eq!(s.crossing_cm, None);
                assert_eq!(s.beta_deg, None);
            }
        }
    }

    /// Direct minimisation for a split below with gravity: for each contact
    /// point P on the interface (depth u) the two-point catenary S → P
    /// (apex depth a found by bisection, monotone arcs a ≤ u) plus either the
    /// vertical through the far material (`ride = false`) or the ride along
    /// the interface on the split's side (`ride = true`); minimised over u by
    /// a scan and a golden-section refinement. Returns (cost, exit y, u).
    fn two_point_min(c: &ContinuumCell, ride: bool) -> (f64, f64, f64) {
        let h = c.height;
        let l = Line::new(c.interface.expect("iface"), h);
        let (mu_a, mu_b) = (c.mu_below, c.mu_above);
        let cost = |u: f64| -> (f64, f64) {
            let y_p = l.yt + u * l.cos / l.sin;
            let off = (y_p - c.split_y).abs();
            if catenary_offset(u, h, u) < off {
                return (f64::INFINITY, y_p);
            }
            let (mut lo, mut hi) = (0.0, u);
            for _ in 0..200 {
                let m = 0.5 * (lo + hi);
                if catenary_offset(m, h, u) < off {
                    lo = m;
                } else {
                    hi = m;
                }
            }
            let a = 0.5 * (lo + hi);
            // The arc must stay on the split's side (g ≤ 0) before P.
            let sigma = (y_p - c.split_y).signum();
            // Sampled, plus the arrival direction: g must not decrease at P
            // (otherwise the arc was in B just before P).
            let tilt = (a / u).asin();
            let arriving = l.sin * sigma * tilt.sin() + l.cos * tilt.cos() >= 0.0;
            let inside = arriving
                && (0..200).all(|j| {
                    let uj = h + (u - h) * j as f64 / 200.0;
                    l.g(c.split_y + sigma * catenary_offset(a, h, uj), h - uj) <= 0.0
                });
            if !inside {
                return (f64::INFINITY, y_p);
            }
            let lower = mu_a * (catenary_f(a, h) - catenary_f(a, u));
            if ride {
                (lower + mu_a * 0.5 * u * u / l.sin, l.yt)
            } else {
                (lower + mu_b * 0.5 * u * u, y_p)
            }
        };
        let n = 4000;
        let (mut best, mut bu) = (f64::INFINITY, 0.0);
        for k in 1..n {
            let u = h * k as f64 / n as f64;
            let (e, _) = cost(u);
            if e < best {
                best = e;
                bu = u;
            }
        }
        let (mut lo, mut hi) = ((bu - h / n as f64).max(1e-9), (bu + h / n as f64).min(h));
        let r = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..100 {
            let (x1, x2) = (hi - r * (hi - lo), lo + r * (hi - lo));
            if cost(x1).0 < cost(x2).0 {
                hi = x2;
            } else {
                lo = x1;
            }
        }
        let u = 0.5 * (lo + hi);
        let (e, y) = cost(u);
        (e, y, u)
    }

    #[test]
    fn gravity_crossing_agrees_with_direct_minimisation() {
        let mut cases: Vec<ContinuumCell> = TABLE_4_3
            .iter()
            .map(|row| refr(4.5, row.0, 0.0, true))
            .collect();
        for phi in [20.0, 30.0, 35.0] {
            cases.push(defl(4.5, phi, -1.13, true));
        }
        for c in cases {
            let s = solved(&c);
            let (e, y, _) = two_point_min(&c, false);
            assert_eq!(s.crossing, Crossing::Refracted);
            assert!((e / s.cost - 1.0).abs() < 1e-9, "cost {e} vs {}", s.cost);
            assert!((y - s.top_cm).abs() < 1e-4, "top {y} vs {}", s.top_cm);
            eprintln!("direct minimisation: top {y:.5}, solver {:.5}", s.top_cm);
        }
    }

    #[test]
    fn gravity_deflected_path_is_the_tangent_catenary() {
        for (phi, yt) in [(59.0, -1.15), (45.0, -1.13), (39.0, -0.6)] {
            let c = defl(4.5, phi, yt, true);
            let s = solved(&c);
            let (e, _, u) = two_point_min(&c, true);
            assert_eq!(s.crossing, Crossing::Deflected);
            assert!(
                (e / s.cost - 1.0).abs() < 1e-9,
                "φ={phi}: cost {e} vs {}",
                s.cost
            );
            // The contact point of the optimum is where the arc touches.
            let touch = s.path[s.path.len() - 2];
            assert!(
                (4.5 - touch[1] - u).abs() < 1e-4,
                "φ={phi}: {touch:?} vs u {u}"
            );
        }
    }

    /// docs/model.md §4.7: a design-phase lattice Dijkstra (h = 0.02 cm,
    /// y_t = −1.13) gave exits of −0.50, −0.34, −0.10 cm for φ = 35°, 30°,
    /// 20°; the continuum gives −0.5624, −0.4174, −0.2099 (confirmed by the
    /// direct minimisation above). The cost is flat near the optimum: the
    /// crossing path through the lattice's exit costs only ≤ 0.1 % more, well inside
    /// the stencil anisotropy (0.49 %, §6.1), so the lattice numbers do not
    /// resolve the exit. Check exactly that, and our values.
    #[test]
    fn gravity_crossing_exits_vs_dijkstra_of_physics_md() {
        for (phi, lattice_top, ours) in [
            (35.0, -0.50, -0.5624),
            (30.0, -0.34, -0.4174),
            (20.0, -0.10, -0.2099),
        ] {
            let c = defl(4.5, phi, -1.13, true);
            let s = solved(&c);
            assert_eq!(s.crossing, Crossing::Refracted);
            assert!((s.top_cm - ours).abs() < 1e-4, "φ={phi}: {}", s.top_cm);
            // Cheapest path constrained to exit at the lattice's position:
            // catenary to the crossing point below `lattice_top`, vertical.
            let l = Line::new(c.interface.expect("iface"), 4.5);
            let u = (lattice_top - l.yt) * l.sin / l.cos;
            let off = lattice_top.abs();
            let (mut lo, mut hi) = (0.0, u);
            for _ in 0..200 {
                let m = 0.5 * (lo + hi);
                if catenary_offset(m, 4.5, u) < off {
                    lo = m;
                } else {
                    hi = m;
                }
            }
            let a = 0.5 * (lo + hi);
            let e = catenary_f(a, 4.5) - catenary_f(a, u) + N * 0.5 * u * u;
            let excess = e / s.cost - 1.0;
            assert!(excess > 0.0 && excess < 1.5e-3, "φ={phi}: {excess}");
        }
    }

    /// No-gravity criterion n' sin φ ≥ cos ψ, cos ψ = (H sin φ − y_t cos φ)/√(H² + y_t²).
    fn criterion(phi_deg: f64, yt: f64, h: f64) -> f64 {
        let p = phi_deg.to_radians();
        N * p.sin() - (h * p.sin() - yt * p.cos()) / h.hypot(yt)
    }

    #[test]
    fn no_gravity_deflection_thresholds() {
        for (yt, phi_star, tol) in [
            (-0.3, 6.0, 0.05),
            (-0.6, 11.7, 0.05),
            (-1.13, 20.25, 0.005),
            (-1.15, 20.53, 0.005),
            (-1.5, 24.9, 0.05),
        ] {
            // Threshold from the criterion by bisection.
            let (mut lo, mut hi) = (0.1, 89.0);
            for _ in 0..100 {
                let mid = 0.5 * (lo + hi);
                if criterion(mid, yt, 4.5) >= 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            let exact = 0.5 * (lo + hi);
            assert!((exact - phi_star).abs() < tol, "y_t={yt}: φ* = {exact}");
            for (phi, expect) in [
                (exact - 0.02, Crossing::Refracted),
                (exact + 0.02, Crossing::Deflected),
            ] {
                let s = solved(&defl(4.5, phi, yt, false));
                assert_eq!(s.crossing, expect, "y_t={yt} φ={phi}");
                if expect == Crossing::Deflected {
                    assert_eq!(s.top_cm, yt);
                    assert!((s.cost - 4.5f64.hypot(yt)).abs() < 1e-12);
                }
            }
            // And the solver's own switch agrees with the criterion.
            for phi in [phi_star - 0.3, phi_star + 0.3] {
                let s = solved(&defl(4.5, phi, yt, false));
                let deflected = criterion(phi, yt, 4.5) >= 0.0;
                assert_eq!(
                    s.crossing == Crossing::Deflected,
                    deflected,
                    "y_t={yt} φ={phi}"
                );
            }
        }
    }

    fn mu(repose_deg: f64) -> f64 {
        repose_deg.to_radians().tan()
    }

    #[test]
    fn paper_refraction_preset() {
        let s = solved(&cell(4.5, 74.0, 0.0, true, mu(33.2), mu(21.9)));
        assert_eq!(s.crossing, Crossing::Refracted);
        // μ ratio 1.6283 instead of 1.63: 0.864 → 0.8636.
        assert!((s.top_cm - 0.864).abs() < 2e-3, "{}", s.top_cm);
    }

    #[test]
    fn paper_deflection_preset() {
        let c = cell(4.5, 59.0, -1.15, true, mu(21.9), mu(33.2));
        let s = solved(&c);
        assert_eq!(s.crossing, Crossing::Deflected);
        assert_eq!(s.top_cm, -1.15);
        // Cheaper than "vertical up to the interface, then ride it".
        let l = Line::new(c.interface.expect("iface"), 4.5);
        let u_v = 4.5 - (l.d / l.cos);
        let naive = mu(21.9) * (0.5 * (4.5 * 4.5 - u_v * u_v) + 0.5 * u_v * u_v / l.sin);
        assert!(s.cost < naive, "{} vs {naive}", s.cost);
    }

    #[test]
    fn split_above_rides_the_interface_when_it_pays() {
        // Split in the high-friction material just right of the bottom end
        // of a steep interface: the head-wave path through the glass wedge.
        let mut c = cell(4.5, 70.0, -1.5, false, 1.0, N);
        c.split_y = 0.2;
        let s = solved(&c);
        let l = Line::new(c.interface.expect("iface"), 4.5);
        assert!(l.g(0.2, 0.0) > 0.0);
        assert_eq!(s.crossing, Crossing::Deflected);
        assert_eq!(s.top_cm, -1.5);
        assert!((s.beta_deg.expect("β") - (1.0 / N).asin().to_degrees()).abs() < 1e-12);
        assert!(s.cost < N * 4.5);
        // Far from the interface the vertical wins.
        c.split_y = 2.0;
        assert_eq!(solved(&c).crossing, Crossing::None);
        c.hydrostatic = true;
        c.split_y = 0.2;
        let g = solved(&c);
        assert_eq!(g.crossing, Crossing::Deflected);
        assert_eq!(g.top_cm, -1.5);
    }

    #[test]
    fn vertical_when_the_interface_is_not_in_the_way() {
        // Split low-friction below, y_t > 0: vertical in A.
        for grav in [false, true] {
            let s = solved(&defl(4.5, 60.0, 0.5, grav));
            assert_eq!(s.crossing, Crossing::None);
            assert_eq!(s.top_cm, 0.0);
        }
        // Steep interface far right, high friction below: refraction still
        // pays (docs/model.md §4.6 compares with the all-vertical path).
        let s = solved(&refr(4.5, 80.0, 1.69, false));
        assert_eq!(s.crossing, Crossing::Refracted);
    }

    #[test]
    fn equal_frictions_give_the_vertical() {
        for grav in [false, true] {
            let s = solved(&cell(4.5, 60.0, -0.5, grav, 0.7, 0.7));
            assert!(s.top_cm.abs() < 1e-9, "{}", s.top_cm);
            assert!((s.cost - 0.7 * if grav { 0.5 * 4.5 * 4.5 } else { 4.5 }).abs() < 1e-9);
        }
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let good = refr(4.5, 60.0, 0.0, true);
        for bad in [
            ContinuumCell { width: 0.0, ..good },
            ContinuumCell {
                height: f64::NAN,
                ..good
            },
            ContinuumCell {
                split_y: 3.0,
                ..good
            },
            ContinuumCell {
                mu_below: -1.0,
                ..good
            },
            ContinuumCell {
                mu_above: f64::INFINITY,
                ..good
            },
            ContinuumCell {
                interface: Some(Interface {
                    phi_deg: 0.0,
                    surface_y: 0.0,
                }),
                ..good
            },
            ContinuumCell {
                interface: Some(Interface {
                    phi_deg: 95.0,
                    surface_y: 0.0,
                }),
                ..good
            },
        ] {
            assert!(
                matches!(solve(&bad), Err(ContinuumError::InvalidInput(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn json_keys() {
        let s = solved(&refr(4.5, 74.0, 0.0, true));
        let v = serde_json::to_value(&s).expect("json");
        assert_eq!(v["crossing"], "refracted");
        for key in [
            "top_cm",
            "alpha_deg",
            "beta_deg",
            "crossing_cm",
            "cost",
            "path",
        ] {
            assert!(v.get(key).is_some(), "{key}");
        }
        let h = solved(&ContinuumCell {
            interface: None,
            ..refr(4.5, 74.0, 0.0, true)
        });
        let v = serde_json::to_value(&h).expect("json");
        assert_eq!(v["crossing"], "none");
        assert!(v["crossing_cm"].is_null() && v["beta_deg"].is_null());
    }

    /// Deterministic sweep over odd geometries: never panics, and every
    /// solution satisfies the invariants.
    #[test]
    fn sweep_never_panics() {
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for k in 0..300 {
            let w = 0.5 + 8.0 * next();
            let c = ContinuumCell {
                width: w,
                height: 0.3 + 6.0 * next(),
                split_y: (next() - 0.5) * w,
                hydrostatic: k % 2 == 0,
                mu_below: 0.1 + 2.0 * next(),
                mu_above: 0.1 + 2.0 * next(),
                interface: Some(Interface {
                    phi_deg: if k % 7 == 0 {
                        90.0
                    } else {
                        0.5 + 89.5 * next()
                    },
                    surface_y: (next() - 0.5) * 2.0 * w,
                }),
            };
            match solve(&c) {
                Ok(s) => check_invariants(&c, &s),
                Err(e) => assert_eq!(e, ContinuumError::NoValidPath),
            }
        }
    }

    // ---------------------------------------------------------------
    // Brute force: `grid_dijkstra` with a large stencil and exact bond
    // integration (docs/model.md §4.7); the stencil's anisotropy (0.49 % at
    // |a|, |b| ≤ 5, docs/model.md §6.1) bounds the excess.

    #[test]
    fn brute_force_dijkstra_agrees() {
        let cases = [
            (
                "refraction, no gravity, φ = 60°",
                refr(4.5, 60.0, 0.0, false),
                0.06,
            ),
            (
                "refraction preset, gravity",
                cell(4.5, 74.0, 0.0, true, mu(33.2), mu(21.9)),
                0.06,
            ),
            (
                "deflection preset, gravity",
                cell(4.5, 59.0, -1.15, true, mu(21.9), mu(33.2)),
                0.06,
            ),
            // Flat landscape: exiting at −0.30 instead of −0.42 costs 0.03 %
            // (see gravity_crossing_exits_vs_dijkstra_of_physics_md), far
            // below the stencil anisotropy, so the exit is not resolved.
            (
                "low-friction split, gravity, φ = 30°",
                defl(4.5, 30.0, -1.15, true),
                0.15,
            ),
            (
                "split above, no gravity, head wave",
                ContinuumCell {
                    split_y: 0.2,
                    ..cell(4.5, 70.0, -1.5, false, 1.0, N)
                },
                0.06,
            ),
        ];
        for (name, c, top_tol) in cases {
            let s = solved(&c);
            let (cost, top) = super::grid_dijkstra(&c, 0.05, 5, |p, q| segment_cost(&c, p, q));
            let excess = cost / s.cost - 1.0;
            eprintln!(
                "{name}: continuum top {:.4} cost {:.5}; dijkstra top {top:.3} cost {cost:.5} (+{:.3} %)",
                s.top_cm,
                s.cost,
                100.0 * excess
            );
            assert!(excess > -1e-9, "{name}: grid path cheaper than the optimum");
            assert!(excess < 6e-3, "{name}: excess {excess}");
            assert!(
                (top - s.top_cm).abs() < top_tol,
                "{name}: top {top} vs {}",
                s.top_cm
            );
        }
    }
}
