//! Bench: throughput of a backend on one fixed lattice, in realizations per
//! second. The lattice is built once and not counted; the timed part is what
//! an ensemble run repeats per realization (weights, solve, path, rasterize,
//! accumulate).

use std::time::Instant;

use serde::Serialize;

use crate::backend::{Backend, Job};
use crate::engine::draw::prepare;
use crate::engine::ensemble::Accumulator;
use crate::engine::medium::Medium;
use crate::engine::raster::Grid;
use crate::error::Result;
use crate::scenario::Scenario;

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
