//! Refraction: an ensemble measured against its interface. Converts a
//! scenario into the continuum solver's cell (the noise-free prediction),
//! classifies the measured zone as refracted or deflected, and measures
//! sin α / sin β with error bars from the per-batch centre lines.
//!
//! The continuum solver and the Snell fit work in the frame of docs/model.md §1.2
//! (interface descending toward +y); for a mirrored scenario the y values are
//! reflected on the way in and out.

use serde::Serialize;

use crate::engine::ensemble::EnsembleResult;
use crate::exact::continuum::{
    self, ContinuumCell, ContinuumSolution, Crossing, Densities, DensityError, Interface,
};
use crate::measure::analysis::{centerline, fractions};
use crate::measure::snell::{self, SnellGeometry, SnellMethod, SplitSide};
use crate::scenario::{PressureLaw, Region, Scenario, Side, half_plane_g};

/// The scenario as a two-material continuum cell (unmirrored frame), when its
/// layout is a base material plus at most one half-plane region.
pub fn continuum_cell(sc: &Scenario) -> Option<ContinuumCell> {
    if sc.cell.is_axisymmetric() {
        // Its noise-free zone is `crate::exact::axisym`'s, and it has no interface.
        return None;
    }
    let friction = |name: &str| {
        sc.resolved()
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.friction)
    };
    let base = friction(&sc.layout.base)?;
    let (mu_below, mu_above, interface) = match sc.layout.regions.as_slice() {
        [] => (base, base, None),
        [
            Region::HalfPlane {
                material,
                phi_deg,
                surface_y_cm,
                side,
            },
        ] => {
            let mu = friction(material)?;
            let (below, above) = match side {
                Side::Above => (base, mu),
                Side::Below => (mu, base),
            };
            (
                below,
                above,
                Some(Interface {
                    phi_deg: *phi_deg,
                    surface_y: *surface_y_cm,
                }),
            )
        }
        _ => return None,
    };
    Some(ContinuumCell {
        width: sc.cell.width_cm,
        height: sc.cell.height_cm,
        split_y: sc.cell.split_cm,
        hydrostatic: sc.pressure.law == PressureLaw::Hydrostatic,
        mu_below,
        mu_above,
        interface,
    })
}

/// The bulk densities below and above the interface of [`continuum_cell`]
/// (both the base material's without an interface), when the layout has a
/// continuum cell.
pub fn densities(sc: &Scenario) -> Option<Densities> {
    let density = |name: &str| {
        sc.resolved()
            .iter()
            .find(|m| m.name == name)
            .map(|m| m.density)
    };
    let base = density(&sc.layout.base)?;
    match sc.layout.regions.as_slice() {
        [] => Some(Densities {
            below: base,
            above: base,
        }),
        [Region::HalfPlane { material, side, .. }] => {
            let rho = density(material)?;
            Some(match side {
                Side::Above => Densities {
                    below: base,
                    above: rho,
                },
                Side::Below => Densities {
                    below: rho,
                    above: base,
                },
            })
        }
        _ => None,
    }
}

/// The noise-free solution of the scenario's continuum cell with its
/// densities, in the unmirrored frame.
fn solve_scenario(
    sc: &Scenario,
    cell: &ContinuumCell,
    rho: Densities,
) -> Result<ContinuumSolution, DensityError> {
    match sc.cell.exit_cm {
        None => continuum::solve_with_densities(cell, rho),
        // With gravity a fixed exit does not bind (docs/model.md §4.8): the
        // free-exit zone, then a ride along the surface at p = 0.
        Some(exit) if cell.hydrostatic && rho.below != rho.above => {
            crate::exact::fermat::solve_fixed_exit(cell, exit)?;
            let mut sol = continuum::solve_with_densities(cell, rho)?;
            if sol.top_cm != exit {
                sol.path.push([exit, cell.height]);
                sol.top_cm = exit;
            }
            Ok(sol)
        }
        Some(exit) => {
            let mut sol = crate::exact::fermat::solve_fixed_exit(cell, exit)?;
            if cell.hydrostatic {
                sol.cost *= rho.below;
            }
            Ok(sol)
        }
    }
}

/// The noise-free model of one scenario, computed once and handed down:
/// the two-material cell its layout reduces to, the cell's densities, the
/// noise-free solution in the scenario's frame (or the sentence saying why
/// there is none) and the friction ratio a refracted zone obeys. A run
/// makes it once; measuring the ensemble ([`measure`]), the summary's
/// thresholds ([`Prediction::thresholds`]), the notices and the files read
/// it instead of rebuilding the cell from the scenario.
///
/// ```
/// use shearzone::{Scenario, exact::continuum::Crossing, measure::refraction::Prediction};
///
/// let sc = Scenario::preset("refraction", &[])?;
/// let p = Prediction::of(&sc).solution.expect("one half-plane interface");
/// assert_eq!(p.crossing, Crossing::Refracted);
/// assert!((p.top_cm - 0.863).abs() < 1e-3); // exit at the free surface (cm)
/// // Snell's law holds on the noise-free path: sin α / sin β = μ_below / μ_above.
/// let (a, b) = (p.alpha_deg.unwrap().to_radians(), p.beta_deg.unwrap().to_radians());
/// assert!((a.sin() / b.sin() - 33.2f64.to_radians().tan() / 21.9f64.to_radians().tan()).abs() < 1e-6);
/// # Ok::<(), shearzone::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct Prediction {
    /// The layout as a two-material continuum cell ([`continuum_cell`],
    /// unmirrored frame); `None` for the axisymmetric cell and for layouts
    /// with layers, polygons or several regions.
    pub cell: Option<ContinuumCell>,
    /// The bulk densities below and above the interface, with `cell`.
    pub densities: Option<Densities>,
    /// The noise-free solution in the scenario's own (possibly mirrored)
    /// frame, when the layout allows one.
    pub solution: Option<ContinuumSolution>,
    /// Why `solution`, the crossing and the Snell fit are missing (a
    /// sentence for the user), or `None` when they apply. They need a base
    /// material and at most one half-plane region; the Snell fit also needs
    /// that region.
    pub unavailable: Option<String>,
    /// μ_split / μ_far: the Snell ratio sin α / sin β a refracted zone obeys
    /// (the split's side of the interface over the other side); `None`
    /// without an interface.
    pub friction_ratio: Option<f64>,
    /// Why `snell.method = "auto"` measures this scenario with straight
    /// lines although it has gravity (different densities and a split left
    /// of where the interface meets the surface); `None` otherwise.
    pub snell_note: Option<String>,
}

impl Prediction {
    /// The model of `sc`: the cell is reduced and solved once.
    pub fn of(sc: &Scenario) -> Prediction {
        if sc.cell.is_axisymmetric() {
            return Prediction {
                cell: None,
                densities: None,
                solution: crate::exact::axisym::prediction(sc),
                unavailable: crate::exact::axisym::unavailable(sc),
                friction_ratio: None,
                snell_note: None,
            };
        }
        let cell = continuum_cell(sc);
        let densities = densities(sc);
        let (solution, failure) = match &cell {
            Some(c) => match solve_scenario(sc, c, densities.unwrap_or_default()) {
                Ok(mut sol) => {
                    let s = sc.mirror_sign();
                    sol.top_cm *= s;
                    if let Some(c) = sol.crossing_cm.as_mut() {
                        c[0] *= s;
                    }
                    for p in &mut sol.path {
                        p[0] *= s;
                    }
                    (Some(sol), None)
                }
                Err(e) => (
                    None,
                    Some(format!(
                        "no noise-free solution for scenario `{}`: {e}",
                        sc.name
                    )),
                ),
            },
            None => (None, None),
        };
        let snell_note = cell.as_ref().and_then(|c| snell_note(sc, c));
        Prediction {
            friction_ratio: cell.as_ref().and_then(friction_ratio),
            unavailable: layout_unavailable(sc).or(failure),
            cell,
            densities,
            solution,
            snell_note,
        }
    }
}

/// μ_split / μ_far of `cell`, when it has an interface.
fn friction_ratio(cell: &ContinuumCell) -> Option<f64> {
    let i = cell.interface?;
    let below = half_plane_g(i.phi_deg, i.surface_y, cell.height, cell.split_y, 0.0) < 0.0;
    Some(if below {
        cell.mu_below / cell.mu_above
    } else {
        cell.mu_above / cell.mu_below
    })
}

/// Why a layout has no continuum cell (layers, polygons, several regions),
/// a sentence for the user; `None` when it has one.
fn layout_unavailable(sc: &Scenario) -> Option<String> {
    let regions = &sc.layout.regions;
    let count = |pred: fn(&Region) -> bool| regions.iter().filter(|r| pred(r)).count();
    let layers = count(|r| matches!(r, Region::Layer { .. }));
    let polygons = count(|r| matches!(r, Region::Polygon { .. }));
    if regions.len() > 1 || layers + polygons > 0 {
        let kinds: Vec<String> = [(layers, "horizontal layer(s)"), (polygons, "polygon(s)")]
            .iter()
            .filter(|(n, _)| *n > 0)
            .map(|(n, what)| format!("{n} of them {what}"))
            .collect();
        let polygon_note = if polygons > 0 {
            " (a polygon's interface is curved or broken: the solver knows straight \
             half-plane interfaces only)"
        } else {
            ""
        };
        return Some(format!(
            "no noise-free solution and no Snell fit for scenario `{}`: they need a base \
             material and at most one half-plane region, and its layout has {} region(s){}{}; \
             summary.json has `null` for them",
            sc.name,
            regions.len(),
            if kinds.is_empty() {
                String::new()
            } else {
                format!(", {}", kinds.join(", "))
            },
            polygon_note
        ));
    }
    None
}

/// Thresholds of a scenario's interface, from the noise-free solver (so a
/// referee does not bisect them by hand).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Thresholds {
    /// arcsin(μ_low / μ_high) (degrees): with gravity and the split in the
    /// low-friction material, no refracted zone exists for φ above it and the
    /// zone is deflected along the interface (docs/model.md §4.4). 37.90° for
    /// the presets' tan 33.2° / tan 21.9°. `None` for equal frictions.
    pub critical_angle_deg: Option<f64>,
    /// The inclination φ (degrees) at which the noise-free zone of this
    /// scenario's geometry (interface through the same surface point, same
    /// cell and split) switches between crossing and deflection, with each
    /// pressure law; `None` where it never switches for φ in (0°, 90°].
    pub deflection_threshold_deg: DeflectionThreshold,
}

/// [`Thresholds::deflection_threshold_deg`] for both pressure laws.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DeflectionThreshold {
    /// Hydrostatic pressure (gravity).
    pub gravity: Option<f64>,
    /// Uniform pressure (no gravity).
    pub no_gravity: Option<f64>,
}

/// The first φ in (0°, 90°] where the noise-free zone of `cell` switches
/// between refracted and deflected: a scan in steps of 0.25°, then
/// bisection to 10⁻⁶°.
fn switch_angle(cell: &ContinuumCell, rho: Densities) -> Option<f64> {
    let iface = cell.interface?;
    let kind = |phi: f64| {
        let mut c = *cell;
        c.interface = Some(continuum::Interface {
            phi_deg: phi,
            surface_y: iface.surface_y,
        });
        continuum::solve_with_densities(&c, rho)
            .ok()
            .map(|s| s.crossing == Crossing::Deflected)
    };
    let mut prev: Option<(f64, bool)> = None;
    for i in 1..=360 {
        let phi = f64::from(i) * 0.25;
        let Some(k) = kind(phi) else { continue };
        if let Some((p0, k0)) = prev
            && k0 != k
        {
            let (mut lo, mut hi) = (p0, phi);
            while hi - lo > 1e-6 {
                let mid = 0.5 * (lo + hi);
                match kind(mid) {
                    Some(m) if m == k0 => lo = mid,
                    Some(_) => hi = mid,
                    None => break,
                }
            }
            return Some(0.5 * (lo + hi));
        }
        prev = Some((phi, k));
    }
    None
}

impl Prediction {
    /// The thresholds of a scenario with one half-plane interface and a
    /// free exit (with `cell.exit_cm` the zone cannot choose between
    /// crossing and deflection, so there is no threshold to report). A scan
    /// of the noise-free solver over φ, so made only when asked for.
    pub fn thresholds(&self, sc: &Scenario) -> Option<Thresholds> {
        if sc.cell.exit_cm.is_some() {
            return None;
        }
        let cell = self.cell?;
        cell.interface?;
        let (lo, hi) = (
            cell.mu_below.min(cell.mu_above),
            cell.mu_below.max(cell.mu_above),
        );
        let rho = self.densities.unwrap_or_default();
        let with = |hydrostatic: bool| {
            let mut c = cell;
            c.hydrostatic = hydrostatic;
            switch_angle(&c, rho)
        };
        Some(Thresholds {
            critical_angle_deg: (hi > lo).then(|| (lo / hi).asin().to_degrees()),
            deflection_threshold_deg: DeflectionThreshold {
                gravity: with(true),
                no_gravity: with(false),
            },
        })
    }
}

/// Snell measurement of an ensemble, as written to `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct SnellReport {
    /// Angle of incidence on the far (exit) side (degrees).
    pub alpha_deg: f64,
    /// Angle of incidence on the split side (degrees).
    pub beta_deg: f64,
    /// sin α / sin β of the whole ensemble.
    pub ratio: f64,
    /// Standard error of the ratio from the batches (std / √batches);
    /// `null` with fewer than 2 measurable batches.
    pub ratio_stderr: Option<f64>,
    /// `straight` (no gravity) or `catenary` (gravity).
    pub method: SnellMethod,
    /// Batches whose ratio could be measured.
    pub batches_used: usize,
}

/// What the ensemble did at the interface.
#[derive(Clone, Debug, Serialize)]
pub struct InterfaceReport {
    /// `refracted` or `deflected`.
    pub crossing: Crossing,
    /// Signed depth (cm) of the mean exit point inside the far material.
    pub exit_depth_far_cm: f64,
    /// The Snell measurement (refracted zones only; `null` if the centre
    /// line has too few rows beyond the margins).
    pub snell: Option<SnellReport>,
    /// Why `snell` is `null`, if it is.
    pub snell_unavailable: Option<String>,
    /// With a catenary fit: the straight-line (chord) estimate of the same
    /// ensemble, the one experiments make.
    pub snell_straight: Option<SnellReport>,
    /// The fraction of realizations whose own zone is deflected
    /// ([`deflected_fraction`]), with its batch-means standard error (`None`
    /// with fewer than two batches holding realizations); `None` with a
    /// fixed exit, where the zone cannot choose.
    pub deflected: Option<(f64, Option<f64>)>,
}

/// Realizations (per batch) whose exit lies less than [`DEFLECTED_DEPTH`]
/// lattice spacings inside the far material, perpendicular to the
/// interface: the per-realization version of the ensemble's criterion
/// (docs/model.md), without its width term, which belongs to the ensemble.
/// Read from each batch's top row of the right-of-path counts: cell k of
/// the top row counts the realizations that exit left of its centre, so
/// the threshold is resolved to the nearest cell centre beyond it (±dy/2).
/// `depth(y)` is the signed depth inside the far material of the top point
/// at y (grid frame). Returns the fraction over all batches and the
/// batch-means standard error of the per-batch fractions.
pub fn deflected_fraction(
    sc: &Scenario,
    res: &EnsembleResult,
    depth: &dyn Fn(f64) -> f64,
) -> Option<(f64, Option<f64>)> {
    let g = res.grid;
    let (ny, nz) = (g.ny, g.nz);
    if ny == 0 || nz == 0 || res.realizations == 0 {
        return None;
    }
    let limit = DEFLECTED_DEPTH * sc.lattice.spacing_cm;
    let rising = depth(g.y_center(ny - 1)) > depth(g.y_center(0));
    // Deflected: left of the first centre beyond the limit (rising depth),
    // or right of the first centre within it (falling depth).
    let k = (0..ny)
        .find(|&k| (depth(g.y_center(k)) > limit) == rising)
        .unwrap_or(ny);
    let top = (nz - 1) * ny;
    let per_batch: Vec<(u64, u64)> = res
        .right_counts
        .iter()
        .zip(&res.batch_exits)
        .filter(|(_, b)| b.n > 0)
        .map(|(c, b)| {
            let left = if k < ny { c[top + k].min(b.n) } else { b.n };
            (if rising { left } else { b.n - left }, b.n)
        })
        .collect();
    let (d, n) = per_batch
        .iter()
        .fold((0u64, 0u64), |(d, n), &(db, nb)| (d + db, n + nb));
    if n == 0 {
        return None;
    }
    let f = d as f64 / n as f64;
    let m = per_batch.len();
    let stderr = (m >= 2).then(|| {
        let fs: Vec<f64> = per_batch
            .iter()
            .map(|&(db, nb)| db as f64 / nb as f64)
            .collect();
        let mean = fs.iter().sum::<f64>() / m as f64;
        let var = fs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (m - 1) as f64;
        (var / m as f64).sqrt()
    });
    Some((f, stderr))
}

/// Lattice spacings inside the far material below which one realization's
/// exit counts as deflected ([`deflected_fraction`]).
pub const DEFLECTED_DEPTH: f64 = 2.0;

/// The Snell measurement of the whole ensemble with its batch error bar.
fn snell_report(
    res: &EnsembleResult,
    s: f64,
    geom: &SnellGeometry,
) -> Result<SnellReport, snell::SnellError> {
    let grid = res.grid;
    let fit_counts = |counts: &[u64], n: u64| {
        let d = fractions(counts, n, &grid);
        let pts: Vec<(f64, f64)> = centerline(&d, &grid)
            .iter()
            .map(|r| (r.z_cm, s * r.y_center_cm))
            .collect();
        snell::measure(&pts, geom)
    };
    let fit = fit_counts(&res.total_right_counts(), res.realizations)?;
    let ratios: Vec<f64> = res
        .right_counts
        .iter()
        .zip(&res.batch_exits)
        .filter(|(_, b)| b.n > 0)
        .filter_map(|(c, b)| fit_counts(c, b.n).ok().map(|f| f.ratio))
        .collect();
    let nb = ratios.len();
    let stderr = (nb >= 2).then(|| {
        let mean = ratios.iter().sum::<f64>() / nb as f64;
        let var = ratios.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (nb - 1) as f64;
        (var / nb as f64).sqrt()
    });
    Ok(SnellReport {
        alpha_deg: fit.alpha_deg,
        beta_deg: fit.beta_deg,
        ratio: fit.ratio,
        ratio_stderr: stderr,
        method: fit.method,
        batches_used: nb,
    })
}

/// `snell.method = "auto"` with gravity fits the split side with a catenary
/// pinned at the split: the vertical one of p = H − z, or with different
/// densities the rotated one of the tilted overburden (docs/model.md §4.11,
/// §5.4), which holds where the upper material overhangs the split. A split
/// below the interface but left of where it meets the surface has a kinked
/// pressure that neither shape follows, so `auto` falls back to straight
/// lines there and [`snell_note`] says so.
fn density_fallback(sc: &Scenario, cell: &ContinuumCell) -> Option<SnellMethod> {
    let rho = densities(sc)?;
    let iface = cell.interface?;
    let below = half_plane_g(
        iface.phi_deg,
        iface.surface_y,
        cell.height,
        cell.split_y,
        0.0,
    ) < 0.0;
    (cell.hydrostatic && rho.below != rho.above && below && cell.split_y < iface.surface_y)
        .then_some(SnellMethod::Straight)
}

/// [`Prediction::snell_note`] of `sc` with its continuum cell.
fn snell_note(sc: &Scenario, cell: &ContinuumCell) -> Option<String> {
    if sc.snell.method.method().is_some() {
        return None;
    }
    density_fallback(sc, cell)?;
    Some(format!(
        "scenario `{}`: the materials' densities differ and the split lies left of where \
         the interface meets the surface, so the pressure on the split's side has a kink \
         that no catenary of the Snell fit follows; snell.method = \"auto\" fits straight \
         lines on both sides (the chord estimate, docs/model.md §4.11)",
        sc.name
    ))
}

/// Depth (cm) below the free surface at which a fixed-exit gravity run is
/// classified: below the zone's ride along the surface, above the crossing.
const FIXED_EXIT_PROBE_CM: f64 = 0.3;

/// How far (cm, signed distance to the interface, positive inside the far
/// material) the ensemble's centre line lies FIXED_EXIT_PROBE_CM below the
/// surface; `None` when no row is there.
fn probe_depth(
    res: &EnsembleResult,
    s: f64,
    h: f64,
    g: &dyn Fn(f64, f64) -> f64,
    far_sign: f64,
) -> Option<f64> {
    let d = fractions(&res.total_right_counts(), res.realizations, &res.grid);
    let rows = centerline(&d, &res.grid);
    let target = h - FIXED_EXIT_PROBE_CM;
    rows.iter()
        .filter(|r| r.y_center_cm.is_finite())
        .min_by(|a, b| (a.z_cm - target).abs().total_cmp(&(b.z_cm - target).abs()))
        .map(|r| far_sign * g(s * r.y_center_cm, r.z_cm))
}

/// Measures an ensemble against the scenario's interface, from its model
/// `model` ([`Prediction::of`]); `None` without a single half-plane
/// interface.
pub fn measure(sc: &Scenario, model: &Prediction, res: &EnsembleResult) -> Option<InterfaceReport> {
    let cell = model.cell?;
    let iface = cell.interface?;
    let s = sc.mirror_sign();
    let h = cell.height;
    let g = |y: f64, z: f64| half_plane_g(iface.phi_deg, iface.surface_y, h, y, z);
    let split_side = if g(cell.split_y, 0.0) < 0.0 {
        SplitSide::Below
    } else {
        SplitSide::Above
    };
    let far_sign = match split_side {
        SplitSide::Below => 1.0,
        SplitSide::Above => -1.0,
    };
    // A zone counts as refracted when its mean exit lies inside the far
    // material by more than two lattice spacings and half the top width;
    // a deflected zone exits where the interface meets the surface.
    let exit_depth = far_sign * g(s * res.exit.mean_cm, h);
    let threshold = (2.0 * sc.lattice.spacing_cm).max(0.5 * res.exit.std_cm);
    let crossed = match sc.cell.exit_cm {
        None => exit_depth > threshold,
        // A fixed exit in the far material forces a crossing without
        // gravity (Fermat). With gravity the zone may reach the surface
        // anywhere and ride it to the exit (module fermat), so the test is
        // made below the ride: the centre line FIXED_EXIT_PROBE_CM under the
        // surface must lie inside the far material.
        Some(_) if !cell.hydrostatic => exit_depth > 0.0,
        Some(_) => probe_depth(res, s, h, &g, far_sign).is_some_and(|d| d > threshold),
    };
    let crossing = if crossed {
        Crossing::Refracted
    } else {
        Crossing::Deflected
    };
    let geom = SnellGeometry {
        height: h,
        split_y: cell.split_y,
        interface: iface,
        hydrostatic: cell.hydrostatic,
        margin_cm: sc.snell.margin_cm,
        split_side,
        method: sc.snell.method.method().or(density_fallback(sc, &cell)),
        densities: model.densities.unwrap_or_default(),
    };
    let refracted = crossing == Crossing::Refracted;
    let (snell, snell_unavailable) = if refracted {
        match snell_report(res, s, &geom) {
            Ok(r) => (Some(r), None),
            Err(e) => (None, Some(e.to_string())),
        }
    } else {
        (
            None,
            Some("the zone is deflected along the interface".into()),
        )
    };
    // Experiments draw straight lines (chords) through the zone on both
    // sides: with a catenary fit, report that estimate beside it.
    let snell_straight = match &snell {
        Some(r) if refracted && r.method == SnellMethod::Catenary => {
            let chord = SnellGeometry {
                method: Some(SnellMethod::Straight),
                ..geom
            };
            snell_report(res, s, &chord).ok()
        }
        _ => None,
    };
    let deflected = match sc.cell.exit_cm {
        None => deflected_fraction(sc, res, &|y| far_sign * g(s * y, h)),
        Some(_) => None,
    };
    Some(InterfaceReport {
        crossing,
        exit_depth_far_cm: exit_depth,
        snell,
        snell_unavailable,
        snell_straight,
        deflected,
    })
}
