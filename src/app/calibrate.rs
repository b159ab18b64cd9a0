//! Calibration of the fluctuation amplitude Δ, the model's one fit parameter:
//! the Δ whose ensemble has a requested top-surface width (std of the exit
//! position), by a bracketing search over ensembles (secant steps kept inside
//! the bracket, 20–80 % of the way). All evaluations use the same seed
//! (common random numbers), so the measured width is a smooth, increasing
//! function of Δ and the bisection is not thrown off by sampling noise.

use serde::Serialize;

use super::measure_run;
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::observer::Observer;
use crate::scenario::Scenario;

/// Search interval of Δ.
pub const DELTA_RANGE: (f64, f64) = (0.02, 0.98);

/// One ensemble of the search.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Evaluation {
    /// Δ tried.
    pub delta: f64,
    /// Measured top width (cm).
    pub top_width_cm: f64,
    /// Its standard error, s / √(2(N − 1)) (cm).
    pub top_width_stderr_cm: f64,
}

/// Result of a calibration.
#[derive(Clone, Debug, Serialize)]
pub struct Calibration {
    /// Requested top width (cm).
    pub target_top_width_cm: f64,
    /// Calibrated Δ.
    pub delta: f64,
    /// Its uncertainty: the width's standard error divided by the local slope
    /// (a secant over at least 0.1 in Δ), combined with the final bracket's
    /// half width.
    pub delta_uncertainty: f64,
    /// Realizations per evaluation.
    pub realizations: u64,
    /// Every ensemble evaluated, in order.
    pub evaluations: Vec<Evaluation>,
}

fn evaluate(
    sc: &Scenario,
    delta: f64,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<Evaluation> {
    let sc = sc.derive(|s| s.noise.delta = delta)?;
    let m = measure_run(&sc, backend, obs)?;
    Ok(Evaluation {
        delta,
        top_width_cm: m.analysis.top_width_cm,
        top_width_stderr_cm: m.analysis.top_width_stderr_cm,
    })
}

/// Finds Δ with the requested top width, in `iterations` bracketing steps.
pub fn calibrate(
    sc: &Scenario,
    target: f64,
    iterations: u32,
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<Calibration> {
    if !(target.is_finite() && target > 0.0) {
        return Err(Error::scenario(
            "--target-top-width",
            target,
            "a width > 0 cm",
        ));
    }
    if !(1..=30).contains(&iterations) {
        return Err(Error::scenario("--iterations", iterations, "1 to 30"));
    }
    for n in crate::scenario::unit_warnings(sc) {
        obs.notice(crate::observer::Notice::Warning(n));
    }
    let total = sc.ensemble.realizations * (2 + u64::from(iterations));
    obs.begin(total);
    let mut evals = Vec::new();
    let mut lo = evaluate(sc, DELTA_RANGE.0, backend, obs)?;
    let mut hi = evaluate(sc, DELTA_RANGE.1, backend, obs)?;
    evals.extend([lo, hi]);
    if !(lo.top_width_cm <= target && target <= hi.top_width_cm) {
        obs.end();
        return Err(Error::scenario(
            "--target-top-width",
            target,
            format!(
                "a width this scenario can reach: {:.4} cm at Δ = {} to {:.4} cm at Δ = {} \
                 (change the lattice spacing or the cell to reach others)",
                lo.top_width_cm, DELTA_RANGE.0, hi.top_width_cm, DELTA_RANGE.1
            ),
        ));
    }
    let (wide_lo, wide_hi) = (lo, hi);
    for _ in 0..iterations {
        // Secant step inside the bracket, kept away from its ends.
        let f = (target - lo.top_width_cm) / (hi.top_width_cm - lo.top_width_cm).max(1e-12);
        let t = f.clamp(0.2, 0.8);
        let mid = evaluate(sc, lo.delta + t * (hi.delta - lo.delta), backend, obs)?;
        evals.push(mid);
        if mid.top_width_cm < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    obs.end();
    let span = hi.top_width_cm - lo.top_width_cm;
    let delta = if span > 0.0 {
        lo.delta + (target - lo.top_width_cm) / span * (hi.delta - lo.delta)
    } else {
        0.5 * (lo.delta + hi.delta)
    };
    // Local slope from the nearest evaluations at least 0.05 below and above
    // the result (a secant over >= 0.1 in Δ: the width's noise would swamp a
    // narrower one); the whole range when there are none.
    let below = evals
        .iter()
        .filter(|e| e.delta <= delta - 0.05)
        .max_by(|x, y| x.delta.total_cmp(&y.delta));
    let above = evals
        .iter()
        .filter(|e| e.delta >= delta + 0.05)
        .min_by(|x, y| x.delta.total_cmp(&y.delta));
    let (a, b) = match (below, above) {
        (Some(a), Some(b)) => (*a, *b),
        _ => (wide_lo, wide_hi),
    };
    let slope = (b.top_width_cm - a.top_width_cm) / (b.delta - a.delta);
    let sigma_w = 0.5 * (lo.top_width_stderr_cm + hi.top_width_stderr_cm);
    let from_noise = if slope > 0.0 {
        sigma_w / slope
    } else {
        f64::NAN
    };
    let from_bracket = 0.5 * (hi.delta - lo.delta);
    Ok(Calibration {
        target_top_width_cm: target,
        delta,
        delta_uncertainty: from_noise.hypot(from_bracket),
        realizations: sc.ensemble.realizations,
        evaluations: evals,
    })
}
