//! A backend that fails part way (a lost GPU) must not throw away what it
//! finished: the run writes the realizations merged before the failure,
//! marks the summary incomplete and still reports the error.

use crate::common;

use std::ops::Range;

use common::scenario;
use shearzone::backend::{Backend, CpuBackend, Job};
use shearzone::engine::ensemble::Accumulator;
use shearzone::observer::{Observer, Silent};
use shearzone::study::{RunOptions, run_on};
use shearzone::{Error, Result};

/// The CPU backend, failing on any call that starts at or after realization
/// `fail_at`.
struct Failing {
    cpu: CpuBackend,
    fail_at: u64,
}

impl Backend for Failing {
    fn describe(&self) -> String {
        "failing test backend".into()
    }
    fn name(&self) -> &'static str {
        "gpu"
    }
    fn threads(&self) -> usize {
        1
    }
    fn run(
        &mut self,
        job: Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        if range.start >= self.fail_at {
            // A runtime error of any kind: the test must not need the gpu feature.
            return Err(Error::Runtime("device lost (injected)".into()));
        }
        self.cpu.run(job, range, acc, progress)
    }
}

#[test]
fn a_failure_part_way_writes_what_was_finished() {
    // Three point sets of 40 realizations; the backend dies on the third.
    let sc = scenario(
        "refraction",
        &[
            "ensemble.realizations=120",
            "lattice.redraw_every=40",
            "ensemble.batches=3",
        ],
    );
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("partial");
    let mut b = Failing {
        cpu: CpuBackend::new(1).unwrap(),
        fail_at: 80,
    };
    let err = run_on(&sc, &out, &RunOptions::default(), &mut b, &Silent).unwrap_err();
    // The error keeps its type: a calling program can tell what happened.
    match &err {
        Error::Partial {
            realizations,
            source,
            ..
        } => {
            assert_eq!(*realizations, 80);
            assert!(matches!(**source, Error::Runtime(_)), "{source:?}");
        }
        other => panic!("expected Error::Partial, got {other:?}"),
    }
    let err = err.to_string();
    assert!(err.contains("device lost (injected)"), "{err}");
    assert!(err.contains("80 realizations"), "{err}");
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["complete"], false);
    assert_eq!(s["realizations"], 80);
    assert!(s["error"].as_str().unwrap().contains("injected"));
    // The partial counts equal a complete run of the same 80 realizations.
    let full = scenario(
        "refraction",
        &[
            "ensemble.realizations=80",
            "lattice.redraw_every=40",
            "ensemble.batches=2",
        ],
    );
    let out2 = tmp.path().join("full");
    let mut cpu = CpuBackend::new(1).unwrap();
    run_on(&full, &out2, &RunOptions::default(), &mut cpu, &Silent).unwrap();
    assert_eq!(
        std::fs::read(out.join("counts.npy")).unwrap(),
        std::fs::read(out2.join("counts.npy")).unwrap()
    );
    // A failure before anything finished writes nothing.
    let out3 = tmp.path().join("nothing");
    let mut b = Failing {
        cpu: CpuBackend::new(1).unwrap(),
        fail_at: 0,
    };
    assert!(run_on(&sc, &out3, &RunOptions::default(), &mut b, &Silent).is_err());
    assert!(!out3.exists());
}

/// Cancels once `after` realizations are done.
struct CancelAfter {
    done: std::sync::atomic::AtomicU64,
    after: u64,
}

impl Observer for CancelAfter {
    fn advance(&self, n: u64) {
        self.done.fetch_add(n, std::sync::atomic::Ordering::SeqCst);
    }
    fn cancelled(&self) -> bool {
        self.done.load(std::sync::atomic::Ordering::SeqCst) >= self.after
    }
}

#[test]
fn a_cancelled_run_writes_the_lattices_it_finished() {
    let sc = scenario(
        "refraction",
        &[
            "ensemble.realizations=120",
            "lattice.redraw_every=40",
            "ensemble.batches=3",
        ],
    );
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cancelled");
    let obs = CancelAfter {
        done: Default::default(),
        after: 40,
    };
    let mut cpu = CpuBackend::new(1).unwrap();
    // Pieces span lattice draws: the run stops after the piece in progress,
    // somewhere past the 40 realizations that asked it to.
    let done = match run_on(&sc, &out, &RunOptions::default(), &mut cpu, &obs).unwrap_err() {
        Error::Partial {
            realizations,
            source,
            ..
        } => {
            assert!((40..120).contains(&realizations), "{realizations}");
            assert!(matches!(*source, Error::Cancelled), "{source:?}");
            realizations
        }
        other => panic!("expected Error::Partial, got {other:?}"),
    };
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["complete"], false);
    assert_eq!(s["realizations"], done);
    // Exactly those realizations: the counts of a complete run of `done`.
    let full = scenario(
        "refraction",
        &[
            &format!("ensemble.realizations={done}"),
            "lattice.redraw_every=40",
            "ensemble.batches=3",
        ],
    );
    let out2 = tmp.path().join("full");
    run_on(&full, &out2, &RunOptions::default(), &mut cpu, &Silent).unwrap();
    assert_eq!(
        std::fs::read(out.join("counts.npy")).unwrap(),
        std::fs::read(out2.join("counts.npy")).unwrap()
    );
}
