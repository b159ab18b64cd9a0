//! Dijkstra (radix heap) and Dial (bucket queue) against a brute-force Bellman–Ford on random small graphs: the
//! same bits for every node not beyond the exit, and therefore the same exit
//! and the same path under the fixed rule.

use proptest::prelude::*;
use shearzone::engine::lattice::Lattice;
use shearzone::engine::path::{Path, trace};
use shearzone::engine::solver::{BellmanFord, Dial, Dijkstra, Solver, UNREACHED};
use shearzone::scenario::LatticeKind;

/// A connected random graph: a random spanning tree plus extra bonds.
fn graph() -> impl Strategy<Value = (Lattice, Vec<f32>)> {
    (3usize..40)
        .prop_flat_map(|n| {
            (
                Just(n),
                proptest::collection::vec(any::<u32>(), n - 1),
                proptest::collection::vec((0..n, 0..n), 0..3 * n),
                proptest::collection::vec(1u32..10_000, 4 * n),
                proptest::collection::vec(any::<bool>(), n),
            )
        })
        .prop_map(|(n, parents, extra, wraw, sinkmask)| {
            let mut bonds = Vec::new();
            for (i, p) in parents.iter().enumerate() {
                let v = i + 1;
                let u = (*p as usize) % v;
                bonds.push([u as u32, v as u32]);
            }
            for (a, b) in extra {
                if a != b {
                    bonds.push([a.min(b) as u32, a.max(b) as u32]);
                }
            }
            bonds.sort_unstable();
            bonds.dedup();
            // Positions only matter for the rasterizer; the solver ignores them.
            let pos = (0..n).map(|i| [i as f64, i as f64]).collect();
            // Weights drawn from a coarse set so that exact ties happen.
            let weights: Vec<f32> = bonds
                .iter()
                .enumerate()
                .map(|(i, _)| (wraw[i % wraw.len()] % 50 + 1) as f32 * 0.125)
                .collect();
            let mut sinks: Vec<u32> = (1..n as u32).filter(|&i| sinkmask[i as usize]).collect();
            if sinks.is_empty() {
                sinks.push(n as u32 - 1);
            }
            let lat = Lattice::from_graph(
                LatticeKind::Square8,
                1.0,
                pos,
                bonds,
                weights.clone(),
                0,
                sinks,
            );
            (lat, weights)
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn dijkstra_equals_bellman_ford((lat, w) in graph()) {
        let mut dij = Dijkstra::new();
        let mut dial = Dial::new();
        let mut bf = BellmanFord::default();
        let d1 = dij.solve(&lat, &w).to_vec();
        let d2 = bf.solve(&lat, &w).to_vec();
        let d3 = dial.solve(&lat, &w).to_vec();
        let exit2 = shearzone::engine::path::exit_node(&lat, &d2).expect("connected graph");
        let dmax = d2[exit2 as usize];
        for v in 0..lat.nodes() {
            prop_assert!(d2[v] != UNREACHED, "graph is connected");
            if d2[v] <= dmax {
                prop_assert_eq!(d1[v], d2[v], "dijkstra, node {} (exit distance {:#x})", v, dmax);
                prop_assert_eq!(d3[v], d2[v], "dial, node {} (exit distance {:#x})", v, dmax);
            } else {
                prop_assert!(d1[v] >= d2[v], "Dijkstra never undercuts the true distance");
                prop_assert!(d3[v] >= d2[v], "Dial never undercuts the true distance");
            }
        }
        let (mut p1, mut p2, mut p3) = (Path::default(), Path::default(), Path::default());
        prop_assert!(trace(&lat, &w, &d1, &mut p1).is_ok());
        prop_assert!(trace(&lat, &w, &d2, &mut p2).is_ok());
        prop_assert!(trace(&lat, &w, &d3, &mut p3).is_ok());
        prop_assert_eq!(&p1, &p2);
        prop_assert_eq!(&p3, &p2);
        // The path's cost is the left fold of its weights, source to exit.
        let mut cost = 0f32;
        for s in p1.steps.iter().rev() {
            cost += w[s.bond as usize];
        }
        prop_assert_eq!(cost.to_bits(), p1.cost);
    }

    #[test]
    fn brute_force_distances_are_shortest((lat, w) in graph()) {
        // Independent check of the oracle itself: no bond can shorten a
        // distance (the fixed point of relaxation), and each reached node but
        // the source has a tight in-bond.
        let mut bf = BellmanFord::default();
        let d = bf.solve(&lat, &w).to_vec();
        for v in 0..lat.nodes() as u32 {
            let dv = d[v as usize];
            let mut tight = v == lat.source;
            for a in lat.neighbours(v) {
                let du = f32::from_bits(d[a.node as usize]);
                let via = (du + w[a.bond as usize]).to_bits();
                prop_assert!(via >= dv);
                tight |= via == dv;
            }
            prop_assert!(tight);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Real lattices and media, including hydrostatic pressure whose weights
    /// span four decades (Dial then works with a coarse ring).
    #[test]
    fn solvers_agree_on_real_lattices(
        kind in 0usize..5,
        hydro in any::<bool>(),
        k in 0u64..1_000_000,
        delta in 0.05f64..0.95,
    ) {
        let kinds = ["isotropic", "triangular12", "square8", "square16", "square32"];
        let law = if hydro { "hydrostatic" } else { "uniform" };
        let sc = shearzone::Scenario::preset(
            "refraction",
            &[
                format!("lattice.kind={}", kinds[kind]),
                format!("pressure.law=\"{law}\""),
                format!("noise.delta={delta}"),
                "cell.width_cm=1.6".into(),
                "cell.height_cm=1.2".into(),
                "layout.regions.0.surface_y_cm=-0.3".into(),
            ],
        )
        .unwrap();
        let lat = Lattice::build(&sc, k);
        let mut w = vec![0f32; lat.bonds.len()];
        shearzone::engine::medium::Medium::new(&sc).fill_weights(k, &lat.base_cost, &mut w);
        let d_ref = BellmanFord::default().solve(&lat, &w).to_vec();
        let exit = shearzone::engine::path::exit_node(&lat, &d_ref).unwrap();
        let mut p_ref = Path::default();
        prop_assert!(trace(&lat, &w, &d_ref, &mut p_ref).is_ok());
        let mut solvers: [Box<dyn Solver>; 2] = [Box::new(Dijkstra::new()), Box::new(Dial::new())];
        for s in solvers.iter_mut() {
            let d = s.solve(&lat, &w).to_vec();
            for v in 0..lat.nodes() {
                if d_ref[v] <= d_ref[exit as usize] {
                    prop_assert_eq!(d[v], d_ref[v], "{} node {}", s.name(), v);
                }
            }
            let mut p = Path::default();
            prop_assert!(trace(&lat, &w, &d, &mut p).is_ok());
            prop_assert_eq!(&p, &p_ref);
        }
    }
}
