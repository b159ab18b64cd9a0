//! Sweep points packed into shared work lists (`study::points`): a sweep's
//! backend calls span several points, and every output equals, byte for
//! byte, what one run per point gives (the CPU), and the CPU's sweep on
//! the GPU.
//!
//! The GPU test needs an adapter (lavapipe is enough); see
//! tests/it/common/gpu.rs for the skip rule.

use crate::common;

use std::ops::Range;
use std::path::Path;
use std::sync::Mutex;

use shearzone::Scenario;
use shearzone::backend::gpu::MemoryVariant;
use shearzone::backend::{Backend, CpuBackend, Job, Work, WorkFor};
use shearzone::engine::ensemble::Accumulator;
use shearzone::error::Result;
use shearzone::observer::Silent;
use shearzone::study::sweep::{Gravity, SweepSpec, sweep};
use shearzone::study::{RunOptions, run_on};

/// The files of a run folder that must be byte-identical.
const EXACT: [&str; 5] = [
    "counts.npy",
    "batch_counts.npy",
    "exits.npy",
    "exit_histogram.npy",
    "ensemble.bin",
];

/// The CPU backend, recording how many accumulators each call fed.
struct Counting {
    cpu: CpuBackend,
    targets: Mutex<Vec<usize>>,
}

impl Backend for Counting {
    fn describe(&self) -> String {
        self.cpu.describe()
    }
    fn name(&self) -> &'static str {
        self.cpu.name()
    }
    fn threads(&self) -> usize {
        self.cpu.threads()
    }
    fn run(
        &mut self,
        job: Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.targets.lock().unwrap().push(1);
        self.cpu.run(job, range, acc, progress)
    }
    fn run_many(
        &mut self,
        work: &[Work<'_>],
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.targets.lock().unwrap().push(1);
        self.cpu.run_many(work, acc, progress)
    }
    fn run_for(
        &mut self,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        let mut seen: Vec<usize> = work.iter().map(|w| w.acc).collect();
        seen.sort_unstable();
        seen.dedup();
        self.targets.lock().unwrap().push(seen.len());
        self.cpu.run_for(work, accs, progress)
    }
}

/// A 4-point sweep of Δ on a coarse homogeneous cell (fast on the CPU).
fn delta_sweep() -> (Scenario, SweepSpec) {
    let base = Scenario::preset(
        "homogeneous",
        &[
            "ensemble.realizations=150".into(),
            "ensemble.batches=4".into(),
            "lattice.redraw_every=25".into(),
            "lattice.spacing_cm=0.2".into(),
            "grid.cell_cm=0.2".into(),
            "cell.width_cm=3.0".into(),
            "cell.height_cm=2.0".into(),
        ],
    )
    .unwrap();
    let spec = SweepSpec {
        param: "noise.delta".into(),
        values: vec![0.3, 0.4, 0.5, 0.6],
        gravity: Gravity::Off,
        auto_geometry: false,
        figure_format: Default::default(),
        keep_points: true,
    };
    (base, spec)
}

fn same_files(a: &Path, b: &Path, files: &[&str], what: &str) {
    for f in files {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{what}: {f} differs"
        );
    }
}

/// The sweep's calls span points (one call fed several accumulators), and
/// each point's folder holds exactly the bytes of a `run` of that point's
/// scenario alone.
#[test]
fn a_packed_sweep_equals_one_run_per_point() {
    let (base, spec) = delta_sweep();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sw");
    let mut counting = Counting {
        cpu: CpuBackend::new(2).unwrap(),
        targets: Mutex::new(Vec::new()),
    };
    let (rows, dir) = sweep(&base, &spec, None, &out, false, &mut counting, &Silent).unwrap();
    assert_eq!(rows.len(), 4);
    let targets = counting.targets.into_inner().unwrap();
    assert!(
        targets.iter().any(|&t| t >= 2),
        "no call spanned two points: {targets:?}"
    );
    for (i, v) in spec.values.iter().enumerate() {
        let point = dir.join("points").join(format!("{i}-{v}"));
        let text = std::fs::read_to_string(point.join("scenario.toml")).unwrap();
        let sc = Scenario::from_toml(&text, Some("point"), &[]).unwrap();
        assert_eq!(sc.noise.delta, *v);
        let alone = tmp.path().join(format!("alone-{i}"));
        let mut cpu = CpuBackend::new(1).unwrap();
        run_on(&sc, &alone, &RunOptions::default(), &mut cpu, &Silent).unwrap();
        same_files(&point, &alone, &EXACT, &format!("point {i}"));
    }
}

/// The same 4-point sweep — here of the cell height, so the points have
/// different lattices and grids — on the GPU equals the CPU's byte for
/// byte, and the GPU's dispatches mixed points.
#[test]
fn a_packed_sweep_on_the_gpu_equals_the_cpu() {
    let base = Scenario::preset(
        "refraction",
        &[
            "cell.width_cm=1.2".into(),
            "lattice.spacing_cm=0.05".into(),
            "ensemble.realizations=30".into(),
            "ensemble.batches=3".into(),
            "lattice.redraw_every=7".into(),
        ],
    )
    .unwrap();
    let spec = SweepSpec {
        param: "cell.height_cm".into(),
        values: vec![1.0, 1.2, 1.4, 1.6],
        gravity: Gravity::Off,
        auto_geometry: false,
        figure_format: Default::default(),
        keep_points: true,
    };
    let Some(mut gpu) = common::gpu::backend(MemoryVariant::Auto, None) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (c, g) = (tmp.path().join("cpu"), tmp.path().join("gpu"));
    let mut cpu = CpuBackend::new(2).unwrap();
    let (rc, dc) = sweep(&base, &spec, None, &c, false, &mut cpu, &Silent).unwrap();
    let (rg, dg) = sweep(&base, &spec, None, &g, false, &mut gpu, &Silent).unwrap();
    assert_eq!(rc, rg);
    same_files(&dc, &dg, &["sweep.csv", "sweep.json"], "sweep");
    for (i, v) in spec.values.iter().enumerate() {
        let name = format!("points/{i}-{v}");
        same_files(&dc.join(&name), &dg.join(&name), &EXACT, &name);
    }
    let t = gpu.timings();
    assert_eq!(t.realizations, 120, "{t:?}");
    assert!(
        t.max_chunk_accumulators >= 2,
        "dispatches mixed points: {t:?}"
    );
}
