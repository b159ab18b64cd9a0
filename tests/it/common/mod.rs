//! Shared helpers of the integration tests: small scenarios and a quiet CPU
//! ensemble run.

#[cfg(feature = "gpu")]
pub mod gpu;

use shearzone::Scenario;
#[cfg(feature = "study")]
use shearzone::backend::CpuBackend;
#[cfg(feature = "study")]
use shearzone::engine::ensemble::EnsembleResult;
#[cfg(feature = "study")]
use shearzone::observer::Silent;
#[cfg(feature = "study")]
use shearzone::study::run_ensemble;

/// A preset with extra `--set` style overrides.
pub fn scenario(preset: &str, overrides: &[&str]) -> Scenario {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::preset(preset, &o).expect("test scenario is valid")
}

/// Runs the ensemble on the CPU with `threads` threads, no progress bar.
#[cfg(feature = "study")]
pub fn run_cpu(sc: &Scenario, threads: usize) -> EnsembleResult {
    let mut b = CpuBackend::new(threads).expect("thread pool");
    run_ensemble(sc, &mut b, &Silent)
        .expect("CPU run succeeds")
        .0
}

/// Moving-side displacement D of row `j` (right slider moving).
#[cfg(feature = "study")]
pub fn row_d(res: &EnsembleResult, j: usize) -> Vec<f64> {
    let g = res.grid;
    let tot = res.total_right_counts();
    (0..g.ny)
        .map(|c| tot[j * g.ny + c] as f64 / res.realizations as f64)
        .collect()
}
