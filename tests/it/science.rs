//! The science layer on real ensembles: the n = 1 control, a no-gravity
//! refraction measurement against μ_cor/μ_gla, and the deflection threshold.
//! Each tolerance is derived from the measurement's own batch error bar.

use crate::common;

use common::{run_cpu, scenario};
use shearzone::exact::continuum::{Crossing, surface_y_for_crossing};
use shearzone::measure::analysis::analyse;
use shearzone::measure::refraction::{Prediction, measure};

/// Interface position that puts the noise-free no-gravity crossing at
/// mid-height for friction ratio `n` (docs/model.md §5.7).
fn mid_height_y_t(phi: f64, n: f64) -> f64 {
    surface_y_for_crossing(4.5, 0.0, phi, n, 2.25, false).expect("valid geometry")
}

#[test]
fn equal_frictions_give_ratio_one() {
    let y_t = mid_height_y_t(60.0, 1.0);
    let sc = scenario(
        "refraction",
        &[
            "pressure.law=\"uniform\"",
            "materials.glass.repose_deg=33.2",
            "layout.regions.0.phi_deg=60",
            &format!("layout.regions.0.surface_y_cm={y_t}"),
            "ensemble.realizations=2000",
            "ensemble.seed=5",
        ],
    );
    let res = run_cpu(&sc, 2);
    let rep = measure(&sc, &Prediction::of(&sc), &res).expect("scenario has an interface");
    assert_eq!(rep.crossing, Crossing::Refracted);
    let s = rep.snell.expect("measurable");
    let se = s.ratio_stderr.expect("batches");
    assert!(se < 0.05, "error bar too wide to test anything: {se}");
    // Ratio 1 within three of its own standard errors.
    assert!((s.ratio - 1.0).abs() < 3.0 * se, "ratio {} ± {se}", s.ratio);
}

#[test]
fn no_gravity_refraction_obeys_snell_with_the_friction_ratio() {
    let n = 33.2f64.to_radians().tan() / 21.9f64.to_radians().tan();
    let y_t = mid_height_y_t(60.0, n);
    let sc = scenario(
        "refraction",
        &[
            "pressure.law=\"uniform\"",
            "layout.regions.0.phi_deg=60",
            &format!("layout.regions.0.surface_y_cm={y_t}"),
            "ensemble.realizations=2000",
            "ensemble.seed=7",
        ],
    );
    let res = run_cpu(&sc, 2);
    let s = measure(&sc, &Prediction::of(&sc), &res)
        .unwrap()
        .snell
        .expect("measurable");
    let se = s.ratio_stderr.unwrap();
    // Tolerance: three batch standard errors for the noise, plus 2 % for the
    // isotropic lattice's residual bias (docs/model.md §6.3: Delaunay + second
    // neighbours at Δ = 0.5 measured 1.626–1.645 for a true 1.63).
    let tol = 3.0 * se + 0.02 * n;
    assert!(se < 0.05, "{se}");
    assert!(
        (s.ratio - n).abs() < tol,
        "ratio {} ± {se}, expected {n} ± {tol}",
        s.ratio
    );
    assert!((s.alpha_deg - 60.0).abs() < 3.0, "alpha {}", s.alpha_deg);
}

#[test]
fn deflection_at_59_degrees_but_refraction_at_30() {
    let n = "ensemble.realizations=1000";
    let deflect = scenario("deflection", &[n]);
    let res = run_cpu(&deflect, 2);
    let rep = measure(&deflect, &Prediction::of(&deflect), &res).unwrap();
    assert_eq!(rep.crossing, Crossing::Deflected, "{rep:?}");
    assert!(rep.snell.is_none());
    // Most realizations are deflected themselves, with an error bar.
    let (f, se) = rep.deflected.expect("a free exit and an interface");
    let se = se.expect("ten batches");
    assert!(f > 0.5 && se > 0.0 && se < 0.1, "{f} ± {se}");
    // The same fraction realization by realization, from the stored exits:
    // the top-row counts resolve the threshold to a cell, so the two agree
    // up to the realizations that exit within a cell (and a row's lean) of
    // it. The interface meets the surface at y_t = −1.15 cm; the far
    // (corundum) side is y > y_t, depth (y − y_t) sin φ.
    let sin = 59f64.to_radians().sin();
    let depth = |y: f64| (y + 1.15) * sin;
    let limit = shearzone::measure::refraction::DEFLECTED_DEPTH * 0.05;
    let exits: Vec<f64> = res
        .exits
        .as_ref()
        .unwrap()
        .iter()
        .filter(|e| e.is_finite())
        .map(|&e| f64::from(e))
        .collect();
    let share = |p: &dyn Fn(f64) -> bool| {
        exits.iter().filter(|&&y| p(y)).count() as f64 / exits.len() as f64
    };
    let exact = share(&|y| depth(y) <= limit);
    let band = (res.grid.dy + res.grid.dz) * sin;
    let near = share(&|y| (depth(y) - limit).abs() <= band);
    assert!(
        (f - exact).abs() <= near + 1e-12,
        "counts {f}, exits {exact}, near {near}"
    );
    // Same cell at phi = 30°: below the critical angle 37.8°, the zone crosses.
    let shallow = scenario("deflection", &[n, "layout.regions.0.phi_deg=30"]);
    let res = run_cpu(&shallow, 2);
    let rep = measure(&shallow, &Prediction::of(&shallow), &res).unwrap();
    assert_eq!(rep.crossing, Crossing::Refracted, "{rep:?}");
    let (f, _) = rep.deflected.unwrap();
    assert!(f < 0.2, "at 30° few realizations are deflected: {f}");
    let pred = Prediction::of(&shallow).solution.unwrap();
    assert_eq!(pred.crossing, Crossing::Refracted);
}

/// The reported standard errors are honest: over 40 seeds, the observed
/// variance of the top centre, of the top width and of the Snell ratio
/// each matches the mean reported variance within the two-sided 99.9 % band
/// of χ² with 39 degrees of freedom (Wilson–Hilferty: 16.2 … 74.8, i.e. a
/// ratio of 0.415 … 1.919).
/// Batches hold whole lattice draws, so the estimate includes the scatter
/// between point sets; the i.i.d. std/√N leaves it out and is reported for
/// comparison.
#[test]
fn reported_errors_match_the_scatter_over_40_seeds() {
    let seeds = 40;
    let (mut centres, mut reported, mut iid) = (Vec::new(), Vec::new(), Vec::new());
    let (mut widths, mut width_se) = (Vec::new(), Vec::new());
    let (mut ratios, mut ratio_se) = (Vec::new(), Vec::new());
    for seed in 1..=seeds {
        let sc = scenario(
            "refraction",
            &[
                "ensemble.realizations=1000",
                "ensemble.batches=5",
                &format!("ensemble.seed={seed}"),
            ],
        );
        let res = run_cpu(&sc, 2);
        let a = analyse(&sc, &res);
        assert_eq!(
            a.error_method,
            shearzone::measure::analysis::ErrorMethod::BatchMeans
        );
        centres.push(a.top_center_cm);
        reported.push(a.top_center_stderr_cm.powi(2));
        iid.push((a.top_width_cm / (res.realizations as f64).sqrt()).powi(2));
        widths.push(a.top_width_cm);
        width_se.push(a.top_width_stderr_cm.powi(2));
        let snell = measure(&sc, &Prediction::of(&sc), &res)
            .and_then(|r| r.snell)
            .expect("refracted");
        ratios.push(snell.ratio);
        ratio_se.push(snell.ratio_stderr.expect("five batches").powi(2));
    }
    // observed / mean reported variance of one quantity over the seeds.
    let chi = |x: &[f64], se2: &[f64]| {
        let n = x.len() as f64;
        let m = x.iter().sum::<f64>() / n;
        let observed = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
        observed / (se2.iter().sum::<f64>() / n)
    };
    let (w, r) = (chi(&widths, &width_se), chi(&ratios, &ratio_se));
    eprintln!("observed/reported variance: width {w:.2}, Snell ratio {r:.2}");
    assert!(
        (0.415..=1.919).contains(&w),
        "width: {w:.3} outside the chi-square band"
    );
    assert!(
        (0.415..=1.919).contains(&r),
        "Snell ratio: {r:.3} outside the chi-square band"
    );
    let s = seeds as f64;
    let mean = centres.iter().sum::<f64>() / s;
    let observed = centres.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / (s - 1.0);
    let ratio = observed / (reported.iter().sum::<f64>() / s);
    let iid_ratio = observed / (iid.iter().sum::<f64>() / s);
    eprintln!(
        "observed sd {:.4} cm; batch-means ratio {ratio:.2}, i.i.d. ratio {iid_ratio:.2}",
        observed.sqrt()
    );
    assert!(
        (0.415..=1.919).contains(&ratio),
        "observed/reported variance {ratio:.3} outside the chi-square band (i.i.d.: {iid_ratio:.3})"
    );
}

/// The thresholds a referee asks for come out of the noise-free solver: the
/// critical angle arcsin(μ_low/μ_high) = 37.90° for the presets' pair, with
/// gravity the deflection threshold of the deflection cell equals it (the
/// criterion μ_high sin φ > μ_low does not depend on the geometry), and each
/// reported threshold really separates refraction from deflection.
#[test]
fn thresholds_are_reported_and_separate_the_regimes() {
    let exact = (21.9f64.to_radians().tan() / 33.2f64.to_radians().tan())
        .asin()
        .to_degrees();
    for preset in ["refraction", "deflection"] {
        let t = Prediction::of(&scenario(preset, &[]))
            .thresholds(&scenario(preset, &[]))
            .expect("one interface");
        assert!(
            (t.critical_angle_deg.unwrap() - exact).abs() < 1e-9,
            "{preset}"
        );
    }
    // Split in the high-friction material: the zone never deflects.
    let r = Prediction::of(&scenario("refraction", &[]))
        .thresholds(&scenario("refraction", &[]))
        .unwrap();
    assert_eq!(r.deflection_threshold_deg.gravity, None);
    let d = Prediction::of(&scenario("deflection", &[]))
        .thresholds(&scenario("deflection", &[]))
        .unwrap();
    let g = d
        .deflection_threshold_deg
        .gravity
        .expect("switches with gravity");
    assert!((g - exact).abs() < 1e-4, "{g} vs {exact}");
    for (law, phi_t) in [
        ("hydrostatic", g),
        (
            "uniform",
            d.deflection_threshold_deg.no_gravity.expect("switches"),
        ),
    ] {
        let at = |phi: f64| {
            let sc = scenario(
                "deflection",
                &[
                    &format!("pressure.law=\"{law}\""),
                    &format!("layout.regions.0.phi_deg={phi}"),
                ],
            );
            Prediction::of(&sc).solution.unwrap().crossing
        };
        assert_eq!(at(phi_t - 0.01), Crossing::Refracted, "{law} below {phi_t}");
        assert_eq!(at(phi_t + 0.01), Crossing::Deflected, "{law} above {phi_t}");
    }
}

/// The estimator is the referee's choice: `snell.method` and
/// `snell.margin_cm` are scenario keys, and a gravity run reports the
/// straight-line (chord) estimate beside the catenary one.
#[test]
fn the_snell_estimator_and_margin_are_scenario_keys() {
    use shearzone::measure::snell::SnellMethod;
    let base = ["ensemble.realizations=1500"];
    let sc = scenario("refraction", &base);
    let res = run_cpu(&sc, 2);
    let auto = measure(&sc, &Prediction::of(&sc), &res).unwrap();
    let cat = auto.snell.expect("refracted");
    let chord = auto
        .snell_straight
        .expect("the chord estimate beside the catenary");
    assert_eq!(cat.method, SnellMethod::Catenary);
    assert_eq!(chord.method, SnellMethod::Straight);
    assert_ne!(cat.ratio, chord.ratio);
    // The same ensemble measured with straight lines only: the chord value.
    let st = scenario("refraction", &[base[0], "snell.method=\"straight\""]);
    let only = measure(&st, &Prediction::of(&st), &res).unwrap();
    assert_eq!(only.snell.as_ref().unwrap().ratio, chord.ratio);
    assert!(only.snell_straight.is_none());
    // A wider margin leaves rows out, so the fit changes; a margin of half
    // the cell or more is refused with its field.
    let wide = scenario("refraction", &[base[0], "snell.margin_cm=0.6"]);
    assert_ne!(
        measure(&wide, &Prediction::of(&wide), &res)
            .unwrap()
            .snell
            .unwrap()
            .ratio,
        cat.ratio
    );
    let e = shearzone::Scenario::preset("refraction", &["snell.margin_cm=3".into()]).unwrap_err();
    assert!(e.to_string().contains("snell.margin_cm"), "{e}");
}

/// Both ends fixed without gravity (the `fermat` preset): the zone must
/// cross, and Snell's law holds with both angles free — the far-side angle
/// follows the noise-free Fermat path, well away from the free exit's α = φ.
#[test]
fn a_fixed_exit_without_gravity_refracts_with_both_angles_free() {
    let n = 33.2f64.to_radians().tan() / 21.9f64.to_radians().tan();
    let sc = scenario("fermat", &["ensemble.realizations=2000", "ensemble.seed=3"]);
    let oracle = Prediction::of(&sc).solution.expect("noise-free solution");
    let alpha0 = oracle.alpha_deg.unwrap();
    assert!(
        (alpha0 - 74.0).abs() > 8.0,
        "the exit should pull α off φ: {alpha0}"
    );
    let res = run_cpu(&sc, 2);
    // Every realization ends at the one sink, the top node nearest 1.6 cm.
    assert!((res.exit.mean_cm - 1.6).abs() < 0.026 && res.exit.std_cm < 1e-6);
    let rep = measure(&sc, &Prediction::of(&sc), &res).unwrap();
    assert_eq!(rep.crossing, Crossing::Refracted);
    let s = rep.snell.expect("measurable");
    let se = s.ratio_stderr.unwrap();
    assert!(se < 0.05, "{se}");
    // Same tolerance as the free-exit test: three batch errors plus 2 % of
    // lattice bias.
    let tol = 3.0 * se + 0.02 * n;
    assert!(
        (s.ratio - n).abs() < tol,
        "ratio {} ± {se}, expected {n}",
        s.ratio
    );
    assert!(
        (s.alpha_deg - alpha0).abs() < 3.0,
        "alpha {} vs {alpha0}",
        s.alpha_deg
    );
}

/// With gravity a fixed exit does not bind: the zone leaves the surface as
/// with a free exit and rides just below it to the exit, so the far side
/// stays vertical (α ≈ φ) and a deflected zone stays deflected.
#[test]
fn a_fixed_exit_with_gravity_rides_the_surface() {
    let sc = scenario(
        "refraction",
        &[
            "cell.exit_cm=1.6",
            "ensemble.realizations=1000",
            "ensemble.seed=4",
        ],
    );
    let free = Prediction::of(&scenario("refraction", &[]))
        .solution
        .unwrap();
    let fixed = Prediction::of(&sc).solution.unwrap();
    assert_eq!(fixed.cost, free.cost);
    let rep = measure(&sc, &Prediction::of(&sc), &run_cpu(&sc, 2)).unwrap();
    assert_eq!(rep.crossing, Crossing::Refracted);
    let s = rep.snell.expect("measurable");
    assert!((s.alpha_deg - 74.0).abs() < 5.0, "alpha {}", s.alpha_deg);
    let deflect = scenario(
        "deflection",
        &["cell.exit_cm=1.6", "ensemble.realizations=500"],
    );
    let rep = measure(&deflect, &Prediction::of(&deflect), &run_cpu(&deflect, 2)).unwrap();
    assert_eq!(rep.crossing, Crossing::Deflected, "{rep:?}");
}
