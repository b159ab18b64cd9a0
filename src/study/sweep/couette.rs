//! The Fenistein–van Hecke comparison of a filling-height sweep of the
//! axisymmetric split-bottom cell (docs/model.md §4.10): `couette.csv` and the
//! `couette` figure, written beside `sweep.csv` by `shearzone sweep --param
//! cell.height_cm` whenever the swept scenario is axisymmetric.
//!
//! Per point: H / R_s, the noise-free 1 − R_c/R_s (1 for a dome, whose zone
//! reaches the axis below the surface), the ensemble's 1 − R_c/R_s from the
//! mean exit with its batch standard error (a dome realization exits on the
//! axis, r = 0, and so counts as R_c = 0, as it would in the top-surface
//! displacement profile, where it moves the whole surface), and the law
//! (H/R_s)^{5/2}.

use std::path::Path;

use serde::Serialize;

use super::{SweepRow, SweepSpec};
use crate::error::{Error, Result};
use crate::figure::{CouettePoint, draw_couette};
use crate::scenario::Scenario;

/// One row of `couette.csv`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CouetteRow {
    /// H / R_s.
    pub h_over_rs: f64,
    /// Noise-free 1 − R_c / R_s (1 for a dome); `None` without a solution.
    pub noise_free_shift: Option<f64>,
    /// Ensemble 1 − R_c / R_s of the mean exit.
    pub ensemble_shift: f64,
    /// Its standard error.
    pub ensemble_shift_stderr: f64,
    /// Fenistein–van Hecke (H / R_s)^{5/2}.
    pub fvh_shift: f64,
}

/// The comparison rows of a sweep of `cell.height_cm` over the axisymmetric
/// scenario `base` (gravity rows only: the law is for a gravity-loaded
/// material); `None` for any other sweep.
pub fn couette_rows(
    base: &Scenario,
    spec: &SweepSpec,
    rows: &[SweepRow],
) -> Option<Vec<CouetteRow>> {
    if !base.cell.is_axisymmetric() || spec.param != "cell.height_cm" {
        return None;
    }
    let rs = base.cell.split_cm;
    Some(
        rows.iter()
            .filter(|r| r.gravity)
            .map(|r| {
                let x = r.value / rs;
                CouetteRow {
                    h_over_rs: x,
                    noise_free_shift: r.continuum_top_cm.map(|t| 1.0 - t / rs),
                    ensemble_shift: 1.0 - r.top_center_cm / rs,
                    ensemble_shift_stderr: r.top_center_stderr_cm / rs,
                    fvh_shift: crate::exact::axisym::fenistein_van_hecke(x),
                }
            })
            .collect(),
    )
}

/// Writes `couette.csv` and the figure into `dir` when the sweep is a
/// filling-height sweep of an axisymmetric scenario (`scenario_toml` is the
/// base scenario's text); does nothing otherwise.
pub fn write_couette(
    dir: &Path,
    scenario_toml: &str,
    spec: &SweepSpec,
    rows: &[SweepRow],
) -> Result<()> {
    let base = Scenario::from_toml(scenario_toml, Some("sweep scenario"), &[])?;
    let Some(table) = couette_rows(&base, spec, rows) else {
        return Ok(());
    };
    let bad = |e: csv::Error| Error::Runtime(format!("couette.csv: {e}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "h_over_rs",
        "noise_free_shift",
        "ensemble_shift",
        "ensemble_shift_stderr",
        "fvh_shift",
    ])
    .map_err(bad)?;
    for r in &table {
        w.write_record([
            r.h_over_rs.to_string(),
            r.noise_free_shift
                .map(|v| v.to_string())
                .unwrap_or_default(),
            r.ensemble_shift.to_string(),
            r.ensemble_shift_stderr.to_string(),
            r.fvh_shift.to_string(),
        ])
        .map_err(bad)?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| Error::Runtime(format!("couette.csv: {e}")))?;
    let p = dir.join("couette.csv");
    std::fs::write(&p, bytes).map_err(|e| Error::io(&p, e))?;
    let pts: Vec<CouettePoint> = table
        .iter()
        .map(|r| CouettePoint {
            x: r.h_over_rs,
            shift: r.ensemble_shift,
            stderr: r.ensemble_shift_stderr,
            noise_free: r.noise_free_shift,
        })
        .collect();
    draw_couette(
        &spec.figure_format.path(dir, "couette"),
        spec.figure_format,
        &pts,
    )
}
