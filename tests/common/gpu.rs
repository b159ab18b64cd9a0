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
use shearzone::ensemble::Accumulator;
use shearzone::lattice::Lattice;
use shearzone::medium::Medium;
use shearzone::raster::{Crossings, Grid};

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
    shearzone::bench::lattice_overrides(shearzone::scenario::LatticeKind::Square8, l, l, a)
}
