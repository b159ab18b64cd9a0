//! Run: `shearzone run` and `shearzone resume` — one ensemble into one result
//! folder, surviving interrupts.
//!
//! The pre-flight ([`Claim::acquire`]) happens before the first realization.
//! Realizations are solved in order, in pieces of about half a second
//! (`study::drive`); every `checkpoint_every` the integer state is saved
//! beside OUT ([`Checkpoint`]). When the run stops early — the observer
//! cancels (Ctrl-C, SIGTERM) or the backend fails — the realizations
//! `[0, done)` are written to OUT as a valid partial result
//! (`"complete": false`) and the checkpoint is brought up to `done`, so
//! [`resume`] continues from there — unless OUT holds an earlier complete
//! result (`--force`): that is replaced only by a complete one, and the
//! stopped run's state stays in the checkpoint beside it
//! ([`Error::Kept`]). A stop asked for during the final write (or a write
//! that fails) leaves OUT as it was and saves every realization finished in
//! the checkpoint, so `resume` only writes. Because every accumulator is an integer
//! sum, a run resumed any number of times ends with the same bytes as one that
//! never stopped; only timing and backend fields of `summary.json` differ.

use std::ops::Range;
use std::path::Path;
use std::time::{Duration, Instant};

use super::{BackendChoice, EngineSpec, Measured, commit_run, drive, open_backend, summarize};
use crate::backend::Backend;
use crate::engine::ensemble::Accumulator;
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::figure::FigureFormat;
use crate::observer::{Notice, Observer, Phase};
use crate::output::{Claim, OutputKind, Summary, run_bytes};
use crate::scenario::Scenario;
use crate::study::checkpoint::{Checkpoint, RunSettings};

/// Default seconds between two checkpoints.
pub const DEFAULT_CHECKPOINT_SECONDS: u64 = 60;

/// Options of `shearzone run` and `shearzone resume`.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Backend to open.
    pub engine: EngineSpec,
    /// Replace an existing shearzone output folder (and start over from
    /// scratch when an interrupted run left a checkpoint).
    pub force: bool,
    /// Save the in-progress state this often; `None` never (an interrupt or a
    /// failure still saves it).
    pub checkpoint_every: Option<Duration>,
    /// Compute only the realizations `[a, b)` of the ensemble (a shard, or
    /// the missing part of a result to be extended); `None` for all of it.
    /// The folder then holds exactly those realizations, ready for `merge`.
    pub part: Option<Range<u64>>,
    /// File format of the maps (`--figure-format`).
    pub figure_format: FigureFormat,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            part: None,
            engine: EngineSpec::default(),
            force: false,
            checkpoint_every: Some(Duration::from_secs(DEFAULT_CHECKPOINT_SECONDS)),
            figure_format: FigureFormat::default(),
        }
    }
}

/// The checkpoint folder of a claimed OUT.
fn checkpoint_of(claim: &Claim) -> Checkpoint {
    Checkpoint::at(claim.sibling("partial"))
}

/// The settings of a run, as its checkpoint keeps them for `resume`.
fn settings_of(opts: &RunOptions) -> RunSettings {
    let e = &opts.engine;
    RunSettings {
        backend: e.choice.name().into(),
        adapter: e.adapter.clone(),
        devices: e.devices.as_ref().map(|d| {
            d.iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(",")
        }),
        threads: e.threads,
        device_weights: e.device_weights,
        figure_format: opts.figure_format,
        checkpoint_every_s: opts.checkpoint_every.map_or(0.0, |d| d.as_secs_f64()),
    }
}

/// What `shearzone resume` was given on its command line: `None` (and
/// `false`) keeps the interrupted run's setting ([`resume_options`]).
#[derive(Clone, Debug, Default)]
pub struct ResumeChoices {
    /// `--backend`.
    pub backend: Option<BackendChoice>,
    /// `--adapter`.
    pub adapter: Option<String>,
    /// `--device`, as given.
    pub devices: Option<String>,
    /// `--threads`.
    pub threads: Option<usize>,
    /// `--device-weights`.
    pub device_weights: bool,
    /// `--figure-format`.
    pub figure_format: Option<FigureFormat>,
    /// `--checkpoint-every` (`Some(None)`: only when stopped).
    pub checkpoint_every: Option<Option<Duration>>,
}

/// The options `shearzone resume OUT` runs with: each setting given in
/// `given`, else the one the interrupted run saved in its checkpoint, else
/// the default. The backend, adapter and device list go together: giving
/// any of them replaces all three. A device list or an adapter filter of
/// the interrupted run that this machine does not have falls back to
/// `auto`, with a notice.
pub fn resume_options(out: &Path, given: &ResumeChoices, obs: &dyn Observer) -> Result<RunOptions> {
    let stored = Checkpoint::at(crate::output::claim::sibling_of(out, "partial")).settings();
    let defaults = RunOptions::default();
    let engine_given =
        given.backend.is_some() || given.adapter.is_some() || given.devices.is_some();
    let mut engine = EngineSpec {
        choice: given.backend.unwrap_or_default(),
        adapter: given.adapter.clone(),
        devices: given
            .devices
            .as_deref()
            .map(super::parse_devices)
            .transpose()?,
        threads: given.threads.unwrap_or(0),
        device_weights: given.device_weights,
    };
    let Some(s) = stored else {
        return Ok(RunOptions {
            engine,
            force: true,
            checkpoint_every: given.checkpoint_every.unwrap_or(defaults.checkpoint_every),
            part: None,
            figure_format: given.figure_format.unwrap_or_default(),
        });
    };
    if !engine_given {
        engine.choice = BackendChoice::from_name(&s.backend).unwrap_or_default();
        engine.adapter = s.adapter.clone();
        engine.device_weights |= s.device_weights;
        // The devices the run named, unless this machine lacks them: a
        // device list, else an adapter filter (a list deals to its own
        // adapters and ignores the filter).
        let missing = match (&s.devices, &s.adapter) {
            (Some(list), _) => match super::parse_devices(list) {
                Ok(d) => super::devices_missing(&d).map_or_else(
                    || {
                        engine.devices = Some(d);
                        None
                    },
                    |why| {
                        Some(format!(
                            "--device {list}, which this machine cannot open ({why})"
                        ))
                    },
                ),
                Err(e) => Some(format!(
                    "--device {list}, which this machine cannot open ({e})"
                )),
            },
            (None, Some(a)) if engine.choice != BackendChoice::Cpu => super::adapter_missing(a)
                .map(|why| format!("--adapter {a}, which matches no adapter here ({why})")),
            _ => None,
        };
        if let Some(what) = missing {
            obs.notice(Notice::Info(format!(
                "resume: the interrupted run used {what}; resuming with --backend auto"
            )));
            engine.choice = BackendChoice::Auto;
            engine.adapter = None;
            engine.devices = None;
        }
    }
    engine.threads = given.threads.unwrap_or(s.threads);
    let kept = if s.checkpoint_every_s == 0.0 {
        None
    } else {
        Duration::try_from_secs_f64(s.checkpoint_every_s)
            .ok()
            .or(defaults.checkpoint_every)
    };
    Ok(RunOptions {
        engine,
        force: true,
        checkpoint_every: given.checkpoint_every.unwrap_or(kept),
        part: None,
        figure_format: given.figure_format.unwrap_or(s.figure_format),
    })
}

/// Bytes the checkpoint needs at most: two state files while one replaces
/// the other.
fn checkpoint_bytes(sc: &Scenario) -> u64 {
    2 * run_bytes(sc)
}

/// `shearzone run`: runs the ensemble and writes `out`. If the backend fails
/// part way or `obs` cancels, the realizations finished before are still
/// written (`summary.json` says `"complete": false` and why), the checkpoint
/// is kept for [`resume`], and the error is returned as [`Error::Partial`].
///
/// A run writes a result directory; reading it back needs nothing but JSON
/// (and numpy for the `.npy` arrays):
///
/// ```
/// use shearzone::{Scenario, study::{BackendChoice, EngineSpec, RunOptions, run}, observer::Silent};
///
/// let sc = Scenario::preset("deflection", &[])?.derive(|s| s.ensemble.realizations = 100)?;
/// let dir = tempfile::tempdir().unwrap();
/// let out = dir.path().join("deflection");
/// let opts = RunOptions {
///     engine: EngineSpec { choice: BackendChoice::Cpu, ..EngineSpec::default() },
///     ..RunOptions::default()
/// };
/// let (measured, summary) = run(&sc, &out, &opts, &Silent)?;
/// assert_eq!(summary.realizations, 100);
/// // The same numbers, read back from the directory.
/// let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
/// let json: serde_json::Value = serde_json::from_str(&text).unwrap();
/// assert_eq!(json["realizations"], 100);
/// assert_eq!(json["crossing"], "deflected");
/// assert_eq!(json["top_center_cm"].as_f64(), Some(measured.analysis.top_center_cm));
/// assert!(out.join("counts.npy").exists());
/// # Ok::<(), shearzone::Error>(())
/// ```
pub fn run(
    sc: &Scenario,
    out: &Path,
    opts: &RunOptions,
    obs: &dyn Observer,
) -> Result<(Measured, Summary)> {
    let part = part_of(sc, opts.part.as_ref())?;
    let claim = claim_for_run(sc, out, opts.force, obs)?;
    let mut backend = open_backend(&opts.engine, obs)?;
    execute(sc, claim, part, None, backend.as_mut(), opts, obs)
}

/// The part a run computes: all of `[0, N)`, or a validated `[a, b)` in it.
fn part_of(sc: &Scenario, part: Option<&Range<u64>>) -> Result<Range<u64>> {
    let n = sc.ensemble.realizations;
    match part {
        None => Ok(0..n),
        Some(r) if r.start < r.end && r.end <= n => Ok(r.clone()),
        Some(r) => Err(Error::scenario(
            "--range",
            format!("{}:{}", r.start, r.end),
            format!("A:B with 0 <= A < B <= N = {n} (the scenario's realizations)"),
        )),
    }
}

/// Realizations `[a, b)` of shard `index` of `count` (0-based, like
/// `SLURM_ARRAY_TASK_ID`): the ensemble's blocks of `lattice.redraw_every`
/// realizations split into `count` contiguous runs of whole blocks, as even
/// as blocks allow. At most one shard per block.
pub fn shard_range(sc: &Scenario, index: u64, count: u64) -> Result<Range<u64>> {
    let n = sc.ensemble.realizations;
    let block = sc.redraw_every();
    let blocks = n.div_ceil(block);
    if count == 0 || index >= count || count > blocks {
        return Err(Error::scenario(
            "--shard",
            format!("{index}/{count}"),
            format!(
                "I/K with 0 <= I < K <= {blocks} (the ensemble has {blocks} blocks of {block} \
                 realizations; a shard holds whole blocks)"
            ),
        ));
    }
    let at =
        |i: u64| ((u128::from(i) * u128::from(blocks) / u128::from(count)) as u64 * block).min(n);
    Ok(at(index)..at(index + 1))
}

/// [`run`] on a backend the caller opened.
pub fn run_on(
    sc: &Scenario,
    out: &Path,
    opts: &RunOptions,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<(Measured, Summary)> {
    let part = part_of(sc, opts.part.as_ref())?;
    let claim = claim_for_run(sc, out, opts.force, obs)?;
    execute(sc, claim, part, None, backend, opts, obs)
}

/// The pre-flight of a fresh run: claims OUT and deals with a checkpoint an
/// interrupted run left there (refused without `force`, removed with it).
fn claim_for_run(sc: &Scenario, out: &Path, force: bool, obs: &dyn Observer) -> Result<Claim> {
    let claim = Claim::acquire(
        out,
        force,
        OutputKind::Run,
        run_bytes(sc) + checkpoint_bytes(sc),
        obs,
    )
    .map_err(|e| match e {
        // An earlier result, and beside it the checkpoint of a `--force`
        // run that stopped: say how to finish that one.
        Error::OutputExists(_)
            if Checkpoint::at(crate::output::claim::sibling_of(out, "partial")).exists() =>
        {
            Error::Usage(format!(
                "--out {}: holds an earlier result, and an interrupted `--force` run into it \
                 left a checkpoint; continue that run with `shearzone resume {}` (it replaces \
                 the result once complete), or pass --force to start over",
                out.display(),
                out.display()
            ))
        }
        e => e,
    })?;
    let ckpt = checkpoint_of(&claim);
    if ckpt.exists() {
        if !force {
            return Err(Error::Usage(format!(
                "--out {}: an interrupted run left a checkpoint at {}; continue it with \
                 `shearzone resume {}`, or pass --force to start over",
                out.display(),
                ckpt.dir().display(),
                out.display()
            )));
        }
        obs.notice(Notice::Info(format!(
            "--force: discarding the checkpoint {} of an interrupted run",
            ckpt.dir().display()
        )));
        ckpt.remove()?;
    }
    crate::study::budget::check(sc)?;
    Ok(claim)
}

/// `shearzone resume OUT`: continues the run whose checkpoint is beside OUT
/// (after `kill -9`, a power cut, an interrupt or a lost device) and writes
/// the complete result. The scenario comes from the checkpoint; `opts.force`
/// is ignored (the partial result at OUT, or the earlier result an
/// interrupted `--force` run was to replace, is replaced once the result is
/// complete). Returns the scenario with the result.
pub fn resume(
    out: &Path,
    opts: &RunOptions,
    obs: &dyn Observer,
) -> Result<(Scenario, Measured, Summary)> {
    // Claim first: the lock keeps a second resume (or run) away.
    let claim = Claim::acquire(out, true, OutputKind::Run, 0, obs)?;
    let ckpt = checkpoint_of(&claim);
    let (manifest, state) = ckpt.load()?;
    let sc = Scenario::from_toml(
        &manifest.scenario_toml,
        Some(&format!("checkpoint {}", ckpt.dir().display())),
        &[],
    )?;
    // A partial result at OUT is this run's; a complete one is an earlier
    // result that an interrupted `--force` run is to replace.
    let stored = claim.out().join("scenario.toml");
    if !crate::output::holds_complete_result(claim.out())
        && let Ok(text) = std::fs::read_to_string(&stored)
        && text != manifest.scenario_toml
    {
        return Err(Error::Usage(format!(
            "{}: the partial result's scenario differs from the checkpoint's; \
             it cannot be resumed (run again with --force to start over)",
            stored.display()
        )));
    }
    let inconsistent = |why: String| {
        Error::Usage(format!(
            "checkpoint {}: {why}; it cannot be resumed (run again with --force to start over)",
            ckpt.dir().display()
        ))
    };
    let acc = Accumulator::try_restore(&sc, Grid::new(&sc), &state)?.map_err(inconsistent)?;
    let (start, done, end) = (manifest.start, manifest.done, manifest.end);
    if !(start <= done && done <= end && end <= sc.ensemble.realizations)
        || acc.solved() != done - start
    {
        return Err(inconsistent(format!(
            "the manifest says realizations [{start}, {done}) of [{start}, {end}) are done, \
             the state holds {}",
            acc.solved()
        )));
    }
    // The disk, now that the scenario is known: the whole result (a
    // partial one at OUT is replaced only after it is written) and one more
    // checkpoint state beside the one there.
    claim.require_space(run_bytes(&sc) + checkpoint_bytes(&sc) / 2)?;
    crate::study::budget::check(&sc)?;
    let mut backend = open_backend(&opts.engine, obs)?;
    let (m, s) = execute(
        &sc,
        claim,
        manifest.start..manifest.end,
        Some((acc, manifest.done)),
        backend.as_mut(),
        opts,
        obs,
    )?;
    Ok((sc, m, s))
}

/// Runs (or continues) the part `part` of the ensemble into a claimed OUT;
/// `from` is a restored accumulator holding `[part.start, done)`.
fn execute(
    sc: &Scenario,
    claim: Claim,
    part: Range<u64>,
    from: Option<(Accumulator, u64)>,
    backend: &mut dyn Backend,
    opts: &RunOptions,
    obs: &dyn Observer,
) -> Result<(Measured, Summary)> {
    super::announce(sc, obs);
    let every = opts.checkpoint_every;
    let ckpt = checkpoint_of(&claim).with_settings(settings_of(opts));
    let resumed_at = from.as_ref().map(|f| f.1);
    let (acc, start) = match from {
        Some(f) => f,
        None => (Accumulator::try_new(sc, Grid::new(sc))?, part.start),
    };
    obs.begin(part.end - part.start);
    obs.restored(start - part.start);
    let mut last = Instant::now();
    let (stats, failure) = drive(
        sc,
        backend,
        obs,
        &acc,
        part.clone(),
        start,
        &mut |acc, done| {
            if every.is_some_and(|e| last.elapsed() >= e) && done < part.end {
                ckpt.save(sc, acc, &part, done)?;
                last = Instant::now();
            }
            Ok(())
        },
    );
    obs.end();
    let failure = match failure {
        // Nothing new and nothing before: there is nothing to write.
        Some(e) if stats.done == part.start => return Err(e),
        f => f,
    };
    // A stop asked for from here on is heard during the final write, which
    // then ends without touching OUT while the checkpoint keeps every
    // realization. A run already stopped writes its partial result (a
    // second signal aborts at once). The phase is announced first, so that
    // a stop's message never says "keeping what is finished" for a stop
    // that cancels the write.
    obs.phase(Phase::WritingRun);
    let stopped_before = obs.cancelled();
    let cancel = || !stopped_before && obs.cancelled();
    // Whether the checkpoint holds `[part.start, stats.done)`, or why not.
    let mut saved: Result<()> = if resumed_at == Some(stats.done) {
        Ok(())
    } else {
        Err(Error::Runtime("not saved yet".into()))
    };
    // Reserved fallibly: on failure the checkpoint saved last is kept.
    let state = acc.try_to_bytes()?;
    // Before the final write the checkpoint holds every realization
    // finished: a stop during the write (or a kill) loses nothing, and is
    // answered at once, without a state to save first.
    if saved.is_err() {
        saved = ckpt.save_state(sc, &state, &part, stats.done);
        if let Err(ce) = &saved {
            obs.notice(Notice::Warning(format!(
                "could not save the checkpoint {}: {ce}",
                ckpt.dir().display()
            )));
        }
    }
    let done = stats.done;
    let out = claim.out().to_path_buf();
    let kept = |source: Error| Error::Kept {
        realizations: done - part.start,
        out: out.clone(),
        checkpoint: ckpt.dir().to_path_buf(),
        source: Box::new(source),
    };
    // The counts and the analysis' fields, reserved fallibly: out of
    // memory here ends the run with OUT as it was and every realization in
    // the checkpoint, like a stop during the write.
    let m = match acc
        .try_finish()
        .and_then(|ensemble| super::measured(sc, ensemble, stats))
    {
        Ok(m) => m,
        Err(e) if saved.is_ok() => return Err(kept(e)),
        Err(e) => return Err(e),
    };
    let mut summary = summarize(sc, &super::BackendFacts::of(backend), &m);
    summary.error = failure.as_ref().map(ToString::to_string);
    summary.complete = failure.is_none();
    summary.completed_ranges = vec![[part.start, m.stats.done]];
    summary.ensemble_crc32 = crc32fast::hash(&state);
    if !m.ensemble.flagged.is_empty() {
        obs.notice(Notice::Warning(format!(
            "{} realization(s) had no traceable path and were left out (see summary.json)",
            m.ensemble.flagged.len()
        )));
    }
    // `--force` replaces a complete earlier result only with a complete
    // one: a run that stopped early keeps its state in the checkpoint.
    let failure = match failure {
        Some(e) if crate::output::holds_complete_result(&out) => {
            return Err(match saved {
                Ok(()) => kept(e),
                Err(ce) => Error::Runtime(format!(
                    "{e}; {} keeps its earlier complete result, and the {} realizations \
                     finished are lost: the checkpoint could not be saved ({ce})",
                    out.display(),
                    done - part.start
                )),
            });
        }
        f => f,
    };
    let written = commit_run(
        claim,
        sc,
        &m,
        &summary,
        &state,
        opts.figure_format,
        obs,
        &cancel,
    );
    if let Err(e) = written {
        // OUT is as it was; the checkpoint holds the state (unless it could
        // not be saved, said above), so that `resume` writes the result.
        return Err(if saved.is_ok() { kept(e) } else { e });
    }
    match failure {
        None => {
            ckpt.remove()?;
            Ok((m, summary))
        }
        Some(e) => Err(Error::Partial {
            realizations: m.stats.done - part.start,
            out,
            source: Box::new(e),
        }),
    }
}
