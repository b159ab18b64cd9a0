//! The `shearzone` binary: the program of [`shearzone::program`], which
//! parses the command line, calls the library and prints. Exit codes: 0
//! success, 2 bad scenario or usage, 1 runtime failure.

use std::process::ExitCode;

#[allow(
    unsafe_code,
    reason = "quiet_headless_vulkan sets an environment variable, before any thread starts"
)]
fn main() -> ExitCode {
    // SAFETY: first thing in `main`, before any other thread exists.
    unsafe { shearzone::program::quiet_headless_vulkan() };
    ExitCode::from(shearzone::program::main(std::env::args_os()))
}
