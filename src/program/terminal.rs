//! Terminal: the binary's [`Observer`]. On a terminal it draws a progress
//! bar that fits the window (80 columns included); when stderr is not a
//! terminal (a batch log, a Slurm output file) it writes a plain line every
//! 10 s instead, from a timer, so a log shows progress without control
//! characters and never stays silent for longer, however long one piece of
//! work takes (`SHEARZONE_PROGRESS_EVERY`, in seconds, changes the period).
//! Rates and ETAs count the work done by this process: realizations
//! restored from a checkpoint are shown as done but not as speed.
//! Notices go to stderr. `--quiet` silences all of it.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::observer::{Notice, Observer};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Seconds between two plain progress lines in a log (the default).
const LOG_EVERY: Duration = Duration::from_secs(10);

/// The period of the plain progress lines: `SHEARZONE_PROGRESS_EVERY`
/// seconds (a positive number) or [`LOG_EVERY`].
fn log_every() -> Duration {
    std::env::var("SHEARZONE_PROGRESS_EVERY")
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(LOG_EVERY, Duration::from_secs_f64)
}

/// Progress and notices on stderr.
pub struct Terminal {
    quiet: bool,
    bar: Option<ProgressBar>,
    log: Option<Arc<Log>>,
}

/// State of the plain-line mode.
struct Log {
    total: AtomicU64,
    done: AtomicU64,
    /// Of `done`, restored from a checkpoint (no part of the rate).
    restored: AtomicU64,
    /// Between `begin` and `end`: the timer writes lines.
    active: AtomicBool,
    every: Duration,
    started: Mutex<Instant>,
    last: Mutex<Instant>,
    stage: Mutex<String>,
}

impl Terminal {
    /// An observer for this process's stderr.
    pub fn new(quiet: bool) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = (!quiet && tty).then(|| {
            let pb = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
            pb.set_style(
                ProgressStyle::with_template(
                    "{msg}{elapsed_precise} [{wide_bar}] {human_pos}/{human_len} {per_sec:>9} ETA {eta}",
                )
                .expect("static template")
                .progress_chars("=> "),
            );
            pb
        });
        let log = (!quiet && !tty).then(|| {
            let log = Arc::new(Log {
                total: AtomicU64::new(0),
                done: AtomicU64::new(0),
                restored: AtomicU64::new(0),
                active: AtomicBool::new(false),
                every: log_every(),
                started: Mutex::new(Instant::now()),
                last: Mutex::new(Instant::now()),
                stage: Mutex::new(String::new()),
            });
            // The timer: it only sleeps and prints (no part of the thread
            // budget, which counts the threads that compute); it ends with
            // the Terminal. A timer that cannot start leaves the lines
            // written as work advances.
            let timer = Arc::downgrade(&log);
            let _ = std::thread::Builder::new()
                .name("progress-timer".into())
                .spawn(move || Log::tick(&timer));
            log
        });
        Self { quiet, bar, log }
    }

    fn eprint(&self, line: &str) {
        match &self.bar {
            Some(pb) => pb.suspend(|| eprintln!("{line}")),
            None => {
                let _ = writeln!(std::io::stderr().lock(), "{line}");
            }
        }
    }
}

impl Log {
    /// Writes a line whenever `every` passed without one, while active,
    /// until the log (its Terminal) is gone.
    fn tick(log: &std::sync::Weak<Log>) {
        while let Some(wait) = log.upgrade().map(|l| {
            l.last
                .lock()
                .map(|last| l.every.saturating_sub(last.elapsed()))
                .unwrap_or(l.every)
        }) {
            std::thread::sleep(wait.max(Duration::from_millis(20)));
            let Some(l) = log.upgrade() else { break };
            if l.active.load(Ordering::Relaxed) && l.due() {
                let _ = writeln!(std::io::stderr().lock(), "{}", l.line());
            }
        }
    }

    /// True (and the clock restarted) when a line is due.
    fn due(&self) -> bool {
        self.last.lock().is_ok_and(|mut last| {
            let due = last.elapsed() >= self.every;
            if due {
                *last = Instant::now();
            }
            due
        })
    }

    fn line(&self) -> String {
        let (done, total) = (
            self.done.load(Ordering::Relaxed),
            self.total.load(Ordering::Relaxed),
        );
        let fresh = done.saturating_sub(self.restored.load(Ordering::Relaxed));
        let secs = self.started.lock().map(|s| s.elapsed()).unwrap_or_default();
        let rate = fresh as f64 / secs.as_secs_f64().max(1e-9);
        let eta = if rate > 0.0 && total >= done {
            format!("{:.0} s", (total - done) as f64 / rate)
        } else {
            "-".into()
        };
        let stage = self.stage.lock().map(|s| s.clone()).unwrap_or_default();
        let stage = if stage.is_empty() {
            String::new()
        } else {
            format!(" [{stage}]")
        };
        format!(
            "progress: {done}/{total} realizations ({:.1} %), {}/s, elapsed {:.0} s, ETA {eta}{stage}",
            100.0 * done as f64 / total.max(1) as f64,
            crate::program::format::grouped(rate.round() as u64),
            secs.as_secs_f64()
        )
    }
}

impl Observer for Terminal {
    fn begin(&self, total: u64) {
        if let Some(pb) = &self.bar {
            pb.set_length(total);
            pb.set_position(0);
            pb.reset_elapsed();
        }
        if let Some(log) = &self.log {
            log.total.store(total, Ordering::Relaxed);
            log.done.store(0, Ordering::Relaxed);
            log.restored.store(0, Ordering::Relaxed);
            if let (Ok(mut s), Ok(mut l)) = (log.started.lock(), log.last.lock()) {
                *s = Instant::now();
                *l = Instant::now();
            }
            log.active.store(true, Ordering::Relaxed);
        }
    }

    fn restored(&self, n: u64) {
        if let Some(pb) = &self.bar {
            // Shown as done; the speed and ETA estimate starts afresh.
            pb.inc(n);
            pb.reset_eta();
        }
        if let Some(log) = &self.log {
            log.done.fetch_add(n, Ordering::Relaxed);
            log.restored.fetch_add(n, Ordering::Relaxed);
        }
    }

    fn stage(&self, label: &str) {
        if let Some(pb) = &self.bar {
            pb.set_message(format!("{label} "));
        }
        if let Some(log) = &self.log
            && let Ok(mut s) = log.stage.lock()
        {
            *s = label.to_owned();
        }
    }

    fn advance(&self, n: u64) {
        if let Some(pb) = &self.bar {
            pb.inc(n);
        }
        if let Some(log) = &self.log {
            log.done.fetch_add(n, Ordering::Relaxed);
            if log.due() {
                self.eprint(&log.line());
            }
        }
    }

    fn end(&self) {
        if let Some(pb) = &self.bar {
            pb.finish_and_clear();
        }
        if let Some(log) = &self.log {
            log.active.store(false, Ordering::Relaxed);
            self.eprint(&log.line());
        }
    }

    fn notice(&self, notice: Notice) {
        if !self.quiet {
            self.eprint(&notice.to_string());
        }
    }

    fn phase(&self, phase: crate::observer::Phase) {
        crate::program::signals::set_phase(phase);
    }

    fn cancelled(&self) -> bool {
        crate::program::signals::received().is_some()
    }
}
