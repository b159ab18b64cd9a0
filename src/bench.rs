//! Bench: throughput of a backend on one fixed lattice, in realizations per
//! second. The lattice is built once and not counted; the timed part is what
//! an ensemble run repeats per realization (weights, solve, path, rasterize,
//! accumulate).

use std::time::Instant;

use serde::Serialize;

use crate::app::prepare;
use crate::backend::{Backend, Job};
use crate::ensemble::Accumulator;
use crate::error::Result;
use crate::medium::Medium;
use crate::raster::Grid;
use crate::scenario::{LatticeKind, Scenario};

/// One benchmark result (one JSON line).
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// What was measured (preset name or lattice and size).
    pub config: String,
    /// `cpu` or `gpu`.
    pub backend: &'static str,
    /// Backend description (solver, adapter).
    pub backend_detail: String,
    /// Lattice family.
    pub lattice: &'static str,
    /// Nodes.
    pub nodes: usize,
    /// Bonds.
    pub bonds: usize,
    /// Host threads.
    pub threads: usize,
    /// Realizations timed.
    pub realizations: u64,
    /// Wall time (s).
    pub seconds: f64,
    /// Throughput.
    pub realizations_per_s: f64,
    /// Time per realization (µs).
    pub us_per_realization: f64,
    /// Backend facts (GPU: adapter, plan, time split between generation,
    /// upload, solve and readback, GPU memory); `null` for the CPU.
    pub details: serde_json::Value,
}

/// Overrides that turn a scenario's cell into `nx` × `ny` nodes of a regular
/// lattice `kind` with spacing `a` (cm) and uniform pressure; the split sits
/// on a node (half a spacing off centre when `nx` is even).
pub fn lattice_overrides(kind: LatticeKind, nx: usize, ny: usize, a: f64) -> Vec<String> {
    let w = (nx.max(2) - 1) as f64 * a;
    let h = (ny.max(2) - 1) as f64 * a;
    let split = if nx.is_multiple_of(2) { a / 2.0 } else { 0.0 };
    vec![
        format!("lattice.kind=\"{}\"", kind.name()),
        format!("cell.width_cm={w}"),
        format!("cell.height_cm={h}"),
        format!("cell.split_cm={split}"),
        format!("lattice.spacing_cm={a}"),
        format!("grid.cell_cm={a}"),
        "pressure.law=\"uniform\"".into(),
    ]
}

/// A scenario whose lattice is `nx` × `ny` nodes of `kind` (square or
/// triangular) with spacing 0.05 cm, one material, uniform pressure, Δ = 0.5:
/// the plain benchmark graph with per-bond uniform weights.
pub fn lattice_scenario(kind: LatticeKind, nx: usize, ny: usize) -> Result<Scenario> {
    let text = format!(
        "name = \"{name}-{nx}x{ny}\"\n\
         [cell]\nwidth_cm = 1.0\nheight_cm = 1.0\n\
         [materials.m]\nfriction = 1.0\n\
         [layout]\nbase = \"m\"\n\
         [noise]\ndelta = 0.5\n\
         [ensemble]\nrealizations = 1000\nbatches = 1\n",
        name = kind.name()
    );
    Scenario::from_toml(
        &text,
        Some("bench lattice"),
        &lattice_overrides(kind, nx, ny, 0.05),
    )
}

/// Times `realizations` realizations of the scenario's first lattice.
pub fn bench(
    config: &str,
    sc: &Scenario,
    backend: &mut dyn Backend,
    realizations: u64,
) -> Result<BenchReport> {
    let sc = sc.derive(|s| {
        s.ensemble.realizations = realizations.max(1);
        s.ensemble.batches = 1;
    })?;
    let grid = Grid::new(&sc);
    let prepared = prepare(&sc, &grid, 0);
    let medium = Medium::new(&sc);
    let job = Job {
        lattice: &prepared.lattice,
        crossings: &prepared.crossings,
        medium: &medium,
    };
    let tick = |_: u64| {};
    // Warm up (first-touch allocations, shader compilation) outside the timing.
    let warm = Accumulator::new(&sc, grid);
    backend.run(job, 0..(realizations / 20).clamp(1, 64), &warm, &tick)?;
    let acc = Accumulator::new(&sc, grid);
    backend.reset_timings();
    let start = Instant::now();
    backend.run(job, 0..sc.ensemble.realizations, &acc, &tick)?;
    let seconds = start.elapsed().as_secs_f64();
    let n = sc.ensemble.realizations;
    Ok(BenchReport {
        config: config.to_owned(),
        backend: backend.name(),
        backend_detail: backend.describe(),
        lattice: sc.lattice.kind.name(),
        nodes: prepared.lattice.nodes(),
        bonds: prepared.lattice.bonds.len(),
        threads: backend.threads(),
        realizations: n,
        seconds,
        realizations_per_s: n as f64 / seconds,
        us_per_realization: seconds * 1e6 / n as f64,
        details: backend.details(),
    })
}
