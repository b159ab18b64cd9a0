//! Study: the one place that wires the stages together. A run builds lattices
//! ahead ([`ahead`]) while the current ones are solved, on the same pool of
//! threads as the backend (one thread budget per run, [`crate::threads`]),
//! hands the backend work lists that span as many lattice draws as a piece
//! of work needs, lets it fill the accumulator, analyses the ensemble and
//! writes the result directory. The science jobs built from runs live beside it: φ sweeps,
//! Δ calibration and the paper's Fig. 5; and the scripts that run one
//! ensemble as a Slurm job array ([`slurm`]).

pub mod ahead;
pub mod analyse;
pub mod bench;
pub mod budget;
pub mod calibrate;
pub mod checkpoint;
mod draws;
pub mod fig5;
pub mod merge;
mod points;
pub mod run;
pub mod slurm;
pub mod sweep;

pub use crate::output::netcdf::Provenance;
pub use run::{ResumeChoices, RunOptions, resume, resume_options, run, run_on};

use std::time::Instant;

use crate::backend::{Backend, CpuBackend, Job, Work};
use crate::engine::draw::{Prepared, prepare};
use crate::engine::ensemble::{Accumulator, EnsembleResult};
use crate::engine::lattice::Lattice;
use crate::engine::medium::Medium;
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::exact::continuum::ContinuumSolution;
use crate::figure::{FigureFormat, MaterialLabel, Overlay};
use crate::measure::analysis::{Analysis, try_analyse};
use crate::measure::refraction::{InterfaceReport, Prediction, measure};
use crate::observer::{Notice, Observer};
use crate::output::{
    BatchSummary, ContinuumSummary, GeometrySummary, GridSummary, LatticeSummary, Summary,
};
use crate::scenario::Scenario;
use crate::threads::{Budget, Pool};

/// Which backend the user asked for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU when there is one, else the CPU.
    #[default]
    Auto,
    /// CPU Dijkstra on all (or `--threads`) cores.
    Cpu,
    /// The GPU (fails when none can be opened).
    Gpu,
}

impl BackendChoice {
    /// `auto`, `cpu` or `gpu`, as `--backend` spells it.
    pub fn name(self) -> &'static str {
        match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Cpu => "cpu",
            BackendChoice::Gpu => "gpu",
        }
    }

    /// The choice `--backend NAME` makes; `None` for any other name.
    pub fn from_name(name: &str) -> Option<Self> {
        [BackendChoice::Auto, BackendChoice::Cpu, BackendChoice::Gpu]
            .into_iter()
            .find(|c| c.name() == name)
    }
}

/// How to open a backend.
#[derive(Clone, Debug, Default)]
pub struct EngineSpec {
    /// Which backend.
    pub choice: BackendChoice,
    /// Threads that compute, all of them together (0 = the default:
    /// `SLURM_CPUS_PER_TASK` or the CPUs this process may use;
    /// [`crate::threads::Budget`]).
    pub threads: usize,
    /// GPU adapter filter: a name substring, or `pci:BUSID` (see
    /// [`crate::backend::gpu::adapter`]).
    pub adapter: Option<String>,
    /// GPU: generate the bond weights in the kernel instead of uploading them.
    pub device_weights: bool,
    /// Several devices side by side (`--device`): work is dealt to all of
    /// them ([`crate::backend::MultiBackend`]); `None` for one backend.
    pub devices: Option<Vec<Device>>,
}

/// One entry of `--device LIST`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Device {
    /// Adapter number N of `shearzone devices`.
    Adapter(usize),
    /// Every hardware GPU adapter.
    AllHardware,
    /// The CPU backend, as one more worker.
    Cpu,
}

impl std::fmt::Display for Device {
    /// As `--device` spells it: `N`, `all` or `cpu`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Device::Adapter(i) => write!(f, "{i}"),
            Device::AllHardware => f.write_str("all"),
            Device::Cpu => f.write_str("cpu"),
        }
    }
}

/// Why this machine cannot open the devices of a `--device` list (an
/// adapter number it does not have, `all` without a hardware GPU), or
/// `None` when it has them all.
pub fn devices_missing(devices: &[Device]) -> Option<String> {
    let count = adapter_count();
    for d in devices {
        match d {
            Device::Adapter(i) if *i >= count => {
                return Some(format!(
                    "adapter {i} does not exist here (this machine has {count})"
                ));
            }
            Device::AllHardware if hardware_adapters().is_empty() => {
                return Some("`all`: this machine has no hardware GPU adapter".into());
            }
            _ => {}
        }
    }
    None
}

/// Why this machine has no adapter that the filter `adapter` (`--adapter`:
/// a name substring, `#N` or `pci:BUSID`) selects, or `None` when it has
/// one (the rule and the reason of [`crate::backend::gpu::adapter`]).
#[cfg(feature = "gpu")]
pub fn adapter_missing(adapter: &str) -> Option<String> {
    use crate::backend::gpu::{GpuOptions, adapter::preferred};
    preferred(&GpuOptions {
        adapter: Some(adapter.to_string()),
        ..GpuOptions::default()
    })
    .err()
    .map(|e| e.to_string())
}

/// Without the GPU backend no adapter can be opened.
#[cfg(not(feature = "gpu"))]
pub fn adapter_missing(_: &str) -> Option<String> {
    Some("this build of shearzone has no GPU backend".into())
}

/// Parses `--device LIST`: comma-separated adapter numbers (as `shearzone
/// devices` lists them), `all` (every hardware adapter) and `cpu`.
pub fn parse_devices(list: &str) -> Result<Vec<Device>> {
    let bad = |item: &str| {
        Error::scenario(
            "--device",
            item,
            "a comma-separated list of adapter numbers from `shearzone devices`, `all` \
             (every hardware GPU) and `cpu`, e.g. 0,1,cpu",
        )
    };
    let mut out = Vec::new();
    for item in list.split(',').map(str::trim) {
        let d = match item {
            "all" => Device::AllHardware,
            "cpu" => Device::Cpu,
            n => Device::Adapter(n.parse().map_err(|_| bad(item))?),
        };
        if out.contains(&d) {
            return Err(Error::scenario(
                "--device",
                list,
                format!("each device at most once (`{item}` appears twice)"),
            ));
        }
        out.push(d);
    }
    if out.is_empty() {
        return Err(bad(list));
    }
    Ok(out)
}

/// Opens the backend the user asked for. `gpu` fails with a clear error when
/// no adapter can be opened; `auto` takes a hardware GPU (or the adapter named
/// by `adapter`) when one opens, else the CPU, and tells `obs` which it
/// chose and why. The run's thread budget is resolved here, once
/// ([`crate::threads::Budget::from_env`]), and every backend opened (all
/// devices of `--device` too) computes on its one pool, which the lattice
/// builders share ([`Backend::pool`]).
pub fn open_backend(spec: &EngineSpec, obs: &dyn Observer) -> Result<Box<dyn Backend>> {
    let cores = crate::threads::available();
    if spec.threads > 4 * cores {
        return Err(Error::scenario(
            "--threads",
            spec.threads,
            format!(
                "0 (all cores) or at most 4 x the {cores} cores of this machine ({})",
                4 * cores
            ),
        ));
    }
    if spec.choice == BackendChoice::Cpu {
        if let Some(a) = &spec.adapter {
            return Err(Error::Usage(format!(
                "--adapter {a:?} applies to the GPU backend only (use --backend gpu or auto)"
            )));
        }
        if spec.device_weights {
            return Err(Error::Usage(
                "--device-weights applies to the GPU backend only (use --backend gpu or auto)"
                    .into(),
            ));
        }
    }
    #[cfg(feature = "gpu")]
    if let Some(a) = &spec.adapter {
        use crate::backend::gpu::{GpuError, adapter::check_filter};
        check_filter(a).map_err(|e| match e {
            GpuError::InvalidOption { value, allowed, .. } => {
                Error::Usage(format!("--adapter {value}: {allowed}"))
            }
            other => Error::from(other),
        })?;
    }
    if spec.devices.is_some() && spec.choice == BackendChoice::Cpu {
        return Err(Error::Usage(
            "--device applies to the GPU backend (use --backend gpu or auto, and add \
             `cpu` to the list to use the CPU too)"
                .into(),
        ));
    }
    let pool = Pool::new(Budget::from_env(spec.threads)?)?;
    if let Some(devices) = &spec.devices {
        return open_devices(spec, devices, &pool, obs);
    }
    match spec.choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend::with_pool(pool))),
        BackendChoice::Gpu => open_gpu(spec, &pool),
        BackendChoice::Auto => {
            let tried = gpu_worth_trying(spec).then(|| open_gpu(spec, &pool));
            match tried {
                Some(Ok(g)) => {
                    obs.notice(Notice::Info(format!(
                        "backend auto: using {}",
                        g.describe()
                    )));
                    Ok(g)
                }
                other => {
                    let cpu = CpuBackend::with_pool(pool);
                    let why = match other {
                        Some(Err(e)) => format!("the GPU could not be opened: {e}"),
                        _ => "no hardware GPU adapter found".into(),
                    };
                    obs.notice(Notice::Info(format!(
                        "backend auto: using {} ({why})",
                        cpu.describe()
                    )));
                    Ok(Box::new(cpu))
                }
            }
        }
    }
}

/// Opens every device of `--device` as one [`crate::backend::MultiBackend`],
/// all on `pool`.
fn open_devices(
    spec: &EngineSpec,
    devices: &[Device],
    pool: &Pool,
    obs: &dyn Observer,
) -> Result<Box<dyn Backend>> {
    let mut backends: Vec<(String, Box<dyn Backend>)> = Vec::new();
    for d in devices {
        match d {
            Device::Cpu => {
                backends.push(("cpu".into(), Box::new(CpuBackend::with_pool(pool.clone()))))
            }
            Device::Adapter(i) => backends.push(open_adapter(spec, *i, pool)?),
            Device::AllHardware => {
                let hardware = hardware_adapters();
                if hardware.is_empty() {
                    return Err(Error::Usage(
                        "--device all: no hardware GPU adapter found (see `shearzone \
                         devices`; name software adapters by number)"
                            .into(),
                    ));
                }
                for i in hardware {
                    backends.push(open_adapter(spec, i, pool)?);
                }
            }
        }
    }
    let multi = crate::backend::MultiBackend::new(backends)?;
    obs.notice(Notice::Info(format!("devices: {}", multi.describe())));
    Ok(Box::new(multi))
}

/// Adapter number `i` of `shearzone devices`, with its label, on `pool`.
fn open_adapter(spec: &EngineSpec, i: usize, pool: &Pool) -> Result<(String, Box<dyn Backend>)> {
    let count = adapter_count();
    if i >= count {
        return Err(Error::scenario(
            "--device",
            i,
            format!(
                "an adapter number of `shearzone devices` (0 to {count} - 1; this machine has {count})"
            ),
        ));
    }
    let one = EngineSpec {
        adapter: Some(format!("#{i}")),
        devices: None,
        choice: BackendChoice::Gpu,
        ..spec.clone()
    };
    Ok((format!("#{i}"), open_gpu(&one, pool)?))
}

/// The command line recorded in the results this process writes.
static COMMAND_LINE: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Records the command line of the program that makes results, for their
/// provenance (`result.nc` → `command_line`, `history`). The library cannot
/// know it: the `shearzone` program calls this once at start with its
/// arguments; a library caller may pass its own description, or leave it
/// unset (then nothing is recorded). Later calls are ignored.
pub fn set_command_line(command: String) {
    let _ = COMMAND_LINE.set(command);
}

/// The command line set by [`set_command_line`], if any.
pub fn command_line() -> Option<String> {
    COMMAND_LINE.get().cloned()
}

/// The bytes of a run's `result.nc` (NetCDF-3, CF-1.8; see
/// [`crate::output::netcdf`]), made in memory: exactly what a run folder
/// holds for the same inputs. `summary` is the run's summary (from
/// [`summarize`]); `provenance` the command line and date to record.
///
/// ```
/// use shearzone::{Scenario, study::{BackendFacts, Provenance, measure_run, netcdf_bytes, summarize}};
/// use shearzone::{backend::CpuBackend, observer::Silent};
///
/// let sc = Scenario::preset("homogeneous", &[])?.derive(|s| s.ensemble.realizations = 20)?;
/// let mut cpu = CpuBackend::new(1)?;
/// let m = measure_run(&sc, &mut cpu, &Silent)?;
/// let summary = summarize(&sc, &BackendFacts::of(&cpu), &m);
/// let nc = netcdf_bytes(&sc, &m, &summary, &Provenance::now(Some("doc test".into())))?;
/// assert_eq!(&nc[..4], b"CDF\x02"); // NetCDF-3, 64-bit offsets
/// # Ok::<(), shearzone::Error>(())
/// ```
pub fn netcdf_bytes(
    sc: &Scenario,
    m: &Measured,
    summary: &Summary,
    provenance: &Provenance,
) -> Result<Vec<u8>> {
    crate::output::netcdf::encode(&crate::output::netcdf::NetcdfInput {
        scenario: sc,
        ensemble: &m.ensemble,
        analysis: &m.analysis,
        summary,
        prediction: m.prediction.solution.as_ref(),
        provenance,
    })
}

/// Writes a run folder's files through its claim (a run, a resume, a merge,
/// an `analyse`). Once `cancel` says stop the write ends with
/// [`Error::Cancelled`] and OUT keeps what it held.
#[allow(
    clippy::too_many_arguments,
    reason = "the parts of one result folder, all needed, none optional"
)]
pub(crate) fn commit_run(
    claim: crate::output::Claim,
    sc: &Scenario,
    m: &Measured,
    summary: &Summary,
    state: &[u8],
    figure_format: FigureFormat,
    obs: &dyn Observer,
    cancel: &dyn Fn() -> bool,
) -> Result<std::path::PathBuf> {
    claim.commit(obs, |dir| {
        write_files(dir, sc, m, summary, state, figure_format, cancel)
    })
}

/// Every file of a measured run into the (fresh) directory `dir`.
fn write_files(
    dir: &std::path::Path,
    sc: &Scenario,
    m: &Measured,
    summary: &Summary,
    state: &[u8],
    figure_format: FigureFormat,
    cancel: &dyn Fn() -> bool,
) -> Result<()> {
    let overlays = prediction_overlay(m.prediction.solution.as_ref());
    let materials = material_labels(sc, &m.ensemble.grid);
    let provenance = Provenance::now(command_line());
    crate::output::write_run_files(
        dir,
        &crate::output::RunFiles {
            scenario: sc,
            ensemble: &m.ensemble,
            analysis: &m.analysis,
            summary,
            overlays: &overlays,
            materials: &materials,
            figure_format,
            state,
            prediction: m.prediction.solution.as_ref(),
            provenance: &provenance,
        },
        cancel,
    )
}

/// How many adapters `shearzone devices` lists.
#[cfg(feature = "gpu")]
fn adapter_count() -> usize {
    crate::backend::gpu::list_adapters().len()
}

#[cfg(not(feature = "gpu"))]
fn adapter_count() -> usize {
    0
}

/// Numbers of the hardware adapters in `shearzone devices`.
#[cfg(feature = "gpu")]
fn hardware_adapters() -> Vec<usize> {
    crate::backend::gpu::list_adapters()
        .iter()
        .enumerate()
        .filter(|(_, a)| a.hardware)
        .map(|(i, _)| i)
        .collect()
}

#[cfg(not(feature = "gpu"))]
fn hardware_adapters() -> Vec<usize> {
    Vec::new()
}

/// Whether `auto` should try the GPU: an adapter was named, or a hardware
/// one exists (a software adapter is slower than the CPU backend).
#[cfg(feature = "gpu")]
fn gpu_worth_trying(spec: &EngineSpec) -> bool {
    spec.adapter.is_some() || crate::backend::gpu::hardware_adapter_available()
}

#[cfg(not(feature = "gpu"))]
fn gpu_worth_trying(_: &EngineSpec) -> bool {
    false
}

#[cfg(feature = "gpu")]
fn open_gpu(spec: &EngineSpec, pool: &Pool) -> Result<Box<dyn Backend>> {
    use crate::backend::gpu::{GpuBackend, GpuOptions};
    let g = GpuBackend::with_pool(
        &GpuOptions {
            adapter: spec.adapter.clone(),
            threads: spec.threads,
            device_weights: spec.device_weights,
            ..GpuOptions::default()
        },
        pool.clone(),
    )?;
    Ok(Box::new(g))
}

#[cfg(not(feature = "gpu"))]
fn open_gpu(_: &EngineSpec, _: &Pool) -> Result<Box<dyn Backend>> {
    Err(Error::Usage(
        "this build of shearzone has no GPU backend (rebuild with the `gpu` feature)".into(),
    ))
}

/// What an ensemble run measured besides the counts.
#[derive(Clone, Debug)]
pub struct RunStats {
    /// Nodes of the first lattice.
    pub nodes: usize,
    /// Bonds of the first lattice.
    pub bonds: usize,
    /// Distinct lattices used.
    pub lattices_drawn: u64,
    /// Of those, built by this process for this ensemble (the rest were
    /// copies of draws built for another point with the same geometry).
    pub lattice_draws_built: u64,
    /// Seconds the backend stood idle because the draws of the next piece
    /// were not built yet (the device waiting for the host), in all and
    /// the most before one piece.
    pub draw_wait_s: f64,
    /// See `draw_wait_s`.
    pub draw_wait_max_s: f64,
    /// Realizations `[part.start, done)` are in the accumulator.
    pub done: u64,
    /// Wall time of the ensemble (s).
    pub elapsed_s: f64,
}

impl RunStats {
    /// Counts `s` seconds of waiting for the draws of one piece.
    pub(crate) fn add_draw_wait(&mut self, s: f64) {
        self.draw_wait_s += s;
        self.draw_wait_max_s = self.draw_wait_max_s.max(s);
    }
}

/// The backend's own facts (`wait_s` in its timings is the host waiting for
/// the device) with the run's wait the other way round: `draw_wait_s`, the
/// backend idle until the host had built the next piece's lattice draws,
/// and `draw_wait_max_s`, the longest such wait before one piece.
fn with_draw_waits(info: serde_json::Value, stats: &RunStats) -> serde_json::Value {
    // `Backend::details` is an object, or null for a backend without any.
    let mut map = match info {
        serde_json::Value::Object(m) => m,
        _ => serde_json::Map::new(),
    };
    map.insert("draw_wait_s".into(), stats.draw_wait_s.into());
    map.insert("draw_wait_max_s".into(), stats.draw_wait_max_s.into());
    serde_json::Value::Object(map)
}

/// What a summary reports of a backend, as a plain value: taken from a
/// live one ([`BackendFacts::of`]; a finished sweep point's files are
/// written on the pool, where the backend cannot go), read back from a
/// stored `summary.json` (`analyse`), or made up by `merge`, where no
/// backend computed.
#[derive(Clone, Debug)]
pub struct BackendFacts {
    /// [`Backend::name`]: `cpu`, `gpu`, `multi`, or `merge`.
    pub name: &'static str,
    /// [`Backend::describe`].
    pub detail: String,
    /// [`Backend::details`].
    pub info: serde_json::Value,
    /// [`Backend::threads`].
    pub threads: usize,
    /// [`Backend::pool`]: its thread budget goes into the summary.
    pub pool: Option<Pool>,
}

impl BackendFacts {
    /// The facts of `b` now.
    pub fn of(b: &dyn Backend) -> BackendFacts {
        BackendFacts {
            name: b.name(),
            detail: b.describe(),
            info: b.details(),
            threads: b.threads(),
            pool: b.pool().cloned(),
        }
    }
}

/// Runs the scenario's ensemble on `backend`; a backend failure is an error.
pub fn run_ensemble(
    sc: &Scenario,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<(EnsembleResult, RunStats)> {
    match run_ensemble_partial(sc, backend, obs) {
        (res, stats, None) => Ok((res, stats)),
        (_, _, Some(e)) => Err(e),
    }
}

/// Runs the scenario's ensemble on `backend`. When the backend fails part
/// way (a lost GPU), the realizations merged before the failure are returned
/// with the error instead of being thrown away: every accumulator is an
/// integer sum over whole realizations, so the partial ensemble is exact for
/// the realizations it holds. The same holds when `obs` cancels: the
/// ensemble stops after the piece in progress and the error is
/// [`Error::Cancelled`].
pub fn run_ensemble_partial(
    sc: &Scenario,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> (EnsembleResult, RunStats, Option<Error>) {
    let acc = Accumulator::new(sc, Grid::new(sc));
    let n = sc.ensemble.realizations;
    let (stats, err) = drive(sc, backend, obs, &acc, 0..n, 0, &mut |_, _| Ok(()));
    (acc.finish(), stats, err)
}

/// Wall time one piece of work should take: the longest wait for an
/// interrupt or a checkpoint.
const PIECE_SECONDS: f64 = 0.5;

/// The next piece's realizations: about [`PIECE_SECONDS`] at `rate` (the
/// realizations per second measured on the last piece; infinite before
/// any), growing at most fourfold from `piece`.
pub(crate) fn next_piece(rate: f64, piece: u64) -> u64 {
    ((rate * PIECE_SECONDS) as u64).clamp(1, piece.saturating_mul(4))
}

/// Lattice draws to hold ahead (built or being built) while `piece` runs:
/// the draws of the piece after it, as [`next_piece`] will size it if the
/// rate holds — so that the builders build during this piece everything the
/// next one takes, also while the pieces still grow fourfold per step —
/// and at least one per pool thread and a full dispatch of the backend
/// (`preferred` realizations); at most `max_window` (the memory's bound).
/// Sized from the measured rate, a device faster than the builders waits
/// only for draws no builder had room to start.
pub(crate) fn draws_ahead(
    rate: f64,
    piece: u64,
    preferred: u64,
    per: u64,
    threads: usize,
    max_window: usize,
) -> usize {
    let coming = next_piece(rate, piece).max(preferred);
    (coming.div_ceil(per.max(1)) as usize + 1)
        .max(threads)
        .clamp(1, max_window.max(1))
}

/// Realizations per lattice draw.
pub(crate) fn per_lattice(sc: &Scenario) -> u64 {
    if Lattice::is_fixed(sc.lattice.kind) {
        sc.ensemble.realizations
    } else {
        sc.redraw_every()
    }
}

/// Most lattice draws held ahead, whatever the memory allows.
const MAX_AHEAD: usize = 256;

/// The pool a run's lattice builders share with `backend` ([`Backend::pool`]);
/// for a backend without one, a pool of its [`Backend::threads`] (0 = the
/// default budget). Refuses to drive a run from a thread of that pool: the
/// driver waits for draws the pool builds, which with every thread waiting
/// would never come.
pub(crate) fn builder_pool(backend: &dyn Backend) -> Result<Pool> {
    let pool = match backend.pool() {
        Some(p) => p.clone(),
        None => Pool::with_threads(backend.threads())?,
    };
    if pool.owns_current_thread() {
        return Err(Error::Runtime(
            "a run cannot be driven from a thread of its own backend's pool (call it from \
             outside `Pool::install`)"
                .into(),
        ));
    }
    Ok(pool)
}

/// Solves realizations `[start, part.end)` of the scenario into `acc`, in order,
/// in pieces of about [`PIECE_SECONDS`] of work. A piece is one work list
/// ([`Backend::run_many`]): as many lattice draws as its realizations span,
/// built ahead on the backend's threads ([`ahead::Ahead`]), at least as many as
/// the backend wants for one full dispatch ([`Backend::preferred_work`]) and
/// at most as many as the memory allows ([`crate::study::budget::lattices_ahead`]).
/// After each piece it calls `after_piece(acc, done)` (realizations
/// `[0, done)` are then merged; a checkpoint may be written) and asks `obs`
/// whether to stop. Nothing is sized by N: pieces, chunk lists and lattices
/// are made as they are needed. Before any work the scenario's memory
/// estimate is checked against this machine's limit ([`crate::study::budget`]).
pub(crate) fn drive(
    sc: &Scenario,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
    acc: &Accumulator,
    part: std::ops::Range<u64>,
    start: u64,
    after_piece: &mut dyn FnMut(&Accumulator, u64) -> Result<()>,
) -> (RunStats, Option<Error>) {
    let clock = Instant::now();
    let mut stats = RunStats {
        nodes: 0,
        bonds: 0,
        lattices_drawn: 0,
        lattice_draws_built: 0,
        draw_wait_s: 0.0,
        draw_wait_max_s: 0.0,
        done: start,
        elapsed_s: 0.0,
    };
    let outcome = drive_pieces(sc, backend, obs, acc, part, &mut stats, after_piece);
    stats.elapsed_s = clock.elapsed().as_secs_f64();
    (stats, outcome.err())
}

fn drive_pieces(
    sc: &Scenario,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
    acc: &Accumulator,
    part: std::ops::Range<u64>,
    stats: &mut RunStats,
    after_piece: &mut dyn FnMut(&Accumulator, u64) -> Result<()>,
) -> Result<()> {
    crate::study::budget::check(sc)?;
    let grid = *acc.grid();
    let medium = Medium::new(sc);
    let n = part.end.min(sc.ensemble.realizations);
    let per = per_lattice(sc);
    if stats.done >= n {
        // Nothing left (a resume of a run whose final write was stopped):
        // the summary still reports lattice 0 and the draws the part spans.
        if n > part.start {
            let l = Lattice::build(sc, 0);
            (stats.nodes, stats.bonds) = (l.nodes(), l.bonds.len());
            stats.lattices_drawn = n.div_ceil(per);
        }
        return Ok(());
    }
    let lattices = n.div_ceil(per);
    let tick = |k: u64| obs.advance(k);
    let first_lattice = stats.done / per;
    // The backend's pool builds the draws too: one thread budget.
    let pool = builder_pool(backend)?;
    let threads = pool.threads();
    // The first draw is built first (on the pool; this thread waits): its
    // size bounds how many fit ahead. The summary reports lattice 0, also
    // when a resumed run starts later.
    let (first, size0) = pool.install(|| {
        let first = prepare(sc, &grid, first_lattice);
        let size0 = if first_lattice == 0 {
            (first.lattice.nodes(), first.lattice.bonds.len())
        } else {
            let l = Lattice::build(sc, 0);
            (l.nodes(), l.bonds.len())
        };
        (first, size0)
    });
    (stats.nodes, stats.bonds) = size0;
    let max_window =
        crate::study::budget::lattices_ahead_here(sc, first.heap_bytes(), 2, MAX_AHEAD).max(2);
    let mut piece = (backend.threads() as u64 * 2).max(1);
    // Draws held ahead (`draws_ahead`): before any rate is measured, for a
    // next piece four times this one.
    let window = |rate: f64, piece: u64, backend: &dyn Backend| {
        draws_ahead(
            rate,
            piece,
            backend.preferred_work(),
            per,
            threads,
            max_window,
        )
    };
    let mut ahead = ahead::Ahead::new(
        sc,
        grid,
        first_lattice + 1..lattices,
        &pool,
        window(f64::INFINITY, piece, backend),
        first.heap_bytes(),
    )?;
    // The draws the current piece spans, in order: (index, lattice).
    let mut held: std::collections::VecDeque<(u64, Prepared)> = [(first_lattice, first)].into();
    // From here on this thread waits: for draws (`take`) and for the
    // backend, which computes on the pool. Besides that it only cuts the
    // pieces and calls `after_piece` (a checkpoint every minute or so).
    while stats.done < n {
        if obs.cancelled() {
            return Err(Error::Cancelled);
        }
        // A piece spans at most the draws the memory lets us hold.
        let span = (max_window as u64).saturating_mul(per);
        let limit = (stats.done / per).saturating_mul(per).saturating_add(span);
        let range = stats.done..(stats.done.saturating_add(piece)).min(n).min(limit);
        let last = (range.end - 1) / per;
        while held.front().is_some_and(|(i, _)| *i < range.start / per) {
            held.pop_front();
        }
        let waited = Instant::now();
        while held.back().is_none_or(|(i, _)| *i < last) {
            match ahead.take()? {
                Some(p) => held.push_back(p),
                None => return Err(Error::Runtime("lattice draws ran out (a bug)".into())),
            }
        }
        stats.add_draw_wait(waited.elapsed().as_secs_f64());
        let work: Vec<Work<'_>> = held
            .iter()
            .filter_map(|(i, p)| {
                let r = range.start.max(i * per)..range.end.min((i + 1) * per);
                (r.start < r.end).then_some(Work {
                    job: Job {
                        lattice: &p.lattice,
                        crossings: &p.crossings,
                        medium: &medium,
                    },
                    range: r,
                })
            })
            .collect();
        stats.lattices_drawn = stats.lattices_drawn.max(last + 1);
        // The first draw was built above, the others by `ahead`.
        stats.lattice_draws_built = 1 + ahead.built();
        let t = Instant::now();
        let before = acc.solved();
        let outcome = backend.run_many(&work, acc, &tick);
        drop(work);
        for notice in backend.notices() {
            obs.notice(notice);
        }
        if let Err(e) = outcome {
            // What merged before the failure is a prefix of the piece (for
            // backends that merge in order): the run holds [0, done).
            if backend.merges_in_order() {
                stats.done = range.start + (acc.solved() - before);
            }
            return Err(e);
        }
        stats.done = range.end;
        after_piece(acc, stats.done)?;
        let secs = t.elapsed().as_secs_f64().max(1e-6);
        let rate = (range.end - range.start) as f64 / secs;
        piece = next_piece(rate, piece);
        ahead.set_window(window(rate, piece, backend));
    }
    Ok(())
}

/// An ensemble with everything measured on it.
#[derive(Clone, Debug)]
pub struct Measured {
    /// The ensemble.
    pub ensemble: EnsembleResult,
    /// Fields and zone statistics.
    pub analysis: Analysis,
    /// The scenario's noise-free model: its solution, when the layout
    /// allows one, and why not otherwise.
    pub prediction: Prediction,
    /// Crossing and Snell measurement, when there is an interface.
    pub interface: Option<InterfaceReport>,
    /// Run facts.
    pub stats: RunStats,
}

/// Runs the ensemble and measures it (no files written).
pub fn measure_run(
    sc: &Scenario,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<Measured> {
    let (ensemble, stats) = run_ensemble(sc, backend, obs)?;
    measured(sc, ensemble, stats)
}

/// The measurement of a finished ensemble, its analysis' fields reserved
/// fallibly ([`Error::OutOfMemory`] instead of an abort).
fn measured(sc: &Scenario, ensemble: EnsembleResult, stats: RunStats) -> Result<Measured> {
    let analysis = try_analyse(sc, &ensemble)?;
    let prediction = Prediction::of(sc);
    let interface = measure(sc, &prediction, &ensemble);
    Ok(Measured {
        ensemble,
        analysis,
        prediction,
        interface,
        stats,
    })
}

/// Writes a complete run folder of a measured ensemble into `dir` (which
/// must not exist yet) with its marker, outside any claim: for the point
/// folders of a sweep, which the sweep's own claim makes atomic. `cancel`
/// is asked as in a run's final write ([`Error::Cancelled`]; the folder
/// is then incomplete and has no marker, and the sweep replaces it when it
/// runs the point again).
pub(crate) fn write_run_folder(
    dir: &std::path::Path,
    sc: &Scenario,
    backend: &BackendFacts,
    m: &Measured,
    state: &[u8],
    figure_format: FigureFormat,
    cancel: &dyn Fn() -> bool,
) -> Result<()> {
    let mut summary = summarize(sc, backend, m);
    summary.ensemble_crc32 = crc32fast::hash(state);
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    write_files(dir, sc, m, &summary, state, figure_format, cancel)?;
    let marker = dir.join(crate::output::MARKER);
    let body = serde_json::json!({
        "kind": crate::output::OutputKind::Run,
        "version": env!("CARGO_PKG_VERSION"),
    });
    std::fs::write(&marker, body.to_string() + "\n").map_err(|e| Error::io(&marker, e))
}

/// What the user should know about a scenario before it runs: each likely
/// unit slip ([`crate::scenario::unit_warnings`]) as a warning, and why the
/// noise-free solution or the Snell fit will be missing, and why the
/// Snell fit falls back to straight lines ([`Prediction`]), as
/// information.
pub fn scenario_notices(sc: &Scenario) -> Vec<Notice> {
    let mut out: Vec<Notice> = crate::scenario::unit_warnings(sc)
        .into_iter()
        .map(Notice::Warning)
        .collect();
    let model = Prediction::of(sc);
    out.extend(model.unavailable.map(Notice::Info));
    out.extend(model.snell_note.map(Notice::Info));
    out
}

/// Passes [`scenario_notices`] to `obs`.
pub fn announce(sc: &Scenario, obs: &dyn Observer) {
    for n in scenario_notices(sc) {
        obs.notice(n);
    }
}

/// The dashed noise-free path for the maps.
pub(crate) fn prediction_overlay(prediction: Option<&ContinuumSolution>) -> Vec<Overlay> {
    prediction
        .iter()
        .map(|p| Overlay {
            points: p.path.iter().map(|q| (q[0], q[1])).collect(),
            dashed: true,
            label: "noise-free path".into(),
        })
        .collect()
}

/// Each material of the layout that occupies some of the grid, with its
/// cells, for the names on the maps.
pub(crate) fn material_labels(sc: &Scenario, g: &Grid) -> Vec<MaterialLabel> {
    let ids = ndarray::Array2::from_shape_fn((g.nz, g.ny), |(j, c)| {
        sc.material_at(g.y_center(c), g.z_center(j))
    });
    sc.resolved()
        .iter()
        .enumerate()
        .map(|(id, m)| MaterialLabel {
            name: m.name.clone(),
            mask: ids.mapv(|i| i == id),
        })
        .filter(|m| m.mask.iter().any(|&b| b))
        .collect()
}

/// `summary.json` of a measured run: the backend's name, description and
/// details come from `backend`; `complete`, `completed_ranges` and
/// `ensemble_crc32` are those of a whole run of `[0, N)` with the CRC left 0
/// (a caller that wrote a part sets them).
pub fn summarize(sc: &Scenario, backend: &BackendFacts, m: &Measured) -> Summary {
    let (ensemble, analysis, stats) = (&m.ensemble, &m.analysis, &m.stats);
    let grid = ensemble.grid;
    let interface = m.interface.as_ref();
    Summary {
        format_version: crate::output::FORMAT_VERSION,
        version: env!("CARGO_PKG_VERSION"),
        scenario: sc.clone(),
        seed: sc.ensemble.seed,
        realizations: ensemble.realizations,
        backend: backend.name,
        backend_detail: backend.detail.clone(),
        backend_info: with_draw_waits(backend.info.clone(), stats),
        threads: backend.threads,
        lattice_draws_built: stats.lattice_draws_built,
        thread_budget: backend.pool.as_ref().map(Pool::budget),
        lattice: LatticeSummary {
            kind: sc.lattice.kind.name(),
            nodes: stats.nodes,
            bonds: stats.bonds,
            spacing_cm: sc.lattice.spacing_cm,
            lattices_drawn: stats.lattices_drawn,
        },
        grid: GridSummary::from(&grid),
        geometry: GeometrySummary::from(sc),
        moving: sc.moving(),
        top_center_cm: analysis.top_center_cm,
        top_center_stderr_cm: analysis.top_center_stderr_cm,
        top_width_cm: analysis.top_width_cm,
        top_width_stderr_cm: analysis.top_width_stderr_cm,
        error_method: analysis.error_method,
        batches: ensemble
            .batch_exits
            .iter()
            .map(|b| BatchSummary {
                realizations: b.n,
                top_center_cm: b.mean_cm,
                top_width_cm: b.std_cm,
            })
            .collect(),
        continuum_top_cm: m.prediction.solution.as_ref().map(|p| p.top_cm),
        continuum: m.prediction.solution.as_ref().map(ContinuumSummary::from),
        thresholds: m.prediction.thresholds(sc),
        crossing: interface.map(|i| i.crossing),
        deflected_fraction: interface.and_then(|i| i.deflected.map(|d| d.0)),
        deflected_fraction_stderr: interface.and_then(|i| i.deflected.and_then(|d| d.1)),
        snell: interface.and_then(|i| i.snell.clone()),
        snell_unavailable: interface.and_then(|i| i.snell_unavailable.clone()),
        snell_straight: interface.and_then(|i| i.snell_straight.clone()),
        flagged_realizations: ensemble.flagged.clone(),
        complete: true,
        error: None,
        completed_ranges: vec![[0, ensemble.realizations + ensemble.flagged.len() as u64]],
        ensemble_crc32: 0,
        elapsed_s: stats.elapsed_s,
        realizations_per_s: ensemble.realizations as f64 / stats.elapsed_s.max(1e-9),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_ahead_cover_the_piece_after_the_next_one() {
        // Steady state: 0.5 s at 400 realizations/s is a piece of 200,
        // 50 draws of 4, plus one being started.
        assert_eq!(next_piece(400.0, 200), 200);
        assert_eq!(draws_ahead(400.0, 200, 1, 4, 2, 256), 51);
        // Still growing: the next piece will be four times this one, and
        // its draws are built while this one runs (before any rate, too).
        assert_eq!(next_piece(1e9, 8), 32);
        assert_eq!(draws_ahead(1e9, 32, 1, 4, 2, 256), 128 / 4 + 1);
        assert_eq!(draws_ahead(f64::INFINITY, 8, 1, 4, 2, 256), 32 / 4 + 1);
        // At least one per thread and a full dispatch; never past the
        // memory's bound.
        assert_eq!(draws_ahead(10.0, 5, 1, 200, 16, 256), 16);
        assert_eq!(draws_ahead(10.0, 5, 4000, 200, 2, 256), 21);
        assert_eq!(draws_ahead(1e9, 1 << 20, 1, 4, 2, 40), 40);
    }
}
