//! Output: a result directory that numpy, matplotlib and a person can read
//! at once. Everything is written into a temporary sibling directory and
//! renamed into place at the end ([`claim`]), so an interrupted or failed run
//! never leaves a half-written result; only a shearzone output folder is ever
//! replaced, and only with `force`.

pub mod claim;
pub mod netcdf;

use std::fs;
use std::io::Write;
use std::path::Path;

use ndarray::{Array1, Array3};
use serde::Serialize;

use crate::engine::ensemble::EnsembleResult;
use crate::error::{Error, Result};
use crate::figure::{FigureFormat, MapSpec, MaterialLabel, Overlay, draw_map_labelled};
use crate::measure::analysis::{Analysis, moving_counts};
use crate::scenario::Scenario;

/// Lattice facts for the summary.
#[derive(Clone, Debug, Serialize)]
pub struct LatticeSummary {
    /// Lattice family.
    pub kind: &'static str,
    /// Nodes of the first lattice drawn.
    pub nodes: usize,
    /// Bonds of the first lattice drawn.
    pub bonds: usize,
    /// Nominal spacing (cm).
    pub spacing_cm: f64,
    /// Number of distinct lattices (point sets) used.
    pub lattices_drawn: u64,
}

/// Per-batch statistics for error bars.
#[derive(Clone, Debug, Serialize)]
pub struct BatchSummary {
    /// Realizations in the batch.
    pub realizations: u64,
    /// Mean exit position (cm).
    pub top_center_cm: f64,
    /// Std of the exit position (cm).
    pub top_width_cm: f64,
}

/// Version of the result folder's layout (`summary.json` → `format_version`,
/// `result.nc` → `format_version`). 2: `result.nc`, the grid's origin and
/// cell-centre coordinates, the geometry and the noise-free path in
/// `summary.json` (1, unnumbered: the folders of shearzone before them).
pub const FORMAT_VERSION: u32 = 2;

/// `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Layout version of the result folder ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// shearzone version.
    pub version: &'static str,
    /// The validated scenario.
    pub scenario: Scenario,
    /// Master seed.
    pub seed: u64,
    /// Realizations in the ensemble (excluding flagged ones).
    pub realizations: u64,
    /// `cpu` or `gpu`.
    pub backend: &'static str,
    /// Backend description (solver, adapter).
    pub backend_detail: String,
    /// Backend facts: for the GPU the adapter, the plan, the timing split and
    /// the GPU memory used; `null` for the CPU.
    pub backend_info: serde_json::Value,
    /// Host threads.
    pub threads: usize,
    /// Lattice draws this process built for the run; fewer than
    /// `lattice.lattices_drawn` when points of a sweep shared their draws
    /// (an execution fact like `elapsed_s`: a merged or resumed result
    /// reports its own).
    pub lattice_draws_built: u64,
    /// The run's thread budget: how many threads computed (solver, lattice
    /// builders, host weights, uploads, all together) and where the number
    /// came from (`--threads`, `SLURM_CPUS_PER_TASK` or
    /// `available_parallelism`); `null` for a merge, which computes nothing.
    pub thread_budget: Option<crate::threads::Budget>,
    /// Lattice facts.
    pub lattice: LatticeSummary,
    /// Evaluation grid: columns, rows, cell size, origin and cell centres (cm).
    pub grid: GridSummary,
    /// The cell and its material interfaces, as polylines.
    pub geometry: GeometrySummary,
    /// Which slider moved (after mirroring).
    pub moving: crate::scenario::Moving,
    /// Mean exit position at the free surface (cm).
    pub top_center_cm: f64,
    /// Its standard error (cm).
    pub top_center_stderr_cm: f64,
    /// Std of the exit position (cm).
    pub top_width_cm: f64,
    /// Its standard error (cm).
    pub top_width_stderr_cm: f64,
    /// How the standard errors are estimated: `batch_means` (batches of
    /// whole lattice draws) or `iid` (fewer than two batches hold data).
    pub error_method: crate::measure::analysis::ErrorMethod,
    /// Per-batch exit statistics.
    pub batches: Vec<BatchSummary>,
    /// Exit position of the noise-free (continuum) zone (cm), when the layout
    /// is a base material plus at most one half-plane interface.
    pub continuum_top_cm: Option<f64>,
    /// The noise-free solution: crossing, angles, cost and its path.
    pub continuum: Option<ContinuumSummary>,
    /// The critical angle and the deflection thresholds of the interface.
    pub thresholds: Option<crate::measure::refraction::Thresholds>,
    /// `refracted` or `deflected` (measured), when there is an interface.
    pub crossing: Option<crate::exact::continuum::Crossing>,
    /// The fraction of realizations whose own zone is deflected
    /// ([`crate::measure::refraction::deflected_fraction`]), when there is an
    /// interface and the exit is free.
    pub deflected_fraction: Option<f64>,
    /// Its batch-means standard error.
    pub deflected_fraction_stderr: Option<f64>,
    /// Measured angles and sin α / sin β with its batch error bar.
    pub snell: Option<crate::measure::refraction::SnellReport>,
    /// Why `snell` is missing although there is an interface.
    pub snell_unavailable: Option<String>,
    /// With a catenary fit (gravity): the straight-line (chord) estimate of
    /// the same ensemble, as experiments measure it.
    pub snell_straight: Option<crate::measure::refraction::SnellReport>,
    /// Realizations whose path could not be traced (left out of the counts).
    pub flagged_realizations: Vec<u64>,
    /// False when the backend failed part way; the files then hold the
    /// realizations finished before the failure (unsolved ones are NaN in
    /// `exits.npy`).
    pub complete: bool,
    /// The failure, when `complete` is false.
    pub error: Option<String>,
    /// The realization ranges `[start, end)` the files hold.
    pub completed_ranges: Vec<[u64; 2]>,
    /// CRC-32 of `ensemble.bin`, the raw integers `merge` combines.
    pub ensemble_crc32: u32,
    /// Wall time of the ensemble (s).
    pub elapsed_s: f64,
    /// Throughput.
    pub realizations_per_s: f64,
}

/// The noise-free solution in `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct ContinuumSummary {
    /// Exit position (cm).
    pub top_cm: f64,
    /// `refracted`, `deflected` or `none`.
    pub crossing: crate::exact::continuum::Crossing,
    /// Angle of incidence on the exit side (degrees).
    pub alpha_deg: Option<f64>,
    /// Angle of incidence on the split side (degrees).
    pub beta_deg: Option<f64>,
    /// Where the zone enters the far material, [y, z] (cm).
    pub crossing_cm: Option<[f64; 2]>,
    /// ∫ μ p dl of the path.
    pub cost: f64,
    /// The path from the split to the free surface, [y, z] (cm).
    pub path: Vec<[f64; 2]>,
}

impl From<&crate::exact::continuum::ContinuumSolution> for ContinuumSummary {
    fn from(s: &crate::exact::continuum::ContinuumSolution) -> Self {
        ContinuumSummary {
            top_cm: s.top_cm,
            crossing: s.crossing,
            alpha_deg: s.alpha_deg,
            beta_deg: s.beta_deg,
            crossing_cm: s.crossing_cm,
            cost: s.cost,
            path: s.path.clone(),
        }
    }
}

/// Grid facts for the summary.
#[derive(Clone, Debug, Serialize)]
pub struct GridSummary {
    /// Columns across y.
    pub ny: usize,
    /// Rows along z.
    pub nz: usize,
    /// Cell width (cm).
    pub dy_cm: f64,
    /// Cell height (cm).
    pub dz_cm: f64,
    /// y of the grid's left edge: the wall y = −W/2, or the axis r = 0 of an
    /// axisymmetric cell (cm).
    pub y0_cm: f64,
    /// z of the grid's bottom edge, the cell bottom (cm).
    pub z0_cm: f64,
    /// y of the column centres, y0 + (c + ½)·dy (cm).
    pub y_cm: Vec<f64>,
    /// z of the row centres, z0 + (j + ½)·dz (cm).
    pub z_cm: Vec<f64>,
}

impl From<&crate::engine::raster::Grid> for GridSummary {
    fn from(g: &crate::engine::raster::Grid) -> Self {
        GridSummary {
            ny: g.ny,
            nz: g.nz,
            dy_cm: g.dy,
            dz_cm: g.dz,
            y0_cm: g.y0,
            z0_cm: 0.0,
            y_cm: (0..g.ny).map(|c| g.y_center(c)).collect(),
            z_cm: (0..g.nz).map(|j| g.z_center(j)).collect(),
        }
    }
}

/// The cell's geometry for the summary (in the possibly mirrored frame).
#[derive(Clone, Debug, Serialize)]
pub struct GeometrySummary {
    /// What the first coordinate of every position in the summary is: `y`
    /// (across a planar cell) or `r` (the radius of an axisymmetric cell,
    /// the axis at r = 0).
    pub coordinate: &'static str,
    /// The cell's outline, [y, z] corners counter-clockwise from the
    /// bottom-left (cm).
    pub cell: Vec<[f64; 2]>,
    /// The split at the bottom, y (cm).
    pub split_cm: f64,
    /// The material interfaces clipped to the cell, one polyline of [y, z]
    /// points each (cm).
    pub interfaces: Vec<Vec<[f64; 2]>>,
}

impl From<&Scenario> for GeometrySummary {
    fn from(sc: &Scenario) -> Self {
        let ((lo, hi), h) = (sc.cell.y_range(), sc.cell.height_cm);
        GeometrySummary {
            coordinate: sc.cell.coordinate(),
            cell: vec![[lo, 0.0], [hi, 0.0], [hi, h], [lo, h]],
            split_cm: sc.split_y(),
            interfaces: sc
                .interface_segments()
                .iter()
                .map(|s| s.iter().map(|p| [p.0, p.1]).collect())
                .collect(),
        }
    }
}

/// Bytes a run's result folder takes, every file counted, per grid cell
/// and batch b: the npy maps (counts, displacement, strain: 8 B each) and
/// `batch_counts.npy` (8 B × b), `result.nc` (its maps and per-batch counts
/// again: 32 B + 8 B × b) and `ensemble.bin` (the accumulator's integers,
/// 8 B × b); the stored exits twice (npy and NetCDF); 8 MiB for the
/// figures, tables and JSON. A test holds a written folder between half
/// this and this. Used by the pre-flight's free-space check.
pub fn run_bytes(sc: &Scenario) -> u64 {
    let (ny, nz) = sc.grid_shape();
    let cells = (ny * nz) as u64;
    let b = u64::from(sc.ensemble.batches);
    let exits = sc
        .ensemble
        .realizations
        .min(crate::engine::ensemble::MAX_STORED_EXITS)
        * 4;
    cells * (56 + 24 * b) + 2 * exits + (8 << 20)
}

/// Bytes written between two looks at the cancel flag: a stop asked for
/// during a large write is heard after at most this much more (a few
/// milliseconds of disk).
const CANCEL_CHUNK: usize = 8 << 20;

/// A writer that asks `cancel` every [`CANCEL_CHUNK`] bytes and fails
/// once it says stop, so that a multi-gigabyte file is cancellable.
struct Cancellable<'a, W> {
    inner: W,
    cancel: &'a dyn Fn() -> bool,
    since: usize,
}

impl<W: Write> Write for Cancellable<'_, W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.since >= CANCEL_CHUNK {
            self.since = 0;
            if (self.cancel)() {
                return Err(std::io::Error::other("stopped"));
            }
        }
        let n = self.inner.write(&buf[..buf.len().min(CANCEL_CHUNK)])?;
        self.since += n;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// [`Error::Cancelled`] once `cancel` says stop.
pub(crate) fn heard(cancel: &dyn Fn() -> bool) -> Result<()> {
    if cancel() {
        Err(Error::Cancelled)
    } else {
        Ok(())
    }
}

/// Creates `path` and runs `body` on a buffered, cancellable writer of it;
/// a failure after a stop was asked for is [`Error::Cancelled`].
fn write_file(
    path: &Path,
    cancel: &dyn Fn() -> bool,
    body: impl FnOnce(&mut dyn Write) -> std::result::Result<(), String>,
) -> Result<()> {
    heard(cancel)?;
    let file = fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = Cancellable {
        inner: std::io::BufWriter::with_capacity(1 << 20, file),
        cancel,
        since: 0,
    };
    body(&mut w)
        .and_then(|()| w.flush().map_err(|e| e.to_string()))
        .map_err(|e| {
            if cancel() {
                Error::Cancelled
            } else {
                Error::Runtime(format!("{}: {e}", path.display()))
            }
        })
}

fn npy<A: ndarray_npy::WritableElement, D: ndarray::Dimension>(
    path: &Path,
    a: &ndarray::Array<A, D>,
    cancel: &dyn Fn() -> bool,
) -> Result<()> {
    use ndarray_npy::WriteNpyExt;
    write_file(path, cancel, |w| a.write_npy(w).map_err(|e| e.to_string()))
}

/// Writes `body` to `path` in pieces of [`CANCEL_CHUNK`], asking `cancel`
/// before the file and between pieces ([`Error::Cancelled`]).
pub(crate) fn text(path: &Path, body: &str, cancel: &dyn Fn() -> bool) -> Result<()> {
    bytes(path, body.as_bytes(), cancel)
}

/// [`text`] of bytes.
pub(crate) fn bytes(path: &Path, body: &[u8], cancel: &dyn Fn() -> bool) -> Result<()> {
    write_file(path, cancel, |w| {
        w.write_all(body).map_err(|e| e.to_string())
    })
}

/// Everything a run directory holds.
pub(crate) struct RunFiles<'a> {
    /// The scenario.
    pub scenario: &'a Scenario,
    /// The ensemble.
    pub ensemble: &'a EnsembleResult,
    /// Its analysis.
    pub analysis: &'a Analysis,
    /// The summary.
    pub summary: &'a Summary,
    /// Paths drawn over the maps (e.g. the noise-free solution).
    pub overlays: &'a [Overlay],
    /// The materials, labelled on the maps.
    pub materials: &'a [MaterialLabel],
    /// The file format of the maps.
    pub figure_format: FigureFormat,
    /// The accumulator's integers ([`crate::engine::ensemble::Accumulator::to_bytes`]).
    pub state: &'a [u8],
    /// The noise-free solution, when there is one (for `result.nc`).
    pub prediction: Option<&'a crate::exact::continuum::ContinuumSolution>,
    /// Command line and date (for `result.nc`).
    pub provenance: &'a netcdf::Provenance,
}

/// Writes every file of a run into `dir` (a fresh directory). `cancel` is
/// asked before every file and every [`CANCEL_CHUNK`] bytes within one;
/// once it says stop the write ends with [`Error::Cancelled`] (the claim
/// then removes `dir`, so what OUT held before stays).
pub(crate) fn write_run_files(
    dir: &Path,
    f: &RunFiles<'_>,
    cancel: &dyn Fn() -> bool,
) -> Result<()> {
    let a = f.analysis;
    let g = f.ensemble.grid;
    let json = serde_json::to_string_pretty(f.summary)
        .map_err(|e| Error::Runtime(format!("summary.json: {e}")))?;
    text(&dir.join("summary.json"), &(json + "\n"), cancel)?;
    text(&dir.join("scenario.toml"), &f.scenario.to_toml(), cancel)?;
    bytes(&dir.join("ensemble.bin"), f.state, cancel)?;
    npy(&dir.join("counts.npy"), &a.counts, cancel)?;
    npy(&dir.join("displacement.npy"), &a.displacement, cancel)?;
    npy(&dir.join("strain.npy"), &a.strain, cancel)?;
    let batches = f.ensemble.right_counts.len();
    let mut bc = Array3::<u64>::from_shape_vec(
        (batches, g.nz, g.ny),
        Error::try_filled(batches * g.cells(), 0, "batch_counts.npy")?,
    )
    .map_err(|e| Error::Runtime(format!("batch_counts.npy: {e}")))?;
    for (b, counts) in f.ensemble.right_counts.iter().enumerate() {
        let n = f.ensemble.batch_exits[b].n;
        bc.index_axis_mut(ndarray::Axis(0), b)
            .assign(&moving_counts(counts, n, &g, f.scenario.moving()));
    }
    npy(&dir.join("batch_counts.npy"), &bc, cancel)?;
    drop(bc);
    npy(
        &dir.join("exit_histogram.npy"),
        &Array1::from(f.ensemble.exit_histogram.clone()),
        cancel,
    )?;
    if let Some(ex) = &f.ensemble.exits {
        npy(&dir.join("exits.npy"), &Array1::from(ex.clone()), cancel)?;
    }
    let mut csv = String::from("z_cm,y_center_cm,width_cm\n");
    for r in &a.centerline {
        csv.push_str(&format!("{},{},{}\n", r.z_cm, r.y_center_cm, r.width_cm));
    }
    text(&dir.join("centerline.csv"), &csv, cancel)?;
    let mut csv = String::from("y_cm,displacement,strain\n");
    let top = g.nz - 1;
    for c in 0..g.ny {
        csv.push_str(&format!(
            "{},{},{}\n",
            g.y_center(c),
            a.displacement[[top, c]],
            a.strain[[top, c]]
        ));
    }
    text(&dir.join("top_profile.csv"), &csv, cancel)?;
    heard(cancel)?;
    let nc = netcdf::encode(&netcdf::NetcdfInput {
        scenario: f.scenario,
        ensemble: f.ensemble,
        analysis: f.analysis,
        summary: f.summary,
        prediction: f.prediction,
        provenance: f.provenance,
    })?;
    bytes(&dir.join(netcdf::FILE), &nc, cancel)?;
    drop(nc);
    let interfaces = f.scenario.interface_segments();
    let title_d = format!("{} (N = {})", f.scenario.name, a.realizations);
    let title_s = title_d.clone();
    for (stem, title, field, bar, clip) in [
        (
            "displacement",
            &title_d,
            &a.displacement,
            &["D (slider travel)"][..],
            1.0,
        ),
        (
            "strain",
            &title_s,
            &a.strain,
            &["γ = ½|∇D| (1/cm),", "clipped at the 99th percentile"][..],
            0.99,
        ),
    ] {
        heard(cancel)?;
        draw_map_labelled(
            &f.figure_format.path(dir, stem),
            f.figure_format,
            &MapSpec {
                title,
                colorbar: bar,
                field,
                grid: &g,
                height_cm: f.scenario.cell.height_cm,
                interfaces: &interfaces,
                overlays: f.overlays,
                materials: f.materials,
                clip_quantile: clip,
            },
            &format!("{} (cm)", f.scenario.cell.coordinate()),
        )?;
    }
    heard(cancel)
}

pub use claim::{Claim, MARKER, OutputKind, holds_complete_result, is_output, remove_temporaries};
