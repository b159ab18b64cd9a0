//! Shared helpers of the GPU tests: getting an adapter (or a visible skip),
//! and building small jobs from presets.
//!
//! Adapter choice: the library's own rule ([`adapter::preferred`]) with the
//! software fallback on: `SHEARZONE_ADAPTER` (a name substring) if set, else
//! a hardware GPU if there is one, else the best software adapter (lavapipe
//! through Vulkan). With no adapter the tests print `skipping: no GPU adapter
//! (...)` and pass, unless `SHEARZONE_REQUIRE_GPU=1`, which turns the skip
//! into a failure.

use std::io::Write;

use shearzone::Scenario;
use shearzone::backend::gpu::{GpuBackend, GpuOptions, MemoryVariant, adapter};
use shearzone::engine::ensemble::Accumulator;
use shearzone::engine::lattice::Lattice;
use shearzone::engine::medium::Medium;
use shearzone::engine::raster::{Crossings, Grid};

fn required() -> bool {
    std::env::var("SHEARZONE_REQUIRE_GPU").is_ok_and(|v| v == "1")
}

fn skip(reason: &str) -> Option<GpuBackend> {
    if required() {
        panic!("SHEARZONE_REQUIRE_GPU=1 but no usable GPU adapter: {reason}");
    }
    // Straight to the stderr handle: the test harness captures `println!`
    // and `eprintln!` of passing tests, and a skip must be visible.
    let _ = writeln!(std::io::stderr(), "skipping: no GPU adapter ({reason})");
    None
}

/// The options of the test backends: the test adapter, `memory`, `batch`,
/// everything else at its default.
pub fn options(memory: MemoryVariant, batch: Option<u32>) -> GpuOptions {
    GpuOptions {
        adapter: adapter::env_filter(),
        software_fallback: true,
        memory,
        batch,
        ..GpuOptions::default()
    }
}

/// A GPU backend with `options(memory, batch)`, or `None` after printing
/// why it is skipped.
pub fn backend(memory: MemoryVariant, batch: Option<u32>) -> Option<GpuBackend> {
    backend_with(&options(memory, batch))
}

/// A GPU backend with `opts`, or `None` after printing why it is skipped.
pub fn backend_with(opts: &GpuOptions) -> Option<GpuBackend> {
    validation::install();
    match GpuBackend::new(opts) {
        Ok(b) => Some(b),
        Err(e) => skip(&e.to_string()),
    }
}

/// A scenario, its lattice 0 and everything a job needs.
pub struct Setup {
    pub sc: Scenario,
    pub lattice: Lattice,
    pub grid: Grid,
    pub crossings: Crossings,
    pub medium: Medium,
}

impl Setup {
    pub fn new(overrides: &[&str]) -> Self {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let sc = Scenario::preset("refraction", &o).expect("valid test scenario");
        let lattice = Lattice::build(&sc, 0);
        Self::with_lattice(sc, lattice)
    }

    pub fn with_lattice(sc: Scenario, lattice: Lattice) -> Self {
        let grid = Grid::new(&sc);
        let crossings = Crossings::new(&lattice, &grid);
        let medium = Medium::new(&sc);
        Setup {
            sc,
            lattice,
            grid,
            crossings,
            medium,
        }
    }

    pub fn job(&self) -> shearzone::backend::Job<'_> {
        shearzone::backend::Job {
            lattice: &self.lattice,
            crossings: &self.crossings,
            medium: &self.medium,
        }
    }

    pub fn accumulator(&self) -> Accumulator {
        Accumulator::new(&self.sc, self.grid)
    }
}

/// Overrides of an L×L square8 lattice with spacing `a` (cm), uniform pressure.
pub fn square_overrides(l: usize, a: f64) -> Vec<String> {
    shearzone::scenario::regular::lattice_overrides(
        shearzone::scenario::LatticeKind::Square8,
        l,
        l,
        a,
    )
}

/// Vulkan validation in the tests (docs/gpu.md §8). With `WGPU_VALIDATION=1
/// WGPU_DEBUG=1` wgpu loads the Khronos validation layer with synchronization validation
/// and reports its messages through the `log` crate (wgpu-hal's debug-utils
/// messenger: layer errors at `log::Level::Error`). This logger fails the
/// test process on the first such error: it prints the message straight to
/// stderr and aborts, because the messenger runs inside a Vulkan call and
/// swallows panics. A thread that expects errors (the test proving the
/// detection) counts them instead.
pub mod validation {
    use std::cell::Cell;
    use std::io::Write;
    use std::sync::Once;
    use std::sync::atomic::{AtomicU64, Ordering};

    thread_local! {
        static EXPECTED: Cell<Option<u64>> = const { Cell::new(None) };
    }

    /// Validation messages (errors and warnings) seen by the logger.
    pub static MESSAGES: AtomicU64 = AtomicU64::new(0);

    /// True when `WGPU_VALIDATION` asks wgpu for the validation layer.
    pub fn requested() -> bool {
        std::env::var("WGPU_VALIDATION").is_ok_and(|v| !v.is_empty() && v != "0")
    }

    struct Hook;

    impl log::Log for Hook {
        fn enabled(&self, m: &log::Metadata) -> bool {
            m.level() <= log::Level::Warn && m.target().starts_with("wgpu")
        }

        fn log(&self, r: &log::Record) {
            if !self.enabled(r.metadata()) {
                return;
            }
            MESSAGES.fetch_add(1, Ordering::Relaxed);
            if r.level() != log::Level::Error {
                return;
            }
            // Debian 12's layer (1.3.239) predates SourceLanguage WGSL (10),
            // which naga writes into OpSource when wgpu runs with DEBUG (needed
            // for the messenger): its SPIR-V validator rejects that operand and
            // stops. Only this exact message is forgiven; naga validates the
            // module itself (tests/it/shaders.rs).
            let text = r.args().to_string();
            // wgpu-hal logs a message's objects, queues and command buffers
            // as separate records starting with a tab; the message itself
            // decides.
            if text.starts_with('\t') {
                return;
            }
            if text.contains("InconsistentSpirv")
                && text.contains("Invalid source language operand: 10")
            {
                return;
            }
            if EXPECTED
                .with(|e| e.get().map(|n| e.set(Some(n + 1))))
                .is_some()
            {
                return;
            }
            let _ = writeln!(
                std::io::stderr(),
                "Vulkan validation error ({}): {}\naborting: CI fails on any validation error",
                r.target(),
                r.args()
            );
            std::process::abort();
        }

        fn flush(&self) {}
    }

    /// Installs the hook once per process when validation is requested.
    /// wgpu registers its debug-utils messenger only with `WGPU_DEBUG=1`;
    /// without it the layer's messages would bypass the hook, so asking for
    /// validation without it is refused.
    pub fn install() {
        static ONCE: Once = Once::new();
        if requested() {
            assert!(
                std::env::var("WGPU_DEBUG").is_ok_and(|v| !v.is_empty() && v != "0"),
                "WGPU_VALIDATION=1 needs WGPU_DEBUG=1 too (wgpu's messenger, which reports \
                 the layer's messages through `log`, exists only with InstanceFlags::DEBUG)"
            );
            ONCE.call_once(|| {
                if log::set_logger(&Hook).is_ok() {
                    log::set_max_level(log::LevelFilter::Warn);
                }
            });
        }
    }

    /// Runs `f` with this thread's validation errors counted instead of
    /// fatal; returns the count.
    pub fn expecting_errors(f: impl FnOnce()) -> u64 {
        install();
        EXPECTED.with(|e| e.set(Some(0)));
        f();
        EXPECTED.with(|e| e.take()).unwrap_or(0)
    }
}
