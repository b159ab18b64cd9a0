//! Studies that split and merge: any split into shards, merged in any order,
//! and any extension of a smaller result, give the bytes of the single run.

use crate::common;

use std::path::{Path, PathBuf};

use common::scenario;
use proptest::prelude::*;
use shearzone::Scenario;
use shearzone::backend::CpuBackend;
use shearzone::observer::Silent;
use shearzone::study::merge::merge;
use shearzone::study::run::shard_range;
use shearzone::study::{RunOptions, run_on};

/// The files that must be byte-identical.
const EXACT: [&str; 5] = [
    "counts.npy",
    "batch_counts.npy",
    "exits.npy",
    "exit_histogram.npy",
    "ensemble.bin",
];

/// A quick scenario: a coarse homogeneous cell, blocks of 25 realizations.
fn quick(n: u64) -> Scenario {
    scenario(
        "homogeneous",
        &[
            &format!("ensemble.realizations={n}"),
            "ensemble.batches=4",
            "lattice.redraw_every=25",
            "lattice.spacing_cm=0.2",
            "grid.cell_cm=0.2",
            "cell.width_cm=3.0",
            "cell.height_cm=2.0",
        ],
    )
}

fn run_part(sc: &Scenario, part: Option<std::ops::Range<u64>>, out: &Path) {
    let mut cpu = CpuBackend::new(1).unwrap();
    let opts = RunOptions {
        part,
        ..RunOptions::default()
    };
    run_on(sc, out, &opts, &mut cpu, &Silent).unwrap();
}

fn same(a: &Path, b: &Path) -> Result<(), TestCaseError> {
    for f in EXACT {
        prop_assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
    let strip = |p: &Path| {
        let mut v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(p.join("summary.json")).unwrap()).unwrap();
        for k in [
            "elapsed_s",
            "realizations_per_s",
            "backend",
            "backend_detail",
            "backend_info",
            "threads",
            "lattice_draws_built",
            "thread_budget",
        ] {
            v.as_object_mut().unwrap().remove(k);
        }
        v
    };
    prop_assert_eq!(strip(a), strip(b));
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// K shards of N, merged in a shuffled order.
    #[test]
    fn shards_merge_to_the_single_run(n in 30u64..400, k in 1u64..6, seed in any::<u64>()) {
        let tmp = tempfile::tempdir().unwrap();
        let sc = quick(n);
        let single = tmp.path().join("single");
        run_part(&sc, None, &single);
        let blocks = n.div_ceil(25);
        let k = k.min(blocks);
        let mut dirs: Vec<PathBuf> = Vec::new();
        for i in 0..k {
            let d = tmp.path().join(format!("shard-{i}"));
            run_part(&sc, Some(shard_range(&sc, i, k).unwrap()), &d);
            dirs.push(d);
        }
        // A deterministic shuffle from the case's seed.
        let mut order: Vec<usize> = (0..dirs.len()).collect();
        let mut s = seed | 1;
        for i in (1..order.len()).rev() {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            order.swap(i, (s % (i as u64 + 1)) as usize);
        }
        let shuffled: Vec<PathBuf> = order.iter().map(|&i| dirs[i].clone()).collect();
        let merged = tmp.path().join("merged");
        merge(&shuffled, &merged, false, &Silent).unwrap();
        same(&single, &merged)?;
    }

    /// A result of N1 < N extended by the range [N1, N) run at N, merged in
    /// either order, equals the run of N.
    #[test]
    fn an_extended_result_equals_the_larger_run(n in 60u64..400, frac in 0.05f64..0.95, first in any::<bool>()) {
        let tmp = tempfile::tempdir().unwrap();
        let n1 = ((n as f64 * frac) as u64).max(1);
        let small = tmp.path().join("small");
        run_part(&quick(n1), None, &small);
        let ext = tmp.path().join("ext");
        run_part(&quick(n), Some(n1..n), &ext);
        let single = tmp.path().join("single");
        run_part(&quick(n), None, &single);
        let dirs = if first { vec![small, ext] } else { vec![ext, small] };
        let merged = tmp.path().join("merged");
        merge(&dirs, &merged, false, &Silent).unwrap();
        same(&single, &merged)?;
    }
}

#[test]
fn merge_refuses_other_scenarios_overlaps_and_gaps() {
    let tmp = tempfile::tempdir().unwrap();
    let sc = quick(100);
    let d = |name: &str| tmp.path().join(name);
    run_part(&sc, Some(0..40), &d("a"));
    run_part(&sc, Some(30..70), &d("b"));
    run_part(&sc, Some(70..100), &d("c"));
    let other = quick(100).derive(|s| s.ensemble.seed = 99).unwrap();
    run_part(&other, Some(40..70), &d("seed99"));
    let err = |dirs: &[&str]| {
        let dirs: Vec<PathBuf> = dirs.iter().map(|n| d(n)).collect();
        let e = merge(&dirs, &d("out"), false, &Silent).unwrap_err();
        assert!(e.is_input_error(), "{e}");
        assert!(!d("out").exists());
        e.to_string()
    };
    let e = err(&["a", "c"]);
    assert!(e.contains("[40, 70)"), "{e}");
    let e = err(&["a", "b", "c"]);
    assert!(e.contains("overlap on [30, 40)"), "{e}");
    let e = err(&["a", "seed99", "c"]);
    assert!(e.contains("ensemble.seed"), "{e}");
    // A folder that is not a result.
    std::fs::create_dir(d("plain")).unwrap();
    let e = err(&["plain"]);
    assert!(e.contains("not a shearzone result"), "{e}");
    // The ranges summary.json claims must match what ensemble.bin holds.
    std::fs::create_dir(d("edited")).unwrap();
    for e in std::fs::read_dir(d("b")).unwrap().flatten() {
        std::fs::copy(e.path(), d("edited").join(e.file_name())).unwrap();
    }
    let sj = d("edited").join("summary.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&sj).unwrap()).unwrap();
    v["completed_ranges"] = serde_json::json!([[40, 70]]);
    std::fs::write(&sj, v.to_string()).unwrap();
    let e = err(&["a", "edited", "c"]);
    assert!(e.contains("ensemble.bin holds 40"), "{e}");
    // The output cannot be one of the inputs.
    let dirs = vec![d("a"), d("c")];
    let e = merge(&dirs, &d("a"), true, &Silent).unwrap_err();
    assert!(e.to_string().contains("also the output folder"), "{e}");
    assert!(d("a").join("ensemble.bin").is_file());
    // A damaged ensemble.bin is caught by its checksum.
    let bin = d("c").join("ensemble.bin");
    let mut bytes = std::fs::read(&bin).unwrap();
    bytes[40] ^= 1;
    std::fs::write(&bin, bytes).unwrap();
    let e = err(&["c"]);
    assert!(e.contains("checksum"), "{e}");
}

#[test]
fn a_sweep_sharded_by_point_merges_to_the_single_sweep() {
    use shearzone::study::sweep::{Gravity, SweepSpec, merge_sweeps, shard_points, sweep};
    let tmp = tempfile::tempdir().unwrap();
    let base = scenario("refraction", &["ensemble.realizations=60"]);
    let spec = SweepSpec {
        param: "layout.regions.0.phi_deg".into(),
        values: vec![50.0, 60.0, 70.0],
        gravity: Gravity::Both,
        auto_geometry: true,
        figure_format: Default::default(),
        keep_points: false,
    };
    let mut cpu = CpuBackend::new(1).unwrap();
    let full = tmp.path().join("full");
    sweep(&base, &spec, None, &full, false, &mut cpu, &Silent).unwrap();
    let mut dirs = Vec::new();
    for i in [2, 0, 3, 1] {
        let d = tmp.path().join(format!("part-{i}"));
        let part = shard_points(spec.points(), i, 4).unwrap();
        sweep(&base, &spec, Some(part), &d, false, &mut cpu, &Silent).unwrap();
        dirs.push(d);
    }
    let merged = tmp.path().join("merged");
    merge_sweeps(&dirs, &merged, false, &Silent).unwrap();
    for f in ["sweep.csv", "sweep.json", "sweep_part.json"] {
        assert_eq!(
            std::fs::read(full.join(f)).unwrap(),
            std::fs::read(merged.join(f)).unwrap(),
            "{f}"
        );
    }
    let e = merge_sweeps(&dirs[..3], &tmp.path().join("gap"), false, &Silent).unwrap_err();
    assert!(e.to_string().contains("missing"), "{e}");
}
