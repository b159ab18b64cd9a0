//! The paper's Fig. 5: strain maps of the `refraction` and `deflection`
//! presets side by side, each with its noise-free path, plus their top-surface
//! profiles, and the measured top centres next to the paper's.

use std::path::Path;

use serde::Serialize;

use super::{Measured, material_labels, prediction_overlay};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::figure::layout::TWO_COLUMN_CM;
use crate::figure::map::color_range;
use crate::figure::{FigureFormat, MapFigure, MapPanel, Profile, draw_profiles};
use crate::observer::Observer;
use crate::output::{Claim, OutputKind};
use crate::scenario::Scenario;

/// Top centres from the paper (simulation, experiment), cm.
const PAPER: [(&str, f64, f64); 2] = [("refraction", 0.85, 0.81), ("deflection", -1.11, -1.15)];

/// One panel's numbers in `fig5.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Fig5Panel {
    /// Preset name.
    pub preset: String,
    /// Realizations.
    pub realizations: u64,
    /// Measured top centre (cm) and its standard error.
    pub top_center_cm: f64,
    /// Standard error of the top centre (cm).
    pub top_center_stderr_cm: f64,
    /// Top width (cm).
    pub top_width_cm: f64,
    /// Noise-free top position (cm).
    pub continuum_top_cm: Option<f64>,
    /// The paper's simulated top centre (cm).
    pub paper_simulation_cm: f64,
    /// The paper's measured top centre (cm).
    pub paper_experiment_cm: f64,
}

/// Runs both presets with `realizations` each and writes `fig5.FORMAT`
/// (both strain maps on one colour scale, panels (a) and (b)),
/// `fig5_profiles.FORMAT` and `fig5.json` into `out`.
pub fn fig5(
    out: &Path,
    force: bool,
    realizations: Option<u64>,
    format: FigureFormat,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<Vec<Fig5Panel>> {
    let claim = Claim::acquire(out, force, OutputKind::Figure, 16 << 20, obs)?;
    let mut scs = Vec::new();
    for (name, _, _) in PAPER {
        let sc = Scenario::preset(name, &[])?;
        scs.push(match realizations {
            Some(n) => sc.derive(|s| s.ensemble.realizations = n)?,
            None => sc,
        });
    }
    obs.begin(scs.iter().map(|s| s.ensemble.realizations).sum());
    // Both presets in one stream of work (study::points): their dispatches
    // are shared where one ends and the other starts.
    let labels: Vec<String> = scs.iter().map(|s| s.name.clone()).collect();
    let mut runs: Vec<Measured> = Vec::new();
    super::points::drive_points(&scs, &labels, backend, obs, &mut |i, acc, stats, _| {
        runs.push(super::measured(&scs[i], acc.try_finish()?, stats)?);
        Ok(())
    })?;
    obs.end();
    let panels: Vec<Fig5Panel> = scs
        .iter()
        .zip(&runs)
        .zip(PAPER)
        .map(|((sc, m), (_, sim, exp))| Fig5Panel {
            preset: sc.name.clone(),
            realizations: m.analysis.realizations,
            top_center_cm: m.analysis.top_center_cm,
            top_center_stderr_cm: m.analysis.top_center_stderr_cm,
            top_width_cm: m.analysis.top_width_cm,
            continuum_top_cm: m.prediction.solution.as_ref().map(|p| p.top_cm),
            paper_simulation_cm: sim,
            paper_experiment_cm: exp,
        })
        .collect();
    claim.commit(obs, |dir| {
        let interfaces: Vec<_> = scs.iter().map(|s| s.interface_segments()).collect();
        let overlays: Vec<_> = runs
            .iter()
            .map(|m| prediction_overlay(m.prediction.solution.as_ref()))
            .collect();
        let grids: Vec<_> = runs.iter().map(|m| m.ensemble.grid).collect();
        let materials: Vec<_> = scs
            .iter()
            .zip(&grids)
            .map(|(s, g)| material_labels(s, g))
            .collect();
        let fig = fig5_figure(
            &panels,
            &runs,
            &scs,
            &grids,
            &interfaces,
            &overlays,
            &materials,
        );
        crate::figure::save(&fig, &format.path(dir, "fig5"), format)?;
        let profiles: Vec<Profile> = runs
            .iter()
            .zip(&panels)
            .map(|(m, p)| {
                let g = m.ensemble.grid;
                let top = g.nz - 1;
                Profile {
                    label: format!(
                        "{}, centre {} cm",
                        p.preset,
                        crate::figure::tick_label(p.top_center_cm, 0.001)
                    ),
                    displacement: (0..g.ny)
                        .map(|c| (g.y_center(c), m.analysis.displacement[[top, c]]))
                        .collect(),
                    strain: (0..g.ny)
                        .map(|c| (g.y_center(c), m.analysis.strain[[top, c]]))
                        .collect(),
                    marker_cm: Some(p.top_center_cm),
                }
            })
            .collect();
        draw_profiles(&format.path(dir, "fig5_profiles"), format, &profiles)?;
        let p = dir.join("fig5.json");
        let text = serde_json::to_string_pretty(&panels)
            .map_err(|e| Error::Runtime(format!("fig5.json: {e}")))?;
        std::fs::write(&p, text + "\n").map_err(|e| Error::io(&p, e))
    })?;
    Ok(panels)
}

/// The two strain maps side by side, on one colour scale (the 99th
/// percentile of both fields together) with one colour bar.
fn fig5_figure<'a>(
    panels: &[Fig5Panel],
    runs: &'a [Measured],
    scs: &[Scenario],
    grids: &'a [crate::engine::raster::Grid],
    interfaces: &'a [Vec<[(f64, f64); 2]>],
    overlays: &'a [Vec<crate::figure::Overlay>],
    materials: &'a [Vec<crate::figure::MaterialLabel>],
) -> MapFigure<'a> {
    let fields: Vec<_> = runs.iter().map(|m| &m.analysis.strain).collect();
    let range = color_range(&fields, 0.99);
    let maps = (0..runs.len())
        .map(|i| MapPanel {
            title: format!(
                "{}: top {} cm (paper {:.2} / {:.2})",
                panels[i].preset,
                crate::figure::tick_label(panels[i].top_center_cm, 0.01),
                panels[i].paper_simulation_cm,
                panels[i].paper_experiment_cm
            )
            .replace('-', "\u{2212}"),
            letter: Some(format!("({})", (b'a' + i as u8) as char)),
            field: fields[i],
            grid: &grids[i],
            height_cm: scs[i].cell.height_cm,
            interfaces: &interfaces[i],
            overlays: &overlays[i],
            materials: &materials[i],
        })
        .collect();
    MapFigure::new(
        maps,
        vec![
            "γ = ½|∇D| (1/cm),".into(),
            "clipped at the 99th percentile".into(),
        ],
        range,
        TWO_COLUMN_CM,
    )
}
