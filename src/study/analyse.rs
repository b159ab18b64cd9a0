//! Analyse: `shearzone analyse DIR` — the analysis, `summary.json`, the
//! figures and `result.nc` of a result folder recomputed from its stored
//! integers (`ensemble.bin`), without solving a realization; e.g. with
//! another Snell method or margin (`--set snell.method=straight`).
//!
//! Only keys that do not change the integers may be set ([`ANALYSIS_KEYS`]):
//! noise, lattice, geometry, seed, N, batches or the grid would need the
//! ensemble to be run again, and are refused naming the key. By default DIR
//! is rewritten in place through the claim machinery ([`Claim`]): the new
//! folder is written beside it and renamed over it, so DIR is always either
//! the old result or the new one, never half written; `ensemble.bin` keeps
//! its bytes. With `out` the new result goes there and DIR is not touched.
//! The backend, timing and range fields of `summary.json` are kept from DIR
//! (they describe how the integers were computed).

use std::path::{Path, PathBuf};

use super::{Measured, RunStats, commit_run, summarize};
use crate::engine::ensemble::Accumulator;
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::observer::{Observer, Phase};
use crate::output::{Claim, OutputKind, Summary, is_output, run_bytes};
use crate::scenario::Scenario;
use crate::study::checkpoint::Checkpoint;

/// The scenario keys `analyse` may change: they steer the analysis, never the
/// integers. `name` only labels the figures.
pub const ANALYSIS_KEYS: &[&str] = &["snell.method", "snell.margin_cm", "name"];

/// Files a run folder holds (`output::write_run_files` and the claim's
/// marker); `analyse` in place refuses a folder with anything else in it,
/// which the rewrite would drop.
const RUN_FILES: &[&str] = &[
    "summary.json",
    "scenario.toml",
    "ensemble.bin",
    "counts.npy",
    "displacement.npy",
    "strain.npy",
    "batch_counts.npy",
    "exit_histogram.npy",
    "exits.npy",
    "centerline.csv",
    "top_profile.csv",
    "displacement.png",
    "strain.png",
    crate::output::netcdf::FILE,
    crate::output::MARKER,
];

fn refuse(dir: &Path, why: impl std::fmt::Display) -> Error {
    Error::Usage(format!("analyse: {}: {why}", dir.display()))
}

/// Checks `--set` keys against [`ANALYSIS_KEYS`] before anything is read.
fn check_keys(sets: &[String]) -> Result<()> {
    for s in sets {
        let key = s.split_once('=').map_or(s.as_str(), |(k, _)| k).trim();
        if !ANALYSIS_KEYS.contains(&key) {
            return Err(Error::Option {
                flag: "--set".into(),
                value: s.clone(),
                allowed: format!(
                    "`{key}` would change the ensemble's integers (or is no scenario key); \
                     analyse may set only {} — run the ensemble again to change `{key}`",
                    ANALYSIS_KEYS.join(", ")
                ),
            });
        }
    }
    Ok(())
}

/// `shearzone analyse DIR [--set KEY=VALUE]... [--out NEW]`: see the module
/// documentation. `force` lets `out` replace an existing shearzone output
/// folder. Returns the (possibly changed) scenario, the measurement, the
/// summary and the folder written.
pub fn analyse(
    dir: &Path,
    sets: &[String],
    out: Option<&Path>,
    force: bool,
    obs: &dyn Observer,
) -> Result<(Scenario, Measured, Summary, PathBuf)> {
    obs.phase(Phase::Analysing);
    check_keys(sets)?;
    if !is_output(dir) || !dir.join("ensemble.bin").is_file() {
        return Err(refuse(dir, "not a shearzone run result folder"));
    }
    let super::merge::Stored {
        summary: s,
        scenario: old,
        state,
    } = super::merge::read_stored(dir, refuse)?;
    let sc = old.with_overrides(sets)?;
    // Belt and braces: with the analysis keys put back, nothing may differ.
    let back = sc.derive(|x| {
        x.name = old.name.clone();
        x.snell = old.snell.clone();
    })?;
    if back.to_toml() != old.to_toml() {
        return Err(refuse(
            dir,
            format!(
                "the --set values change `{}`, which would change the integers",
                super::merge::first_difference(&old.to_toml(), &back.to_toml())
            ),
        ));
    }
    let acc = Accumulator::try_restore(&sc, Grid::new(&sc), &state)?
        .map_err(|why| refuse(dir, format!("ensemble.bin: {why}")))?;
    let ranges: Vec<[u64; 2]> = serde_json::from_value(s["completed_ranges"].clone())
        .map_err(|e| refuse(dir, format!("summary.json: completed_ranges: {e}")))?;
    let claimed: u64 = ranges.iter().map(|r| r[1].saturating_sub(r[0])).sum();
    if acc.solved() != claimed {
        return Err(refuse(
            dir,
            format!(
                "summary.json claims {claimed} realizations in {ranges:?}, ensemble.bin holds {}",
                acc.solved()
            ),
        ));
    }
    let target = out.unwrap_or(dir);
    let in_place =
        out.is_none() || std::fs::canonicalize(target).ok() == std::fs::canonicalize(dir).ok();
    if in_place {
        check_in_place(dir, &sc, &old)?;
    }
    let claim = Claim::acquire(
        target,
        force || in_place,
        OutputKind::Run,
        2 * run_bytes(&sc),
        obs,
    )?;
    let ensemble = acc.try_finish()?;
    let lattice = &s["lattice"];
    let stats = RunStats {
        nodes: lattice["nodes"].as_u64().unwrap_or(0) as usize,
        bonds: lattice["bonds"].as_u64().unwrap_or(0) as usize,
        lattices_drawn: lattice["lattices_drawn"].as_u64().unwrap_or(0),
        lattice_draws_built: s["lattice_draws_built"].as_u64().unwrap_or(0),
        draw_wait_s: s["backend_info"]["draw_wait_s"].as_f64().unwrap_or(0.0),
        draw_wait_max_s: s["backend_info"]["draw_wait_max_s"].as_f64().unwrap_or(0.0),
        done: ranges.last().map_or(0, |r| r[1]),
        elapsed_s: s["elapsed_s"].as_f64().unwrap_or(0.0),
    };
    let m = super::measured(&sc, ensemble, stats)?;
    // The backend a re-analysed summary reports: the one that computed the
    // integers, as DIR's `summary.json` names it.
    let stored = super::BackendFacts {
        name: backend_name(s["backend"].as_str().unwrap_or("")),
        detail: s["backend_detail"].as_str().unwrap_or("").to_string(),
        info: s["backend_info"].clone(),
        threads: s["threads"].as_u64().unwrap_or(0) as usize,
        pool: None,
    };
    let mut summary = summarize(&sc, &stored, &m);
    summary.thread_budget = serde_json::from_value(s["thread_budget"].clone()).ok();
    summary.complete = s["complete"].as_bool().unwrap_or(true);
    summary.error = s["error"].as_str().map(str::to_string);
    summary.completed_ranges = ranges;
    summary.ensemble_crc32 = crc32fast::hash(&state);
    if let Some(r) = s["realizations_per_s"].as_f64() {
        summary.realizations_per_s = r;
    }
    // The maps are redrawn in the format the folder has them in.
    let format = crate::figure::FigureFormat::detect(dir, "strain").unwrap_or_default();
    let written = commit_run(claim, &sc, &m, &summary, &state, format, obs, &|| {
        obs.cancelled()
    })?;
    Ok((sc, m, summary, written))
}

/// The stored backend name as a `'static` label.
fn backend_name(name: &str) -> &'static str {
    ["cpu", "gpu", "multi", "merge"]
        .into_iter()
        .find(|n| *n == name)
        .unwrap_or("unknown")
}

/// Rewriting DIR in place must lose nothing: no foreign files in it, and no
/// checkpoint beside it whose scenario the rewrite would contradict.
fn check_in_place(dir: &Path, sc: &Scenario, old: &Scenario) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for e in entries {
        let e = e.map_err(|e| Error::io(dir, e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if !RUN_FILES.contains(&name.as_str()) {
            return Err(refuse(
                dir,
                format!(
                    "holds `{name}`, which shearzone did not write and the rewrite would drop; \
                     move it away or write the new result elsewhere with --out NEW"
                ),
            ));
        }
    }
    let ckpt = Checkpoint::at(crate::output::claim::sibling_of(dir, "partial"));
    if ckpt.exists() && sc.to_toml() != old.to_toml() {
        return Err(refuse(
            dir,
            format!(
                "an interrupted run's checkpoint {} belongs to it, and `shearzone resume` \
                 needs the scenario unchanged; finish it first, or write the new analysis \
                 elsewhere with --out NEW",
                ckpt.dir().display()
            ),
        ));
    }
    Ok(())
}
