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

use serde::Serialize;

use super::measure_run;
use crate::backend::Backend;
use crate::continuum::{self, Crossing};
use crate::error::{Error, Result};
use crate::figure::{SnellPoint, draw_snell};
use crate::observer::Observer;
use crate::output::Claim;
use crate::refraction::continuum_cell;
use crate::scenario::{PressureLaw, Region, Scenario};

/// Distance kept between the zone (exit, split) and a side wall: about three
/// top widths of the paper's cell at Δ = 0.5.
pub const WALL_CLEARANCE_CM: f64 = 1.0;

/// Pressure laws to sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gravity {
    /// Hydrostatic pressure only.
    On,
    /// Uniform pressure only.
    Off,
    /// Both, one after the other.
    Both,
}

/// One measured point of a sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SweepRow {
    /// Parameter value.
    pub value: f64,
    /// Hydrostatic pressure (true) or uniform (false).
    pub gravity: bool,
    /// Measured sin α / sin β (refracted zones).
    pub ratio: Option<f64>,
    /// Its batch standard error.
    pub ratio_stderr: Option<f64>,
    /// Measured α (degrees).
    pub alpha_deg: Option<f64>,
    /// Measured β (degrees).
    pub beta_deg: Option<f64>,
    /// Mean exit position (cm).
    pub top_center_cm: f64,
    /// Std of the exit position (cm).
    pub top_width_cm: f64,
    /// Measured crossing, when there is an interface.
    pub crossing: Option<Crossing>,
    /// Noise-free exit position (cm).
    pub continuum_top_cm: Option<f64>,
    /// Noise-free crossing.
    pub continuum_crossing: Option<Crossing>,
    /// Interface surface position used (cm), for φ sweeps with geometry.
    pub surface_y_cm: Option<f64>,
    /// Cell width used (cm).
    pub width_cm: f64,
}

/// What to sweep.
#[derive(Clone, Debug)]
pub struct SweepSpec {
    /// Dotted scenario key, e.g. `layout.regions.0.phi_deg`.
    pub param: String,
    /// Values, in order.
    pub values: Vec<f64>,
    /// Pressure laws.
    pub gravity: Gravity,
    /// Choose the interface position and cell width per φ value.
    pub auto_geometry: bool,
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
            (0..n).map(|i| a + i as f64 * st).collect()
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
    let total = points.iter().map(|p| p.2.ensemble.realizations).sum();
    obs.begin(total);
    let mut rows = Vec::new();
    for (value, gravity, sc, y_t) in points {
        obs.stage(&format!("{} = {value}", spec.param));
        let m = measure_run(&sc, backend, obs)?;
        let snell = m.interface.as_ref().and_then(|i| i.snell.as_ref());
        rows.push(SweepRow {
            value,
            gravity,
            ratio: snell.map(|s| s.ratio),
            ratio_stderr: snell.and_then(|s| s.ratio_stderr),
            alpha_deg: snell.map(|s| s.alpha_deg),
            beta_deg: snell.map(|s| s.beta_deg),
            top_center_cm: m.analysis.top_center_cm,
            top_width_cm: m.analysis.top_width_cm,
            crossing: m.interface.as_ref().map(|i| i.crossing),
            continuum_top_cm: m.prediction.as_ref().map(|p| p.top_cm),
            continuum_crossing: m.prediction.as_ref().map(|p| p.crossing),
            surface_y_cm: y_t,
            width_cm: sc.cell.width_cm,
        });
    }
    obs.end();
    Ok(rows)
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

/// Writes `sweep.csv`, `sweep.json` and `snell.png` into the claimed folder
/// (atomically); returns where they went.
pub fn write_sweep(
    claim: Claim,
    obs: &dyn Observer,
    spec: &SweepSpec,
    friction_ratio: Option<f64>,
    rows: &[SweepRow],
) -> Result<std::path::PathBuf> {
    claim.commit(obs, |tmp| {
        let mut csv = String::from(
            "value,gravity,ratio,stderr,alpha_deg,beta_deg,top_center_cm,top_width_cm,crossing,continuum_top_cm,continuum_crossing,surface_y_cm,width_cm\n",
        );
        for r in rows {
            csv.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                r.value,
                if r.gravity { "on" } else { "off" },
                opt(r.ratio),
                opt(r.ratio_stderr),
                opt(r.alpha_deg),
                opt(r.beta_deg),
                r.top_center_cm,
                r.top_width_cm,
                crossing_name(r.crossing),
                opt(r.continuum_top_cm),
                crossing_name(r.continuum_crossing),
                opt(r.surface_y_cm),
                r.width_cm,
            ));
        }
        let p = tmp.join("sweep.csv");
        std::fs::write(&p, csv).map_err(|e| Error::io(&p, e))?;
        let json = serde_json::json!({
            "param": spec.param,
            "friction_ratio": friction_ratio,
            "rows": rows,
        });
        let p = tmp.join("sweep.json");
        let text = serde_json::to_string_pretty(&json)
            .map_err(|e| Error::Runtime(format!("sweep.json: {e}")))?;
        std::fs::write(&p, text + "\n").map_err(|e| Error::io(&p, e))?;
        let points: Vec<SnellPoint> = rows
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
        draw_snell(&tmp.join("snell.png"), &spec.param, &points, friction_ratio)
    })
}
