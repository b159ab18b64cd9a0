//! The paper's Fig. 5: strain maps of the `refraction` and `deflection`
//! presets side by side, each with its noise-free path, plus their top-surface
//! profiles, and the measured top centres next to the paper's.

use std::path::Path;

use plotters::prelude::*;
use serde::Serialize;

use super::{Measured, measure_run, prediction_overlay};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::figure::{MapSpec, Profile, draw_map_on, draw_profiles, map_size};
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

/// Runs both presets with `realizations` each and writes `fig5.png`,
/// `fig5_profiles.png` and `fig5.json` into `out`.
pub fn fig5(
    out: &Path,
    force: bool,
    realizations: Option<u64>,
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
    let mut runs: Vec<Measured> = Vec::new();
    for sc in &scs {
        obs.stage(&sc.name);
        runs.push(measure_run(sc, backend, obs)?);
    }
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
            continuum_top_cm: m.prediction.as_ref().map(|p| p.top_cm),
            paper_simulation_cm: sim,
            paper_experiment_cm: exp,
        })
        .collect();
    claim.commit(obs, |dir| {
        let titles: Vec<String> = panels
            .iter()
            .map(|p| {
                format!(
                    "{}: top {:.2} cm (paper {:.2} / {:.2})",
                    p.preset, p.top_center_cm, p.paper_simulation_cm, p.paper_experiment_cm
                )
            })
            .collect();
        let interfaces: Vec<_> = scs.iter().map(|s| s.interface_segments()).collect();
        let overlays: Vec<_> = runs
            .iter()
            .map(|m| prediction_overlay(m.prediction.as_ref()))
            .collect();
        let grids: Vec<_> = runs.iter().map(|m| m.ensemble.grid).collect();
        let specs: Vec<MapSpec<'_>> = (0..2)
            .map(|i| MapSpec {
                title: &titles[i],
                colorbar: "½|∇D| (1/cm), clipped at 99th pct",
                field: &runs[i].analysis.strain,
                grid: &grids[i],
                height_cm: scs[i].cell.height_cm,
                interfaces: &interfaces[i],
                overlays: &overlays[i],
                clip_quantile: 0.99,
            })
            .collect();
        let (w, h) = map_size(&specs[0]);
        let path = dir.join("fig5.png");
        {
            let root = BitMapBackend::new(&path, (2 * w, h)).into_drawing_area();
            root.fill(&WHITE)
                .map_err(|e| Error::Runtime(format!("fig5: {e}")))?;
            let (left, right) = root.split_horizontally(w);
            draw_map_on(&left, &specs[0])?;
            draw_map_on(&right, &specs[1])?;
            root.present()
                .map_err(|e| Error::Runtime(format!("fig5: {e}")))?;
        }
        let profiles: Vec<Profile> = runs
            .iter()
            .zip(&panels)
            .map(|(m, p)| {
                let g = m.ensemble.grid;
                let top = g.nz - 1;
                Profile {
                    label: format!("{} (centre {:.3} cm)", p.preset, p.top_center_cm),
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
        draw_profiles(
            &dir.join("fig5_profiles.png"),
            "Top-surface profiles",
            &profiles,
        )?;
        let p = dir.join("fig5.json");
        let text = serde_json::to_string_pretty(&panels)
            .map_err(|e| Error::Runtime(format!("fig5.json: {e}")))?;
        std::fs::write(&p, text + "\n").map_err(|e| Error::io(&p, e))
    })?;
    Ok(panels)
}
