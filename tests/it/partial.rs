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

/// A stop that arrives during the final write: once the computation is
/// over, the first question (was the run stopped before its write?) is
/// answered no, every later one yes.
#[derive(Default)]
struct StopDuringWrite {
    ended: std::sync::atomic::AtomicBool,
    asked: std::sync::atomic::AtomicU64,
}

impl Observer for StopDuringWrite {
    fn end(&self) {
        self.ended.store(true, std::sync::atomic::Ordering::SeqCst);
    }
    fn cancelled(&self) -> bool {
        self.ended.load(std::sync::atomic::Ordering::SeqCst)
            && self.asked.fetch_add(1, std::sync::atomic::Ordering::SeqCst) > 0
    }
}

/// Every file of `dir`, by name, with its bytes.
fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// Names beside `out` that belong to it (`.NAME.*`).
fn beside(out: &std::path::Path) -> Vec<String> {
    let prefix = format!(".{}.", out.file_name().unwrap().to_string_lossy());
    let mut v: Vec<_> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    v.sort();
    v
}

/// A stop heard during the final write leaves OUT as it was (absent, or
/// the earlier result `--force` was to replace) and keeps every realization
/// in the checkpoint; `resume` then only writes, the same bytes as a run
/// that was never stopped. A `--force` run that fails part way keeps the
/// earlier complete result too, and its state beside it.
#[test]
fn a_stop_during_the_final_write_keeps_the_earlier_result_and_the_checkpoint() {
    use shearzone::study::{BackendChoice, EngineSpec, resume};
    let sc = scenario(
        "refraction",
        &[
            "ensemble.realizations=120",
            "lattice.redraw_every=40",
            "ensemble.batches=3",
        ],
    );
    let opts = RunOptions {
        engine: EngineSpec {
            choice: BackendChoice::Cpu,
            threads: 1,
            ..EngineSpec::default()
        },
        ..RunOptions::default()
    };
    let tmp = tempfile::tempdir().unwrap();
    let reference = tmp.path().join("reference");
    let mut cpu = CpuBackend::new(1).unwrap();
    run_on(&sc, &reference, &opts, &mut cpu, &Silent).unwrap();
    let exact = |a: &std::path::Path, b: &std::path::Path| {
        for f in [
            "counts.npy",
            "batch_counts.npy",
            "exit_histogram.npy",
            "exits.npy",
            "ensemble.bin",
        ] {
            assert_eq!(
                std::fs::read(a.join(f)).unwrap(),
                std::fs::read(b.join(f)).unwrap(),
                "{f}"
            );
        }
        let s = |d: &std::path::Path| -> serde_json::Value {
            serde_json::from_slice(&std::fs::read(d.join("summary.json")).unwrap()).unwrap()
        };
        assert_eq!(s(a)["lattice"], s(b)["lattice"]);
        assert_eq!(s(a)["complete"], true);
    };
    let kept = |e: Error, source_cancelled: bool| -> u64 {
        match e {
            Error::Kept {
                realizations,
                source,
                ..
            } => {
                assert_eq!(
                    matches!(*source, Error::Cancelled),
                    source_cancelled,
                    "{source:?}"
                );
                realizations
            }
            other => panic!("expected Error::Kept, got {other:?}"),
        }
    };

    // A fresh run: nothing at OUT, all 120 in the checkpoint, no temporary.
    let out = tmp.path().join("fresh");
    let e = run_on(&sc, &out, &opts, &mut cpu, &StopDuringWrite::default()).unwrap_err();
    assert_eq!(kept(e, true), 120);
    assert!(!out.exists());
    assert_eq!(beside(&out), [".fresh.partial"]);
    resume(&out, &opts, &Silent).unwrap();
    exact(&reference, &out);
    assert!(beside(&out).is_empty(), "{:?}", beside(&out));

    // `--force` over a complete result of another scenario: stopped during
    // the write, the earlier result stays byte for byte; resumed, the new
    // one replaces it.
    let other = scenario("refraction", &["ensemble.realizations=40"]);
    let out = tmp.path().join("forced");
    run_on(&other, &out, &opts, &mut cpu, &Silent).unwrap();
    let before = files(&out);
    let force = RunOptions {
        force: true,
        ..opts.clone()
    };
    let e = run_on(&sc, &out, &force, &mut cpu, &StopDuringWrite::default()).unwrap_err();
    assert_eq!(kept(e, true), 120);
    assert_eq!(files(&out), before, "the earlier result changed");
    // A plain run says how to finish the stopped one.
    let e = run_on(&sc, &out, &opts, &mut cpu, &Silent).unwrap_err();
    assert!(e.to_string().contains("shearzone resume"), "{e}");
    resume(&out, &opts, &Silent).unwrap();
    exact(&reference, &out);

    // `--force` over a complete result, the backend failing part way: the
    // earlier result stays, the 80 realizations finished wait beside it.
    let out = tmp.path().join("failed");
    run_on(&other, &out, &opts, &mut cpu, &Silent).unwrap();
    let before = files(&out);
    let mut failing = Failing {
        cpu: CpuBackend::new(1).unwrap(),
        fail_at: 80,
    };
    let e = run_on(&sc, &out, &force, &mut failing, &Silent).unwrap_err();
    assert!(e.to_string().contains("device lost (injected)"), "{e}");
    assert_eq!(kept(e, false), 80);
    assert_eq!(files(&out), before, "the earlier result changed");
    assert_eq!(beside(&out), [".failed.partial"]);
    resume(&out, &opts, &Silent).unwrap();
    exact(&reference, &out);
    assert!(beside(&out).is_empty());
}

/// Every file under `dir`, by path, with its bytes.
fn tree(dir: &std::path::Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(tree(&p));
        } else {
            v.push((p.clone(), std::fs::read(&p).unwrap()));
        }
    }
    v.sort();
    v
}

/// Asks to stop once the job announces `at` (and from then on); records
/// every phase announced.
struct StopAtPhase {
    at: shearzone::observer::Phase,
    seen: std::sync::Mutex<Vec<shearzone::observer::Phase>>,
}

impl StopAtPhase {
    fn new(at: shearzone::observer::Phase) -> Self {
        Self {
            at,
            seen: std::sync::Mutex::new(Vec::new()),
        }
    }
}

impl Observer for StopAtPhase {
    fn phase(&self, phase: shearzone::observer::Phase) {
        self.seen.lock().unwrap().push(phase);
    }
    fn cancelled(&self) -> bool {
        self.seen.lock().unwrap().contains(&self.at)
    }
}

/// A stop heard while a sweep writes its files (every point computed and
/// in its checkpoint) ends the write: OUT stays as it was — absent, or the
/// earlier complete sweep that `--force` was to replace —, the checkpoint
/// keeps every point and the kept point folders, and `resume` only writes,
/// the bytes of a sweep that was never stopped.
#[test]
fn a_stop_during_a_sweeps_write_keeps_its_checkpoint_and_resumes_exactly() {
    use shearzone::observer::Phase;
    use shearzone::study::sweep::{Gravity, SweepSpec, resume_sweep, sweep};
    let base = scenario("refraction", &["ensemble.realizations=60"]);
    let spec = SweepSpec {
        param: "layout.regions.0.phi_deg".into(),
        values: vec![50.0, 70.0],
        gravity: Gravity::Off,
        auto_geometry: true,
        figure_format: Default::default(),
        keep_points: true,
    };
    let tmp = tempfile::tempdir().unwrap();
    let mut cpu = CpuBackend::new(1).unwrap();
    let reference = tmp.path().join("reference");
    sweep(&base, &spec, None, &reference, false, &mut cpu, &Silent).unwrap();
    let same = |a: &std::path::Path, b: &std::path::Path| {
        for f in ["sweep.csv", "sweep.json", "sweep_part.json"] {
            assert_eq!(
                std::fs::read(a.join(f)).unwrap(),
                std::fs::read(b.join(f)).unwrap(),
                "{f}"
            );
        }
        for p in ["0-50", "1-70"] {
            for f in ["counts.npy", "ensemble.bin", "batch_counts.npy"] {
                let f = format!("points/{p}/{f}");
                assert_eq!(
                    std::fs::read(a.join(&f)).unwrap(),
                    std::fs::read(b.join(&f)).unwrap(),
                    "{f}"
                );
            }
        }
    };
    let stopped = |e: Error| match e {
        Error::SweepPartial {
            points_done,
            points,
            source,
            ..
        } => {
            assert!(matches!(*source, Error::Cancelled), "{source:?}");
            (points_done, points)
        }
        other => panic!("expected Error::SweepPartial, got {other:?}"),
    };
    for force in [false, true] {
        let out = tmp.path().join(format!("s{force}"));
        if force {
            // An earlier complete sweep of other values at OUT.
            let other = SweepSpec {
                values: vec![60.0],
                ..spec.clone()
            };
            sweep(&base, &other, None, &out, false, &mut cpu, &Silent).unwrap();
        }
        let before = force.then(|| tree(&out));
        let obs = StopAtPhase::new(Phase::WritingSweep);
        let e = sweep(&base, &spec, None, &out, force, &mut cpu, &obs).unwrap_err();
        assert_eq!(stopped(e), (2, 2));
        assert_eq!(*obs.seen.lock().unwrap(), [Phase::WritingSweep]);
        match &before {
            Some(b) => assert!(&tree(&out) == b, "the earlier sweep changed"),
            None => assert!(!out.exists()),
        }
        let partial = tmp.path().join(format!(".s{force}.partial"));
        assert!(partial.join("sweep.json").is_file());
        assert!(partial.join("points/1-70/counts.npy").is_file());
        assert_eq!(beside(&out), [format!(".s{force}.partial")]);
        let (_, rows, _) = resume_sweep(&out, None, &mut cpu, &Silent).unwrap();
        assert_eq!(rows.len(), 2);
        same(&reference, &out);
        assert!(beside(&out).is_empty(), "{:?}", beside(&out));
    }
}

/// A merge stopped part way writes nothing (a stop is heard between the
/// parts and during the write) and announces itself as a merge, so that
/// the stop's message says what a stop of a merge does.
#[test]
fn a_stopped_merge_writes_nothing_and_says_it_merges() {
    use shearzone::observer::Phase;
    let sc = scenario("refraction", &["ensemble.realizations=40"]);
    let tmp = tempfile::tempdir().unwrap();
    let part = tmp.path().join("part");
    let mut cpu = CpuBackend::new(1).unwrap();
    run_on(&sc, &part, &RunOptions::default(), &mut cpu, &Silent).unwrap();
    let out = tmp.path().join("merged");
    let obs = StopAtPhase::new(Phase::Merging);
    let e =
        shearzone::study::merge::merge(std::slice::from_ref(&part), &out, false, &obs).unwrap_err();
    assert!(matches!(e, Error::Cancelled), "{e:?}");
    assert_eq!(*obs.seen.lock().unwrap(), [Phase::Merging]);
    assert!(
        !out.exists() && beside(&out).is_empty(),
        "{:?}",
        beside(&out)
    );
    let obs = StopAtPhase::new(Phase::Analysing);
    let e = shearzone::study::analyse::analyse(&part, &[], Some(&out), false, &obs).unwrap_err();
    assert!(matches!(e, Error::Cancelled), "{e:?}");
    assert!(
        !out.exists() && beside(&out).is_empty(),
        "{:?}",
        beside(&out)
    );
}
