//! Calibration of the fluctuation amplitude Δ, the model's one fit parameter:
//! the Δ whose ensemble has a requested top-surface width (std of the exit
//! position), by a bracketing search over ensembles. All evaluations use
//! the same seed (common random numbers), so the measured width is a smooth,
//! increasing function of Δ and the search is not thrown off by sampling
//! noise.
//!
//! The search starts from the bracket [`DELTA_RANGE`] (its two ends are
//! evaluated together) and narrows it in steps. With one evaluation per
//! step (the default) a step is a secant step kept 20–80 % inside the
//! bracket. With `per_step` = K > 1 a step evaluates K Δ values together,
//! equally spaced inside the bracket at 1/(K+1), …, K/(K+1) of the way
//! (one stream of work, `study::points`: a GPU solves them in shared
//! dispatches, the CPU's threads side by side), and the new bracket is the
//! first adjacent pair, in Δ order, whose widths straddle the target — one
//! exists because the ends do. Each step shrinks the bracket by K+1, against
//! about 2 (often more, by the secant) for one evaluation per step; the
//! final Δ is the linear interpolation inside the last bracket either way.
//! An evaluation's numbers do not depend on what it ran beside: the same Δ
//! gives the same width alone or together.

use serde::Serialize;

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
    /// Δ values evaluated together per step.
    pub per_step: u32,
    /// Every ensemble evaluated, in order (within a step, in Δ order).
    pub evaluations: Vec<Evaluation>,
}

/// Most Δ values evaluated together per step.
pub const MAX_PER_STEP: u32 = 16;

/// The ensembles of `deltas`, evaluated together as one stream of work.
fn evaluate(
    sc: &Scenario,
    deltas: &[f64],
    backend: &mut dyn Backend,
    obs: &dyn Observer,
) -> Result<Vec<Evaluation>> {
    let scs = deltas
        .iter()
        .map(|&d| sc.derive(|s| s.noise.delta = d))
        .collect::<Result<Vec<_>>>()?;
    let labels: Vec<String> = deltas.iter().map(|d| format!("Δ = {d:.4}")).collect();
    let mut evals = Vec::with_capacity(deltas.len());
    super::points::drive_points(&scs, &labels, backend, obs, &mut |i, acc, stats, _| {
        let m = super::measured(&scs[i], acc.try_finish()?, stats)?;
        evals.push(Evaluation {
            delta: deltas[i],
            top_width_cm: m.analysis.top_width_cm,
            top_width_stderr_cm: m.analysis.top_width_stderr_cm,
        });
        Ok(())
    })?;
    Ok(evals)
}

/// Finds Δ with the requested top width, in `iterations` bracketing steps
/// of `per_step` evaluations each (see the module docs).
pub fn calibrate(
    sc: &Scenario,
    target: f64,
    iterations: u32,
    per_step: u32,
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
    if !(1..=MAX_PER_STEP).contains(&per_step) {
        return Err(Error::scenario(
            "--per-step",
            per_step,
            format!("1 to {MAX_PER_STEP}"),
        ));
    }
    for n in crate::scenario::unit_warnings(sc) {
        obs.notice(crate::observer::Notice::Warning(n));
    }
    let total = sc.ensemble.realizations * (2 + u64::from(iterations) * u64::from(per_step));
    obs.begin(total);
    let mut evals = evaluate(sc, &[DELTA_RANGE.0, DELTA_RANGE.1], backend, obs)?;
    let (mut lo, mut hi) = (evals[0], evals[1]);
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
        if per_step == 1 {
            // Secant step inside the bracket, kept away from its ends.
            let f = (target - lo.top_width_cm) / (hi.top_width_cm - lo.top_width_cm).max(1e-12);
            let t = f.clamp(0.2, 0.8);
            let mid = evaluate(sc, &[lo.delta + t * (hi.delta - lo.delta)], backend, obs)?[0];
            evals.push(mid);
            if mid.top_width_cm < target {
                lo = mid;
            } else {
                hi = mid;
            }
        } else {
            let k = f64::from(per_step + 1);
            let deltas: Vec<f64> = (1..=per_step)
                .map(|i| lo.delta + f64::from(i) / k * (hi.delta - lo.delta))
                .collect();
            let step = evaluate(sc, &deltas, backend, obs)?;
            evals.extend(&step);
            (lo, hi) = straddle(lo, &step, hi, target);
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
        per_step,
        evaluations: evals,
    })
}

/// The first adjacent pair of `lo`, `inner` (in Δ order) and `hi` whose
/// widths straddle `target` (the lower one below it, the upper one at or
/// above it). `lo` is below and `hi` at or above, so one exists.
fn straddle(
    lo: Evaluation,
    inner: &[Evaluation],
    hi: Evaluation,
    target: f64,
) -> (Evaluation, Evaluation) {
    let mut all = vec![lo];
    all.extend_from_slice(inner);
    all.push(hi);
    all.windows(2)
        .find(|p| p[0].top_width_cm < target && target <= p[1].top_width_cm)
        .map_or((lo, hi), |p| (p[0], p[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::cpu::CpuBackend;
    use crate::observer::Silent;

    fn e(delta: f64, w: f64) -> Evaluation {
        Evaluation {
            delta,
            top_width_cm: w,
            top_width_stderr_cm: 0.0,
        }
    }

    #[test]
    fn the_new_bracket_is_the_first_pair_that_straddles_the_target() {
        let (lo, hi) = (e(0.0, 0.1), e(1.0, 0.9));
        let inner = [e(0.25, 0.3), e(0.5, 0.5), e(0.75, 0.7)];
        let (a, b) = straddle(lo, &inner, hi, 0.6);
        assert_eq!((a.delta, b.delta), (0.5, 0.75));
        // On a width equal to the target the bracket closes on that point.
        let (a, b) = straddle(lo, &inner, hi, 0.5);
        assert_eq!((a.delta, b.delta), (0.25, 0.5));
        // Below every inner point, above every inner point.
        assert_eq!(straddle(lo, &inner, hi, 0.2).1.delta, 0.25);
        assert_eq!(straddle(lo, &inner, hi, 0.8).0.delta, 0.75);
        // A noisy, non-monotone step: the first crossing wins.
        let noisy = [e(0.25, 0.65), e(0.5, 0.55), e(0.75, 0.7)];
        let (a, b) = straddle(lo, &noisy, hi, 0.6);
        assert_eq!((a.delta, b.delta), (0.0, 0.25));
    }

    /// Several Δ per step: the ends are the same numbers as with one per
    /// step (an evaluation does not depend on what runs beside it), every
    /// step's Δ values lie inside the previous bracket, and the result
    /// lies inside the last one.
    #[test]
    fn several_per_step_narrow_the_same_bracket() {
        let sc = Scenario::preset(
            "homogeneous",
            &[
                "cell.height_cm=1.5".into(),
                "cell.width_cm=2.0".into(),
                "ensemble.realizations=60".into(),
            ],
        )
        .unwrap();
        let mut cpu = CpuBackend::new(2).unwrap();
        let one = calibrate(&sc, 0.15, 2, 1, &mut cpu, &Silent).unwrap();
        let three = calibrate(&sc, 0.15, 2, 3, &mut cpu, &Silent).unwrap();
        assert_eq!((one.evaluations.len(), three.evaluations.len()), (4, 8));
        assert_eq!(three.per_step, 3);
        for i in 0..2 {
            let (a, b) = (one.evaluations[i], three.evaluations[i]);
            assert_eq!(a.delta, b.delta);
            assert_eq!(a.top_width_cm.to_bits(), b.top_width_cm.to_bits());
        }
        // Step 1 splits the whole range in quarters; step 2 a quarter.
        let d: Vec<f64> = three.evaluations.iter().map(|e| e.delta).collect();
        let q = (DELTA_RANGE.1 - DELTA_RANGE.0) / 4.0;
        for (i, want) in [1.0, 2.0, 3.0].iter().enumerate() {
            assert!((d[2 + i] - (DELTA_RANGE.0 + want * q)).abs() < 1e-12);
        }
        let step2 = &d[5..8];
        let (lo2, hi2) = (step2[0] - q / 4.0, step2[2] + q / 4.0);
        assert!((hi2 - lo2 - q).abs() < 1e-12, "{step2:?}");
        assert!(
            three.delta >= lo2 && three.delta <= hi2,
            "{} {lo2} {hi2}",
            three.delta
        );
        // An evaluation at a Δ both runs tried has the same width.
        for a in &one.evaluations {
            for b in &three.evaluations {
                if a.delta == b.delta {
                    assert_eq!(a.top_width_cm.to_bits(), b.top_width_cm.to_bits());
                }
            }
        }
        match calibrate(&sc, 0.15, 2, 0, &mut cpu, &Silent) {
            Err(Error::Option { flag, allowed, .. }) => {
                assert_eq!((flag.as_str(), allowed.as_str()), ("--per-step", "1 to 16"));
            }
            other => panic!("{other:?}"),
        }
    }
}
