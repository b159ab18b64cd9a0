//! Statistical physics checks of CPU ensembles, each with a stated tolerance.
//! Sized to run in seconds on two cores.

use crate::common;

use common::{row_d, run_cpu, scenario};
use shearzone::measure::analysis::{analyse, strain};
use shearzone::measure::refraction::Prediction;

/// Homogeneous cell: the zone is centred on the split, D is antisymmetric
/// about it, and ∫γ dy = ½ across a vertical zone (docs/model.md §2.6).
fn homogeneous(law: &str) {
    let sc = scenario(
        "homogeneous",
        &[
            &format!("pressure.law=\"{law}\""),
            "cell.width_cm=3.0",
            "cell.height_cm=3.0",
            "ensemble.realizations=3000",
            "ensemble.batches=20",
            "ensemble.seed=11",
        ],
    );
    let res = run_cpu(&sc, 2);
    assert_eq!(res.realizations, 3000);
    assert!(res.flagged.is_empty());
    // Mean exit within 3 standard errors of the split (y = 0).
    let se = res.exit.std_cm / (res.realizations as f64).sqrt();
    assert!(
        res.exit.mean_cm.abs() < 3.0 * se,
        "{law}: mean exit {} vs 3 s.e. {}",
        res.exit.mean_cm,
        3.0 * se
    );
    // D(−y) = 1 − D(y): per column pair, the batch mean of D(y) + D(−y) − 1
    // must lie within 5 batch standard errors of zero (20 batches).
    let g = res.grid;
    // Batches are whole blocks of 200 dealt round-robin: only 15 of the 20
    // hold realizations at N = 3000.
    let used: Vec<usize> = (0..res.right_counts.len())
        .filter(|&i| res.batch_exits[i].n > 0)
        .collect();
    let b = used.len();
    assert_eq!(b, 15);
    for j in [g.nz / 2, g.nz - 1] {
        for c in 0..g.ny / 2 {
            let m = g.ny - 1 - c;
            let vals: Vec<f64> = used
                .iter()
                .map(|&i| {
                    let n = res.batch_exits[i].n as f64;
                    let r = &res.right_counts[i];
                    (r[j * g.ny + c] + r[j * g.ny + m]) as f64 / n - 1.0
                })
                .collect();
            let mean = vals.iter().sum::<f64>() / b as f64;
            let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (b - 1) as f64;
            let se = (var / b as f64).sqrt();
            if se == 0.0 {
                assert_eq!(mean, 0.0, "{law}: row {j} col {c}");
            } else {
                assert!(
                    mean.abs() < 5.0 * se,
                    "{law}: row {j} col {c}: {mean} vs se {se}"
                );
            }
        }
    }
    // ∫γ dy across the zone at mid-height ≈ ½ (REF-IMPL 0.500–0.504).
    let a = analyse(&sc, &res);
    let gamma = strain(&a.displacement, &g);
    let j = g.nz / 2;
    let integral: f64 = (0..g.ny).map(|c| gamma[[j, c]] * g.dy).sum();
    assert!((integral - 0.5).abs() < 0.02, "{law}: ∫γ dy = {integral}");
    // The zone is centred at the split in every row.
    let d = row_d(&res, j);
    assert!(d[0] < 0.01 && d[g.ny - 1] > 0.99);
}

#[test]
fn homogeneous_cell_uniform_pressure() {
    homogeneous("uniform");
}

#[test]
fn homogeneous_cell_hydrostatic_pressure() {
    homogeneous("hydrostatic");
}

#[test]
fn refraction_goes_to_the_glass_side_and_deflection_follows_the_interface() {
    let n = "ensemble.realizations=2000";
    let refr = run_cpu(&scenario("refraction", &[n]), 2);
    let defl = run_cpu(&scenario("deflection", &[n]), 2);
    let se = |r: &shearzone::engine::ensemble::EnsembleResult| {
        r.exit.std_cm / (r.realizations as f64).sqrt()
    };
    // Refraction: the zone exits in glass, y > 0, far beyond its error bar
    // (noise-free prediction 0.864 cm, the paper's simulation 0.85 cm).
    assert!(
        refr.exit.mean_cm > 10.0 * se(&refr),
        "{}",
        refr.exit.mean_cm
    );
    assert!(
        (refr.exit.mean_cm - 0.86).abs() < 0.1,
        "{}",
        refr.exit.mean_cm
    );
    // Deflection: the zone rides the interface to where it meets the surface
    // (y_t = −1.15; the paper's simulation −1.11 cm).
    assert!(
        (defl.exit.mean_cm + 1.11).abs() < 0.08,
        "{}",
        defl.exit.mean_cm
    );
    // The deflected zone is narrower at the top than the refracted one.
    assert!(
        defl.exit.std_cm < 0.6 * refr.exit.std_cm,
        "{} vs {}",
        defl.exit.std_cm,
        refr.exit.std_cm
    );
}

#[test]
fn a_horizontal_layer_keeps_the_zone_vertical() {
    // Normal incidence on a horizontal interface: Snell gives no deflection,
    // so the zone still exits above the split (mirror symmetry of the cell).
    let sc = scenario(
        "homogeneous",
        &[
            "materials.corundum={ repose_deg = 33.2 }",
            "layout.regions=[{ kind = \"layer\", material = \"corundum\", z_min_cm = 0.0, z_max_cm = 2.0 }]",
            "ensemble.realizations=2000",
            "cell.height_cm=3.5",
        ],
    );
    assert_eq!(sc.interface_segments().len(), 1, "the layer top is drawn");
    let res = run_cpu(&sc, 2);
    let se = res.exit.std_cm / (res.realizations as f64).sqrt();
    assert!(
        res.exit.mean_cm.abs() < 3.0 * se,
        "{} ± {se}",
        res.exit.mean_cm
    );
    // No noise-free interface measurement for layers, but a prediction is
    // not claimed either.
    assert!(Prediction::of(&sc).solution.is_none());
}
