//! CPU backend: realizations in parallel over the run's thread pool
//! ([`crate::threads::Pool`], shared with the lattice builders), one
//! Dijkstra (Dial's bucket-queue variant, the fastest here on every
//! lattice) and one weight buffer per worker. Results are integers merged
//! per chunk, so they do not depend on the thread count or the scheduling.

use std::ops::Range;

use rayon::prelude::*;

use super::{Backend, Job, Work, WorkFor, check_targets};
use crate::engine::ensemble::{Accumulator, Tally};
use crate::engine::path::{Path, trace};
use crate::engine::solver::{Dial, Solver};
use crate::error::Result;
use crate::threads::Pool;

/// Realizations per work item: large enough to amortise merging, small
/// enough to balance two cores and keep the progress bar moving.
const CHUNK: u64 = 32;

/// Dijkstra on a thread pool.
pub struct CpuBackend {
    pool: Pool,
}

impl CpuBackend {
    /// A backend with `threads` workers on a pool of its own (0 = the
    /// default budget, [`crate::threads::Budget::from_env`]).
    pub fn new(threads: usize) -> Result<Self> {
        Ok(CpuBackend::with_pool(Pool::with_threads(threads)?))
    }

    /// A backend on `pool`, the run's shared pool.
    pub fn with_pool(pool: Pool) -> Self {
        CpuBackend { pool }
    }
}

/// Per-thread scratch.
struct Worker {
    solver: Dial,
    weights: Vec<f32>,
    path: Path,
    /// The rasterizer's sorted crossings.
    cells: Vec<u32>,
    tally: Tally,
}

/// Solves realization `k` of `job` into `w.tally`.
fn solve_one(job: &Job<'_>, k: u64, w: &mut Worker) {
    let lat = job.lattice;
    w.weights.resize(lat.bonds.len(), 0.0);
    job.medium.fill_weights(k, &lat.base_cost, &mut w.weights);
    let dist = w.solver.solve(lat, &w.weights);
    match trace(lat, &w.weights, dist, &mut w.path) {
        Ok(()) => {
            let tally = &mut w.tally;
            job.crossings
                .rasterize(lat, &w.path.steps, w.path.exit, &mut w.cells, |c, s| {
                    tally.diff.push((c, s))
                });
            tally
                .exits
                .push((k, lat.pos[w.path.exit as usize][0] as f32));
            tally.n += 1;
        }
        Err(_) => w.tally.flagged.push(k),
    }
}

impl Backend for CpuBackend {
    fn describe(&self) -> String {
        let t = self.threads();
        format!(
            "cpu (Dijkstra/Dial, {t} thread{})",
            if t == 1 { "" } else { "s" }
        )
    }

    fn name(&self) -> &'static str {
        "cpu"
    }

    fn threads(&self) -> usize {
        self.pool.threads()
    }

    fn pool(&self) -> Option<&Pool> {
        Some(&self.pool)
    }

    fn run(
        &mut self,
        job: Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.run_many(&[Work { job, range }], acc, progress)
    }

    /// All items' work items in one parallel loop, so that the threads stay
    /// busy across lattice boundaries.
    fn run_many(
        &mut self,
        work: &[Work<'_>],
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.run_for(&WorkFor::all_to_first(work), &[acc], progress)
    }

    /// Every item's work items, of every accumulator, in one parallel loop:
    /// the points of a sweep run side by side on the threads. Each work
    /// item (at most `CHUNK` realizations of one batch of one
    /// accumulator) is tallied alone and merged into its own accumulator;
    /// every accumulator is an integer sum, so the order of the merges does
    /// not matter.
    fn run_for(
        &mut self,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        check_targets(work, accs.len())?;
        // All of it on the pool: the calling thread only waits.
        self.pool.install(|| {
            // A piece of a run is short: collecting its chunk list is cheap.
            let chunks: Vec<(&Job<'_>, &Accumulator, Range<u64>)> = work
                .iter()
                .flat_map(|w| {
                    let acc = accs[w.acc];
                    acc.chunks(w.work.range.clone(), CHUNK)
                        .map(move |r| (&w.work.job, acc, r))
                })
                .collect();
            chunks.par_iter().for_each_init(
                || Worker {
                    solver: Dial::new(),
                    weights: Vec::new(),
                    path: Path::default(),
                    cells: Vec::new(),
                    tally: Tally::default(),
                },
                |w, (job, acc, r)| {
                    w.tally.reset(acc.batch_of(r.start));
                    for k in r.clone() {
                        solve_one(job, k, w);
                    }
                    acc.merge(&w.tally);
                    progress(r.end - r.start);
                },
            );
        });
        Ok(())
    }
}
