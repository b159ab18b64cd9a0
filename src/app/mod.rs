//! App: the one place that wires the stages together. A run builds lattices
//! (the next one in the background while the current one is solved), lets the
//! backend fill the accumulator, analyses the ensemble and writes the result
//! directory. The science jobs built from runs live beside it: φ sweeps,
//! Δ calibration and the paper's Fig. 5.

pub mod calibrate;
pub mod fig5;
pub mod sweep;

use std::path::Path;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::analysis::{Analysis, analyse};
use crate::backend::gpu::hardware_adapter_available;
use crate::backend::{Backend, CpuBackend, GpuBackend, GpuOptions, Job};
use crate::continuum::ContinuumSolution;
use crate::ensemble::{Accumulator, EnsembleResult};
use crate::error::{Error, Result};
use crate::figure::Overlay;
use crate::lattice::Lattice;
use crate::medium::Medium;
use crate::output::{
    BatchSummary, ContinuumSummary, GridSummary, LatticeSummary, RunFiles, Summary, check_target,
    write_atomically, write_run_files,
};
use crate::raster::{Crossings, Grid};
use crate::refraction::{InterfaceReport, measure, prediction};
use crate::scenario::Scenario;

/// Which backend the user asked for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    /// A hardware GPU when there is one, else the CPU.
    #[default]
    Auto,
    /// CPU Dijkstra on all (or `--threads`) cores.
    Cpu,
    /// The GPU (fails when none can be opened).
    Gpu,
}

/// How to open a backend.
#[derive(Clone, Debug, Default)]
pub struct EngineSpec {
    /// Which backend.
    pub choice: BackendChoice,
    /// Host threads (0 = all cores).
    pub threads: usize,
    /// GPU adapter name filter.
    pub adapter: Option<String>,
    /// GPU: generate the bond weights in the kernel instead of uploading them.
    pub device_weights: bool,
    /// No notices.
    pub quiet: bool,
}

/// Opens the backend the user asked for. `gpu` fails with a clear error when
/// no adapter can be opened; `auto` takes a hardware GPU (or the adapter named
/// by `adapter`) when one opens, else the CPU, and says on stderr which it
/// chose and why.
pub fn open_backend(spec: &EngineSpec) -> Result<Box<dyn Backend>> {
    let gpu = || -> Result<GpuBackend> {
        let g = GpuBackend::new(&GpuOptions {
            adapter: spec.adapter.clone(),
            threads: spec.threads,
            device_weights: spec.device_weights,
            ..GpuOptions::default()
        })?;
        Ok(g)
    };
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
    match spec.choice {
        BackendChoice::Cpu => Ok(Box::new(CpuBackend::new(spec.threads)?)),
        BackendChoice::Gpu => Ok(Box::new(gpu()?)),
        BackendChoice::Auto => {
            let tried = (spec.adapter.is_some() || hardware_adapter_available()).then(gpu);
            match tried {
                Some(Ok(g)) => {
                    if !spec.quiet {
                        eprintln!("backend auto: using {}", g.describe());
                    }
                    Ok(Box::new(g))
                }
                other => {
                    let cpu = CpuBackend::new(spec.threads)?;
                    if !spec.quiet {
                        let why = match other {
                            Some(Err(e)) => format!("the GPU could not be opened: {e}"),
                            _ => "no hardware GPU adapter found".into(),
                        };
                        eprintln!("backend auto: using {} ({why})", cpu.describe());
                    }
                    Ok(Box::new(cpu))
                }
            }
        }
    }
}

/// A lattice and its crossing table.
pub struct Prepared {
    /// The graph.
    pub lattice: Lattice,
    /// Its crossings with the grid rows.
    pub crossings: Crossings,
}

/// Builds lattice number `index` with its crossing table.
pub fn prepare(sc: &Scenario, grid: &Grid, index: u64) -> Prepared {
    let lattice = Lattice::build(sc, index);
    let crossings = Crossings::new(&lattice, grid);
    Prepared { lattice, crossings }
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
    /// Wall time of the ensemble (s).
    pub elapsed_s: f64,
}

/// Runs the scenario's ensemble on `backend`; a backend failure is an error.
pub fn run_ensemble(
    sc: &Scenario,
    backend: &mut dyn Backend,
    progress: &ProgressBar,
) -> Result<(EnsembleResult, RunStats)> {
    match run_ensemble_partial(sc, backend, progress) {
        (res, stats, None) => Ok((res, stats)),
        (_, _, Some(e)) => Err(e),
    }
}

/// Runs the scenario's ensemble on `backend`. When the backend fails part
/// way (a lost GPU), the realizations merged before the failure are returned
/// with the error instead of being thrown away: every accumulator is an
/// integer sum over whole realizations, so the partial ensemble is exact for
/// the realizations it holds.
pub fn run_ensemble_partial(
    sc: &Scenario,
    backend: &mut dyn Backend,
    progress: &ProgressBar,
) -> (EnsembleResult, RunStats, Option<Error>) {
    let start = Instant::now();
    let grid = Grid::new(sc);
    let acc = Accumulator::new(sc, grid);
    let medium = Medium::new(sc);
    let n = sc.ensemble.realizations;
    let per_lattice = if Lattice::is_fixed(sc.lattice.kind) {
        n
    } else {
        sc.redraw_every()
    };
    let lattices = n.div_ceil(per_lattice);
    let tick = |k: u64| progress.inc(k);
    let mut first = None;
    let mut drawn = 0;
    let outcome = std::thread::scope(|s| -> Result<()> {
        let mut current = prepare(sc, &grid, 0);
        for l in 0..lattices {
            let next = (l + 1 < lattices).then(|| s.spawn(move || prepare(sc, &grid, l + 1)));
            if first.is_none() {
                first = Some((current.lattice.nodes(), current.lattice.bonds.len()));
            }
            let job = Job {
                lattice: &current.lattice,
                crossings: &current.crossings,
                medium: &medium,
            };
            let range = l * per_lattice..((l + 1) * per_lattice).min(n);
            drawn = l + 1;
            backend.run(job, range, &acc, &tick)?;
            if let Some(h) = next {
                current = h
                    .join()
                    .map_err(|_| Error::Runtime("lattice builder thread panicked".into()))?;
            }
        }
        Ok(())
    });
    let (nodes, bonds) = first.unwrap_or((0, 0));
    let stats = RunStats {
        nodes,
        bonds,
        lattices_drawn: drawn,
        elapsed_s: start.elapsed().as_secs_f64(),
    };
    (acc.finish(), stats, outcome.err())
}

/// A progress bar on stderr (hidden when `quiet`).
pub fn progress_bar(total: u64, quiet: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    if quiet {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    }
    pb.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} realizations, {per_sec}, ETA {eta}",
        )
        .expect("static template")
        .progress_chars("=> "),
    );
    pb
}

/// Options of `shearzone run`.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Backend to open.
    pub engine: EngineSpec,
    /// Replace an existing output directory.
    pub force: bool,
}

/// An ensemble with everything measured on it.
#[derive(Clone, Debug)]
pub struct Measured {
    /// The ensemble.
    pub ensemble: EnsembleResult,
    /// Fields and zone statistics.
    pub analysis: Analysis,
    /// The noise-free solution, when the layout allows one.
    pub prediction: Option<ContinuumSolution>,
    /// Crossing and Snell measurement, when there is an interface.
    pub interface: Option<InterfaceReport>,
    /// Run facts.
    pub stats: RunStats,
}

/// Runs the ensemble and measures it (no files written).
pub fn measure_run(
    sc: &Scenario,
    backend: &mut dyn Backend,
    progress: &ProgressBar,
) -> Result<Measured> {
    let (ensemble, stats) = run_ensemble(sc, backend, progress)?;
    let analysis = analyse(sc, &ensemble);
    let prediction = prediction(sc);
    let interface = measure(sc, &ensemble);
    Ok(Measured {
        ensemble,
        analysis,
        prediction,
        interface,
        stats,
    })
}

/// The dashed noise-free path for the maps.
pub fn prediction_overlay(prediction: Option<&ContinuumSolution>) -> Vec<Overlay> {
    prediction
        .iter()
        .map(|p| Overlay {
            points: p.path.iter().map(|q| (q[0], q[1])).collect(),
            dashed: true,
            label: "noise-free path".into(),
        })
        .collect()
}

/// `summary.json` of a measured run.
pub fn summarize(sc: &Scenario, backend: &dyn Backend, m: &Measured) -> Summary {
    let (ensemble, analysis, stats) = (&m.ensemble, &m.analysis, &m.stats);
    let grid = ensemble.grid;
    let interface = m.interface.as_ref();
    Summary {
        version: env!("CARGO_PKG_VERSION"),
        scenario: sc.clone(),
        seed: sc.ensemble.seed,
        realizations: ensemble.realizations,
        backend: backend.name(),
        backend_detail: backend.describe(),
        backend_info: backend.details(),
        threads: backend.threads(),
        lattice: LatticeSummary {
            kind: sc.lattice.kind.name(),
            nodes: stats.nodes,
            bonds: stats.bonds,
            spacing_cm: sc.lattice.spacing_cm,
            lattices_drawn: stats.lattices_drawn,
        },
        grid: GridSummary {
            ny: grid.ny,
            nz: grid.nz,
            dy_cm: grid.dy,
            dz_cm: grid.dz,
        },
        moving: sc.moving(),
        top_center_cm: analysis.top_center_cm,
        top_center_stderr_cm: analysis.top_center_stderr_cm,
        top_width_cm: analysis.top_width_cm,
        batches: ensemble
            .batch_exits
            .iter()
            .map(|b| BatchSummary {
                realizations: b.n,
                top_center_cm: b.mean_cm,
                top_width_cm: b.std_cm,
            })
            .collect(),
        continuum_top_cm: m.prediction.as_ref().map(|p| p.top_cm),
        continuum: m.prediction.as_ref().map(ContinuumSummary::from),
        crossing: interface.map(|i| i.crossing),
        snell: interface.and_then(|i| i.snell.clone()),
        snell_unavailable: interface.and_then(|i| i.snell_unavailable.clone()),
        flagged_realizations: ensemble.flagged.clone(),
        complete: true,
        error: None,
        elapsed_s: stats.elapsed_s,
        realizations_per_s: ensemble.realizations as f64 / stats.elapsed_s.max(1e-9),
    }
}

/// `shearzone run`: runs the ensemble and writes `out`. If the backend fails
/// part way, the realizations finished before the failure are still written
/// (`summary.json` says `"complete": false` and why) and the error is returned.
pub fn run(sc: &Scenario, out: &Path, opts: &RunOptions) -> Result<(Measured, Summary)> {
    let mut backend = open_backend(&opts.engine)?;
    run_on(sc, out, opts.force, opts.engine.quiet, backend.as_mut())
}

/// [`run`] on a backend the caller opened.
pub fn run_on(
    sc: &Scenario,
    out: &Path,
    force: bool,
    quiet: bool,
    backend: &mut dyn Backend,
) -> Result<(Measured, Summary)> {
    // Refuse before the (possibly long) run, and again before the rename.
    check_target(out, force)?;
    let pb = progress_bar(sc.ensemble.realizations, quiet);
    let (ensemble, stats, failure) = run_ensemble_partial(sc, backend, &pb);
    pb.finish_and_clear();
    let failure = match failure {
        Some(e) if ensemble.realizations == 0 => return Err(e),
        other => other,
    };
    let m = Measured {
        analysis: analyse(sc, &ensemble),
        prediction: prediction(sc),
        interface: measure(sc, &ensemble),
        ensemble,
        stats,
    };
    let mut summary = summarize(sc, backend, &m);
    summary.error = failure.as_ref().map(ToString::to_string);
    summary.complete = failure.is_none();
    if !m.ensemble.flagged.is_empty() && !quiet {
        eprintln!(
            "warning: {} realization(s) had no traceable path and were left out (see summary.json)",
            m.ensemble.flagged.len()
        );
    }
    let overlays = prediction_overlay(m.prediction.as_ref());
    write_atomically(out, force, |dir| {
        write_run_files(
            dir,
            &RunFiles {
                scenario: sc,
                ensemble: &m.ensemble,
                analysis: &m.analysis,
                summary: &summary,
                overlays: &overlays,
            },
        )
    })?;
    match failure {
        None => Ok((m, summary)),
        Some(e) => Err(Error::Runtime(format!(
            "{e}; the {} realizations finished before the failure were written to {} \
             (summary.json: \"complete\": false)",
            m.ensemble.realizations,
            out.display()
        ))),
    }
}
