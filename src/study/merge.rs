//! Merge: result folders of parts of one ensemble (shards, a result and the
//! range that extends it, partial results) → one result folder, byte-identical
//! to the run that computed everything at once.
//!
//! Every run folder keeps the accumulator's raw integers (`ensemble.bin`,
//! checksummed in `summary.json`) and the realization ranges it holds
//! (`completed_ranges`). Because realization k depends only on
//! (scenario, seed, k) and every accumulator is an integer sum, adding the
//! parts gives exactly the integers of the single run (ROOT's `hadd` does the
//! same for histograms). The parts must come from the same program version
//! and the same scenario up to `ensemble.realizations` (a part of a smaller
//! N is a prefix of the larger run); the merged N is the largest. Overlaps and
//! gaps are refused, naming the folders and the missing ranges.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::{Measured, RunStats, commit_run, per_lattice, summarize};
use crate::engine::ensemble::Accumulator;
use crate::engine::lattice::Lattice;
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::observer::{Observer, Phase};
use crate::output::{Claim, OutputKind, Summary, is_output, run_bytes};
use crate::scenario::Scenario;

/// One part, read from its folder.
struct Part {
    dir: PathBuf,
    scenario: Scenario,
    ranges: Vec<Range<u64>>,
    state: Vec<u8>,
}

fn refuse(dir: &Path, why: impl std::fmt::Display) -> Error {
    Error::Usage(format!("merge: {}: {why}", dir.display()))
}

/// What a run folder stores for commands that work from its integers
/// (`merge`, `analyse`): its summary, its scenario (text and sealed) and
/// `ensemble.bin`, checked against this version and its checksum.
pub(crate) struct Stored {
    /// `summary.json`.
    pub summary: serde_json::Value,
    /// The scenario read from it.
    pub scenario: Scenario,
    /// `ensemble.bin`, matching `summary.json`'s `ensemble_crc32`.
    pub state: Vec<u8>,
}

/// Reads and checks a run folder's stored state; errors are made by
/// `refuse` (which names the command).
pub(crate) fn read_stored(dir: &Path, refuse: impl Fn(&Path, String) -> Error) -> Result<Stored> {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .map_err(|e| refuse(dir, format!("summary.json: {e}")))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| refuse(dir, format!("summary.json: {e}")))?;
    let version = summary["version"].as_str().unwrap_or("?");
    if version != env!("CARGO_PKG_VERSION") {
        return Err(refuse(
            dir,
            format!(
                "written by shearzone {version}, this is {}; its ensemble.bin cannot be read",
                env!("CARGO_PKG_VERSION")
            ),
        ));
    }
    let toml_path = dir.join("scenario.toml");
    let toml = std::fs::read_to_string(&toml_path)
        .map_err(|e| refuse(dir, format!("scenario.toml: {e}")))?;
    let scenario = Scenario::from_toml(&toml, Some(&toml_path.display().to_string()), &[])?;
    let state = std::fs::read(dir.join("ensemble.bin"))
        .map_err(|e| refuse(dir, format!("ensemble.bin: {e}")))?;
    if summary["ensemble_crc32"].as_u64() != Some(u64::from(crc32fast::hash(&state))) {
        return Err(refuse(
            dir,
            "ensemble.bin does not match its checksum in summary.json".into(),
        ));
    }
    Ok(Stored {
        summary,
        scenario,
        state,
    })
}

/// Reads and checks one run folder.
fn read_part(dir: &Path) -> Result<Part> {
    if !is_output(dir) {
        return Err(refuse(dir, "not a shearzone result folder"));
    }
    let Stored {
        summary: s,
        scenario,
        state,
    } = read_stored(dir, refuse)?;
    let ranges = s["completed_ranges"]
        .as_array()
        .ok_or_else(|| refuse(dir, "summary.json has no completed_ranges"))?
        .iter()
        .map(|r| match (r[0].as_u64(), r[1].as_u64()) {
            (Some(a), Some(b)) if a <= b => Ok(a..b),
            _ => Err(refuse(dir, format!("bad completed range {r}"))),
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Part {
        dir: dir.to_path_buf(),
        scenario,
        ranges,
        state,
    })
}

/// The scenario with N left out: what parts of one ensemble share.
fn identity(sc: &Scenario) -> Result<String> {
    Ok(sc.derive(|s| s.ensemble.realizations = 1)?.to_toml())
}

/// The first top-level key whose TOML differs between two scenario texts.
pub(crate) fn first_difference(a: &str, b: &str) -> String {
    let (ta, tb): (toml::Table, toml::Table) = (
        toml::from_str(a).unwrap_or_default(),
        toml::from_str(b).unwrap_or_default(),
    );
    for (k, v) in &ta {
        if let (toml::Value::Table(x), Some(toml::Value::Table(y))) = (v, tb.get(k)) {
            for (kk, vv) in x {
                if y.get(kk) != Some(vv) {
                    return format!("{k}.{kk}");
                }
            }
        } else if tb.get(k) != Some(v) {
            return k.clone();
        }
    }
    "the scenario".into()
}

/// Checks that the parts tile `[0, n)`: no overlap, no gap.
fn check_coverage(parts: &[Part], n: u64) -> Result<()> {
    let mut all: Vec<(Range<u64>, &Path)> = parts
        .iter()
        .flat_map(|p| p.ranges.iter().map(move |r| (r.clone(), p.dir.as_path())))
        .filter(|(r, _)| r.start < r.end)
        .collect();
    all.sort_by_key(|(r, _)| (r.start, r.end));
    for w in all.windows(2) {
        let ((a, da), (b, db)) = (&w[0], &w[1]);
        if b.start < a.end {
            return Err(Error::Usage(format!(
                "merge: {} [{}, {}) and {} [{}, {}) overlap on [{}, {})",
                da.display(),
                a.start,
                a.end,
                db.display(),
                b.start,
                b.end,
                b.start,
                a.end.min(b.end)
            )));
        }
    }
    let mut missing = Vec::new();
    let mut at = 0;
    for (r, _) in &all {
        if r.start > at {
            missing.push(format!("[{at}, {})", r.start));
        }
        at = at.max(r.end);
    }
    if at < n {
        missing.push(format!("[{at}, {n})"));
    }
    if !missing.is_empty() {
        return Err(Error::Usage(format!(
            "merge: the parts leave realizations {} of [0, {n}) missing; compute them with \
             `shearzone run … --range A:B` and merge again",
            missing.join(", ")
        )));
    }
    Ok(())
}

/// `shearzone merge DIR… --out OUT`: see the module documentation. Returns
/// the merged scenario with the result.
pub fn merge(
    dirs: &[PathBuf],
    out: &Path,
    force: bool,
    obs: &dyn Observer,
) -> Result<(Scenario, Measured, Summary)> {
    let clock = Instant::now();
    obs.phase(Phase::Merging);
    if dirs.is_empty() {
        return Err(Error::Usage("merge: no folders given".into()));
    }
    let parts = dirs
        .iter()
        .map(|d| read_part(d))
        .collect::<Result<Vec<_>>>()?;
    let out_real = std::fs::canonicalize(out).ok();
    if let Some(o) = &out_real
        && let Some(p) = parts
            .iter()
            .find(|p| std::fs::canonicalize(&p.dir).ok().as_ref() == Some(o))
    {
        return Err(refuse(
            &p.dir,
            "is also the output folder; merge into a new folder",
        ));
    }
    let first = identity(&parts[0].scenario)?;
    for p in &parts[1..] {
        let this = identity(&p.scenario)?;
        if this != first {
            return Err(refuse(
                &p.dir,
                format!(
                    "a different scenario than {} ({} differs); only parts of one ensemble \
                     (same scenario and seed) merge",
                    parts[0].dir.display(),
                    first_difference(&first, &this)
                ),
            ));
        }
    }
    let target = parts
        .iter()
        .map(|p| &p.scenario)
        .max_by_key(|s| s.ensemble.realizations)
        .expect("at least one part")
        .clone();
    let n = target.ensemble.realizations;
    check_coverage(&parts, n)?;
    let claim = Claim::acquire(out, force, OutputKind::Run, 2 * run_bytes(&target), obs)?;
    let grid = Grid::new(&target);
    let acc = Accumulator::try_new(&target, grid)?;
    for p in &parts {
        // Read and added part by part: a stop is heard between parts.
        if obs.cancelled() {
            return Err(Error::Cancelled);
        }
        let a = Accumulator::try_restore(&p.scenario, Grid::new(&p.scenario), &p.state)?
            .map_err(|why| refuse(&p.dir, format!("ensemble.bin: {why}")))?;
        let claimed: u64 = p.ranges.iter().map(|r| r.end - r.start).sum();
        let part_n = p.scenario.ensemble.realizations;
        if a.solved() != claimed || p.ranges.iter().any(|r| r.end > part_n) {
            return Err(refuse(
                &p.dir,
                format!(
                    "summary.json claims {claimed} realizations in {:?}, ensemble.bin holds {}",
                    p.ranges,
                    a.solved()
                ),
            ));
        }
        acc.absorb(&a).map_err(|why| refuse(&p.dir, why))?;
    }
    let state = acc.try_to_bytes()?;
    let ensemble = acc.try_finish()?;
    let lattice0 = Lattice::build(&target, 0);
    let stats = RunStats {
        nodes: lattice0.nodes(),
        bonds: lattice0.bonds.len(),
        lattices_drawn: n.div_ceil(per_lattice(&target)),
        lattice_draws_built: 0,
        draw_wait_s: 0.0,
        draw_wait_max_s: 0.0,
        done: n,
        elapsed_s: clock.elapsed().as_secs_f64(),
    };
    let m = super::measured(&target, ensemble, stats)?;
    // No backend computed: the summary says so.
    let facts = super::BackendFacts {
        name: "merge",
        detail: format!("merge of {} folders", parts.len()),
        info: serde_json::Value::Null,
        threads: 0,
        pool: None,
    };
    let mut summary = summarize(&target, &facts, &m);
    summary.completed_ranges = vec![[0, n]];
    summary.ensemble_crc32 = crc32fast::hash(&state);
    commit_run(
        claim,
        &target,
        &m,
        &summary,
        &state,
        // The maps in the format the (first) part drew them in.
        crate::figure::FigureFormat::detect(&dirs[0], "strain").unwrap_or_default(),
        obs,
        &|| obs.cancelled(),
    )?;
    Ok((target, m, summary))
}
