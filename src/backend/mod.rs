//! Backend: solves many realizations and adds them to the ensemble. The CPU
//! backend runs Dijkstra per realization on a thread pool; the GPU backend
//! runs Bellman–Ford per workgroup. Both see the same [`Job`]s — one call
//! may carry a work list of several lattices ([`Work`]) — and must add
//! identical integers to the [`Accumulator`].

pub mod cpu;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod kernel;
pub mod multi;
pub mod twin;

use std::ops::Range;

use crate::engine::ensemble::Accumulator;
use crate::engine::lattice::Lattice;
use crate::engine::medium::Medium;
use crate::engine::raster::Crossings;
use crate::error::Result;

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

/// One item of a work list: realizations `range` of one lattice's [`Job`].
#[derive(Clone, Debug)]
pub struct Work<'a> {
    /// The lattice, its crossings and the medium.
    pub job: Job<'a>,
    /// Realizations of this lattice to solve.
    pub range: Range<u64>,
}

/// One item of a work list that spans several accumulators (the points of
/// a sweep, the panels of a figure): a [`Work`] and the index of the
/// accumulator its realizations go to, in the slice passed to
/// [`Backend::run_for`].
#[derive(Clone, Debug)]
pub struct WorkFor<'a> {
    /// The lattice, its crossings, the medium and the realizations.
    pub work: Work<'a>,
    /// Index of its accumulator.
    pub acc: usize,
}

impl<'a> WorkFor<'a> {
    /// A one-accumulator work list as a [`Backend::run_for`] list: every
    /// item goes to accumulator 0 (backends that implement `run_for`
    /// express `run_many` through it).
    pub fn all_to_first(work: &[Work<'a>]) -> Vec<WorkFor<'a>> {
        work.iter()
            .map(|w| WorkFor {
                work: w.clone(),
                acc: 0,
            })
            .collect()
    }
}

/// Refuses a work list whose accumulator index is out of range.
pub(crate) fn check_targets(work: &[WorkFor<'_>], accs: usize) -> Result<()> {
    match work.iter().find(|w| w.acc >= accs) {
        Some(w) => Err(crate::error::Error::Runtime(format!(
            "work list item for accumulator {} of only {accs} (a bug in the caller)",
            w.acc
        ))),
        None => Ok(()),
    }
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

    /// The pool this backend computes on ([`crate::threads::Pool`]), which
    /// the run's lattice builders share so that the run stays within one
    /// thread budget; `None` for a backend without one (the driver then
    /// builds its lattices on a pool of [`Backend::threads`] threads).
    fn pool(&self) -> Option<&crate::threads::Pool> {
        None
    }

    /// Backend-specific facts for reports (adapter, plan, timing split,
    /// memory); `null` when there are none.
    fn details(&self) -> serde_json::Value {
        serde_json::Value::Null
    }

    /// What the user should hear now that happened during the last calls
    /// (a device of several lost), each once; the driver passes them to its
    /// observer after every piece of work.
    fn notices(&mut self) -> Vec<crate::observer::Notice> {
        Vec::new()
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

    /// Solves every item of a work list (several lattices, ranges in
    /// increasing order and disjoint) and merges them into `acc`: the same
    /// integers as one [`Backend::run`] per item. A backend may solve items
    /// together (the GPU packs several lattices into one dispatch). On an
    /// error the realizations merged before it stay in `acc`; when
    /// [`Backend::merges_in_order`] they are a prefix of the list's
    /// realizations. The default runs the items one after the other.
    fn run_many(
        &mut self,
        work: &[Work<'_>],
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        for w in work {
            self.run(w.job, w.range.clone(), acc, progress)?;
        }
        Ok(())
    }

    /// Solves every item of a work list that spans several accumulators:
    /// item `w` goes to `accs[w.acc]`. The same integers in every
    /// accumulator as one [`Backend::run`] per item; items of one
    /// accumulator must be in increasing order and disjoint (as for
    /// [`Backend::run_many`]). The CPU runs all items side by side on its
    /// threads, the GPU packs items of different accumulators and media into
    /// one dispatch (docs/gpu.md §7.3). On an error the realizations merged
    /// before it stay in their accumulators; when
    /// [`Backend::merges_in_order`] they are a prefix of the list. The
    /// default runs each stretch of consecutive items of one accumulator as
    /// one [`Backend::run_many`]. Errors: an index beyond `accs`.
    fn run_for(
        &mut self,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        check_targets(work, accs.len())?;
        let mut at = 0;
        while at < work.len() {
            let a = work[at].acc;
            let end = work[at..]
                .iter()
                .position(|w| w.acc != a)
                .map_or(work.len(), |n| at + n);
            let list: Vec<Work<'_>> = work[at..end].iter().map(|w| w.work.clone()).collect();
            self.run_many(&list, accs[a], progress)?;
            at = end;
        }
        Ok(())
    }

    /// True when, after a failed call, what this backend merged is a prefix
    /// of the call's realizations (so a run can say exactly which
    /// realizations it holds). Backends that deal work out of order say no.
    fn merges_in_order(&self) -> bool {
        true
    }

    /// Realizations this backend would like in one call to fill itself (the
    /// GPU: one full dispatch once its plan is known); the driver builds
    /// enough lattices ahead to offer them. 1 when it has no preference.
    fn preferred_work(&self) -> u64 {
        1
    }
}
