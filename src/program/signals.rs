//! Signals: SIGINT (Ctrl-C) and SIGTERM (`kill`, Slurm's time limit) ask a
//! run to stop. The first one is remembered and the terminal observer reports
//! the run as cancelled: it ends after the piece in progress (about half a
//! second), writes what it finished as a partial result (unless OUT holds
//! an earlier complete result, which only a complete one replaces: then the
//! state stays in the checkpoint beside it), keeps the checkpoint, and the
//! program exits with 128 + the signal number (130 or 143). One heard during
//! the final write stops the write within a few milliseconds of disk,
//! leaves OUT as it was and keeps every realization in the checkpoint. A
//! second signal exits at once, after removing the run's temporaries (the
//! last checkpoint stays, so `resume` still works).

use std::sync::atomic::{AtomicI32, Ordering};

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

/// The first stop signal received, 0 before any.
static RECEIVED: AtomicI32 = AtomicI32::new(0);

/// Starts the thread that watches for SIGINT and SIGTERM.
pub fn install() {
    let Ok(mut signals) = Signals::new([SIGINT, SIGTERM]) else {
        eprintln!("warning: cannot watch for SIGINT/SIGTERM; an interrupt will lose the run");
        return;
    };
    std::thread::spawn(move || {
        for sig in signals.forever() {
            if RECEIVED
                .compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst)
                .is_ok()
            {
                eprintln!(
                    "\n{}: stopping after the work in progress and writing what is finished \
                     (send it again to abort at once)",
                    name(sig)
                );
            } else {
                crate::output::remove_temporaries();
                eprintln!("\n{}: aborted", name(sig));
                std::process::exit(128 + RECEIVED.load(Ordering::SeqCst));
            }
        }
    });
}

fn name(sig: i32) -> &'static str {
    match sig {
        SIGINT => "interrupt (SIGINT)",
        SIGTERM => "SIGTERM",
        _ => "signal",
    }
}

/// The first stop signal received, if any.
pub fn received() -> Option<i32> {
    match RECEIVED.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}
