//! Shared helpers of the GPU tests: getting an adapter (or a visible skip),
//! and building small jobs from presets.
//!
//! Adapter choice: `SHEARZONE_ADAPTER` (a name substring) if set, else a
//! hardware GPU if there is one, else any adapter wgpu sees (lavapipe). With
//! no adapter the tests print `skipping: no GPU adapter (...)` and pass,
//! unless `SHEARZONE_REQUIRE_GPU=1`, which turns the skip into a failure.

#![allow(dead_code)]

use std::io::Write;

use shearzone::Scenario;
use shearzone::backend::gpu::{GpuBackend, GpuOptions, MemoryVariant, list_adapters};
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

/// The adapter name filter the tests use, or `Err(reason)` when there is none.
pub fn adapter_filter() -> Result<Option<String>, String> {
    if let Ok(name) = std::env::var("SHEARZONE_ADAPTER")
        && !name.is_empty()
    {
        return Ok(Some(name));
    }
    let all = list_adapters();
    if all.is_empty() {
        return Err("wgpu found no adapter; install mesa-vulkan-drivers for lavapipe".into());
    }
    if all.iter().any(|a| a.hardware) {
        return Ok(None);
    }
    // Software only: prefer its Vulkan flavour (the backend ranks it first
    // among adapters of the same name).
    let pick = all
        .iter()
        .find(|a| a.backend == "Vulkan")
        .unwrap_or(&all[0]);
    Ok(Some(pick.name.clone()))
}

/// A GPU backend for the tests, or `None` after printing why it is skipped.
pub fn backend(memory: MemoryVariant, batch: Option<u32>) -> Option<GpuBackend> {
    let adapter = match adapter_filter() {
        Ok(a) => a,
        Err(reason) => return skip(&reason),
    };
    match GpuBackend::new(&GpuOptions {
        adapter,
        memory,
        batch,
        ..GpuOptions::default()
    }) {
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
