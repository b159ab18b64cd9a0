//! Backend: solves many realizations of one lattice and adds them to the
//! ensemble. The CPU backend runs Dijkstra per realization on a thread pool;
//! the GPU backend runs Bellman–Ford per workgroup. Both see the same
//! [`Job`] and must add identical integers to the [`Accumulator`].

pub mod cpu;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod multi;

use std::ops::Range;

use crate::ensemble::Accumulator;
use crate::error::Result;
use crate::lattice::Lattice;
use crate::medium::Medium;
use crate::raster::Crossings;

pub use cpu::CpuBackend;
#[cfg(feature = "gpu")]
pub use gpu::{GpuBackend, GpuOptions, MemoryVariant};
pub use multi::MultiBackend;

/// One lattice's work: the graph, its crossing table and the medium.
#[derive(Clone, Copy, Debug)]
pub struct Job<'a> {
    /// The graph with noise-free costs.
    pub lattice: &'a Lattice,
    /// Crossings of its bonds with the evaluation grid's rows.
    pub crossings: &'a Crossings,
    /// Generator of the bond factors.
    pub medium: &'a Medium,
}

/// An ensemble solver. `Send`, so that several devices can work side by
/// side ([`MultiBackend`]).
pub trait Backend: Send {
    /// Human-readable description (e.g. `cpu (2 threads)`).
    fn describe(&self) -> String;

    /// Short name written into `summary.json` (`cpu` or `gpu`).
    fn name(&self) -> &'static str;

    /// Host threads used.
    fn threads(&self) -> usize;

    /// Backend-specific facts for reports (adapter, plan, timing split,
    /// memory); `null` when there are none.
    fn details(&self) -> serde_json::Value {
        serde_json::Value::Null
    }

    /// Forgets accumulated timings (before a timed benchmark run).
    fn reset_timings(&mut self) {}

    /// Solves realizations `range` of `job` and merges them into `acc`.
    /// `progress` is called with the number of realizations just finished.
    fn run(
        &mut self,
        job: Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()>;
}
