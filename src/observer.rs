//! Observer: how a long computation reports to whoever started it. The
//! library never prints; it tells an [`Observer`] how many realizations are
//! done, passes on notices (which backend `auto` chose, realizations left
//! out) and asks whether to stop. The `shearzone` binary's observer draws a
//! progress bar and prints notices on stderr; a library user passes
//! [`Silent`] or an observer of their own.

use std::sync::atomic::{AtomicBool, Ordering};

/// Something the user should know about a run; not an error.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Notice {
    /// A choice made for the user (e.g. the backend `auto` picked, and why).
    Info(String),
    /// Something that may affect the result (e.g. realizations left out).
    Warning(String),
}

impl std::fmt::Display for Notice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Notice::Info(m) => write!(f, "{m}"),
            Notice::Warning(m) => write!(f, "warning: {m}"),
        }
    }
}

/// What a job is doing, so that whoever asks it to stop can say what a
/// stop does now ([`Observer::phase`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Phase {
    /// Computing realizations (a run, a sweep's points, a calibration): a
    /// stop ends after the piece in progress and keeps what is finished.
    Computing,
    /// Writing a run's result while its checkpoint holds every realization
    /// finished: a stop ends the write and leaves OUT as it was.
    WritingRun,
    /// Writing a sweep's files (`sweep.csv`, `sweep.json`, the figures,
    /// the kept point folders) while its checkpoint holds every point: a
    /// stop ends the write and leaves OUT as it was.
    WritingSweep,
    /// Merging parts into one folder: a stop writes nothing and changes no
    /// part.
    Merging,
    /// Re-analysing a result folder: a stop writes nothing and leaves the
    /// folder as it was.
    Analysing,
}

/// Receives progress, notices and is asked about cancellation. Every method
/// has a do-nothing default. Called from the computing threads, so it is
/// `Sync`; calls are cheap and frequent (once per finished chunk).
pub trait Observer: Sync {
    /// A computation of `total` realizations begins (a run, or a whole sweep).
    fn begin(&self, total: u64) {
        let _ = total;
    }

    /// The part now being computed changed (a sweep point, a panel).
    fn stage(&self, label: &str) {
        let _ = label;
    }

    /// `n` more realizations are finished.
    fn advance(&self, n: u64) {
        let _ = n;
    }

    /// `n` realizations were restored from a checkpoint: done, but not by
    /// this process (a progress display counts them without a rate).
    fn restored(&self, n: u64) {
        self.advance(n);
    }

    /// The computation that [`Observer::begin`] announced is over.
    fn end(&self) {}

    /// The job now does `phase` (what a stop asked for from now on does);
    /// a job starts in [`Phase::Computing`].
    fn phase(&self, phase: Phase) {
        let _ = phase;
    }

    /// Something the user should know.
    fn notice(&self, notice: Notice) {
        let _ = notice;
    }

    /// True once the caller wants the computation to stop. It is checked
    /// between units of work; what finished before is kept.
    fn cancelled(&self) -> bool {
        false
    }
}

/// An observer that ignores everything and never cancels.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Observer for Silent {}

/// A cancellation flag that can be raised from another thread (a signal
/// handler's watcher, a UI), for observers that want one.
#[derive(Debug, Default)]
pub struct CancelFlag(AtomicBool);

impl CancelFlag {
    /// A lowered flag.
    pub const fn new() -> Self {
        Self(AtomicBool::new(false))
    }

    /// Asks the computation to stop.
    pub fn raise(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether [`CancelFlag::raise`] was called.
    pub fn is_raised(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Counting(std::sync::atomic::AtomicU64, CancelFlag);

    impl Observer for Counting {
        fn advance(&self, n: u64) {
            self.0.fetch_add(n, Ordering::Relaxed);
        }
        fn cancelled(&self) -> bool {
            self.1.is_raised()
        }
    }

    #[test]
    fn defaults_do_nothing_and_a_raised_flag_cancels() {
        let s = Silent;
        s.begin(10);
        s.advance(3);
        s.notice(Notice::Info("x".into()));
        s.phase(Phase::WritingRun);
        assert!(!s.cancelled());
        let c = Counting(Default::default(), CancelFlag::new());
        c.advance(2);
        c.advance(5);
        assert_eq!(c.0.load(Ordering::Relaxed), 7);
        assert!(!c.cancelled());
        c.1.raise();
        assert!(c.cancelled());
        assert_eq!(Notice::Warning("w".into()).to_string(), "warning: w");
    }
}
