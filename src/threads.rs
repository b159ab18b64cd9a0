//! The thread budget of a run: how many threads may compute at once, where
//! that number came from, and the one pool of that many threads that every
//! part of the run computes on.
//!
//! Input: `--threads N` (0 = the default), `SLURM_CPUS_PER_TASK` and the
//! CPUs this process may use. Output: a [`Budget`] (the count and its
//! [`Source`], recorded in `summary.json` → `thread_budget`) and a [`Pool`]
//! of exactly that many rayon threads, named `shearzone-I`. The backends
//! solve on it (the CPU's Dijkstra, the GPU's host weights, lattice packing,
//! uploads and read-back), and the lattice builders ([`crate::study::ahead`])
//! spawn their draws onto it, for every open point of a sweep together; a
//! thread that is not in the pool only waits (for the pool, a channel, the
//! device) while the pool computes. So `--threads 1` uses one core, whatever
//! the backend and however often the lattice is redrawn.
//!
//! The order: an explicit `--threads N` (N ≥ 1) wins; else the smaller of
//! `SLURM_CPUS_PER_TASK` (a positive integer; anything else is an error
//! naming the variable) and [`std::thread::available_parallelism`] (which
//! honours the CPU affinity mask and the cgroup's CPU quota); else the
//! latter alone. The thread count never changes a result: every realization
//! is a pure function of the seed and its index.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The environment variable Slurm sets from `--cpus-per-task`.
pub const SLURM_CPUS_PER_TASK: &str = "SLURM_CPUS_PER_TASK";

/// The names of the pool's threads start with this (`shearzone-0`, …; a
/// Linux thread name holds 15 bytes, so up to `shearzone-99999`).
pub const THREAD_PREFIX: &str = "shearzone-";

/// Where a thread count came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Source {
    /// `--threads N` (or a library caller's explicit count).
    #[serde(rename = "--threads")]
    Explicit,
    /// The Slurm task's CPUs (at most the CPUs this process may use).
    #[serde(rename = "SLURM_CPUS_PER_TASK")]
    Slurm,
    /// The CPUs this process may use (affinity, cgroup quota).
    #[serde(rename = "available_parallelism")]
    Available,
}

/// A resolved thread budget: how many threads compute, and why that many.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Budget {
    /// Threads that compute (≥ 1).
    pub count: usize,
    /// Where the count came from.
    pub source: Source,
}

/// The CPUs this process may use ([`std::thread::available_parallelism`]:
/// the affinity mask and the cgroup's CPU quota), 1 when unknown.
pub fn available() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Budget {
    /// The budget for `explicit` threads (0 = the default) given the value
    /// of `SLURM_CPUS_PER_TASK` (`None` when unset) and `available` CPUs: a
    /// pure function, so that the order can be tested without touching the
    /// process environment. Errors: a `SLURM_CPUS_PER_TASK` that is not a
    /// positive integer, when it is consulted (an explicit count never reads
    /// it).
    pub fn resolve(explicit: usize, slurm: Option<&str>, available: usize) -> Result<Budget> {
        if explicit > 0 {
            return Ok(Budget {
                count: explicit,
                source: Source::Explicit,
            });
        }
        let available = available.max(1);
        match slurm {
            None => Ok(Budget {
                count: available,
                source: Source::Available,
            }),
            Some(v) => match v.trim().parse::<usize>() {
                Ok(n) if n > 0 => Ok(if n <= available {
                    Budget {
                        count: n,
                        source: Source::Slurm,
                    }
                } else {
                    Budget {
                        count: available,
                        source: Source::Available,
                    }
                }),
                _ => Err(Error::Option {
                    flag: SLURM_CPUS_PER_TASK.into(),
                    value: format!("{v:?}"),
                    allowed: "a positive whole number of CPUs (Slurm sets it from \
                              --cpus-per-task); unset it, or pass --threads N, which wins"
                        .into(),
                }),
            },
        }
    }

    /// [`Budget::resolve`] with this process's `SLURM_CPUS_PER_TASK` and
    /// [`available`] CPUs. A value that is not valid Unicode is refused
    /// like any other malformed value.
    pub fn from_env(explicit: usize) -> Result<Budget> {
        if explicit > 0 {
            return Budget::resolve(explicit, None, 1);
        }
        let slurm = std::env::var_os(SLURM_CPUS_PER_TASK);
        let slurm = slurm.as_ref().map(|v| v.to_string_lossy());
        Budget::resolve(0, slurm.as_deref(), available())
    }
}

/// The run's one pool of computing threads: `budget.count` rayon threads,
/// shared (cloning is cheap and shares the threads) by the backends and the
/// lattice builders of a run.
#[derive(Clone, Debug)]
pub struct Pool {
    inner: Arc<rayon::ThreadPool>,
    budget: Budget,
}

impl Pool {
    /// A pool of `budget.count` threads named [`THREAD_PREFIX`]`I`.
    /// Errors: the threads cannot start.
    pub fn new(budget: Budget) -> Result<Pool> {
        let count = budget.count.max(1);
        let inner = rayon::ThreadPoolBuilder::new()
            .num_threads(count)
            .thread_name(|i| format!("{THREAD_PREFIX}{i}"))
            .build()
            .map_err(|e| Error::Runtime(format!("cannot start {count} threads: {e}")))?;
        Ok(Pool {
            inner: Arc::new(inner),
            budget: Budget { count, ..budget },
        })
    }

    /// A pool for `threads` threads (0 = the default), resolved by
    /// [`Budget::from_env`].
    pub fn with_threads(threads: usize) -> Result<Pool> {
        Pool::new(Budget::from_env(threads)?)
    }

    /// The budget this pool was made for.
    pub fn budget(&self) -> Budget {
        self.budget
    }

    /// Its threads.
    pub fn threads(&self) -> usize {
        self.inner.current_num_threads()
    }

    /// Runs `op` on a thread of the pool (directly when called from one)
    /// and returns its result; the calling thread only waits. Parallel
    /// iterators inside `op` run on the pool.
    pub fn install<R: Send>(&self, op: impl FnOnce() -> R + Send) -> R {
        self.inner.install(op)
    }

    /// Queues `op` to run on a thread of the pool; returns at once.
    pub fn spawn(&self, op: impl FnOnce() + Send + 'static) {
        self.inner.spawn(op);
    }

    /// True when `self` and `other` are the same threads.
    pub fn same(&self, other: &Pool) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
    }

    /// True when the calling thread is one of this pool's.
    pub fn owns_current_thread(&self) -> bool {
        self.inner.current_thread_index().is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(explicit: usize, slurm: Option<&str>, available: usize) -> (usize, Source) {
        let b = Budget::resolve(explicit, slurm, available).unwrap();
        (b.count, b.source)
    }

    /// Explicit > SLURM_CPUS_PER_TASK (capped by the CPUs) > available.
    #[test]
    fn explicit_wins_then_slurm_then_available() {
        use Source::*;
        assert_eq!(ok(3, Some("8"), 16), (3, Explicit));
        assert_eq!(ok(3, None, 16), (3, Explicit));
        // Above the CPUs is allowed when asked for (open_backend bounds it).
        assert_eq!(ok(40, None, 16), (40, Explicit));
        // An explicit count never reads the variable, even a malformed one.
        assert_eq!(ok(2, Some("lots"), 16), (2, Explicit));
        assert_eq!(ok(0, Some("8"), 16), (8, Slurm));
        assert_eq!(ok(0, Some(" 4\n"), 16), (4, Slurm));
        assert_eq!(ok(0, Some("16"), 16), (16, Slurm));
        // More CPUs than this process may use: the smaller wins.
        assert_eq!(ok(0, Some("32"), 16), (16, Available));
        assert_eq!(ok(0, None, 16), (16, Available));
        assert_eq!(ok(0, None, 0), (1, Available));
    }

    #[test]
    fn a_malformed_slurm_value_is_an_error_naming_it() {
        for bad in ["", "0", "-2", "two", "2.5", "8(x2)"] {
            let e = Budget::resolve(0, Some(bad), 16).unwrap_err();
            let msg = e.to_string();
            assert!(matches!(e, Error::Option { .. }), "{bad:?}: {msg}");
            assert!(msg.contains("SLURM_CPUS_PER_TASK"), "{msg}");
            assert!(msg.contains(&format!("{bad:?}")), "{msg}");
            assert!(msg.contains("positive whole number"), "{msg}");
        }
    }

    #[test]
    fn the_budget_serializes_with_its_sources_names() {
        let b = Budget {
            count: 2,
            source: Source::Explicit,
        };
        let j = serde_json::to_value(b).unwrap();
        assert_eq!(j, serde_json::json!({"count": 2, "source": "--threads"}));
        assert_eq!(serde_json::from_value::<Budget>(j).unwrap(), b);
        for (s, name) in [
            (Source::Slurm, "SLURM_CPUS_PER_TASK"),
            (Source::Available, "available_parallelism"),
        ] {
            assert_eq!(serde_json::to_value(s).unwrap(), name);
        }
    }

    #[test]
    fn a_pool_has_its_budgets_threads_and_clones_share_them() {
        let p = Pool::new(Budget {
            count: 2,
            source: Source::Explicit,
        })
        .unwrap();
        assert_eq!(p.threads(), 2);
        let q = p.clone();
        assert!(p.same(&q));
        assert!(!p.same(&Pool::with_threads(2).unwrap()));
        let name = q.install(|| std::thread::current().name().map(str::to_string));
        assert!(name.unwrap().starts_with(THREAD_PREFIX));
        assert!(!p.owns_current_thread());
        assert!(p.install(|| q.owns_current_thread()));
    }
}
