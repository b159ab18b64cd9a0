use proptest::prelude::*;

use super::*;
use crate::engine::medium::Medium;
use crate::engine::path::{Path, trace};
use crate::engine::solver::{Dijkstra, Solver};
use crate::scenario::regular::{lattice_overrides, lattice_scenario};
use crate::scenario::{LatticeKind, Scenario};

/// A random medium on a small lattice of a random family: the lattice, the
/// stored weights of realization `k`.
fn medium() -> impl Strategy<Value = (Lattice, Vec<f32>)> {
    (
        prop_oneof![
            Just(LatticeKind::Square8),
            Just(LatticeKind::Square16),
            Just(LatticeKind::Triangular12),
            Just(LatticeKind::Isotropic),
        ],
        5usize..24,
        5usize..24,
        0u64..(1 << 62),
        0u64..1000,
        // Noise amplitude; 1e-8 makes ξ round to exactly 1 (exact ties).
        prop_oneof![Just(1e-8), 0.05f64..0.95],
        any::<bool>(),
    )
        .prop_map(|(kind, nx, ny, seed, k, noise, gravity)| {
            let mut ov = lattice_overrides(kind, nx, ny, 0.05);
            ov.push("snell.margin_cm=0.0".into());
            ov.push(format!("ensemble.seed={seed}"));
            ov.push(format!("noise.delta={noise}"));
            if gravity {
                ov.push("pressure.law=\"hydrostatic\"".into());
            }
            let text = "name = \"twin\"\n[cell]\nwidth_cm = 1.0\nheight_cm = 1.0\n\
                        [materials.m]\nfriction = 1.0\n[layout]\nbase = \"m\"\n";
            let sc = Scenario::from_toml(text, None, &ov).expect("valid small lattice");
            let lat = Lattice::build(&sc, k);
            let mut w = vec![0f32; lat.bonds.len()];
            Medium::new(&sc).fill_weights(k, &lat.base_cost, &mut w);
            (lat, w)
        })
}

fn options() -> impl Strategy<Value = (u32, f64, WeightOrder, LaneWork, u32)> {
    (
        prop_oneof![Just(1u32), Just(7), Just(32), Just(64), Just(256)],
        prop_oneof![
            Just(0.03f64),
            Just(0.5),
            Just(1.0),
            Just(2.0),
            Just(8.0),
            Just(1e3)
        ],
        prop_oneof![Just(WeightOrder::Bond), Just(WeightOrder::Arc)],
        prop_oneof![Just(LaneWork::Node), Just(LaneWork::Arc)],
        // Arc queues that overflow (1, 4) and the default.
        prop_oneof![Just(1u32), Just(4), Just(super::ARC_QUEUE_CAP)],
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// The twin reaches Dijkstra's distances bit for bit on every node not
    /// beyond the exit, and therefore the same exit and the same path (the
    /// strict-predecessor rule reads only those, docs/gpu.md §5.3).
    #[test]
    fn twin_equals_dijkstra((lat, w) in medium(), (wg, factor, weights, lanes, queue) in options()) {
        let mut opts = TwinOptions::kernel(&lat, factor);
        opts.workgroup_size = wg;
        opts.weights = weights;
        opts.lanes = lanes;
        opts.queue_cap = queue;
        let run = solve(&lat, &w, &opts);
        let mut dij = Dijkstra::new();
        let d = dij.solve(&lat, &w).to_vec();
        let exit = crate::engine::path::exit_node(&lat, &d);
        prop_assert_eq!(run.exit, exit);
        if let Some(e) = exit {
            let dmax = d[e as usize];
            for (v, (&got, &want)) in run.dist.iter().zip(&d).enumerate() {
                if want <= dmax {
                    prop_assert_eq!(got, want, "node {} (exit distance {:#x})", v, dmax);
                } else {
                    // Beyond the exit both are tentative (early stop, pruning),
                    // but no tentative value is below the true distance.
                    prop_assert!(got > dmax, "node {}", v);
                }
            }
        }
        let mut path = Path::default();
        let flag = trace(&lat, &w, &d, &mut path).err();
        prop_assert_eq!(run.flag, flag);
        if flag.is_none() {
            prop_assert_eq!(&run.steps, &path.steps);
        }
        // Internal consistency of the counters.
        let c = run.counters;
        prop_assert_eq!(c.weight_bytes, 4 * (c.weight_reads_scattered + c.weight_reads_contiguous));
        prop_assert!(c.relaxations_won + c.relaxations_pruned <= c.relaxations);
        prop_assert!(c.busiest_lane <= c.relaxations);
        // A warp's slots are its busiest lane's work times its lanes.
        prop_assert!(c.warp_relaxations * u64::from(wg.min(WARP)) >= c.relaxations);
        prop_assert!(c.warp_relaxations >= c.busiest_lane && c.warp_relaxations <= c.relaxations);
        prop_assert_eq!(c.path_steps, run.steps.len() as u64);
        // At least one relaxation reached every node below the exit.
        if let Some(e) = exit {
            let below = d.iter().filter(|&&x| x < d[e as usize]).count() as u64;
            prop_assert!(c.relaxations_won + 1 >= below);
        }
    }
}

fn square(l: usize) -> (Scenario, Lattice, Vec<f32>) {
    let sc = lattice_scenario(LatticeKind::Square8, l, l).unwrap();
    let lat = Lattice::build(&sc, 0);
    let mut w = vec![0f32; lat.bonds.len()];
    Medium::new(&sc).fill_weights(3, &lat.base_cost, &mut w);
    (sc, lat, w)
}

/// One lane and a tiny Δ: the near set holds one bucket of width Δ, so the
/// twin is a bucketed Dijkstra and relaxes each reached node about once.
#[test]
fn small_delta_is_nearly_work_efficient_and_large_delta_needs_few_rounds() {
    let (_, lat, w) = square(32);
    let mut small = TwinOptions::kernel(&lat, 1.0 / 64.0);
    small.workgroup_size = 1;
    let mut large = small;
    large.delta = 1e6;
    let s = solve(&lat, &w, &small).counters;
    let l = solve(&lat, &w, &large).counters;
    assert!(
        (s.nodes_relaxed as f64) < 1.3 * lat.nodes() as f64,
        "{} relaxed node visits for {} nodes",
        s.nodes_relaxed,
        lat.nodes()
    );
    assert!(
        l.rounds < s.rounds / 4,
        "{} vs {} rounds",
        l.rounds,
        s.rounds
    );
    assert!(l.relaxations > s.relaxations);
}

/// CSR-ordered weights make a node's weight reads contiguous: on square8
/// (at most 8 arcs = 32 bytes) a relaxed node touches at most 2 sectors.
#[test]
fn arc_ordered_weights_read_at_most_two_sectors_per_node() {
    let (_, lat, w) = square(48);
    let mut o = TwinOptions::kernel(&lat, 2.0);
    let bond = solve(&lat, &w, &o).counters;
    o.weights = WeightOrder::Arc;
    let arc = solve(&lat, &w, &o).counters;
    assert!(arc.weight_reads_scattered <= 2 * (arc.nodes_relaxed + arc.path_steps + 1));
    assert!(bond.weight_reads_scattered > arc.weight_reads_scattered);
}

/// Dealing arcs over the lanes bounds the busiest lane by ⌈arcs / W⌉ per
/// round.
#[test]
fn spread_lanes_balance_the_round() {
    let (_, lat, w) = square(48);
    let mut o = TwinOptions::kernel(&lat, 2.0);
    o.lanes = LaneWork::Arc;
    o.workgroup_size = 64;
    let c = solve(&lat, &w, &o).counters;
    assert!(c.busiest_lane <= c.relaxations / 64 + c.rounds);
}
