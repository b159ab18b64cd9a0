//! `shearzone._core`: the compiled half of the Python package. It turns
//! Python arguments into calls of the engine's library (`shearzone::study`),
//! runs every computation on a worker thread with the GIL released, and
//! polls from the calling thread — every [`POLL`] — for progress (handed to
//! a Python reporter object) and for Python signals (Ctrl-C in a notebook
//! raises `KeyboardInterrupt` there). A signal raises the engine's
//! cancellation flag: the run stops after the piece in progress, exactly as
//! `shearzone run` does on SIGINT, and with `out` it writes the partial
//! result and keeps the checkpoint.
//!
//! The Python wrappers in `shearzone/__init__.py` are the public API; this
//! module's functions take already-normalised arguments.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

use pyo3::exceptions::PyKeyboardInterrupt;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use shearzone::backend::gpu::GpuError;
use shearzone::observer::{CancelFlag, Notice, Observer};
use shearzone::scenario::{PRESETS, preset_text as engine_preset_text};
use shearzone::study::sweep::{Gravity, SweepSpec, parse_values};
use shearzone::study::{self, BackendChoice, EngineSpec, Measured, Provenance, RunOptions};
use shearzone::{Error, Result, Scenario};

/// How often the calling thread looks at progress and Python signals.
const POLL: Duration = Duration::from_millis(50);

/// The observer the worker thread reports to; the calling thread reads it.
#[derive(Default)]
struct Shared {
    cancel: CancelFlag,
    total: AtomicU64,
    done: AtomicU64,
    stage: Mutex<Option<String>>,
    notices: Mutex<Vec<Notice>>,
}

impl Observer for Shared {
    fn begin(&self, total: u64) {
        self.total.store(total, Ordering::SeqCst);
        self.done.store(0, Ordering::SeqCst);
    }
    fn stage(&self, label: &str) {
        if let Ok(mut s) = self.stage.lock() {
            *s = Some(label.to_owned());
        }
    }
    fn advance(&self, n: u64) {
        self.done.fetch_add(n, Ordering::SeqCst);
    }
    fn notice(&self, notice: Notice) {
        if let Ok(mut v) = self.notices.lock() {
            v.push(notice);
        }
    }
    fn cancelled(&self) -> bool {
        self.cancel.is_raised()
    }
}

/// What the reporter was last told: (done, total, stage).
type Told = (u64, u64, Option<String>);

/// Hands new progress and notices to the Python reporter (its methods
/// `update(done, total, stage)` and `notice(level, message)`; its `close()`
/// is the caller's).
fn report(reporter: &Bound<'_, PyAny>, obs: &Shared, told: &mut Told) -> PyResult<()> {
    let notices: Vec<Notice> = obs
        .notices
        .lock()
        .map(|mut v| std::mem::take(&mut *v))
        .unwrap_or_default();
    for n in notices {
        let (level, text) = match n {
            Notice::Info(m) => ("info", m),
            Notice::Warning(m) => ("warning", m),
        };
        reporter.call_method1("notice", (level, text))?;
    }
    let now = (
        obs.done.load(Ordering::SeqCst),
        obs.total.load(Ordering::SeqCst),
        obs.stage.lock().ok().and_then(|s| s.clone()),
    );
    if now != *told && now.1 > 0 {
        reporter.call_method1("update", (now.0, now.1, now.2.clone()))?;
        *told = now;
    }
    Ok(())
}

/// Runs `work` on a worker thread with the GIL released. The calling
/// thread wakes every [`POLL`] to report progress and to run Python's
/// signal handlers; an exception from either (`KeyboardInterrupt`) raises
/// the cancellation flag and is returned beside the work's result, which
/// the worker still delivers (a cancelled run ends after the piece in
/// progress, having written what it finished).
fn compute<T, F>(
    py: Python<'_>,
    reporter: Option<&Bound<'_, PyAny>>,
    work: F,
) -> (Result<T>, Option<PyErr>)
where
    T: Send,
    F: FnOnce(&Shared) -> Result<T> + Send,
{
    library_command_line();
    let obs = Shared::default();
    let mut interrupt: Option<PyErr> = None;
    let mut told: Told = (u64::MAX, u64::MAX, None);
    let joined = std::thread::scope(|s| {
        let (tx, mut rx) = mpsc::channel::<()>();
        let shared = &obs;
        let worker = s.spawn(move || {
            let r = work(shared);
            let _ = tx.send(());
            r
        });
        loop {
            // `Receiver` is `Send` but not `Sync`: move it through the
            // GIL-free section and back.
            let (finished, back) = py.detach(move || {
                let r = rx.recv_timeout(POLL);
                (!matches!(r, Err(RecvTimeoutError::Timeout)), rx)
            });
            rx = back;
            let mut stop = |e: PyErr| {
                if interrupt.is_none() {
                    obs.cancel.raise();
                    interrupt = Some(e);
                }
            };
            if let Some(r) = reporter
                && let Err(e) = report(r, &obs, &mut told)
            {
                stop(e);
            }
            if let Err(e) = py.check_signals() {
                stop(e);
            }
            if finished {
                break;
            }
        }
        worker.join()
    });
    let result = joined.unwrap_or_else(|_| {
        Err(Error::Runtime(
            "the computation panicked (a bug: please report it)".into(),
        ))
    });
    if let Some(r) = reporter {
        // The last progress and notices (the caller closes the reporter).
        if let Err(e) = report(r, &obs, &mut told)
            && interrupt.is_none()
        {
            interrupt = Some(e);
        }
    }
    (result, interrupt)
}

/// An engine error as the Python exception of `shearzone._errors`:
/// `ScenarioError` (also a `ValueError`) for bad input, `ShearzoneError`
/// for the rest; `field`, `value`, `allowed`, `out` and `realizations`
/// attributes where the error has them.
fn to_py(py: Python<'_>, e: &Error) -> PyErr {
    match build_error(py, e) {
        Ok(err) => err,
        Err(err) => err,
    }
}

fn build_error(py: Python<'_>, e: &Error) -> PyResult<PyErr> {
    if matches!(e, Error::Cancelled) {
        return Ok(PyKeyboardInterrupt::new_err("shearzone: cancelled"));
    }
    let errors = py.import("shearzone._errors")?;
    let class = if e.is_input_error() {
        "ScenarioError"
    } else {
        "ShearzoneError"
    };
    let kw = PyDict::new(py);
    match e {
        Error::Scenario {
            field,
            value,
            allowed,
        }
        | Error::Option {
            flag: field,
            value,
            allowed,
        } => {
            kw.set_item("field", field)?;
            kw.set_item("value", value)?;
            kw.set_item("allowed", allowed)?;
        }
        Error::Partial {
            realizations, out, ..
        } => {
            kw.set_item("out", out)?;
            kw.set_item("realizations", realizations)?;
        }
        Error::Kept {
            realizations,
            out,
            checkpoint,
            ..
        } => {
            kw.set_item("out", out)?;
            kw.set_item("realizations", realizations)?;
            kw.set_item("checkpoint", checkpoint)?;
        }
        Error::SweepPartial { out, .. } | Error::OutputExists(out) => {
            kw.set_item("out", out)?;
        }
        _ => {}
    }
    let value = errors
        .getattr("_from_engine")?
        .call((class, kind_of(e), e.to_string()), Some(&kw))?;
    Ok(PyErr::from_value(value))
}

/// The error's kind for `shearzone._errors._from_engine`: which Python
/// class and which rewording of the CLI's words it gets.
fn kind_of(e: &Error) -> &'static str {
    match e {
        Error::Scenario { .. } => "scenario",
        Error::Parse { .. } => "parse",
        Error::Option { .. } => "option",
        Error::Usage(_) => "usage",
        Error::OutputExists(_) => "output_exists",
        Error::Gpu(g) => match g.cause() {
            GpuError::NoAdapter { .. } => "no_adapter",
            _ => "gpu",
        },
        Error::Partial { source, .. }
        | Error::SweepPartial { source, .. }
        | Error::Kept { source, .. } => kind_of(source),
        Error::OutOfMemory { .. } => "out_of_memory",
        _ => "other",
    }
}

/// The result of [`compute`] as a Python result: an interrupt wins (as
/// `KeyboardInterrupt`, carrying the engine's message when a partial result
/// was written), then the engine's error.
fn finish<T>(py: Python<'_>, (result, interrupt): (Result<T>, Option<PyErr>)) -> PyResult<T> {
    match (result, interrupt) {
        (
            Err(e @ (Error::Partial { .. } | Error::SweepPartial { .. } | Error::Kept { .. })),
            Some(i),
        ) if i.is_instance_of::<PyKeyboardInterrupt>(py) => {
            let err = PyKeyboardInterrupt::new_err(format!("shearzone: {e}"));
            let value = err.value(py);
            match &e {
                Error::Partial {
                    realizations, out, ..
                } => {
                    value.setattr("out", out)?;
                    value.setattr("realizations", realizations)?;
                }
                Error::Kept {
                    realizations,
                    out,
                    checkpoint,
                    ..
                } => {
                    value.setattr("out", out)?;
                    value.setattr("realizations", realizations)?;
                    value.setattr("checkpoint", checkpoint)?;
                }
                Error::SweepPartial { out, .. } => value.setattr("out", out)?,
                _ => {}
            }
            Err(err)
        }
        (_, Some(i)) => Err(i),
        (Err(e), None) => Err(to_py(py, &e)),
        (Ok(v), None) => Ok(v),
    }
}

/// Where the scenario comes from: `("toml", text, origin)`, `("json", text,
/// origin)` (a dict, as JSON) or `("preset", name, None)`.
type Source = (String, String, Option<String>);

/// The scenario the Python arguments select, like the CLI's selection then
/// `--realizations` and `--seed`.
fn load(
    source: &Source,
    overrides: &[String],
    realizations: Option<u64>,
    seed: Option<u64>,
) -> Result<Scenario> {
    let (kind, text, origin) = source;
    let sc = match kind.as_str() {
        "preset" => Scenario::preset(text, overrides)?,
        "toml" => Scenario::from_toml(text, origin.as_deref(), overrides)?,
        "json" => {
            let parse = |message: String| Error::Parse {
                origin: origin.clone(),
                message,
            };
            let value: serde_json::Value =
                serde_json::from_str(text).map_err(|e| parse(e.to_string()))?;
            let value = toml::Value::try_from(value).map_err(|e| parse(e.to_string()))?;
            let text = toml::to_string(&value).map_err(|e| parse(e.to_string()))?;
            Scenario::from_toml(&text, origin.as_deref(), overrides)?
        }
        other => return Err(Error::Usage(format!("unknown scenario source {other:?}"))),
    };
    let sc = match realizations {
        Some(n) => sc.derive(|s| s.ensemble.realizations = n)?,
        None => sc,
    };
    match seed {
        Some(s) if s > i64::MAX as u64 => {
            Err(Error::scenario("seed", s, "a seed <= 9223372036854775807"))
        }
        Some(s) => sc.derive(|spec| spec.ensemble.seed = s),
        None => Ok(sc),
    }
}

/// The engine options of `backend=`, `threads=` and `adapter=`.
fn engine(backend: &str, threads: usize, adapter: Option<String>) -> Result<EngineSpec> {
    let choice = match backend {
        "auto" => BackendChoice::Auto,
        "cpu" => BackendChoice::Cpu,
        "gpu" => BackendChoice::Gpu,
        other => {
            return Err(Error::scenario(
                "backend",
                other,
                "one of \"auto\" (a hardware GPU when there is one, else the CPU), \"cpu\", \"gpu\"",
            ));
        }
    };
    Ok(EngineSpec {
        choice,
        threads,
        adapter,
        ..EngineSpec::default()
    })
}

/// The built-in presets as (name, description).
#[pyfunction]
fn presets() -> Vec<(&'static str, &'static str)> {
    PRESETS.iter().map(|p| (p.0, p.1)).collect()
}

/// A preset's TOML text.
#[pyfunction]
fn preset_text(py: Python<'_>, name: &str) -> PyResult<&'static str> {
    engine_preset_text(name).ok_or_else(|| {
        to_py(
            py,
            &Error::scenario(
                "preset",
                name,
                format!(
                    "one of {}",
                    PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
                ),
            ),
        )
    })
}

/// The validated scenario as TOML (what a run's `scenario.toml` holds).
#[pyfunction]
#[pyo3(signature = (source, overrides, realizations=None, seed=None))]
fn scenario_toml(
    py: Python<'_>,
    source: Source,
    overrides: Vec<String>,
    realizations: Option<u64>,
    seed: Option<u64>,
) -> PyResult<String> {
    load(&source, &overrides, realizations, seed)
        .map(|sc| sc.to_toml())
        .map_err(|e| to_py(py, &e))
}

/// `shearzone continuum --json`: the noise-free solution with the critical
/// angle and the deflection thresholds, as JSON text.
#[pyfunction]
fn continuum(py: Python<'_>, source: Source, overrides: Vec<String>) -> PyResult<String> {
    let json = || -> Result<String> {
        let sc = load(&source, &overrides, None, None)?;
        let model = shearzone::measure::refraction::Prediction::of(&sc);
        let thresholds = model.thresholds(&sc);
        let sol = model.solution.ok_or_else(|| {
            Error::Usage(format!(
                "scenario `{}` has no noise-free solution: it needs a base material and at \
                 most one half-plane region, and a path inside the cell",
                sc.name
            ))
        })?;
        let mut v = serde_json::to_value(&sol).map_err(|e| Error::Runtime(e.to_string()))?;
        if let (Some(obj), Some(t)) = (v.as_object_mut(), thresholds) {
            obj.insert("critical_angle_deg".into(), t.critical_angle_deg.into());
            obj.insert(
                "deflection_threshold_deg".into(),
                serde_json::json!(t.deflection_threshold_deg),
            );
        }
        serde_json::to_string(&v).map_err(|e| Error::Runtime(e.to_string()))
    };
    json().map_err(|e| to_py(py, &e))
}

/// What a run computed: a folder, or the NetCDF bytes of an in-memory
/// result with the failure (a cancellation) that stopped it part way.
enum Outcome {
    Folder,
    Memory(Vec<u8>, Option<Error>),
}

/// `checkpoint_every` seconds as the engine's option.
fn every(checkpoint_every: Option<f64>) -> Result<Option<Duration>> {
    match checkpoint_every {
        Some(s) if !(s.is_finite() && s >= 0.0) => Err(Error::scenario(
            "checkpoint_every",
            s,
            "seconds >= 0 (0: only when stopped), or None for never",
        )),
        Some(s) => Ok(Some(Duration::from_secs_f64(s))),
        None => Ok(None),
    }
}

/// One ensemble. With `out`, the normal `shearzone run` into that folder
/// (claim, checkpoints, every file) and returns `None`; without, solves in
/// memory, writes nothing and returns the result as NetCDF bytes. `part`
/// is `[a, b)` of the ensemble (`range=`), or `(i, k)` with `shard`.
/// Stopped part way in memory, the exception carries the finished
/// realizations as NetCDF bytes in its `partial_nc` attribute.
#[pyfunction]
#[pyo3(signature = (source, overrides, realizations, seed, backend, threads, adapter, out, force, checkpoint_every, reporter, part=None, shard=false))]
#[allow(
    clippy::too_many_arguments,
    reason = "one Python keyword argument each"
)]
fn run<'py>(
    py: Python<'py>,
    source: Source,
    overrides: Vec<String>,
    realizations: Option<u64>,
    seed: Option<u64>,
    backend: &str,
    threads: usize,
    adapter: Option<String>,
    out: Option<PathBuf>,
    force: bool,
    checkpoint_every: Option<f64>,
    reporter: Option<Bound<'py, PyAny>>,
    part: Option<(u64, u64)>,
    shard: bool,
) -> PyResult<Option<Bound<'py, PyBytes>>> {
    let prepared = || -> Result<(Scenario, EngineSpec, Option<std::ops::Range<u64>>)> {
        let sc = load(&source, &overrides, realizations, seed)?;
        let part = match part {
            Some((i, k)) if shard => Some(study::run::shard_range(&sc, i, k)?),
            Some((a, b)) => Some(a..b),
            None => None,
        };
        Ok((sc, engine(backend, threads, adapter)?, part))
    };
    let (sc, spec, part) = prepared().map_err(|e| to_py(py, &e))?;
    let (result, interrupt) = compute(py, reporter.as_ref(), |obs| -> Result<Outcome> {
        match &out {
            Some(dir) => {
                let opts = RunOptions {
                    engine: spec,
                    force,
                    checkpoint_every: every(checkpoint_every)?,
                    part,
                    ..RunOptions::default()
                };
                study::run(&sc, dir, &opts, obs)?;
                Ok(Outcome::Folder)
            }
            None => {
                if part.is_some() {
                    return Err(Error::scenario(
                        "range",
                        "given",
                        "a part of the ensemble (range= or shard=) only with out= (a folder for merge)",
                    ));
                }
                let (bytes, failure) = in_memory(&sc, &spec, obs)?;
                Ok(Outcome::Memory(bytes, failure))
            }
        }
    });
    match result {
        Ok(Outcome::Memory(bytes, failure)) => {
            let err = match (interrupt, failure) {
                (None, None) => return Ok(Some(PyBytes::new(py, &bytes))),
                (Some(i), _) => i,
                (None, Some(e)) => to_py(py, &e),
            };
            err.value(py)
                .setattr("partial_nc", PyBytes::new(py, &bytes))?;
            Err(err)
        }
        Ok(Outcome::Folder) => finish(py, (Ok(()), interrupt)).map(|()| None),
        Err(e) => finish::<()>(py, (Err(e), interrupt)).map(|()| None),
    }
}

/// A run without files: the result as NetCDF bytes, and the failure that
/// stopped it part way (a cancellation, a lost device), when the bytes hold
/// only the realizations finished before (`complete` false, as a folder's
/// partial result). Stopped before any realization finished, the failure.
fn in_memory(sc: &Scenario, spec: &EngineSpec, obs: &Shared) -> Result<(Vec<u8>, Option<Error>)> {
    let mut backend = study::open_backend(spec, obs)?;
    obs.begin(sc.ensemble.realizations);
    let (ensemble, stats, failure) = study::run_ensemble_partial(sc, backend.as_mut(), obs);
    obs.end();
    let failure = match failure {
        Some(e) if stats.done == 0 => return Err(e),
        other => other,
    };
    let model = shearzone::measure::refraction::Prediction::of(sc);
    let m = Measured {
        analysis: shearzone::measure::analysis::analyse(sc, &ensemble),
        interface: shearzone::measure::refraction::measure(sc, &model, &ensemble),
        prediction: model,
        ensemble,
        stats,
    };
    // As a run into a folder says it.
    if !m.ensemble.flagged.is_empty() {
        obs.notice(Notice::Warning(format!(
            "{} realization(s) had no traceable path and were left out (the Dataset's \
             summary lists them)",
            m.ensemble.flagged.len()
        )));
    }
    let mut summary = study::summarize(sc, &study::BackendFacts::of(backend.as_ref()), &m);
    if let Some(e) = &failure {
        summary.error = Some(e.to_string());
        summary.complete = false;
        summary.completed_ranges = vec![[0, m.stats.done]];
    }
    let bytes = study::netcdf_bytes(sc, &m, &summary, &Provenance::now(study::command_line()))?;
    Ok((bytes, failure))
}

/// What the CLI announces before a run of this scenario, as `(kind,
/// message)`: `"unit"` for a likely unit slip, `"unavailable"` for why the
/// noise-free solution is missing, `"note"` for the Snell fit's remarks.
#[pyfunction]
#[pyo3(signature = (source, overrides, realizations=None, seed=None))]
fn scenario_notices(
    py: Python<'_>,
    source: Source,
    overrides: Vec<String>,
    realizations: Option<u64>,
    seed: Option<u64>,
) -> PyResult<Vec<(&'static str, String)>> {
    let sc = load(&source, &overrides, realizations, seed).map_err(|e| to_py(py, &e))?;
    let mut out: Vec<(&'static str, String)> = shearzone::scenario::unit_warnings(&sc)
        .into_iter()
        .map(|m| ("unit", m))
        .collect();
    let model = shearzone::measure::refraction::Prediction::of(&sc);
    out.extend(model.unavailable.map(|m| ("unavailable", m)));
    out.extend(model.snell_note.map(|m| ("note", m)));
    Ok(out)
}

/// `shearzone resume OUT`: a run's or a sweep's checkpoint, continued.
/// Returns `"run"` or `"sweep"` (which folder `out` now is).
#[pyfunction]
#[pyo3(signature = (out, backend, threads, adapter, checkpoint_every, reporter))]
fn resume(
    py: Python<'_>,
    out: PathBuf,
    backend: &str,
    threads: usize,
    adapter: Option<String>,
    checkpoint_every: Option<f64>,
    reporter: Option<Bound<'_, PyAny>>,
) -> PyResult<&'static str> {
    let spec = engine(backend, threads, adapter).map_err(|e| to_py(py, &e))?;
    finish(
        py,
        compute(py, reporter.as_ref(), |obs| -> Result<&'static str> {
            if study::sweep::has_checkpoint(&out) {
                let mut backend = study::open_backend(&spec, obs)?;
                study::sweep::resume_sweep(&out, None, backend.as_mut(), obs)?;
                return Ok("sweep");
            }
            let opts = RunOptions {
                engine: spec,
                force: true,
                checkpoint_every: every(checkpoint_every)?,
                ..RunOptions::default()
            };
            study::resume(&out, &opts, obs)?;
            Ok("run")
        }),
    )
}

/// `shearzone merge DIR... --out OUT`: runs, or sweeps when the first
/// folder is a sweep part. Returns `"run"` or `"sweep"`.
#[pyfunction]
fn merge(
    py: Python<'_>,
    dirs: Vec<PathBuf>,
    out: PathBuf,
    force: bool,
    reporter: Option<Bound<'_, PyAny>>,
) -> PyResult<&'static str> {
    finish(
        py,
        compute(py, reporter.as_ref(), |obs| -> Result<&'static str> {
            if dirs
                .first()
                .is_some_and(|d| d.join("sweep_part.json").is_file())
            {
                study::sweep::merge_sweeps(&dirs, &out, force, obs)?;
                return Ok("sweep");
            }
            study::merge::merge(&dirs, &out, force, obs)?;
            Ok("run")
        }),
    )
}

/// `shearzone analyse DIR [--set ...] [--out NEW]`: returns the folder
/// written.
#[pyfunction]
fn analyse(
    py: Python<'_>,
    dir: PathBuf,
    sets: Vec<String>,
    out: Option<PathBuf>,
    force: bool,
    reporter: Option<Bound<'_, PyAny>>,
) -> PyResult<PathBuf> {
    finish(
        py,
        compute(py, reporter.as_ref(), |obs| -> Result<PathBuf> {
            let (_, _, _, written) =
                study::analyse::analyse(&dir, &sets, out.as_deref(), force, obs)?;
            Ok(written)
        }),
    )
}

/// `shearzone calibrate --json`: Δ for a top width, as JSON text.
#[pyfunction]
#[pyo3(signature = (source, overrides, realizations, target, iterations, per_step, backend, threads, adapter, reporter))]
#[allow(
    clippy::too_many_arguments,
    reason = "one Python keyword argument each"
)]
fn calibrate(
    py: Python<'_>,
    source: Source,
    overrides: Vec<String>,
    realizations: Option<u64>,
    target: f64,
    iterations: u32,
    per_step: u32,
    backend: &str,
    threads: usize,
    adapter: Option<String>,
    reporter: Option<Bound<'_, PyAny>>,
) -> PyResult<String> {
    let prepared = || -> Result<(Scenario, EngineSpec)> {
        Ok((
            load(&source, &overrides, realizations, None)?,
            engine(backend, threads, adapter)?,
        ))
    };
    let (sc, spec) = prepared().map_err(|e| to_py(py, &e))?;
    finish(
        py,
        compute(py, reporter.as_ref(), |obs| -> Result<String> {
            let mut backend = study::open_backend(&spec, obs)?;
            let cal = study::calibrate::calibrate(
                &sc,
                target,
                iterations,
                per_step,
                backend.as_mut(),
                obs,
            )?;
            serde_json::to_string(&cal).map_err(|e| Error::Runtime(e.to_string()))
        }),
    )
}

/// `shearzone sweep`: one ensemble per value (and pressure law). With
/// `out`, into that folder (and returns `None`: read its `sweep.json`);
/// without, in memory, returning what `sweep.json` would hold as JSON text.
#[pyfunction]
#[pyo3(signature = (source, overrides, realizations, param, values, gravity, fixed_geometry, backend, threads, adapter, out, force, reporter))]
#[allow(
    clippy::too_many_arguments,
    reason = "one Python keyword argument each"
)]
fn sweep(
    py: Python<'_>,
    source: Source,
    overrides: Vec<String>,
    realizations: Option<u64>,
    param: String,
    values: &str,
    gravity: &str,
    fixed_geometry: bool,
    backend: &str,
    threads: usize,
    adapter: Option<String>,
    out: Option<PathBuf>,
    force: bool,
    reporter: Option<Bound<'_, PyAny>>,
) -> PyResult<Option<String>> {
    let prepared = || -> Result<(Scenario, SweepSpec, EngineSpec)> {
        let gravity = match gravity {
            "on" => Gravity::On,
            "off" => Gravity::Off,
            "both" => Gravity::Both,
            other => {
                return Err(Error::scenario(
                    "gravity",
                    other,
                    "one of \"on\" (hydrostatic pressure), \"off\" (uniform), \"both\"",
                ));
            }
        };
        let spec = SweepSpec {
            param,
            values: parse_values(values)?,
            gravity,
            auto_geometry: !fixed_geometry,
            figure_format: Default::default(),
            keep_points: false,
        };
        Ok((
            load(&source, &overrides, realizations, None)?,
            spec,
            engine(backend, threads, adapter)?,
        ))
    };
    let (sc, spec, engine) = prepared().map_err(|e| to_py(py, &e))?;
    finish(
        py,
        compute(py, reporter.as_ref(), |obs| -> Result<Option<String>> {
            let mut backend = study::open_backend(&engine, obs)?;
            match &out {
                Some(dir) => {
                    study::sweep::sweep(&sc, &spec, None, dir, force, backend.as_mut(), obs)?;
                    Ok(None)
                }
                None => {
                    let rows = study::sweep::run_sweep(&sc, &spec, backend.as_mut(), obs)?;
                    let json = study::sweep::sweep_json(&spec, &rows)?;
                    serde_json::to_string(&json)
                        .map(Some)
                        .map_err(|e| Error::Runtime(e.to_string()))
                }
            }
        }),
    )
}

/// What `result.nc` records as the command (`history`, `command_line`) of
/// every result the library calls of this process make, in memory or in a
/// folder. Set by the first computation, not at import, so that the
/// package's `shearzone` command ([`main`]) records its own command line
/// as the binary does (the first setting holds).
fn library_command_line() {
    study::set_command_line(format!(
        "shearzone Python package {} (shearzone.run)",
        env!("CARGO_PKG_VERSION")
    ));
}

/// The `shearzone` program on the command line `argv` (the program's name
/// first), returning its exit code: the package's `shearzone` command. The
/// same code as the binary (`shearzone::program::main`), so it prints what
/// the binary prints; it takes over SIGINT and SIGTERM for the rest of the
/// process, so it is for the console script, not for a notebook.
#[pyfunction]
fn main(py: Python<'_>, argv: Vec<std::ffi::OsString>) -> u8 {
    py.detach(move || shearzone::program::main(argv))
}

/// The compiled core of the `shearzone` Python package.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(main, m)?)?;
    m.add_function(wrap_pyfunction!(presets, m)?)?;
    m.add_function(wrap_pyfunction!(preset_text, m)?)?;
    m.add_function(wrap_pyfunction!(scenario_toml, m)?)?;
    m.add_function(wrap_pyfunction!(continuum, m)?)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(scenario_notices, m)?)?;
    m.add_function(wrap_pyfunction!(resume, m)?)?;
    m.add_function(wrap_pyfunction!(merge, m)?)?;
    m.add_function(wrap_pyfunction!(analyse, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    Ok(())
}
