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
//!
//! What the first signal's message says follows the job's [`Phase`], which
//! the library reports through the observer ([`set_phase`]): a stop while
//! computing keeps what is finished, one during the final write stops the
//! write, one during a merge or an analysis writes nothing.

use std::sync::atomic::{AtomicI32, AtomicU8, Ordering};

use crate::observer::Phase;

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;

/// The first stop signal received, 0 before any.
static RECEIVED: AtomicI32 = AtomicI32::new(0);

/// What the job does now, as [`Phase`]'s position in [`PHASES`].
static PHASE: AtomicU8 = AtomicU8::new(0);

/// The phases in the order [`PHASE`] numbers them.
const PHASES: [Phase; 5] = [
    Phase::Computing,
    Phase::WritingRun,
    Phase::WritingSweep,
    Phase::Merging,
    Phase::Analysing,
];

/// Records what the job does now (the terminal observer's
/// [`crate::observer::Observer::phase`]).
pub fn set_phase(phase: Phase) {
    let i = PHASES.iter().position(|p| *p == phase).unwrap_or(0);
    PHASE.store(i as u8, Ordering::SeqCst);
}

/// What the job does now.
pub fn phase() -> Phase {
    PHASES
        .get(usize::from(PHASE.load(Ordering::SeqCst)))
        .copied()
        .unwrap_or(Phase::Computing)
}

/// What a first stop signal does in `phase`, as its message says it.
pub fn stopping(phase: Phase) -> &'static str {
    match phase {
        Phase::WritingRun => {
            "stopping the write of the result; the output folder stays as it was and the \
             checkpoint keeps every realization finished"
        }
        Phase::WritingSweep => {
            "stopping the write of the sweep's files; the output folder stays as it was and \
             the sweep's checkpoint keeps every point finished"
        }
        Phase::Merging => "stopping the merge; nothing is written and the parts stay as they are",
        Phase::Analysing => {
            "stopping the analysis; nothing is written and the folder stays as it was"
        }
        _ => "stopping after the work in progress and keeping what is finished",
    }
}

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
                    "\n{}: {} (send it again to abort at once)",
                    name(sig),
                    stopping(phase())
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
