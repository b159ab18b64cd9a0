//! Multi: every device of a workstation as one backend. The realizations of
//! each call (a work list of one or many lattice draws) are cut into work
//! units (whole blocks of `lattice.redraw_every` realizations, never
//! straddling a batch) and dealt out dynamically, one thread per device: a
//! fast GPU takes more units than a slow one or the CPU. A device takes as
//! many consecutive units at once as it wants for one call
//! ([`Backend::preferred_work`]), so a GPU packs several draws per dispatch.
//!
//! A unit is atomic: it is solved into a private accumulator and added to
//! the run's only when it completed, so when a device fails (a lost GPU) its
//! unfinished unit goes back to the queue and another device solves it, with
//! a notice in `details()`; the failed device takes no more work. Because all
//! accumulators are integer sums, the result is byte-identical to a
//! single-device run whatever the dealing. Only when every device has failed
//! does a call fail.

use std::collections::VecDeque;
use std::ops::Range;
use std::sync::{Condvar, Mutex};

use super::{Backend, Job, Work, WorkFor, check_targets};
use crate::engine::ensemble::Accumulator;
use crate::error::{Error, Result};
use crate::threads::Pool;

/// One device's worker.
struct Worker {
    label: String,
    backend: Box<dyn Backend>,
    realizations: u64,
    lost: Option<String>,
    /// Whether the loss was handed to [`Backend::notices`].
    announced: bool,
}

/// Several backends dealt work units dynamically.
pub struct MultiBackend {
    workers: Vec<Worker>,
}

impl MultiBackend {
    /// Backends with the labels they report under (e.g. `#0 NVIDIA H100`,
    /// `cpu`). At least one.
    pub fn new(backends: Vec<(String, Box<dyn Backend>)>) -> Result<Self> {
        if backends.is_empty() {
            return Err(Error::Usage("--device: no device given".into()));
        }
        Ok(Self {
            workers: backends
                .into_iter()
                .map(|(label, backend)| Worker {
                    label,
                    backend,
                    realizations: 0,
                    lost: None,
                    announced: true,
                })
                .collect(),
        })
    }

    /// Realizations each device solved so far, with its label.
    pub fn realizations_per_device(&self) -> Vec<(String, u64)> {
        self.workers
            .iter()
            .map(|w| (w.label.clone(), w.realizations))
            .collect()
    }
}

impl Backend for MultiBackend {
    fn describe(&self) -> String {
        let names: Vec<String> = self.workers.iter().map(|w| w.backend.describe()).collect();
        format!("{} devices: {}", self.workers.len(), names.join(" + "))
    }

    fn name(&self) -> &'static str {
        "multi"
    }

    /// The host threads of all devices: a pool the devices share (as
    /// `open_backend` opens them, on the run's one pool) counts once.
    fn threads(&self) -> usize {
        let mut pools: Vec<&Pool> = Vec::new();
        let mut n = 0;
        for w in &self.workers {
            match w.backend.pool() {
                Some(p) if pools.iter().any(|q| q.same(p)) => {}
                Some(p) => {
                    pools.push(p);
                    n += p.threads();
                }
                None => n += w.backend.threads(),
            }
        }
        n
    }

    /// The first device's pool (all devices share it when `open_backend`
    /// opened them).
    fn pool(&self) -> Option<&Pool> {
        self.workers.iter().find_map(|w| w.backend.pool())
    }

    fn details(&self) -> serde_json::Value {
        serde_json::json!({
            "devices": self.workers.iter().map(|w| serde_json::json!({
                "device": w.label,
                "backend": w.backend.describe(),
                "realizations": w.realizations,
                "lost": w.lost,
                "details": w.backend.details(),
            })).collect::<Vec<_>>(),
        })
    }

    /// Units are dealt dynamically: after a failure the merged ones need
    /// not be a prefix.
    fn merges_in_order(&self) -> bool {
        false
    }

    /// A device lost since the last call, once: which, why, and who
    /// takes its work.
    fn notices(&mut self) -> Vec<crate::observer::Notice> {
        let left = self.workers.iter().filter(|w| w.lost.is_none()).count();
        let mut out = Vec::new();
        for w in self.workers.iter_mut().filter(|w| !w.announced) {
            w.announced = true;
            out.push(crate::observer::Notice::Warning(format!(
                "device {} ({}) was lost after {} realizations: {}; {}",
                w.label,
                w.backend.describe(),
                w.realizations,
                w.lost.as_deref().unwrap_or("unknown error"),
                if left == 0 {
                    "no device is left".to_string()
                } else {
                    format!(
                        "its work goes to the {left} other device{} (summary.json: \
                         backend_info.devices)",
                        if left == 1 { "" } else { "s" }
                    )
                }
            )));
        }
        out
    }

    fn reset_timings(&mut self) {
        for w in &mut self.workers {
            w.backend.reset_timings();
        }
    }

    fn preferred_work(&self) -> u64 {
        self.workers
            .iter()
            .filter(|w| w.lost.is_none())
            .map(|w| w.backend.preferred_work())
            .sum::<u64>()
            .max(1)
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

    fn run_many(
        &mut self,
        work: &[Work<'_>],
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.run_for(&WorkFor::all_to_first(work), &[acc], progress)
    }

    /// One queue of units over every accumulator: a device's call may span
    /// several (the points of a sweep); each unit is solved into a private
    /// accumulator of its own target and absorbed when the call succeeded.
    fn run_for(
        &mut self,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        check_targets(work, accs.len())?;
        let units: VecDeque<(usize, Range<u64>)> = work
            .iter()
            .enumerate()
            .flat_map(|(i, w)| {
                accs[w.acc]
                    .chunks(w.work.range.clone(), u64::MAX)
                    .map(move |r| (i, r))
            })
            .collect();
        // The queue, the number of devices holding units, and the number
        // that have taken none yet in this call: a device stops only when
        // the queue is empty and nobody can give units back. Every device
        // works: one that has taken none takes at most its share of what is
        // queued, and the others leave it a unit.
        let live = self.workers.iter().filter(|w| w.lost.is_none()).count();
        let queue = Mutex::new((units, 0usize, live));
        let changed = Condvar::new();
        let last_error: Mutex<Option<Error>> = Mutex::new(None);
        let pool = self.pool().cloned();
        let pool = pool.as_ref();
        // One thread per device that only deals units and waits: for the
        // queue, and for its device, whose computing runs on the pool (the
        // CPU's solving, a GPU's host work); units are absorbed on the pool.
        std::thread::scope(|s| {
            for w in self.workers.iter_mut().filter(|w| w.lost.is_none()) {
                let (queue, changed, last_error) = (&queue, &changed, &last_error);
                s.spawn(move || {
                    let mut fresh = true;
                    loop {
                        // As many consecutive units as this device wants.
                        let want = w.backend.preferred_work().max(1);
                        let mut taken: Vec<(usize, Range<u64>)> = Vec::new();
                        {
                            let mut q = queue.lock().expect("queue");
                            // Units left for the devices yet to take any.
                            let keep = |q: &(VecDeque<_>, usize, usize)| {
                                if fresh { 0 } else { q.2 }
                            };
                            while q.0.len() <= keep(&q) && !(q.0.is_empty() && q.1 == 0) {
                                q = changed.wait(q).expect("queue");
                            }
                            let most = if fresh {
                                q.0.len().div_ceil(q.2.max(1))
                            } else {
                                q.0.len().saturating_sub(q.2)
                            };
                            let mut n = 0;
                            while n < want
                                && taken.len() < most
                                && let Some(u) = q.0.pop_front()
                            {
                                n += u.1.end - u.1.start;
                                taken.push(u);
                            }
                            if taken.is_empty() {
                                break;
                            }
                            q.1 += 1;
                            if fresh {
                                fresh = false;
                                q.2 -= 1;
                                drop(q);
                                changed.notify_all();
                            }
                        }
                        // A private accumulator per target the units touch.
                        let mut targets: Vec<usize> = Vec::new();
                        let list: Vec<WorkFor<'_>> = taken
                            .iter()
                            .map(|(i, r)| {
                                let a = work[*i].acc;
                                let local =
                                    targets.iter().position(|&t| t == a).unwrap_or_else(|| {
                                        targets.push(a);
                                        targets.len() - 1
                                    });
                                WorkFor {
                                    work: Work {
                                        job: work[*i].work.job,
                                        range: r.clone(),
                                    },
                                    acc: local,
                                }
                            })
                            .collect();
                        // Reserved fallibly: memory that runs out fails the
                        // unit like a device error (the units go back).
                        let n: u64 = taken.iter().map(|(_, r)| r.end - r.start).sum();
                        let outcome = targets
                            .iter()
                            .map(|&a| accs[a].try_empty_like())
                            .collect::<Result<Vec<Accumulator>>>()
                            .and_then(|own| {
                                let own_refs: Vec<&Accumulator> = own.iter().collect();
                                w.backend.run_for(&list, &own_refs, &|_| {})?;
                                Ok(own)
                            });
                        let mut q = queue.lock().expect("queue");
                        q.1 -= 1;
                        match outcome {
                            Ok(own) => {
                                drop(q);
                                changed.notify_all();
                                let absorb = || {
                                    for (&a, o) in targets.iter().zip(&own) {
                                        accs[a].absorb(o).expect("same shape by construction");
                                    }
                                };
                                match pool {
                                    Some(p) => p.install(absorb),
                                    None => absorb(),
                                }
                                w.realizations += n;
                                progress(n);
                            }
                            Err(e) => {
                                // Give the units back; this device takes no more.
                                for u in taken.into_iter().rev() {
                                    q.0.push_front(u);
                                }
                                drop(q);
                                changed.notify_all();
                                w.lost = Some(e.to_string());
                                w.announced = false;
                                *last_error.lock().expect("error") = Some(e);
                                break;
                            }
                        }
                    }
                });
            }
        });
        let (left, _, _) = queue.into_inner().expect("queue");
        if left.is_empty() {
            return Ok(());
        }
        // Every device has failed and work is left.
        Err(last_error
            .into_inner()
            .expect("error")
            .unwrap_or_else(|| Error::Runtime("no device left to run on".into())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::CpuBackend;
    use crate::engine::medium::Medium;
    use crate::engine::raster::Grid;
    use crate::scenario::Scenario;

    /// The CPU backend, failing from its `fail_after`-th unit on.
    struct Flaky {
        cpu: CpuBackend,
        calls: usize,
        fail_after: usize,
    }

    impl Backend for Flaky {
        fn describe(&self) -> String {
            "flaky".into()
        }
        fn name(&self) -> &'static str {
            "flaky"
        }
        fn threads(&self) -> usize {
            1
        }
        fn run(
            &mut self,
            job: Job<'_>,
            range: Range<u64>,
            acc: &Accumulator,
            p: &(dyn Fn(u64) + Sync),
        ) -> Result<()> {
            self.calls += 1;
            if self.calls > self.fail_after {
                // Merge half of the unit first: a real device may fail part way.
                let half = range.start..(range.start + range.end) / 2;
                self.cpu.run(job, half, acc, p)?;
                return Err(Error::Runtime("device lost (injected)".into()));
            }
            self.cpu.run(job, range, acc, p)
        }
    }

    fn run_with(
        sc: &Scenario,
        backend: &mut dyn Backend,
    ) -> Result<crate::engine::ensemble::EnsembleResult> {
        let grid = Grid::new(sc);
        let p = crate::engine::draw::prepare(sc, &grid, 0);
        let medium = Medium::new(sc);
        let job = Job {
            lattice: &p.lattice,
            crossings: &p.crossings,
            medium: &medium,
        };
        let acc = Accumulator::new(sc, grid);
        backend.run(job, 0..sc.ensemble.realizations, &acc, &|_| {})?;
        Ok(acc.finish())
    }

    /// 240 realizations on square8 lattices redrawn every 20, in 3 batches.
    fn square_cell() -> Scenario {
        Scenario::preset("homogeneous", &[])
            .unwrap()
            .derive(|s| {
                s.ensemble.realizations = 240;
                s.lattice.kind = crate::scenario::LatticeKind::Square8;
                s.lattice.redraw_every = Some(20);
                s.ensemble.batches = 3;
            })
            .unwrap()
    }

    #[test]
    fn a_lost_device_hands_its_units_to_the_others_and_the_result_is_unchanged() {
        let sc = square_cell();
        let reference = run_with(&sc, &mut CpuBackend::new(1).unwrap()).unwrap();
        let mut multi = MultiBackend::new(vec![
            (
                "flaky".into(),
                Box::new(Flaky {
                    cpu: CpuBackend::new(1).unwrap(),
                    calls: 0,
                    fail_after: 2,
                }) as Box<dyn Backend>,
            ),
            ("cpu".into(), Box::new(CpuBackend::new(1).unwrap())),
        ])
        .unwrap();
        let got = run_with(&sc, &mut multi).unwrap();
        assert_eq!(got, reference);
        let per = multi.realizations_per_device();
        assert_eq!(per[0].1, 40, "the flaky device finished two units of 20");
        assert_eq!(per[0].1 + per[1].1, 240);
        assert!(multi.details()["devices"][0]["lost"].is_string());
        // The loss is told once, naming the device and who takes over.
        let told = multi.notices();
        assert_eq!(told.len(), 1, "{told:?}");
        let text = told[0].to_string();
        assert!(
            text.contains("device flaky") && text.contains("after 40 realizations"),
            "{text}"
        );
        assert!(text.contains("the 1 other device "), "{text}");
        assert!(multi.notices().is_empty());
        // With every device lost, the call fails.
        let mut dead = MultiBackend::new(vec![(
            "flaky".into(),
            Box::new(Flaky {
                cpu: CpuBackend::new(1).unwrap(),
                calls: 0,
                fail_after: 0,
            }) as Box<dyn Backend>,
        )])
        .unwrap();
        assert!(run_with(&sc, &mut dead).is_err());
    }

    /// A device that wants every realization at once (a GPU's full
    /// dispatch) still leaves the others their share: each device of the
    /// list solves some, and the result is one CPU's.
    #[test]
    fn every_device_works_however_much_one_wants() {
        struct Greedy(CpuBackend);
        impl Backend for Greedy {
            fn describe(&self) -> String {
                "greedy".into()
            }
            fn name(&self) -> &'static str {
                "greedy"
            }
            fn threads(&self) -> usize {
                1
            }
            fn preferred_work(&self) -> u64 {
                u64::MAX
            }
            fn run(
                &mut self,
                job: Job<'_>,
                range: Range<u64>,
                acc: &Accumulator,
                p: &(dyn Fn(u64) + Sync),
            ) -> Result<()> {
                self.0.run(job, range, acc, p)
            }
        }
        let sc = square_cell();
        let reference = run_with(&sc, &mut CpuBackend::new(1).unwrap()).unwrap();
        let mut multi = MultiBackend::new(vec![
            (
                "greedy".into(),
                Box::new(Greedy(CpuBackend::new(1).unwrap())) as Box<dyn Backend>,
            ),
            ("a".into(), Box::new(CpuBackend::new(1).unwrap())),
            ("b".into(), Box::new(CpuBackend::new(1).unwrap())),
        ])
        .unwrap();
        assert_eq!(run_with(&sc, &mut multi).unwrap(), reference);
        let per = multi.realizations_per_device();
        assert!(per.iter().all(|(_, n)| *n > 0), "{per:?}");
        assert_eq!(per.iter().map(|(_, n)| n).sum::<u64>(), 240);
        assert!(multi.notices().is_empty());
    }

    /// A work list of many draws is dealt over the devices as one queue
    /// (no device waits at a draw boundary), units handed back by a failing
    /// device included, and the result equals one CPU's.
    #[test]
    fn a_work_list_of_many_draws_is_dealt_as_one_queue() {
        let sc = Scenario::preset(
            "refraction",
            &[
                "cell.width_cm=1.2".into(),
                "cell.height_cm=1.0".into(),
                "ensemble.realizations=50".into(),
                "lattice.redraw_every=5".into(),
                "ensemble.batches=3".into(),
            ],
        )
        .unwrap();
        let grid = Grid::new(&sc);
        let medium = Medium::new(&sc);
        let preps: Vec<_> = (0..10)
            .map(|i| crate::engine::draw::prepare(&sc, &grid, i))
            .collect();
        let work: Vec<Work<'_>> = preps
            .iter()
            .enumerate()
            .map(|(i, p)| Work {
                job: Job {
                    lattice: &p.lattice,
                    crossings: &p.crossings,
                    medium: &medium,
                },
                range: 5 * i as u64..5 * i as u64 + 5,
            })
            .collect();
        let reference = Accumulator::new(&sc, grid);
        CpuBackend::new(1)
            .unwrap()
            .run_many(&work, &reference, &|_| {})
            .unwrap();
        let mut multi = MultiBackend::new(vec![
            (
                "flaky".into(),
                Box::new(Flaky {
                    cpu: CpuBackend::new(1).unwrap(),
                    calls: 0,
                    fail_after: 3,
                }) as Box<dyn Backend>,
            ),
            ("cpu".into(), Box::new(CpuBackend::new(1).unwrap())),
        ])
        .unwrap();
        let got = Accumulator::new(&sc, grid);
        let done = std::sync::atomic::AtomicU64::new(0);
        multi
            .run_many(&work, &got, &|n| {
                done.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
            })
            .unwrap();
        assert_eq!(done.into_inner(), 50);
        assert_eq!(got.to_bytes(), reference.to_bytes());
        let per = multi.realizations_per_device();
        assert!(per[0].1 <= 15, "at most three units before the failure");
        assert_eq!(per[0].1 + per[1].1, 50);
    }

    /// Devices on one shared pool count its threads once (the run's
    /// budget); devices with pools of their own add up. On one shared pool
    /// the result is still one CPU's.
    #[test]
    fn a_shared_pool_counts_once_and_changes_no_result() {
        let pool = Pool::with_threads(2).unwrap();
        let mut shared = MultiBackend::new(vec![
            (
                "a".into(),
                Box::new(CpuBackend::with_pool(pool.clone())) as Box<dyn Backend>,
            ),
            ("b".into(), Box::new(CpuBackend::with_pool(pool.clone()))),
        ])
        .unwrap();
        assert_eq!(shared.threads(), 2);
        assert!(shared.pool().unwrap().same(&pool));
        let own = MultiBackend::new(vec![
            (
                "a".into(),
                Box::new(CpuBackend::new(2).unwrap()) as Box<dyn Backend>,
            ),
            ("b".into(), Box::new(CpuBackend::new(1).unwrap())),
        ])
        .unwrap();
        assert_eq!(own.threads(), 3);
        let sc = Scenario::preset("homogeneous", &[])
            .unwrap()
            .derive(|s| {
                s.ensemble.realizations = 120;
                s.lattice.kind = crate::scenario::LatticeKind::Square8;
                s.lattice.redraw_every = Some(10);
                s.ensemble.batches = 3;
            })
            .unwrap();
        let reference = run_with(&sc, &mut CpuBackend::new(1).unwrap()).unwrap();
        assert_eq!(run_with(&sc, &mut shared).unwrap(), reference);
    }
}
