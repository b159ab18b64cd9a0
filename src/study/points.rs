//! Several ensembles (the points of a sweep, the panels of a figure) run as
//! one stream of work: the backend's work lists span the points, so the
//! end of one point and the start of the next share a dispatch (the GPU
//! packs them into one chunk, docs/gpu.md §7.3) and the CPU's threads work
//! on both side by side, instead of draining at every point.
//!
//! Input: the points' scenarios, in order. Output: each point's
//! [`Accumulator`] and [`RunStats`], handed to `finished` in point order as
//! soon as its last realization is merged — the same integers as one
//! [`super::measure_run`] per point, because every realization is solved
//! with its own point's lattice, medium and batch, and the accumulators are
//! integer sums.
//!
//! Why one stream, in point order, and not every point at once: a piece of
//! work takes about [`super::PIECE_SECONDS`] and is filled with the
//! realizations that come next in (point, realization) order, so points
//! still finish one after the other. A sweep checkpoints after each
//! finished point and loses only the point in progress when it is stopped
//! (Ctrl-C is honoured after each piece, as for a run); running all points
//! abreast would finish them all at the very end and lose every point on an
//! interrupt. On a device whose dispatch is larger than a point (a real GPU
//! runs 8 192 realizations per chunk, a sweep point often 2 000) a piece
//! spans several whole points, so they are solved together anyway.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use super::draws::DrawCache;
use super::{Prepared, RunStats, ahead, draws_ahead, next_piece, per_lattice};
use crate::backend::{Backend, Job, Work, WorkFor};
use crate::engine::ensemble::Accumulator;
use crate::engine::medium::Medium;
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::observer::Observer;
use crate::scenario::Scenario;
use crate::threads::Pool;

/// One point's run in progress.
struct Stream {
    index: usize,
    medium: Medium,
    per: u64,
    n: u64,
    acc: Accumulator,
    ahead: ahead::Ahead,
    max_window: usize,
    held: VecDeque<(u64, Prepared)>,
    stats: RunStats,
    clock: Instant,
    staged: bool,
}

impl Stream {
    /// Pre-flight of point `index` (its memory estimate) and its first
    /// lattice (built on `pool`; this thread waits); the others are built
    /// ahead on `pool`, which every open point and the backend share.
    /// Draws come from `cache`, shared with the other points of the same
    /// geometry.
    fn open(index: usize, sc: &Scenario, pool: &Pool, cache: &Arc<DrawCache>) -> Result<Stream> {
        crate::study::budget::check(sc)?;
        let grid = Grid::new(sc);
        let per = per_lattice(sc);
        let n = sc.ensemble.realizations;
        let lattices = n.div_ceil(per);
        let (first, first_built) = pool.install(|| cache.get(sc, &grid, 0));
        let stats = RunStats {
            nodes: first.lattice.nodes(),
            bonds: first.lattice.bonds.len(),
            lattices_drawn: 0,
            lattice_draws_built: u64::from(first_built),
            draw_wait_s: 0.0,
            draw_wait_max_s: 0.0,
            done: 0,
            elapsed_s: 0.0,
        };
        let max_window =
            crate::study::budget::lattices_ahead_here(sc, first.heap_bytes(), 2, super::MAX_AHEAD)
                .max(2);
        let window = pool.threads().clamp(1, max_window);
        let ahead = ahead::Ahead::new(sc, grid, 1..lattices, pool, window, first.heap_bytes())?
            .with_cache(cache.clone());
        Ok(Stream {
            index,
            medium: Medium::new(sc),
            per,
            n,
            acc: Accumulator::try_new(sc, grid)?,
            ahead,
            max_window,
            held: [(0, first)].into(),
            stats,
            clock: Instant::now(),
            staged: false,
        })
    }

    /// Takes realizations `[done, done + want)` (fewer at the point's end
    /// or beyond the draws the memory lets it hold) and holds their draws.
    fn take(&mut self, want: u64) -> Result<std::ops::Range<u64>> {
        let per = self.per;
        let done = self.stats.done;
        let span = (self.max_window as u64).saturating_mul(per);
        let limit = (done / per).saturating_mul(per).saturating_add(span);
        let range = done..done.saturating_add(want).min(self.n).min(limit);
        if range.is_empty() {
            return Ok(range);
        }
        let last = (range.end - 1) / per;
        while self
            .held
            .front()
            .is_some_and(|(i, _)| *i < range.start / per)
        {
            self.held.pop_front();
        }
        let waited = Instant::now();
        while self.held.back().is_none_or(|(i, _)| *i < last) {
            match self.ahead.take()? {
                Some(p) => self.held.push_back(p),
                None => return Err(Error::Runtime("lattice draws ran out (a bug)".into())),
            }
        }
        self.stats.add_draw_wait(waited.elapsed().as_secs_f64());
        self.stats.lattices_drawn = self.stats.lattices_drawn.max(last + 1);
        Ok(range)
    }

    /// The work items of `range` (taken before), one per draw.
    fn work<'a>(&'a self, range: &std::ops::Range<u64>, acc: usize, out: &mut Vec<WorkFor<'a>>) {
        let per = self.per;
        for (i, p) in &self.held {
            let r = range.start.max(i * per)..range.end.min((i + 1) * per);
            if r.start < r.end {
                out.push(WorkFor {
                    work: Work {
                        job: Job {
                            lattice: &p.lattice,
                            crossings: &p.crossings,
                            medium: &self.medium,
                        },
                        range: r,
                    },
                    acc,
                });
            }
        }
    }
}

/// What is done with each finished point: `(index, accumulator, stats,
/// backend)`. It runs on the run's pool (its analysis and files count
/// against the thread budget), so it is `Send`, and sees the backend's
/// facts ([`super::BackendFacts`]), not the backend.
pub(crate) type Finished<'f> =
    dyn FnMut(usize, Accumulator, RunStats, &super::BackendFacts) -> Result<()> + Send + 'f;

/// Runs the ensembles of `scs` as one stream (see the module docs) on
/// `backend`. `labels[i]` is shown as the stage when point i starts.
/// `finished(i, acc, stats, backend)` is called for each point, in order,
/// once all its realizations are merged; an error from it stops the stream.
/// `obs` is asked after each piece whether to stop ([`Error::Cancelled`]).
/// A backend failure is returned as it is; the points finished before it
/// were handed to `finished`, the point in progress is lost.
pub(crate) fn drive_points(
    scs: &[Scenario],
    labels: &[String],
    backend: &mut dyn Backend,
    obs: &dyn Observer,
    finished: &mut Finished<'_>,
) -> Result<()> {
    // One pool for the backend and the builders of every open point: the
    // run's thread budget holds for all of them together.
    let pool = super::builder_pool(backend)?;
    let threads = pool.threads();
    // Points with one geometry share their draws; the kept copies may take
    // an eighth of the memory the run may use.
    let budget = crate::study::budget::memory_limit_bytes().unwrap_or(16 << 30) / 8;
    let cache = Arc::new(DrawCache::new(scs, budget));
    let mut streams: VecDeque<Stream> = VecDeque::new();
    let mut next = 0usize;
    let mut piece = (backend.threads() as u64 * 2).max(1);
    loop {
        // Hand over finished points, in order.
        while streams.front().is_some_and(|s| s.stats.done >= s.n) {
            let mut s = streams.pop_front().expect("present");
            s.stats.elapsed_s = s.clock.elapsed().as_secs_f64();
            s.stats.lattices_drawn = s.n.div_ceil(s.per);
            s.stats.lattice_draws_built += s.ahead.built();
            drop(s.ahead);
            // On the pool, as all computing: this thread waits.
            let facts = super::BackendFacts::of(&*backend);
            let (index, acc, stats) = (s.index, s.acc, s.stats);
            pool.install(|| finished(index, acc, stats, &facts))?;
        }
        // Keep the next point open (its draws building) beside the current.
        while streams.len() < 2 && next < scs.len() {
            streams.push_back(Stream::open(next, &scs[next], &pool, &cache)?);
            next += 1;
        }
        if streams.is_empty() {
            return Ok(());
        }
        if obs.cancelled() {
            return Err(Error::Cancelled);
        }
        // Fill the piece in (point, realization) order.
        let mut ranges: Vec<(usize, std::ops::Range<u64>)> = Vec::new();
        let mut budget = piece;
        let mut at = 0usize;
        while budget > 0 {
            if at == streams.len() {
                if next >= scs.len() {
                    break;
                }
                streams.push_back(Stream::open(next, &scs[next], &pool, &cache)?);
                next += 1;
            }
            let s = &mut streams[at];
            let r = s.take(budget)?;
            budget -= r.end - r.start;
            let whole = r.end >= s.n;
            if !r.is_empty() {
                if !s.staged {
                    obs.stage(&labels[s.index]);
                    s.staged = true;
                }
                ranges.push((at, r));
            }
            if !whole {
                // Bounded by the draws held: the piece ends here.
                break;
            }
            at += 1;
        }
        let mut work: Vec<WorkFor<'_>> = Vec::new();
        let accs: Vec<&Accumulator> = ranges.iter().map(|(i, _)| &streams[*i].acc).collect();
        for (local, (i, r)) in ranges.iter().enumerate() {
            streams[*i].work(r, local, &mut work);
        }
        let t = Instant::now();
        let outcome = backend.run_for(&work, &accs, &|k| obs.advance(k));
        for notice in backend.notices() {
            obs.notice(notice);
        }
        outcome?;
        drop(work);
        drop(accs);
        let solved: u64 = ranges.iter().map(|(_, r)| r.end - r.start).sum();
        for (i, r) in ranges {
            streams[i].stats.done = r.end;
        }
        // The next piece and the draws held for the one after it, from the
        // measured rate (as a single run's pieces).
        let secs = t.elapsed().as_secs_f64().max(1e-6);
        let rate = solved as f64 / secs;
        piece = next_piece(rate, piece);
        for s in streams.iter_mut() {
            s.ahead.set_window(draws_ahead(
                rate,
                piece,
                backend.preferred_work(),
                s.per,
                threads,
                s.max_window,
            ));
        }
    }
}
