//! Material densities (docs/model.md §2.2, §4.11): the overburden pressure
//! on the lattice, its invariance under a common density factor, and the
//! noise-free lattice zone against the exact solution.

use crate::common;

use common::scenario;
use shearzone::engine::lattice::Lattice;
use shearzone::engine::medium::Medium;
use shearzone::engine::path::{Path, trace};
use shearzone::engine::solver::{Dijkstra, Solver};
use shearzone::measure::refraction::Prediction;

/// Paths (route only) of the first `n` realizations.
fn paths(sc: &shearzone::Scenario, n: u64) -> Vec<Path> {
    let lat = Lattice::build(sc, 0);
    let m = Medium::new(sc);
    let mut w = vec![0f32; lat.bonds.len()];
    let mut d = Dijkstra::new();
    (0..n)
        .map(|k| {
            m.fill_weights(k, &lat.base_cost, &mut w);
            let dist = d.solve(&lat, &w);
            let mut p = Path::default();
            trace(&lat, &w, dist, &mut p).expect("traceable");
            p.cost = 0; // costs scale; only the route is compared
            p
        })
        .collect()
}

fn with_densities(corundum: f64, glass: f64) -> shearzone::Scenario {
    scenario(
        "refraction",
        &[
            &format!("materials.corundum.density={corundum}"),
            &format!("materials.glass.density={glass}"),
        ],
    )
}

#[test]
fn unit_densities_change_no_bond_cost() {
    let plain = Lattice::build(&scenario("refraction", &[]), 0);
    let ones = Lattice::build(&with_densities(1.0, 1.0), 0);
    assert_eq!(plain.base_cost, ones.base_cost);
}

#[test]
fn a_common_density_factor_leaves_every_path_unchanged() {
    let base = with_densities(1.6, 1.0);
    let reference = paths(&base, 60);
    // A power of two scales every f64 product and sum exactly, hence every
    // f32 cost, weight and path sum: identical bits, identical paths.
    let doubled = with_densities(3.2, 2.0);
    let (l0, l1) = (Lattice::build(&base, 0), Lattice::build(&doubled, 0));
    assert!(
        l0.base_cost
            .iter()
            .zip(&l1.base_cost)
            .all(|(a, b)| (2.0 * a).to_bits() == b.to_bits())
    );
    assert_eq!(paths(&doubled, 60), reference, "densities x 2");
    // Other factors round differently in f32; near-degenerate alternatives
    // may swap, so demand nearly all paths, and every exit within two
    // spacings.
    let tripled = with_densities(4.8, 3.0);
    let other = paths(&tripled, 60);
    let same = other.iter().zip(&reference).filter(|(a, b)| a == b).count();
    assert!(same >= 57, "densities x 3: {same}/60 paths unchanged");
    let lat = Lattice::build(&tripled, 0);
    for (a, b) in other.iter().zip(&reference) {
        let dy = lat.pos[a.exit as usize][0] - lat.pos[b.exit as usize][0];
        assert!(dy.abs() <= 2.0 * 0.05 + 1e-9, "exit moved by {dy} cm");
    }
}

/// The noise-free lattice zone (weights = c0, mean exit over 12 point sets)
/// exits where the exact solution does, within the lattice's own
/// discretisation (at a = 0.05 cm the refraction preset's ensemble top
/// centre extrapolates to 0.885 cm at Δ → 0 against the exact 0.863 cm,
/// docs/studies.md, "The finite-Δ bias"), and a density contrast moves both the same
/// way by about the same amount.
#[test]
fn the_noise_free_lattice_zone_follows_the_density_contrast() {
    // Mean over 12 point sets: one draw's noise-free exit scatters by
    // about 0.05 cm around the mean.
    let exit = |sc: &shearzone::Scenario| {
        let draws = 12;
        (0..draws)
            .map(|i| {
                let lat = Lattice::build(sc, i);
                let mut d = Dijkstra::new();
                let dist = d.solve(&lat, &lat.base_cost);
                let mut p = Path::default();
                trace(&lat, &lat.base_cost, dist, &mut p).expect("traceable");
                lat.pos[p.exit as usize][0]
            })
            .sum::<f64>()
            / draws as f64
    };
    let mut tops = Vec::new();
    for (cor, glass) in [(1.0, 1.0), (1.6, 1.0), (1.0, 1.1)] {
        let sc = with_densities(cor, glass);
        let exact = Prediction::of(&sc)
            .solution
            .expect("noise-free solution")
            .top_cm;
        let lattice = exit(&sc);
        eprintln!("ρ = ({cor}, {glass}): exact {exact:.4}, noise-free lattice {lattice:.4}");
        assert!((lattice - exact).abs() < 0.08, "{lattice} vs {exact}");
        tops.push((exact, lattice));
    }
    for k in [1, 2] {
        let (de, dl) = (tops[k].0 - tops[0].0, tops[k].1 - tops[0].1);
        assert!(
            de.abs() > 0.05 && de.signum() == dl.signum(),
            "{de} vs {dl}"
        );
        assert!(
            (dl - de).abs() < 0.04,
            "shift {dl} on the lattice, {de} exact"
        );
    }
}

/// Layouts the density-aware noise-free solver does not solve get a reason,
/// and a Snell fit that cannot follow the pressure says that it falls back.
#[test]
fn unsupported_density_layouts_say_why() {
    let defl = scenario("deflection", &["materials.corundum.density=1.6"]);
    assert!(Prediction::of(&defl).solution.is_none());
    let why = Prediction::of(&defl).unavailable.expect("a reason");
    assert!(why.contains("not an extremal"), "{why}");
    // Equal densities are the density-free solution, with no notice.
    let equal = scenario(
        "deflection",
        &[
            "materials.corundum.density=1.6",
            "materials.glass.density=1.6",
        ],
    );
    assert_eq!(
        Prediction::of(&equal).solution.unwrap().path,
        Prediction::of(&scenario("deflection", &[]))
            .solution
            .unwrap()
            .path
    );
    assert!(Prediction::of(&equal).unavailable.is_none());
    // Split left of where the interface meets the surface: refused, and the
    // Snell fit falls back to straight lines with a notice.
    let left = scenario(
        "refraction",
        &[
            "materials.corundum.density=1.6",
            "layout.regions.0.surface_y_cm=0.3",
        ],
    );
    assert!(Prediction::of(&left).solution.is_none());
    let why = Prediction::of(&left).unavailable.expect("a reason");
    assert!(why.contains("left of where the interface meets"), "{why}");
    let note = Prediction::of(&left).snell_note.expect("a note");
    assert!(note.contains("straight"), "{note}");
    // The paper's cell with denser corundum is solved, and fitted with the
    // rotated catenary (no note).
    let cor = with_densities(1.6, 1.0);
    assert!(Prediction::of(&cor).solution.is_some());
    assert!(Prediction::of(&cor).snell_note.is_none());
    assert!(Prediction::of(&cor).unavailable.is_none());
}
