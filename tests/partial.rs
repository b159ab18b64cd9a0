//! A backend that fails part way (a lost GPU) must not throw away what it
//! finished: the run writes the realizations merged before the failure,
//! marks the summary incomplete and still reports the error.

mod common;

use std::ops::Range;

use common::scenario;
use shearzone::app::run_on;
use shearzone::backend::{Backend, CpuBackend, Job};
use shearzone::ensemble::Accumulator;
use shearzone::error::GpuError;
use shearzone::{Error, Result};

/// The CPU backend, failing from its `fail_at`-th call on.
struct Failing {
    cpu: CpuBackend,
    calls: usize,
    fail_at: usize,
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
        self.calls += 1;
        if self.calls >= self.fail_at {
            return Err(Error::Gpu(GpuError::DeviceLost {
                detail: "injected".into(),
            }));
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
        calls: 0,
        fail_at: 3,
    };
    let err = run_on(&sc, &out, false, true, &mut b)
        .unwrap_err()
        .to_string();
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
    run_on(&full, &out2, false, true, &mut cpu).unwrap();
    assert_eq!(
        std::fs::read(out.join("counts.npy")).unwrap(),
        std::fs::read(out2.join("counts.npy")).unwrap()
    );
    // A failure before anything finished writes nothing.
    let out3 = tmp.path().join("nothing");
    let mut b = Failing {
        cpu: CpuBackend::new(1).unwrap(),
        calls: 0,
        fail_at: 1,
    };
    assert!(run_on(&sc, &out3, false, true, &mut b).is_err());
    assert!(!out3.exists());
}
