//! Lattices built ahead, on the run's thread pool, handed out in order.
//!
//! Input: a scenario, its grid, a range of lattice draws and the run's
//! [`Pool`]. Output: the [`Prepared`] lattices (graph and crossing table)
//! in increasing index order. Building an isotropic lattice (points,
//! Delaunay, crossings) takes tens of milliseconds, so one builder thread
//! caps a fast device; here every draw is a task spawned onto the pool the
//! backend computes on (so builders and solver share one thread budget,
//! [`crate::threads`]: up to the pool's threads build at once when the
//! backend leaves them idle), and at most `window` draws are held (built or
//! being built) beyond the ones taken, which bounds the memory
//! ([`crate::study::budget::lattices_ahead`]). Lattice i is a pure function of
//! (scenario, i), so building ahead, in any order and on any thread,
//! changes no result.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

use super::draws::DrawCache;
use super::{Prepared, prepare};
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::scenario::Scenario;
use crate::threads::Pool;

/// A built draw and whether it was built here rather than copied from
/// the [`DrawCache`], or `None` when its builder panicked.
type Built = (u64, Option<(Prepared, bool)>);

/// Lattice draws `next..end`, built ahead in parallel.
pub struct Ahead {
    sc: Arc<Scenario>,
    grid: Grid,
    pool: Pool,
    tx: Sender<Built>,
    rx: Mutex<Receiver<Built>>,
    /// Draws that arrived but were not taken yet.
    ready: BTreeMap<u64, (Prepared, bool)>,
    /// Next draw to hand out.
    next: u64,
    /// Next draw to start building.
    spawned: u64,
    end: u64,
    window: usize,
    stop: Arc<AtomicBool>,
    /// Draws shared with other points, if any.
    cache: Option<Arc<DrawCache>>,
    /// Draws taken so far that were built for this range (not copied).
    built: u64,
    /// Heap bytes of one draw, reserved fallibly before each is started.
    draw_bytes: u64,
}

impl Ahead {
    /// Draws `range` of `sc` on `grid`, built on `pool` (shared: several
    /// `Ahead`s and a backend may use one pool), holding at most `window`
    /// (≥ 1) draws not yet taken. [`Ahead::take`] must not be called from
    /// a thread of `pool` (it waits for the pool's builds). `draw_bytes`
    /// (the heap bytes of one draw, [`Prepared::heap_bytes`]) is reserved
    /// fallibly before each build starts, since the lattice builder's own
    /// allocations cannot fail softly: a draw ahead that does not fit is
    /// not started yet (fewer draws are held), and the draw needed next
    /// that does not fit is [`Error::OutOfMemory`] instead of an abort.
    pub fn new(
        sc: &Scenario,
        grid: Grid,
        range: std::ops::Range<u64>,
        pool: &Pool,
        window: usize,
        draw_bytes: u64,
    ) -> Result<Self> {
        let (tx, rx) = channel();
        Ok(Ahead {
            sc: Arc::new(sc.clone()),
            grid,
            pool: pool.clone(),
            tx,
            rx: Mutex::new(rx),
            ready: BTreeMap::new(),
            next: range.start,
            spawned: range.start,
            end: range.end,
            window: window.max(1),
            stop: Arc::new(AtomicBool::new(false)),
            cache: None,
            built: 0,
            draw_bytes,
        })
    }

    /// Takes the draws from `cache` (shared with other points) instead of
    /// building each one here.
    pub fn with_cache(mut self, cache: Arc<DrawCache>) -> Self {
        self.cache = Some(cache);
        self
    }

    /// Draws handed out so far that were built for them, not copied from
    /// another point's build.
    pub fn built(&self) -> u64 {
        self.built
    }

    /// Threads of the pool the draws are built on.
    pub fn threads(&self) -> usize {
        self.pool.threads()
    }

    /// Draws held at most (built or being built, not yet taken).
    pub fn window(&self) -> usize {
        self.window
    }

    /// Changes the number of draws held (≥ 1); takes effect with the next
    /// [`Ahead::take`].
    pub fn set_window(&mut self, window: usize) {
        self.window = window.max(1);
    }

    /// Starts builds until `window` draws are held or all are started, or
    /// until one's memory cannot be reserved: an error only when that is
    /// the draw needed next (nothing of it is held or being built).
    fn fill(&mut self) -> Result<()> {
        while self.spawned < self.end && (self.spawned - self.next) < self.window as u64 {
            let mut room: Vec<u8> = Vec::new();
            if let Err(e) = Error::try_reserve(
                &mut room,
                usize::try_from(self.draw_bytes).unwrap_or(usize::MAX),
                &format!("lattice draw {} (built ahead)", self.spawned),
            ) {
                if self.spawned == self.next {
                    return Err(e);
                }
                break;
            }
            drop(room);
            let (sc, grid, tx, stop, cache) = (
                self.sc.clone(),
                self.grid,
                self.tx.clone(),
                self.stop.clone(),
                self.cache.clone(),
            );
            let i = self.spawned;
            self.pool.spawn(move || {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                let built =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match &cache {
                        Some(c) => c.get(&sc, &grid, i),
                        None => (prepare(&sc, &grid, i), true),
                    }));
                // The receiver is gone when the run stopped: nothing to do.
                let _ = tx.send((i, built.ok()));
            });
            self.spawned += 1;
        }
        Ok(())
    }

    /// The next draw in order (waits for it: a thread that only waits,
    /// while the pool builds). `None` after the last one.
    pub fn take(&mut self) -> Result<Option<(u64, Prepared)>> {
        if self.next >= self.end {
            return Ok(None);
        }
        self.fill()?;
        let want = self.next;
        while !self.ready.contains_key(&want) {
            let rx = self.rx.get_mut().expect("receiver lock");
            let (i, built) = rx
                .recv()
                .map_err(|_| Error::Runtime("lattice builder threads stopped".into()))?;
            let p = built
                .ok_or_else(|| Error::Runtime(format!("building lattice {i} panicked (a bug)")))?;
            self.ready.insert(i, p);
        }
        let (p, built) = self.ready.remove(&want).expect("present");
        self.built += u64::from(built);
        self.next += 1;
        // The draw after it is asked for again at the next take.
        let _ = self.fill();
        Ok(Some((want, p)))
    }
}

impl Drop for Ahead {
    /// Builds not yet started are skipped; running ones finish on their own.
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_come_in_order_and_equal_a_direct_build() {
        let sc = Scenario::preset(
            "refraction",
            &[
                "cell.width_cm=1.2".into(),
                "cell.height_cm=1.0".into(),
                "lattice.redraw_every=3".into(),
            ],
        )
        .unwrap();
        let grid = Grid::new(&sc);
        let pool = Pool::with_threads(3).unwrap();
        let mut a = Ahead::new(&sc, grid, 2..9, &pool, 2, 1 << 20).unwrap();
        assert_eq!((a.threads(), a.window()), (3, 2));
        let mut got = Vec::new();
        while let Some((i, p)) = a.take().unwrap() {
            // Never more than the window held beyond what was taken.
            assert!(a.spawned - a.next <= 2);
            let direct = prepare(&sc, &grid, i);
            assert_eq!(p.lattice.pos, direct.lattice.pos);
            assert_eq!(p.crossings.cells, direct.crossings.cells);
            got.push(i);
        }
        assert_eq!(got, (2..9).collect::<Vec<_>>());
        assert!(a.take().unwrap().is_none());
    }

    /// A draw whose memory the allocator cannot give is an error naming
    /// it, not an abort (half the address space cannot be reserved).
    #[test]
    fn a_draw_that_does_not_fit_is_an_error() {
        let sc = Scenario::preset("homogeneous", &["lattice.redraw_every=3".into()]).unwrap();
        let pool = Pool::with_threads(1).unwrap();
        let mut a = Ahead::new(&sc, Grid::new(&sc), 1..4, &pool, 2, u64::MAX >> 2).unwrap();
        let e = a.take().err().expect("refused");
        assert!(matches!(e, Error::OutOfMemory { .. }), "{e:?}");
        assert!(
            e.to_string().contains("lattice draw 1 (built ahead)"),
            "{e}"
        );
    }
}
