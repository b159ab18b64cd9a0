//! Sweep: one scenario per value of a parameter (usually the interface
//! inclination φ), with or without gravity, measured like a run and gathered
//! into `sweep.csv`, `sweep.json` and `snell.png` (sin α / sin β against the
//! parameter with error bars and the friction ratio as a dashed line: the
//! paper's Fig. 4(b)).
//!
//! For a φ sweep the geometry is chosen per value (docs/model.md §5.7): the
//! interface is placed so that the noise-free crossing lies at mid-height
//! without gravity and at H/3 with gravity, and the cell is widened so that
//! the zone's exit and the split stay at least [`WALL_CLEARANCE_CM`] from the
//! walls.

pub mod couette;

use serde::{Deserialize, Serialize};

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::exact::continuum::{self, Crossing};
use crate::figure::{FigureFormat, SnellPoint, draw_snell};
use crate::measure::refraction::continuum_cell;
use crate::observer::{Notice, Observer, Phase};
use crate::output::{Claim, OutputKind};
use crate::scenario::{PressureLaw, Region, Scenario};

/// Distance kept between the zone (exit, split) and a side wall: about three
/// top widths of the paper's cell at Δ = 0.5.
pub const WALL_CLEARANCE_CM: f64 = 1.0;

/// Pressure laws to sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gravity {
    /// Hydrostatic pressure only.
    On,
    /// Uniform pressure only.
    Off,
    /// Both, one after the other.
    Both,
}

/// One measured point of a sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// Parameter value.
    pub value: f64,
    /// Hydrostatic pressure (true) or uniform (false).
    pub gravity: bool,
    /// Measured sin α / sin β (refracted zones).
    pub ratio: Option<f64>,
    /// Its batch standard error.
    pub ratio_stderr: Option<f64>,
    /// The friction ratio μ_split / μ_far of this point's scenario
    /// ([`crate::measure::refraction::Prediction::friction_ratio`]): the value `ratio` is
    /// compared with. It differs between points when a friction is swept.
    #[serde(default)]
    pub friction_ratio: Option<f64>,
    /// Measured α (degrees).
    pub alpha_deg: Option<f64>,
    /// Measured β (degrees).
    pub beta_deg: Option<f64>,
    /// Mean exit position (cm).
    pub top_center_cm: f64,
    /// Its standard error (cm; batch means, see `analysis::ErrorMethod`).
    pub top_center_stderr_cm: f64,
    /// Std of the exit position (cm).
    pub top_width_cm: f64,
    /// Its standard error (cm; batch means, as the centre's).
    #[serde(default)]
    pub top_width_stderr_cm: f64,
    /// Measured crossing, when there is an interface.
    pub crossing: Option<Crossing>,
    /// The fraction of realizations deflected, with its standard error.
    #[serde(default)]
    pub deflected_fraction: Option<f64>,
    /// See `deflected_fraction`.
    #[serde(default)]
    pub deflected_fraction_stderr: Option<f64>,
    /// Noise-free exit position (cm).
    pub continuum_top_cm: Option<f64>,
    /// Noise-free crossing.
    pub continuum_crossing: Option<Crossing>,
    /// Interface surface position used (cm), for φ sweeps with geometry.
    pub surface_y_cm: Option<f64>,
    /// Cell width used (cm).
    pub width_cm: f64,
    /// Distinct lattice draws the point used (how many of them this
    /// process built, which sharing between points lowers, is in the
    /// point's `summary.json`: `lattice_draws_built`).
    #[serde(default)]
    pub lattices_drawn: u64,
}

impl SweepSpec {
    /// The same points (parameter, values, pressure laws, geometry),
    /// whatever the figure format and whether point folders are kept.
    pub fn same_points(&self, other: &SweepSpec) -> bool {
        self.measured() == other.measured()
    }

    /// Points of the sweep: values × pressure laws.
    pub fn points(&self) -> usize {
        self.values.len() * if self.gravity == Gravity::Both { 2 } else { 1 }
    }
}

/// What to sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// Dotted scenario key, e.g. `layout.regions.0.phi_deg`.
    pub param: String,
    /// Values, in order.
    pub values: Vec<f64>,
    /// Pressure laws.
    pub gravity: Gravity,
    /// Choose the interface position and cell width per φ value.
    pub auto_geometry: bool,
    /// File format of `snell` (`--figure-format`); not part of what is
    /// computed, so a sweep resumes whatever format it was asked for.
    #[serde(default)]
    pub figure_format: FigureFormat,
    /// Keep each point's full result folder under `OUT/points/<i>-<value>/`.
    #[serde(default)]
    pub keep_points: bool,
}

impl SweepSpec {
    /// The spec without what only changes which files are written (point
    /// folders, figure format): two sweeps whose `measured` parts are equal
    /// compute the same points.
    fn measured(&self) -> Self {
        Self {
            keep_points: false,
            figure_format: FigureFormat::default(),
            ..self.clone()
        }
    }
}

/// The name of point `index` (of the whole sweep) under `OUT/points/`.
pub fn point_dir_name(index: usize, value: f64) -> String {
    format!("{index}-{value}")
}

/// Parses `A:B:STEP` (inclusive) or a comma-separated list.
pub fn parse_values(s: &str) -> Result<Vec<f64>> {
    let bad = || {
        Error::scenario(
            "--values",
            s,
            "A:B:STEP with STEP > 0 (e.g. 40:70:10) or a list (e.g. 40,55,70), at most 1000 values",
        )
    };
    let parts: Vec<&str> = s.split(':').collect();
    let vals: Vec<f64> = match parts.as_slice() {
        [a, b, step] => {
            let (a, b, st): (f64, f64, f64) = (
                a.trim().parse().map_err(|_| bad())?,
                b.trim().parse().map_err(|_| bad())?,
                step.trim().parse().map_err(|_| bad())?,
            );
            if !(st > 0.0 && a.is_finite() && b.is_finite() && b >= a) {
                return Err(bad());
            }
            let n = ((b - a) / st + 1e-9).floor() as usize + 1;
            if n > 1000 {
                return Err(bad());
            }
            // a + i·STEP carries binary rounding (5.949999999999999 for
            // 5.7 + 5 · 0.05); the values are the decimals the user meant,
            // to the places A and STEP are written with.
            let places = [parts[0], parts[2]].map(decimal_places);
            let round = |v: f64| match places {
                [Some(p), Some(q)] => format!("{v:.*}", p.max(q)).parse().unwrap_or(v),
                _ => v,
            };
            (0..n).map(|i| round(a + i as f64 * st)).collect()
        }
        [list] => list
            .split(',')
            .map(|v| v.trim().parse::<f64>().map_err(|_| bad()))
            .collect::<Result<_>>()?,
        _ => return Err(bad()),
    };
    if vals.is_empty() || vals.len() > 1000 || vals.iter().any(|v| !v.is_finite()) {
        return Err(bad());
    }
    Ok(vals)
}

/// Digits after the point of a plain decimal (`"0.05"` → 2, `"40"` → 0);
/// `None` for an exponent form such as `1e-3`.
fn decimal_places(s: &str) -> Option<usize> {
    let s = s.trim();
    if s.contains(['e', 'E']) {
        return None;
    }
    Some(s.split_once('.').map_or(0, |(_, f)| f.len()))
}

/// The scenario of one sweep point. The swept key is the user's dotted key
/// (textual by nature); everything the sweep itself changes is typed.
fn point_scenario(
    base: &Scenario,
    spec: &SweepSpec,
    value: f64,
    gravity: bool,
) -> Result<(Scenario, Option<f64>)> {
    let law = if gravity {
        PressureLaw::Hydrostatic
    } else {
        PressureLaw::Uniform
    };
    let sc = base
        .with_overrides(&[format!("{}={value}", spec.param)])?
        .derive(|s| s.pressure.law = law)?;
    let is_phi = spec.param.ends_with("phi_deg");
    if !(spec.auto_geometry && is_phi) {
        return Ok((sc, None));
    }
    let [Region::HalfPlane { .. }] = sc.layout.regions.as_slice() else {
        return Err(Error::Usage(
            "a phi sweep with geometry needs a layout of one half-plane region \
             (or pass --fixed-geometry)"
                .into(),
        ));
    };
    let cell = continuum_cell(&sc).ok_or_else(|| Error::Usage("no continuum cell".into()))?;
    let h = cell.height;
    let z_c = if gravity { h / 3.0 } else { h / 2.0 };
    let n = cell.mu_below / cell.mu_above;
    let y_t = continuum::surface_y_for_crossing(h, cell.split_y, value, n, z_c, gravity)
        .ok_or_else(|| {
            Error::scenario(
                &spec.param,
                value,
                "an inclination for which the noise-free crossing can be placed inside the cell",
            )
        })?;
    let placed = |width: f64| {
        sc.derive(|s| {
            if let Some(Region::HalfPlane { surface_y_cm, .. }) = s.layout.regions.first_mut() {
                *surface_y_cm = y_t;
            }
            s.cell.width_cm = width;
        })
    };
    // Widen until exit, split and interface top stay clear of the walls.
    let mut width = sc.cell.width_cm;
    for _ in 0..4 {
        let trial = placed(width)?;
        let top = continuum_cell(&trial)
            .and_then(|c| continuum::solve(&c).ok())
            .map(|s| s.top_cm)
            .unwrap_or(0.0);
        let need = 2.0 * (top.abs().max(cell.split_y.abs()).max(y_t.abs()) + WALL_CLEARANCE_CM);
        if need <= width {
            break;
        }
        width = (need * 10.0).ceil() / 10.0;
    }
    Ok((placed(width)?, Some(y_t)))
}

/// Runs every point of the sweep on `backend`, one progress bar for all.
pub fn run_sweep(
    base: &Scenario,
    spec: &SweepSpec,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<Vec<SweepRow>> {
    let all = 0..spec.points();
    run_sweep_from(base, spec, backend, obs, all, Vec::new(), None, &mut |_| {
        Ok(())
    })
}

/// [`run_sweep`] of the points `part` (indices into the sweep's points, in
/// order: all values with gravity, then all without), continuing after the
/// points in `done` (the first `done.len()` points of `part`); `after_point`
/// sees all rows so far after each new point (to save a checkpoint; it runs
/// on the backend's pool, as the point's analysis and files do). With
/// `points_dir`, each new point's full result folder is written under it as
/// [`point_dir_name`] (a folder left there by an unfinished point is
/// replaced).
#[allow(
    clippy::too_many_arguments,
    reason = "the CLI, Python and resume entry points each pass a different subset"
)]
pub fn run_sweep_from(
    base: &Scenario,
    spec: &SweepSpec,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
    part: std::ops::Range<usize>,
    done: Vec<SweepRow>,
    points_dir: Option<&std::path::Path>,
    after_point: &mut (dyn FnMut(&[SweepRow]) -> Result<()> + Send),
) -> Result<Vec<SweepRow>> {
    let first = part.start;
    let laws: &[bool] = match spec.gravity {
        Gravity::On => &[true],
        Gravity::Off => &[false],
        Gravity::Both => &[true, false],
    };
    // Validate every point before the first run.
    let mut points = Vec::new();
    for &g in laws {
        for &v in &spec.values {
            let (sc, y_t) = point_scenario(base, spec, v, g)?;
            points.push((v, g, sc, y_t));
        }
    }
    if part.start > part.end || part.end > points.len() {
        return Err(Error::Usage(format!(
            "sweep points {}..{} of a sweep of {}",
            part.start,
            part.end,
            points.len()
        )));
    }
    let points: Vec<_> = points.drain(part).collect();
    if done.len() > points.len()
        || done
            .iter()
            .zip(&points)
            .any(|(r, p)| r.value != p.0 || r.gravity != p.1)
    {
        return Err(Error::Usage(
            "the sweep's checkpoint holds other points than this sweep has".into(),
        ));
    }
    let total = points.iter().map(|p| p.2.ensemble.realizations).sum();
    obs.begin(total);
    obs.restored(
        points[..done.len()]
            .iter()
            .map(|p| p.2.ensemble.realizations)
            .sum(),
    );
    let skip = done.len();
    let mut rows = done;
    // Every pending point in one stream of work (study::points): a dispatch
    // may span the end of one point and the start of the next, and each
    // point is finished (folder, row, checkpoint) as soon as it is complete.
    let pending: Vec<_> = points.into_iter().skip(skip).collect();
    let scs: Vec<Scenario> = pending.iter().map(|p| p.2.clone()).collect();
    let labels: Vec<String> = pending
        .iter()
        .map(|p| format!("{} = {}", spec.param, p.0))
        .collect();
    super::points::drive_points(
        &scs,
        &labels,
        backend,
        obs,
        &mut |i, acc, stats, backend| {
            let (value, gravity, sc, y_t) = &pending[i];
            let (value, gravity, y_t) = (*value, *gravity, *y_t);
            let lattices_drawn = stats.lattices_drawn;
            let m = match points_dir {
                Some(dir) => {
                    let state = acc.try_to_bytes()?;
                    let m = super::measured(sc, acc.try_finish()?, stats)?;
                    let d = dir.join(point_dir_name(first + skip + i, value));
                    if d.exists() {
                        std::fs::remove_dir_all(&d).map_err(|e| Error::io(&d, e))?;
                    }
                    // A stop is heard during the folder's write too: the
                    // point is then run again on resume.
                    super::write_run_folder(
                        &d,
                        sc,
                        backend,
                        &m,
                        &state,
                        spec.figure_format,
                        &|| obs.cancelled(),
                    )?;
                    m
                }
                None => super::measured(sc, acc.try_finish()?, stats)?,
            };
            let snell = m.interface.as_ref().and_then(|i| i.snell.as_ref());
            rows.push(SweepRow {
                value,
                gravity,
                ratio: snell.map(|s| s.ratio),
                ratio_stderr: snell.and_then(|s| s.ratio_stderr),
                friction_ratio: m.prediction.friction_ratio,
                alpha_deg: snell.map(|s| s.alpha_deg),
                beta_deg: snell.map(|s| s.beta_deg),
                top_center_cm: m.analysis.top_center_cm,
                top_center_stderr_cm: m.analysis.top_center_stderr_cm,
                top_width_cm: m.analysis.top_width_cm,
                top_width_stderr_cm: m.analysis.top_width_stderr_cm,
                crossing: m.interface.as_ref().map(|i| i.crossing),
                deflected_fraction: m.interface.as_ref().and_then(|i| i.deflected.map(|d| d.0)),
                deflected_fraction_stderr: m
                    .interface
                    .as_ref()
                    .and_then(|i| i.deflected.and_then(|d| d.1)),
                continuum_top_cm: m.prediction.solution.as_ref().map(|p| p.top_cm),
                continuum_crossing: m.prediction.solution.as_ref().map(|p| p.crossing),
                surface_y_cm: y_t,
                width_cm: sc.cell.width_cm,
                lattices_drawn,
            });
            after_point(&rows)
        },
    )?;
    obs.end();
    Ok(rows)
}

/// A weighted straight line y = a + b·x through (x, y, s.e.) points: the
/// intercept a with its standard error, and the slope. `None` with fewer
/// than two points or without positive errors.
pub fn line_fit(points: &[(f64, f64, f64)]) -> Option<LineFit> {
    let pts: Vec<_> = points
        .iter()
        .filter(|p| p.2.is_finite() && p.2 > 0.0 && p.0.is_finite() && p.1.is_finite())
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let (mut s, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &&(x, y, e) in &pts {
        let w = 1.0 / (e * e);
        s += w;
        sx += w * x;
        sy += w * y;
        sxx += w * x * x;
        sxy += w * x * y;
    }
    let det = s * sxx - sx * sx;
    if det.abs() < 1e-300 {
        return None;
    }
    Some(LineFit {
        at_zero: (sxx * sy - sx * sxy) / det,
        at_zero_stderr: (sxx / det).sqrt(),
        slope: (s * sxy - sx * sy) / det,
        points: pts.len(),
    })
}

/// A weighted straight-line fit (see [`line_fit`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LineFit {
    /// The intercept: the value extrapolated to x = 0.
    pub at_zero: f64,
    /// Its standard error (from the points' errors).
    pub at_zero_stderr: f64,
    /// The slope.
    pub slope: f64,
    /// Points used.
    pub points: usize,
}

/// For a sweep of Δ: sin α / sin β and the top centre extrapolated to
/// Δ → 0 by weighted straight lines, per pressure law: against Δ² (the
/// leading bias of a noise symmetric about 1 is even in Δ) and, for
/// comparison, against Δ. The points share their seed, so their errors are
/// correlated and the intercepts' errors are indicative only.
#[derive(Clone, Debug, Serialize)]
pub struct DeltaExtrapolation {
    /// `on` (gravity) or `off`.
    pub gravity: &'static str,
    /// The Snell ratio against Δ².
    pub ratio_in_delta_squared: Option<LineFit>,
    /// The Snell ratio against Δ.
    pub ratio_in_delta: Option<LineFit>,
    /// The top centre (cm) against Δ².
    pub top_center_in_delta_squared: Option<LineFit>,
    /// The top centre (cm) against Δ.
    pub top_center_in_delta: Option<LineFit>,
}

fn extrapolate(rows: &[SweepRow]) -> Vec<DeltaExtrapolation> {
    [true, false]
        .into_iter()
        .filter(|g| rows.iter().any(|r| r.gravity == *g))
        .map(|g| {
            let pts: Vec<(f64, f64, f64)> = rows
                .iter()
                .filter(|r| r.gravity == g)
                .filter_map(|r| Some((r.value, r.ratio?, r.ratio_stderr?)))
                .collect();
            let centre: Vec<(f64, f64, f64)> = rows
                .iter()
                .filter(|r| r.gravity == g)
                .map(|r| (r.value, r.top_center_cm, r.top_center_stderr_cm))
                .collect();
            let sq = |p: &[(f64, f64, f64)]| -> Vec<(f64, f64, f64)> {
                p.iter().map(|&(x, y, e)| (x * x, y, e)).collect()
            };
            DeltaExtrapolation {
                gravity: if g { "on" } else { "off" },
                ratio_in_delta_squared: line_fit(&sq(&pts)),
                ratio_in_delta: line_fit(&pts),
                top_center_in_delta_squared: line_fit(&sq(&centre)),
                top_center_in_delta: line_fit(&centre),
            }
        })
        .collect()
}

/// What `sweep.json` holds for the sweep `spec` with these rows: `param`,
/// `friction_ratio` (the points' common μ ratio, `null` when they differ;
/// each row carries its own), `rows` and, for a `noise.delta` sweep,
/// `extrapolation_to_zero_delta` (what the Python package returns for a
/// sweep run in memory).
pub fn sweep_json(spec: &SweepSpec, rows: &[SweepRow]) -> Result<serde_json::Value> {
    let mut json = serde_json::json!({
        "param": spec.param,
        "friction_ratio": common_friction_ratio(rows),
        "rows": rows,
    });
    if spec.param == "noise.delta" {
        json["extrapolation_to_zero_delta"] = serde_json::to_value(extrapolate(rows))
            .map_err(|e| Error::Runtime(format!("sweep.json: {e}")))?;
    }
    Ok(json)
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

/// The CSV spelling of a crossing: serde's (the JSON's), so the two files
/// cannot disagree; empty when there is none.
fn crossing_name(c: Option<Crossing>) -> String {
    c.and_then(|c| serde_json::to_value(c).ok())
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

/// The columns of `sweep.csv`, in order.
pub const CSV_COLUMNS: [&str; 18] = [
    "value",
    "gravity",
    "ratio",
    "stderr",
    "friction_ratio",
    "alpha_deg",
    "beta_deg",
    "top_center_cm",
    "top_center_stderr_cm",
    "top_width_cm",
    "top_width_stderr_cm",
    "crossing",
    "deflected_fraction",
    "deflected_fraction_stderr",
    "continuum_top_cm",
    "continuum_crossing",
    "surface_y_cm",
    "width_cm",
];

/// `sweep.csv`: one row per point, [`CSV_COLUMNS`], empty cells for `null`.
fn sweep_csv(rows: &[SweepRow]) -> Result<Vec<u8>> {
    let bad = |e: csv::Error| Error::Runtime(format!("sweep.csv: {e}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(CSV_COLUMNS).map_err(bad)?;
    for r in rows {
        w.write_record([
            r.value.to_string(),
            if r.gravity { "on" } else { "off" }.to_string(),
            opt(r.ratio),
            opt(r.ratio_stderr),
            opt(r.friction_ratio),
            opt(r.alpha_deg),
            opt(r.beta_deg),
            r.top_center_cm.to_string(),
            r.top_center_stderr_cm.to_string(),
            r.top_width_cm.to_string(),
            r.top_width_stderr_cm.to_string(),
            crossing_name(r.crossing),
            opt(r.deflected_fraction),
            opt(r.deflected_fraction_stderr),
            opt(r.continuum_top_cm),
            crossing_name(r.continuum_crossing),
            opt(r.surface_y_cm),
            r.width_cm.to_string(),
        ])
        .map_err(bad)?;
    }
    w.into_inner()
        .map_err(|e| Error::Runtime(format!("sweep.csv: {e}")))
}

/// The friction ratio every point shares, or `None` when the points differ
/// (a friction sweep) or none has one.
fn common_friction_ratio(rows: &[SweepRow]) -> Option<f64> {
    let first = rows.first()?.friction_ratio?;
    rows.iter()
        .all(|r| r.friction_ratio == Some(first))
        .then_some(first)
}

/// Writes `sweep.csv`, `sweep.json` and `snell.png` (when a point has a
/// Snell ratio or a friction ratio) into the claimed folder
/// (atomically), with the point folders of `--keep-points` moved in from
/// `points` (the checkpoint's); returns where they went. `cancel` is
/// asked as in a run's final write (before every file and every 8 MiB):
/// once it says stop the write ends with [`Error::Cancelled`], the
/// temporary goes and OUT and the checkpoint (its point folders
/// included: they are moved in last, after the last look) stay as they
/// were.
fn write_sweep(
    claim: Claim,
    obs: &dyn Observer,
    spec: &SweepSpec,
    rows: &[SweepRow],
    record: &SweepPart,
    points: Option<&std::path::Path>,
    cancel: &dyn Fn() -> bool,
) -> Result<std::path::PathBuf> {
    use crate::output::{bytes, heard, text};
    fn json(what: &str, v: &impl Serialize) -> Result<String> {
        serde_json::to_string_pretty(v)
            .map(|t| t + "\n")
            .map_err(|e| Error::Runtime(format!("{what}: {e}")))
    }
    claim.commit(obs, |tmp| {
        text(
            &tmp.join("sweep_part.json"),
            &json("sweep_part.json", record)?,
            cancel,
        )?;
        bytes(&tmp.join("sweep.csv"), &sweep_csv(rows)?, cancel)?;
        text(
            &tmp.join("sweep.json"),
            &json("sweep.json", &sweep_json(spec, rows)?)?,
            cancel,
        )?;
        let pts: Vec<SnellPoint> = rows
            .iter()
            .filter_map(|r| {
                r.ratio.map(|ratio| SnellPoint {
                    x: r.value,
                    ratio,
                    stderr: r.ratio_stderr.unwrap_or(0.0),
                    gravity: r.gravity,
                })
            })
            .collect();
        let reference: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| Some((r.value, r.friction_ratio?)))
            .collect();
        // No interface, no Snell ratio (a homogeneous or Couette sweep):
        // no empty figure either.
        if !pts.is_empty() || !reference.is_empty() {
            heard(cancel)?;
            draw_snell(
                &spec.figure_format.path(tmp, "snell"),
                spec.figure_format,
                &spec.param,
                &pts,
                &reference,
            )?;
        }
        heard(cancel)?;
        couette::write_couette(tmp, &record.scenario_toml, spec, rows)?;
        // The last look: after it the point folders move in and the
        // folder is renamed into place.
        heard(cancel)?;
        if let Some(src) = points.filter(|p| p.is_dir()) {
            let dst = tmp.join("points");
            std::fs::rename(src, &dst).map_err(|e| Error::io(&dst, e))?;
        }
        Ok(())
    })
}

/// Layout version of a sweep checkpoint.
const SWEEP_CHECKPOINT_FORMAT: u32 = 1;

/// A sweep's checkpoint, `.NAME.partial/sweep.json`: the sweep itself and
/// the rows of the points finished so far. A sweep resumes point by point;
/// the point in progress when it stopped is run again from its start.
#[derive(Debug, Serialize, Deserialize)]
struct SweepCheckpoint {
    format: u32,
    version: String,
    scenario_toml: String,
    spec: SweepSpec,
    part: [usize; 2],
    rows: Vec<SweepRow>,
}

/// `sweep_part.json` in every sweep folder: which sweep, and which of its
/// points the folder holds, so that shards of a sweep merge exactly.
#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct SweepPart {
    format: u32,
    version: String,
    scenario_toml: String,
    spec: SweepSpec,
    /// The points `[a, b)` of the sweep this folder holds.
    part: [usize; 2],
    /// Points of the whole sweep.
    points: usize,
}

/// Points `[a, b)` of shard `index` of `count` of a sweep of `points` points.
pub fn shard_points(points: usize, index: u64, count: u64) -> Result<std::ops::Range<usize>> {
    if count == 0 || index >= count || count > points as u64 {
        return Err(Error::scenario(
            "--shard",
            format!("{index}/{count}"),
            format!("I/K with 0 <= I < K <= {points} (the sweep's points)"),
        ));
    }
    let at = |i: u64| (i as usize * points) / count as usize;
    Ok(at(index)..at(index + 1))
}

/// Merges sweep folders that hold parts of one sweep into `out`, whose
/// `sweep.csv` and `sweep.json` equal the single sweep's. Refuses parts of
/// another sweep or version, overlaps and gaps.
pub fn merge_sweeps(
    dirs: &[std::path::PathBuf],
    out: &std::path::Path,
    force: bool,
    obs: &dyn Observer,
) -> Result<(SweepSpec, Vec<SweepRow>, std::path::PathBuf)> {
    obs.phase(Phase::Merging);
    let refuse =
        |d: &std::path::Path, why: String| Error::Usage(format!("merge: {}: {why}", d.display()));
    let mut parts = Vec::new();
    for d in dirs {
        let p = d.join("sweep_part.json");
        let rec: SweepPart = serde_json::from_slice(
            &std::fs::read(&p).map_err(|e| refuse(d, format!("sweep_part.json: {e}")))?,
        )
        .map_err(|e| refuse(d, format!("sweep_part.json: {e}")))?;
        if rec.version != env!("CARGO_PKG_VERSION") {
            return Err(refuse(d, format!("written by shearzone {}", rec.version)));
        }
        let json: serde_json::Value = serde_json::from_slice(
            &std::fs::read(d.join("sweep.json"))
                .map_err(|e| refuse(d, format!("sweep.json: {e}")))?,
        )
        .map_err(|e| refuse(d, format!("sweep.json: {e}")))?;
        let rows: Vec<SweepRow> = serde_json::from_value(json["rows"].clone())
            .map_err(|e| refuse(d, format!("sweep.json rows: {e}")))?;
        if rows.len() != rec.part[1] - rec.part[0] {
            return Err(refuse(
                d,
                "sweep.json holds another number of points".into(),
            ));
        }
        parts.push((d.clone(), rec, rows));
    }
    for (d, rec, _) in &parts[1..] {
        if rec.scenario_toml != parts[0].1.scenario_toml || !rec.spec.same_points(&parts[0].1.spec)
        {
            return Err(refuse(
                d,
                format!(
                    "a different sweep than {} (scenario or swept values)",
                    parts[0].0.display()
                ),
            ));
        }
    }
    parts.sort_by_key(|p| p.1.part[0]);
    let first = &parts[0].1;
    let mut at = 0;
    let mut rows = Vec::new();
    for (d, rec, r) in &parts {
        if rec.part[0] < at {
            return Err(refuse(
                d,
                format!(
                    "its points {}..{} overlap another part",
                    rec.part[0], rec.part[1]
                ),
            ));
        }
        if rec.part[0] > at {
            return Err(Error::Usage(format!(
                "merge: sweep points {at}..{} of {} are missing",
                rec.part[0], first.points
            )));
        }
        at = rec.part[1];
        rows.extend(r.iter().cloned());
    }
    if at < first.points {
        return Err(Error::Usage(format!(
            "merge: sweep points {at}..{} of {} are missing",
            first.points, first.points
        )));
    }
    let spec = first.spec.clone();
    let claim = Claim::acquire(out, force, OutputKind::Sweep, 16 << 20, obs)?;
    let record = SweepPart {
        format: SWEEP_CHECKPOINT_FORMAT,
        version: env!("CARGO_PKG_VERSION").into(),
        scenario_toml: first.scenario_toml.clone(),
        spec: spec.clone(),
        part: [0, first.points],
        points: first.points,
    };
    if parts.iter().any(|p| p.0.join("points").is_dir()) {
        obs.notice(Notice::Info(
            "merge: the parts' points/ folders are not copied into the merged sweep (they stay \
             in the parts)"
                .into(),
        ));
    }
    let dir = write_sweep(claim, obs, &spec, &rows, &record, None, &|| obs.cancelled())?;
    Ok((spec, rows, dir))
}

fn checkpoint_file(claim: &Claim) -> std::path::PathBuf {
    claim.sibling("partial").join("sweep.json")
}

fn read_checkpoint(path: &std::path::Path) -> Result<Option<SweepCheckpoint>> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes).map(Some).map_err(|e| {
            Error::Usage(format!(
                "sweep checkpoint {}: {e}; it cannot be resumed (pass --force to start over)",
                path.display()
            ))
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Error::io(path, e)),
    }
}

fn save_checkpoint(path: &std::path::Path, cp: &SweepCheckpoint) -> Result<()> {
    let dir = path.parent().expect("inside the checkpoint folder");
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let text = serde_json::to_string_pretty(cp)
        .map_err(|e| Error::Runtime(format!("sweep checkpoint: {e}")))?;
    let tmp = path.with_extension("json.tmp");
    {
        use std::io::Write as _;
        let mut f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        f.write_all(text.as_bytes())
            .map_err(|e| Error::io(&tmp, e))?;
        f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Whether `dir` exists and holds nothing but a `points` folder.
fn only_points(dir: &std::path::Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        let names: Vec<_> = entries.flatten().map(|e| e.file_name()).collect();
        names.len() == 1 && names[0] == "points"
    })
}

/// Whether the output folder `out` has a sweep checkpoint beside it.
pub fn has_checkpoint(out: &std::path::Path) -> bool {
    crate::output::claim::sibling_of(out, "partial")
        .join("sweep.json")
        .is_file()
}

/// `shearzone sweep` into `out`: pre-flight, every point of `part` (a
/// shard of the points; `None` for all), the files. When
/// an interrupted run of the same sweep (same scenario, parameter, values and
/// pressure laws) left a checkpoint, its finished points are kept and the
/// sweep continues after them; a checkpoint of anything else is refused
/// without `force` and discarded with it. If the sweep stops early the
/// finished points stay in the checkpoint and the error is
/// [`Error::SweepPartial`].
pub fn sweep(
    base: &Scenario,
    spec: &SweepSpec,
    part: Option<std::ops::Range<usize>>,
    out: &std::path::Path,
    force: bool,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<(Vec<SweepRow>, std::path::PathBuf)> {
    let part = part.unwrap_or(0..spec.points());
    let claim = Claim::acquire(out, force, OutputKind::Sweep, 16 << 20, obs)?;
    super::announce(base, obs);
    let path = checkpoint_file(&claim);
    let toml = base.to_toml();
    let stale = |why: &str| -> Result<Vec<SweepRow>> {
        if !force {
            return Err(Error::Usage(format!(
                "--out {}: {why} left a checkpoint at {}; continue it with \
                 `shearzone resume {}`, or pass --force to start over",
                out.display(),
                claim.sibling("partial").display(),
                out.display()
            )));
        }
        crate::study::checkpoint::Checkpoint::at(claim.sibling("partial")).remove()?;
        Ok(Vec::new())
    };
    let done = match read_checkpoint(&path)? {
        Some(cp)
            if cp.format == SWEEP_CHECKPOINT_FORMAT
                && cp.version == env!("CARGO_PKG_VERSION")
                && cp.scenario_toml == toml
                && cp.spec.same_points(spec)
                && cp.part == [part.start, part.end] =>
        {
            obs.notice(Notice::Info(format!(
                "resuming the interrupted sweep: {} point(s) already done",
                cp.rows.len()
            )));
            cp.rows
        }
        Some(_) => stale("an interrupted, different sweep")?,
        // Only point folders of `--keep-points` and no checkpoint: a sweep
        // stopped inside its first point; nothing of it was recorded.
        None if only_points(&claim.sibling("partial")) => {
            crate::study::checkpoint::Checkpoint::at(claim.sibling("partial")).remove()?;
            Vec::new()
        }
        None if claim.sibling("partial").exists() => stale("an interrupted run")?,
        None => Vec::new(),
    };
    let points = part.end - part.start;
    let points_dir = spec
        .keep_points
        .then(|| claim.sibling("partial").join("points"));
    let rows = match run_sweep_from(
        base,
        spec,
        backend,
        obs,
        part.clone(),
        done,
        points_dir.as_deref(),
        &mut |rows| {
            save_checkpoint(
                &path,
                &SweepCheckpoint {
                    format: SWEEP_CHECKPOINT_FORMAT,
                    version: env!("CARGO_PKG_VERSION").into(),
                    scenario_toml: toml.clone(),
                    spec: spec.clone(),
                    part: [part.start, part.end],
                    rows: rows.to_vec(),
                },
            )
        },
    ) {
        Ok(rows) => rows,
        Err(e) if e.is_input_error() => return Err(e),
        Err(e) => {
            let kept = read_checkpoint(&path)
                .ok()
                .flatten()
                .map_or(0, |c| c.rows.len());
            return Err(Error::SweepPartial {
                points_done: kept,
                points,
                out: out.to_path_buf(),
                source: Box::new(e),
            });
        }
    };
    let record = SweepPart {
        format: SWEEP_CHECKPOINT_FORMAT,
        version: env!("CARGO_PKG_VERSION").into(),
        scenario_toml: toml.clone(),
        spec: spec.clone(),
        part: [part.start, part.end],
        points: spec.points(),
    };
    // Every point is in the checkpoint: a stop from here on ends the write
    // and leaves OUT as it was (announced before the first look, so that
    // the stop's message says so).
    obs.phase(Phase::WritingSweep);
    let written = write_sweep(
        claim,
        obs,
        spec,
        &rows,
        &record,
        points_dir.as_deref(),
        &|| obs.cancelled(),
    );
    let dir = match written {
        Ok(dir) => dir,
        Err(e) if e.is_input_error() => return Err(e),
        Err(e) => {
            return Err(Error::SweepPartial {
                points_done: rows.len(),
                points,
                out: out.to_path_buf(),
                source: Box::new(e),
            });
        }
    };
    crate::study::checkpoint::Checkpoint::at(crate::output::claim::sibling_of(&dir, "partial"))
        .remove()?;
    Ok((rows, dir))
}

/// `shearzone resume OUT` for a sweep: reads the sweep and its finished
/// points from the checkpoint and completes it (replacing an earlier
/// complete result at OUT, which an interrupted `--force` sweep left). Returns the sweep with the
/// rows and the folder written.
pub fn resume_sweep(
    out: &std::path::Path,
    figure_format: Option<FigureFormat>,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<(SweepSpec, Vec<SweepRow>, std::path::PathBuf)> {
    let path = crate::output::claim::sibling_of(out, "partial").join("sweep.json");
    let cp = read_checkpoint(&path)?.ok_or_else(|| {
        Error::Usage(format!(
            "no sweep checkpoint at {} (nothing to resume)",
            path.display()
        ))
    })?;
    if cp.format != SWEEP_CHECKPOINT_FORMAT || cp.version != env!("CARGO_PKG_VERSION") {
        return Err(Error::Usage(format!(
            "sweep checkpoint {}: written by shearzone {} (layout {}), this is {} (layout \
             {SWEEP_CHECKPOINT_FORMAT}); it cannot be resumed",
            path.display(),
            cp.version,
            cp.format,
            env!("CARGO_PKG_VERSION")
        )));
    }
    let base = Scenario::from_toml(&cp.scenario_toml, Some("sweep checkpoint"), &[])?;
    let part = cp.part[0]..cp.part[1];
    let mut spec = cp.spec;
    if let Some(f) = figure_format {
        spec.figure_format = f;
    }
    // OUT may hold the earlier complete result that an interrupted
    // `--force` sweep was to replace: it is replaced once this one is
    // written (as a run's `resume` does), never by less.
    let (rows, dir) = sweep(&base, &spec, Some(part), out, true, backend, obs)?;
    Ok((spec, rows, dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A range gives the decimals it spells (as a list of them would),
    /// not a + i·STEP with its binary rounding; bad ranges name the flag.
    #[test]
    fn ranges_give_the_decimals_they_spell() {
        let v = parse_values("5.7:6.0:0.05").unwrap();
        assert_eq!(v, parse_values("5.7,5.75,5.8,5.85,5.9,5.95,6.0").unwrap());
        assert_eq!(v[5].to_string(), "5.95");
        assert_eq!(
            parse_values("40:70:10").unwrap(),
            vec![40.0, 50.0, 60.0, 70.0]
        );
        assert_eq!(parse_values("0.1:0.3:0.1").unwrap(), vec![0.1, 0.2, 0.3]);
        // An exponent form is left as computed.
        assert_eq!(parse_values("1e-3:3e-3:1e-3").unwrap().len(), 3);
        for bad in ["1:0:0.5", "0:1:0", "0:1", "a:b:c", "0:2000:1"] {
            let e = parse_values(bad).unwrap_err().to_string();
            assert!(e.contains("--values"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_figure_format_does_not_make_another_sweep() {
        let a = SweepSpec {
            param: "layout.regions.0.phi_deg".into(),
            values: vec![40.0, 50.0],
            gravity: Gravity::Both,
            auto_geometry: true,
            figure_format: FigureFormat::Png,
            keep_points: false,
        };
        let b = SweepSpec {
            figure_format: FigureFormat::Pdf,
            ..a.clone()
        };
        assert!(a.same_points(&b) && b.same_points(&a));
        let c = SweepSpec {
            values: vec![40.0, 60.0],
            ..b.clone()
        };
        assert!(!a.same_points(&c));
        // Checkpoints written before the field existed read as PNG.
        let mut v = serde_json::to_value(&a).unwrap();
        v.as_object_mut().unwrap().remove("figure_format");
        let old: SweepSpec = serde_json::from_value(v).unwrap();
        assert_eq!(old, a);
    }
}
