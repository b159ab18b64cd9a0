//! Determinism and invariances: results depend on the scenario and the seed
//! only, never on threads, and the symmetries of the model hold exactly.

use crate::common;

use common::{run_cpu, scenario};
use shearzone::engine::lattice::Lattice;
use shearzone::engine::medium::Medium;
use shearzone::engine::path::{Path, trace};
use shearzone::engine::solver::{Dijkstra, Solver};
use shearzone::measure::analysis::analyse;

#[test]
fn thread_count_does_not_change_any_integer() {
    let sc = scenario(
        "refraction",
        &["ensemble.realizations=500", "lattice.redraw_every=120"],
    );
    let one = run_cpu(&sc, 1);
    let two = run_cpu(&sc, 2);
    let again = run_cpu(&sc, 2);
    assert_eq!(one, two);
    assert_eq!(two, again);
}

#[test]
fn mirroring_the_scenario_mirrors_d_exactly() {
    // The regular lattices share the grid's spacing, so diagonal bonds cross
    // row lines exactly at cell centres: the tie rule must mirror too.
    for kind in ["isotropic", "square8", "triangular12"] {
        let kind = format!("lattice.kind={kind}");
        let base = [
            "ensemble.realizations=300",
            "cell.split_cm=0.3",
            kind.as_str(),
        ];
        let a = scenario("refraction", &base);
        let mut mirrored = base.to_vec();
        mirrored.push("cell.mirror=true");
        let b = scenario("refraction", &mirrored);
        let (ra, rb) = (run_cpu(&a, 2), run_cpu(&b, 2));
        let (da, db) = (analyse(&a, &ra), analyse(&b, &rb));
        let (nz, ny) = da.counts.dim();
        for j in 0..nz {
            for c in 0..ny {
                assert_eq!(
                    da.counts[[j, c]],
                    db.counts[[j, ny - 1 - c]],
                    "{kind} row {j} col {c}"
                );
            }
        }
        let (ea, eb) = (ra.exits.unwrap(), rb.exits.unwrap());
        assert!(ea.iter().zip(&eb).all(|(x, y)| *x == -*y), "{kind}");
        let (ha, hb) = (&ra.exit_histogram, &rb.exit_histogram);
        assert_eq!(ha.len(), ny + 1);
        assert!(
            ha.iter().rev().eq(hb.iter()),
            "{kind}: histogram not mirrored"
        );
        // Exits sit on bin centres: no bin between two occupied ones is empty
        // just because of rounding (the old floor() binning alternated).
        let occupied: Vec<usize> = (0..ha.len()).filter(|&i| ha[i] > 0).collect();
        let span = occupied.last().unwrap() - occupied.first().unwrap() + 1;
        assert!(
            occupied.len() * 10 >= span * 7,
            "{kind}: sparse histogram {ha:?}"
        );
    }
}

/// Paths of the first `n` realizations.
fn paths(sc: &shearzone::Scenario, scale_xi: f32, n: u64) -> Vec<Path> {
    let lat = Lattice::build(sc, 0);
    let m = Medium::new(sc);
    let mut w = vec![0f32; lat.bonds.len()];
    let mut d = Dijkstra::new();
    (0..n)
        .map(|k| {
            m.fill_weights(k, &lat.base_cost, &mut w);
            w.iter_mut().for_each(|x| *x *= scale_xi);
            let dist = d.solve(&lat, &w);
            let mut p = Path::default();
            trace(&lat, &w, dist, &mut p).expect("traceable");
            p.cost = 0; // costs scale; only the route is compared
            p
        })
        .collect()
}

#[test]
fn scaling_friction_pressure_or_noise_leaves_every_path_unchanged() {
    let sc = scenario("refraction", &[]);
    let reference = paths(&sc, 1.0, 60);
    // Powers of two scale every f32 exactly, so every path must be identical.
    let glass = 21.9f64.to_radians().tan();
    let cor = 33.2f64.to_radians().tan();
    let scaled_mu = shearzone::Scenario::preset(
        "refraction",
        &[
            "materials.glass={ friction = ".to_string() + &format!("{} }}", 4.0 * glass),
            "materials.corundum={ friction = ".to_string() + &format!("{} }}", 4.0 * cor),
        ],
    )
    .unwrap();
    assert_eq!(paths(&scaled_mu, 1.0, 60), reference, "mu x 4");
    let scaled_p = scenario("refraction", &["pressure.scale=0.5"]);
    assert_eq!(paths(&scaled_p, 1.0, 60), reference, "p x 1/2");
    assert_eq!(paths(&sc, 2.0, 60), reference, "xi x 2");
    // Other factors round differently in f32; near-degenerate alternatives
    // may then swap, so demand nearly all, not all, paths unchanged.
    let scaled_p3 = scenario("refraction", &["pressure.scale=3.0"]);
    let same = paths(&scaled_p3, 1.0, 60)
        .iter()
        .zip(&reference)
        .filter(|(a, b)| a == b)
        .count();
    assert!(same >= 57, "p x 3: {same}/60 paths unchanged");
}
