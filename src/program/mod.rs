//! The `shearzone` program: parses the command line, calls the library,
//! prints results, progress and errors — the one part of the crate that
//! prints. Exit codes: 0 success, 2 bad scenario or usage, 1 runtime
//! failure. Built with the `cli` feature; the binary (`src/bin/shearzone/`)
//! and the Python package's `shearzone` command both run [`main`].

mod cli;
mod commands;
mod format;
mod signals;
mod terminal;

use clap::Parser;
use cli::{Cli, Command};

/// A path as a shell word: quoted when it holds anything but
/// `A-Za-z0-9/._-+:@%`, so that the printed command can be pasted.
pub fn shell_word(p: &std::path::Path) -> String {
    let s = p.display().to_string();
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+:@%".contains(c))
    {
        s
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// Keeps Mesa's Vulkan device-select layer (`VkLayer_MESA_device_select`,
/// an implicit layer every Mesa install enables) from printing "error:
/// XDG_RUNTIME_DIR is invalid or not set in the environment." in a headless
/// shell: the layer connects to Wayland to learn which GPU drives the
/// display, and libwayland prints that line when there is no session
/// directory. Without a session there is no display GPU to prefer, so the
/// layer is switched off (`NODEVICE_SELECT=1`) for this process, unless the
/// user configured it (`MESA_VK_DEVICE_SELECT`, `NODEVICE_SELECT`) or a
/// session directory exists. Adapter enumeration is otherwise unchanged,
/// and real errors (no driver, a failed device) are still reported.
///
/// # Safety
///
/// Sets an environment variable: call it before any other thread exists
/// (the binary does, first thing in `main`). The Python package sets the
/// same variable from Python instead.
#[cfg(feature = "gpu")]
#[allow(
    unsafe_code,
    reason = "set_var before any thread starts, the one way to quiet the Vulkan loader"
)]
pub unsafe fn quiet_headless_vulkan() {
    use std::env::var_os;
    let session = var_os("XDG_RUNTIME_DIR").is_some_and(|d| {
        let p = std::path::Path::new(&d);
        p.is_absolute() && p.is_dir()
    });
    let configured =
        var_os("MESA_VK_DEVICE_SELECT").is_some() || var_os("NODEVICE_SELECT").is_some();
    if !session && !configured {
        // SAFETY: the caller guarantees that no other thread exists yet
        // (signal watcher, rayon, wgpu), so nothing reads the environment
        // concurrently.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

/// Without the GPU backend there is no Vulkan loader to quiet.
///
/// # Safety
///
/// Nothing to uphold; `unsafe` only to match the GPU build's signature.
#[cfg(not(feature = "gpu"))]
#[allow(
    unsafe_code,
    reason = "the same signature as the GPU build's, which sets an environment variable"
)]
pub unsafe fn quiet_headless_vulkan() {}

/// Fixes glibc's heap thresholds for the process: allocations from 32 MiB
/// up are mapped on their own (and given back when freed), and freed memory
/// at the top of a heap is given back to the kernel only beyond 128 MiB.
///
/// glibc's default adapts both thresholds to the largest block freed so far
/// (~1 MiB for a paper-size lattice, so ~2 MiB of trim), while a lattice
/// builder allocates and frees ~4 MiB per draw (the triangulation's working
/// arrays, the lattice and its crossing table): the heap then shrinks and
/// grows again on every draw, and the kernel's page faults on the new pages
/// cost ~15 % of the build (measured: 635 minor faults per draw, 0.35 s of
/// system time in 2.3 s). With the thresholds fixed the builders reuse
/// their memory. Peak memory does not grow: only memory already used stays
/// mapped. The program calls it first thing; the library does not touch
/// the allocator of a process it is loaded into (the Python package). A
/// no-op off glibc.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[allow(
        unsafe_code,
        reason = "mallopt is glibc's documented way to set the heap thresholds"
    )]
    // SAFETY: mallopt takes glibc's arena locks; any thread may call it at
    // any time, and both parameters are valid with these values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
}

/// The exit code of a run stopped by a signal: 128 + the signal (130 for
/// SIGINT, 143 for SIGTERM), as a shell reports a process it killed.
fn stopped_code() -> u8 {
    let sig = signals::received().unwrap_or(2);
    u8::try_from(128 + sig).unwrap_or(130)
}

/// What a job stopped in `phase` before it wrote anything left behind.
fn stopped_message(phase: crate::observer::Phase) -> &'static str {
    use crate::observer::Phase;
    match phase {
        Phase::Merging => {
            "stopped: the merge was not written; the output folder and the parts are as they were \
             (merge again to finish it)"
        }
        Phase::Analysing => {
            "stopped: the analysis was not written; the folder is as it was (analyse again to \
             finish it)"
        }
        Phase::WritingRun | Phase::WritingSweep => {
            "stopped during the write: the output folder is as it was"
        }
        _ => "stopped before any realization finished: nothing was written",
    }
}

/// The program on the command line `args` (the program's name first, as
/// `std::env::args_os` gives it): parses it, runs the command, prints, and
/// returns the exit code — 0 success, 2 bad scenario or usage, 1 runtime
/// failure, 128 + the signal for a run stopped by SIGINT or SIGTERM. It
/// installs the program's SIGINT/SIGTERM handling for the rest of the
/// process. The `shearzone` binary is this function; the Python package's
/// `shearzone` command calls it too, so both print the same.
pub fn main<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    tune_allocator();
    let args: Vec<std::ffi::OsString> = args.into_iter().map(Into::into).collect();
    let cli = match Cli::try_parse_from(&args) {
        Ok(c) => c,
        Err(e) => {
            // Help and --version are "errors" that print to stdout and exit 0.
            let _ = e.print();
            return u8::try_from(e.exit_code()).unwrap_or(2);
        }
    };
    crate::study::set_command_line(
        args.iter()
            .map(|a| shell_word(std::path::Path::new(a)))
            .collect::<Vec<_>>()
            .join(" "),
    );
    signals::install();
    commands::set_verbose(cli.verbose);
    let outcome = match cli.command {
        Command::Run(a) => commands::run(a),
        Command::Resume(a) => commands::resume(a),
        Command::Merge(a) => commands::merge(a),
        Command::Analyse(a) => commands::analyse(a),
        Command::Continuum(a) => commands::continuum(a),
        Command::Sweep(a) => commands::sweep(a),
        Command::Calibrate(a) => commands::calibrate(a),
        Command::Figure(a) => commands::figure(a),
        Command::Devices(a) => commands::devices(a),
        Command::Presets(a) => commands::presets(a),
        Command::Bench(a) => commands::bench(a),
        Command::Slurm(a) => commands::slurm(a),
        Command::Completions(a) => commands::completions(a),
        Command::Man(a) => commands::man(a),
    };
    match outcome {
        Ok(()) => 0,
        Err(crate::Error::Partial {
            realizations,
            out,
            source,
        }) => {
            let resume = format!("shearzone resume {}", shell_word(&out));
            if matches!(*source, crate::Error::Cancelled) {
                eprintln!(
                    "stopped: the {realizations} realizations finished were written to {} \
                     (\"complete\": false); to finish the run: {resume}",
                    out.display()
                );
                stopped_code()
            } else {
                eprintln!(
                    "error: {source}; the {realizations} realizations finished before were \
                     written to {} (\"complete\": false); to finish the run: {resume}",
                    out.display()
                );
                1
            }
        }
        Err(crate::Error::Kept {
            realizations,
            out,
            checkpoint,
            source,
        }) => {
            let resume = format!("shearzone resume {}", shell_word(&out));
            let cancelled = matches!(*source, crate::Error::Cancelled);
            if !cancelled {
                eprintln!("error: {source}");
            }
            let before = if out.exists() {
                "keeps what it held before"
            } else {
                "was not written"
            };
            eprintln!(
                "stopped: {} {before}; the {realizations} realizations finished are kept in \
                 the checkpoint {}; to finish the run: {resume} (or run again with --force to \
                 discard them)",
                out.display(),
                checkpoint.display()
            );
            if cancelled { stopped_code() } else { 1 }
        }
        Err(crate::Error::SweepPartial {
            points_done,
            points,
            out,
            source,
        }) => {
            let resume = format!("shearzone resume {}", shell_word(&out));
            let cancelled = matches!(*source, crate::Error::Cancelled);
            if !cancelled {
                eprintln!("error: {source}");
            }
            if signals::phase() == crate::observer::Phase::WritingSweep {
                let before = if out.exists() {
                    "keeps what it held before"
                } else {
                    "was not written"
                };
                eprintln!(
                    "stopped during the write: {} {before}; all {points_done} sweep points are \
                     done and kept in the checkpoint; to write the sweep: {resume}",
                    out.display()
                );
            } else if points_done == 0 && !crate::study::sweep::has_checkpoint(&out) {
                eprintln!(
                    "stopped before the first sweep point finished: nothing was kept; run the \
                     sweep again to start it"
                );
            } else {
                eprintln!(
                    "stopped: {points_done} of {points} sweep points are done and kept; \
                     to finish the sweep: {resume}"
                );
            }
            if cancelled { stopped_code() } else { 1 }
        }
        Err(crate::Error::Cancelled) => {
            eprintln!("{}", stopped_message(signals::phase()));
            stopped_code()
        }
        Err(e) => {
            eprintln!("error: {e}");
            if e.is_input_error() { 2 } else { 1 }
        }
    }
}
