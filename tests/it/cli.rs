//! The binary end to end: a small run writes every documented file, numpy
//! reads them with the documented shapes and dtypes, runs are byte-identical
//! across thread counts, and every bad scenario exits with code 2 and names
//! the field without writing anything.

use std::path::Path;
use std::process::{Command, Output};

fn shearzone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shearzone"))
        .args(args)
        .output()
        .expect("binary runs")
}

const SMALL: [&str; 8] = [
    "--set",
    "ensemble.realizations=300",
    "--set",
    "ensemble.batches=5",
    "--set",
    "cell.height_cm=3.0",
    "--set",
    "lattice.redraw_every=100",
];

fn run_small(out: &Path, threads: &str) -> Output {
    let mut args = vec![
        "run",
        "--preset",
        "refraction",
        "--quiet",
        "--threads",
        threads,
    ];
    args.extend_from_slice(&SMALL);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    shearzone(&args)
}

#[test]
fn run_writes_every_file_and_is_byte_identical_across_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let out = run_small(&a, "1");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(run_small(&b, "2").status.success());
    for f in [
        "summary.json",
        "scenario.toml",
        "counts.npy",
        "displacement.npy",
        "strain.npy",
        "exits.npy",
        "batch_counts.npy",
        "exit_histogram.npy",
        "centerline.csv",
        "top_profile.csv",
        "displacement.png",
        "strain.png",
        "result.nc",
    ] {
        assert!(a.join(f).is_file(), "{f} missing");
    }
    for f in [
        "counts.npy",
        "exits.npy",
        "batch_counts.npy",
        "centerline.csv",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between 1 and 2 threads"
        );
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("summary.json")).unwrap()).unwrap();
    for key in [
        "version",
        "scenario",
        "seed",
        "realizations",
        "backend",
        "threads",
        "lattice_draws_built",
        "top_center_cm",
        "top_center_stderr_cm",
        "top_width_cm",
        "elapsed_s",
        "realizations_per_s",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    for key in ["kind", "nodes", "bonds", "spacing_cm", "lattices_drawn"] {
        assert!(summary["lattice"].get(key).is_some(), "lattice.{key}");
    }
    // Both waits: the backend's for the host's draws, in all and per piece.
    let info = &summary["backend_info"];
    let (all, most) = (
        info["draw_wait_s"].as_f64().unwrap(),
        info["draw_wait_max_s"].as_f64().unwrap(),
    );
    assert!(0.0 <= most && most <= all, "{info}");
    assert!(summary["lattice_draws_built"].as_u64().unwrap() >= 1);
    assert_eq!(summary["realizations"], 300);
    assert_eq!(summary["lattice"]["lattices_drawn"], 3);
    assert_eq!(summary["backend"], "cpu");
    let top = summary["top_center_cm"].as_f64().unwrap();
    assert!(top > 0.3 && top < 1.5, "{top}");
    // The saved scenario reproduces the run.
    let c = tmp.path().join("c");
    let out = shearzone(&[
        "run",
        a.join("scenario.toml").to_str().unwrap(),
        "--quiet",
        "--out",
        c.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(a.join("counts.npy")).unwrap(),
        std::fs::read(c.join("counts.npy")).unwrap()
    );
    numpy_check(&a);
}

/// numpy loads every .npy with the documented shape and dtype.
fn numpy_check(dir: &Path) {
    let probe = Command::new("python3")
        .args(["-c", "import numpy"])
        .output();
    if !probe.map(|o| o.status.success()).unwrap_or(false) {
        assert!(
            std::env::var_os("CI").is_none(),
            "numpy is required in CI (.ci/run installs it)"
        );
        eprintln!("skipping numpy check: python3 with numpy not found");
        return;
    }
    let script = r#"
import json, sys, numpy as np
d = sys.argv[1]
s = json.load(open(d + "/summary.json"))
nz, ny, n, b = s["grid"]["nz"], s["grid"]["ny"], s["realizations"], len(s["batches"])
c = np.load(d + "/counts.npy"); assert c.dtype == np.uint64 and c.shape == (nz, ny), (c.dtype, c.shape)
D = np.load(d + "/displacement.npy"); assert D.dtype == np.float64 and D.shape == (nz, ny)
g = np.load(d + "/strain.npy"); assert g.dtype == np.float64 and g.shape == (nz, ny)
e = np.load(d + "/exits.npy"); assert e.dtype == np.float32 and e.shape == (n,)
bc = np.load(d + "/batch_counts.npy"); assert bc.dtype == np.uint64 and bc.shape == (b, nz, ny)
h = np.load(d + "/exit_histogram.npy"); assert h.dtype == np.uint64 and h.shape == (ny + 1,)
assert np.array_equal(bc.sum(axis=0), c)
assert np.allclose(D, c / n)
assert h.sum() == n
assert abs(float(e.mean()) - s["top_center_cm"]) < 1e-5
assert D[0, 0] == 0.0 and D[-1, -1] == 1.0   # right slider moves
print("ok")
"#;
    let out = Command::new("python3")
        .args(["-c", script, dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "numpy check failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn force_replaces_only_a_shearzone_result() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("precious.txt"), "keep me").unwrap();
    let o = run_small(&out, "2");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert!(out.join("precious.txt").is_file());
    // Not a shearzone output folder: refused even with --force, untouched.
    let mut args = vec!["run", "--preset", "refraction", "--quiet", "--force"];
    args.extend_from_slice(&SMALL);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    let o = shearzone(&args);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a shearzone output folder"));
    assert!(out.join("precious.txt").is_file());
    // A shearzone result is replaced with --force, and only with it.
    std::fs::remove_file(out.join("precious.txt")).unwrap();
    assert!(run_small(&out, "2").status.success());
    assert!(out.join(".shearzone-output").is_file());
    assert_eq!(run_small(&out, "2").status.code(), Some(2));
    assert!(shearzone(&args).status.success());
    assert!(out.join("counts.npy").is_file());
    // No temporaries, locks or checkpoints are left behind.
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn every_bad_scenario_exits_2_and_names_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("never");
    let bad_friction = tmp.path().join("bad.toml");
    std::fs::write(
        &bad_friction,
        shearzone::scenario::preset_text("homogeneous")
            .unwrap()
            .replace("repose_deg = 21.9", "friction = -0.4"),
    )
    .unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["--set", "materials.glass.repose_deg=0"],
            "materials.glass.repose_deg",
        ),
        (
            &["--set", "materials.glass={ friction = 0.0 }"],
            "materials.glass.friction",
        ),
        (&["--set", "noise.delta=1.0"], "noise.delta"),
        (&["--set", "noise.delta=0"], "noise.delta"),
        (&["--set", "noise.delta=-0.2"], "noise.delta"),
        (&["--set", "cell.split_cm=2.5"], "cell.split_cm"),
        (
            &["--set", "layout.regions.0.surface_y_cm=40"],
            "layout.regions[0].surface_y_cm",
        ),
        (
            &["--set", "layout.regions.0.phi_deg=120"],
            "layout.regions[0].phi_deg",
        ),
        (
            &["--set", "layout.regions.0.material=\"mud\""],
            "layout.regions[0].material",
        ),
        (&["--set", "layout.base=\"mud\""], "layout.base"),
        (
            &["--set", "ensemble.realizations=0"],
            "ensemble.realizations",
        ),
        (&["--realizations", "0"], "ensemble.realizations"),
        (
            &["--set", "lattice.spacing_cm=0.00005"],
            "lattice.spacing_cm",
        ),
        (&["--set", "lattice.spacing_cm=-1"], "lattice.spacing_cm"),
        (&["--set", "cell.width_cm=-4"], "cell.width_cm"),
        (&["--set", "cell.colour=3"], "colour"),
        (&["--set", "cell.width_cm=\"wide\""], "cell.width_cm"),
        (&["--set", "lattice.kind=\"hexagonal\""], "lattice.kind"),
        (&["--set", "pressure.law=\"lunar\""], "pressure.law"),
        (&["--set", "ensemble.batches=0"], "ensemble.batches"),
        (&["--set", "grid.cell_cm=0"], "grid.cell_cm"),
        (&["--preset", "nonsense"], "preset"),
        (&["--set", "novalue"], "KEY=VALUE"),
    ];
    for (extra, field) in cases {
        let mut args = vec!["run", "--quiet", "--out", out.to_str().unwrap()];
        if !extra.contains(&"--preset") {
            args.extend_from_slice(&["--preset", "refraction"]);
        }
        args.extend_from_slice(extra);
        let o = shearzone(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(
            err.contains(field),
            "{extra:?}: message does not name {field}: {err}"
        );
        assert!(!err.contains("panicked"), "{extra:?}: {err}");
        assert!(!out.exists(), "{extra:?} wrote output");
    }
    let o = shearzone(&[
        "run",
        bad_friction.to_str().unwrap(),
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("materials.glass.friction"));
    let o = shearzone(&[
        "run",
        "/nonexistent/scenario.toml",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/scenario.toml"));
}

#[test]
fn presets_list_and_print_valid_toml() {
    let o = shearzone(&["presets"]);
    let list = String::from_utf8_lossy(&o.stdout);
    for p in ["refraction", "deflection", "homogeneous", "fermat", "lens"] {
        assert!(list.contains(p));
        let o = shearzone(&["presets", "show", p]);
        assert!(o.status.success());
        let text = String::from_utf8(o.stdout).unwrap();
        shearzone::Scenario::from_toml(&text, None, &[]).expect("printed preset parses");
    }
}

#[test]
fn bench_prints_one_json_object_per_configuration() {
    let o = shearzone(&[
        "bench",
        "--lattice",
        "square8",
        "--size",
        "32x24",
        "--threads",
        "1,2",
        "--realizations",
        "50",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    for (l, t) in lines.iter().zip([1, 2]) {
        assert_eq!(l["threads"], t);
        assert_eq!(l["nodes"], 32 * 24);
        assert_eq!(l["lattice"], "square8");
        assert_eq!(l["realizations"], 50);
        for k in [
            "backend",
            "bonds",
            "seconds",
            "realizations_per_s",
            "us_per_realization",
        ] {
            assert!(l.get(k).is_some(), "{k}");
        }
    }
}

#[test]
fn bench_model_prints_the_twins_counts_and_an_estimate_per_device() {
    let o = shearzone(&[
        "bench",
        "--model",
        "--lattice",
        "square8",
        "--size",
        "32x24",
        "--device",
        "h100,lavapipe",
        "--alternatives",
        "--realizations",
        "3",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).expect("one JSON object");
    let variants = r["variants"].as_array().unwrap();
    assert_eq!(variants[0]["profile"]["label"], "kernel");
    assert!(variants.len() >= 6, "kernel and the alternatives");
    for v in variants {
        let p = &v["profile"];
        assert_eq!(p["nodes"], 32 * 24);
        assert_eq!(p["realizations"], 3);
        assert!(p["total"]["rounds"].as_u64().unwrap() > 0);
        assert!(p["total"]["busiest_lane"].as_u64().unwrap() > 0);
        let devices: Vec<&str> = v["estimates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["device"].as_str().unwrap())
            .collect();
        assert!(devices.contains(&"h100") && devices.contains(&"lavapipe"));
        for e in v["estimates"].as_array().unwrap() {
            assert!(e["realizations_per_s"].as_f64().unwrap() > 0.0);
        }
    }
    // The text table names the bound of each estimate.
    let o = shearzone(&[
        "bench",
        "--model",
        "--lattice",
        "square8",
        "--size",
        "32x24",
    ]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("kernel") && text.contains("h100") && text.contains("latency"));
    // Draws that bind (a new one per realization) come with the
    // `redraw_every` that would unbind them, in the table's text and the
    // JSON, and only where the draws bind.
    let args = [
        "bench",
        "--model",
        "--preset",
        "refraction",
        "--set",
        "lattice.redraw_every=1",
        "--realizations",
        "1",
    ];
    let o = shearzone(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("the lattice draws bind; lattice.redraw_every >= "),
        "{text}"
    );
    let o = shearzone(&[&args[..], &["--json"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    for e in r["variants"][0]["estimates"].as_array().unwrap() {
        let every = &e["redraw_every_to_unbind"];
        match (
            e["bound"].as_str().unwrap(),
            e["device_weights"].as_bool().unwrap(),
        ) {
            // With device weights nothing else shares the host's threads.
            ("lattice builds", true) => assert!(every.as_u64().unwrap() >= 2, "{e}"),
            // With host weights, unless the weights alone bind the host.
            ("lattice builds", false) => assert!(every.is_null() || every.as_u64().unwrap() >= 2),
            _ => assert!(every.is_null(), "{e}"),
        }
    }
    // --host-threads scales the host's share: with host weights on one
    // thread the host binds, on 256 it does not.
    let host_rate = |threads: &str| -> f64 {
        let o = shearzone(&[
            "bench",
            "--model",
            "--lattice",
            "square8",
            "--size",
            "32x24",
            "--host-threads",
            threads,
            "--realizations",
            "2",
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r: serde_json::Value =
            serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
        let e = &r["variants"][0]["estimates"];
        e.as_array()
            .unwrap()
            .iter()
            .filter(|e| e["device_weights"] == false)
            .map(|e| e["realizations_per_s"].as_f64().unwrap())
            .fold(f64::INFINITY, f64::min)
    };
    assert!(host_rate("256") > 2.0 * host_rate("1"));
    let o = shearzone(&["bench", "--model", "--host-threads", "0"]);
    assert_eq!(o.status.code(), Some(2), "0 host threads is refused");
    // An unknown device is a usage error naming the flag and the choices.
    let o = shearzone(&["bench", "--model", "--device", "gtx480"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--device") && err.contains("gtx480") && err.contains("rtx4090"),
        "{err}"
    );
}

#[test]
fn continuum_prints_the_documented_json_keys() {
    let o = shearzone(&["continuum", "--preset", "refraction", "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "top_cm",
        "alpha_deg",
        "beta_deg",
        "crossing_cm",
        "cost",
        "crossing",
        "path",
    ] {
        assert!(v.get(k).is_some(), "{k}");
    }
    assert_eq!(v["crossing"], "refracted");
    assert!((v["top_cm"].as_f64().unwrap() - 0.863).abs() < 0.002);
    let o = shearzone(&["continuum", "--preset", "deflection", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["crossing"], "deflected");
    assert_eq!(v["top_cm"], -1.15);
}

/// A height sweep of the Couette cell writes its table and figure against
/// the Fenistein–van Hecke law, one row per height, and no Snell figure
/// (there is no interface to refract at).
#[test]
fn couette_sweep_writes_its_table_and_no_snell_figure() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("cw");
    let o = shearzone(&[
        "sweep",
        "--preset",
        "couette",
        "--param",
        "cell.height_cm",
        "--values",
        "1.7:3.4:0.85",
        "--gravity",
        "on",
        "--realizations",
        "60",
        "--set",
        "ensemble.batches=3",
        "--quiet",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("couette.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let h: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    // H / R_s of 1.7, 2.55 and 3.4 cm at R_s = 8.5 cm.
    assert_eq!(h.len(), 3);
    for (got, want) in h.iter().zip([0.2, 0.3, 0.4]) {
        assert!((got - want).abs() < 1e-12, "{h:?}");
    }
    for r in &rows {
        // The law (H/R_s)^{5/2}, and shifts that grow with the height.
        assert!((r[4] - r[0].powf(2.5)).abs() < 1e-12, "{r:?}");
        assert!(r[1] > 0.0 && r[2] > 0.0, "{r:?}");
    }
    assert!(
        rows[0][1] < rows[2][1] && rows[0][2] < rows[2][2],
        "{rows:?}"
    );
    assert!(out.join("couette.png").is_file());
    assert!(!out.join("snell.png").exists());
}

#[test]
fn sweep_writes_csv_json_and_figure() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sw");
    let o = shearzone(&[
        "sweep",
        "--preset",
        "refraction",
        "--values",
        "50,70",
        "--gravity",
        "off",
        "--realizations",
        "200",
        "--set",
        "ensemble.batches=5",
        "--quiet",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "value,gravity,ratio,stderr,friction_ratio,alpha_deg,beta_deg,top_center_cm,top_center_stderr_cm,top_width_cm,top_width_stderr_cm,crossing,deflected_fraction,deflected_fraction_stderr,continuum_top_cm,continuum_crossing,surface_y_cm,width_cm"
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2);
    assert!(rows[0].starts_with("50,off,") && rows[1].starts_with("70,off,"));
    assert!(out.join("snell.png").is_file() && out.join("sweep.json").is_file());
    // Bad values are rejected before anything runs.
    let o = shearzone(&[
        "sweep",
        "--preset",
        "refraction",
        "--values",
        "70:40:10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--values"));
}

#[test]
fn calibrate_brackets_the_target_width() {
    // A small homogeneous cell, target 0.2 cm, on the CPU; `steps` is
    // (--iterations, --per-step).
    let calibrate = |steps: [&str; 2]| {
        shearzone(&[
            "calibrate",
            "--json",
            "--preset",
            "homogeneous",
            "--target-top-width",
            "0.2",
            "--set",
            "cell.height_cm=2.0",
            "--set",
            "cell.width_cm=3.0",
            "--realizations",
            "300",
            "--iterations",
            steps[0],
            "--per-step",
            steps[1],
            "--quiet",
            "--backend",
            "cpu",
        ])
    };
    let o = calibrate(["3", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let d = v["delta"].as_f64().unwrap();
    assert!(d > 0.02 && d < 0.98, "{d}");
    assert!(v["delta_uncertainty"].as_f64().unwrap() > 0.0);
    let evals = v["evaluations"].as_array().unwrap();
    assert_eq!(evals.len(), 5);
    // The two ends bracket the target.
    assert!(evals[0]["top_width_cm"].as_f64().unwrap() < 0.2);
    assert!(evals[1]["top_width_cm"].as_f64().unwrap() > 0.2);
    // Two Δ per step: 2 + 2·2 evaluations, the same ends, a result inside.
    let per_step = |k: &str| calibrate(["2", k]);
    let o = per_step("2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let w: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(w["per_step"], 2);
    let evals2 = w["evaluations"].as_array().unwrap();
    assert_eq!(evals2.len(), 6);
    assert_eq!(evals2[..2], evals[..2]);
    let d2 = w["delta"].as_f64().unwrap();
    assert!(d2 > 0.02 && d2 < 0.98, "{d2}");
    let o = per_step("0");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--per-step"));
    // An unreachable width is a usage error naming the flag.
    let o = shearzone(&[
        "calibrate",
        "--preset",
        "homogeneous",
        "--target-top-width",
        "5",
        "--set",
        "cell.height_cm=2.0",
        "--realizations",
        "100",
        "--iterations",
        "1",
        "--quiet",
        "--backend",
        "cpu",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--target-top-width"));
}

#[test]
fn figure_fig5_writes_both_panels() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("f5");
    let o = shearzone(&[
        "figure",
        "fig5",
        "--realizations",
        "200",
        "--quiet",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["fig5.png", "fig5_profiles.png", "fig5.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("fig5.json")).unwrap()).unwrap();
    assert_eq!(v[0]["preset"], "refraction");
    assert!(v[0]["top_center_cm"].as_f64().unwrap() > 0.5);
    assert!(v[1]["top_center_cm"].as_f64().unwrap() < -0.9);
}

#[test]
fn gpu_run_writes_the_same_bytes_as_the_cpu_run() {
    if shearzone::backend::gpu::list_adapters().is_empty() {
        assert!(
            std::env::var_os("SHEARZONE_REQUIRE_GPU").is_none_or(|v| v != "1"),
            "SHEARZONE_REQUIRE_GPU=1 but no GPU adapter was found"
        );
        eprintln!("skipping: no GPU adapter (install a Vulkan driver, e.g. mesa-vulkan-drivers)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // An empty filter matches every adapter, software ones included.
    let adapter = std::env::var("SHEARZONE_ADAPTER").unwrap_or_default();
    let mut outs = Vec::new();
    for (name, backend) in [
        ("cpu", "cpu"),
        ("gpu", "gpu"),
        ("gpu-device-weights", "gpu"),
    ] {
        let out = tmp.path().join(name);
        let mut args = vec![
            "run",
            "--preset",
            "refraction",
            "--quiet",
            "--backend",
            backend,
        ];
        args.extend_from_slice(&[
            "--set",
            "ensemble.realizations=30",
            "--set",
            "ensemble.batches=4",
            "--set",
            "lattice.redraw_every=13",
            "--set",
            "cell.height_cm=2.0",
        ]);
        if backend == "gpu" {
            args.extend_from_slice(&["--adapter", adapter.as_str()]);
        }
        if name == "gpu-device-weights" {
            args.push("--device-weights");
        }
        args.extend_from_slice(&["--out", out.to_str().unwrap()]);
        let o = shearzone(&args);
        assert!(
            o.status.success(),
            "{backend}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        outs.push(out);
    }
    for f in [
        "counts.npy",
        "batch_counts.npy",
        "exits.npy",
        "exit_histogram.npy",
        "strain.npy",
    ] {
        assert_eq!(
            std::fs::read(outs[0].join(f)).unwrap(),
            std::fs::read(outs[1].join(f)).unwrap(),
            "{f} differs between cpu and gpu"
        );
    }
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(outs[1].join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["backend"], "gpu");
    assert!(s["backend_info"]["adapter"]["name"].is_string());
    // The plan rule applied, and the plan follows it.
    let info = &s["backend_info"];
    let rule = &info["rule"];
    if info["adapter"]["device_type"] == "Cpu" {
        assert_eq!(
            rule["name"], "software",
            "lavapipe gets the software rule: {rule}"
        );
    }
    assert!(rule["name"].is_string() && rule["source"].is_string());
    assert!(rule["workgroup_size"].as_u64().unwrap().is_power_of_two());
    assert!(info["plan"]["batch"].as_u64().unwrap() >= 1);
}

/// Every device of the machine side by side: on a machine with Mesa, the
/// Vulkan and GL llvmpipe adapters are two devices, plus the CPU backend as
/// a third worker. The result equals the CPU run byte for byte and
/// summary.json says how many realizations each device did.
#[test]
fn several_devices_deal_the_work_and_give_the_same_bytes() {
    let list = Command::new(env!("CARGO_BIN_EXE_shearzone"))
        .args(["devices", "--json"])
        .env_remove("WGPU_BACKEND")
        .output()
        .unwrap();
    let adapters: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap_or_default();
    let n = adapters.as_array().map_or(0, Vec::len);
    if n < 2 {
        assert!(
            std::env::var_os("SHEARZONE_REQUIRE_GPU").is_none_or(|v| v != "1"),
            "SHEARZONE_REQUIRE_GPU=1 but only {n} adapter(s) with WGPU_BACKEND unset \
             (Mesa gives llvmpipe through Vulkan and GL)"
        );
        eprintln!("skipping: fewer than two GPU adapters");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let scenario = [
        "--preset",
        "homogeneous",
        "--set",
        "lattice.kind=\"square8\"",
        "--set",
        "lattice.spacing_cm=0.1",
        "--set",
        "lattice.redraw_every=50",
        "--realizations",
        "1500",
    ];
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec!["run", "--quiet", "--out", out.to_str().unwrap()];
        args.extend_from_slice(&scenario);
        args.extend_from_slice(extra);
        let o = Command::new(env!("CARGO_BIN_EXE_shearzone"))
            .args(&args)
            .env_remove("WGPU_BACKEND")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let cpu = tmp.path().join("cpu");
    run(&cpu, &["--backend", "cpu"]);
    let multi = tmp.path().join("multi");
    run(&multi, &["--device", "0,1,cpu"]);
    for f in [
        "counts.npy",
        "batch_counts.npy",
        "exits.npy",
        "exit_histogram.npy",
    ] {
        assert_eq!(
            std::fs::read(cpu.join(f)).unwrap(),
            std::fs::read(multi.join(f)).unwrap(),
            "{f} differs between the CPU run and the three-device run"
        );
    }
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(multi.join("summary.json")).unwrap()).unwrap();
    let devices = s["backend_info"]["devices"].as_array().unwrap();
    assert_eq!(devices.len(), 3);
    // Every device of the list solved realizations (a device that wants a
    // whole dispatch leaves the others their share), and none was lost.
    for d in devices {
        assert!(
            d["realizations"].as_u64().is_some_and(|n| n > 0),
            "{} solved none: {d}",
            d["device"]
        );
        assert!(d["lost"].is_null(), "{d}");
    }
    let total: u64 = devices
        .iter()
        .map(|d| d["realizations"].as_u64().unwrap())
        .sum();
    assert_eq!(total, 1500);
    // --device with the CPU backend is refused.
    let o = shearzone(&[
        "run",
        "--quiet",
        "--backend",
        "cpu",
        "--device",
        "cpu",
        "--out",
        tmp.path().join("x").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
}

/// What `/proc` saw of one child run of the program.
#[cfg(target_os = "linux")]
struct Watched {
    /// Most of the child's threads named like the pool's at one time.
    pool_max: usize,
    /// Most of its threads at one time, all names.
    tasks_max: usize,
    /// Each thread name seen, for the failure message.
    names: std::collections::BTreeSet<String>,
    /// Mean number of its threads that were running or runnable (state
    /// `R`) at a sample: the threads that want a core, whatever the load of
    /// the machine (unlike CPU time, which load lowers).
    runnable_mean: f64,
    /// User + system CPU time of the whole process (s).
    cpu_s: f64,
    /// Wall time from spawn to exit (s).
    wall_s: f64,
    status: std::process::ExitStatus,
    stderr: String,
}

/// Clock ticks per second of `/proc/PID/stat` (`AT_CLKTCK` of the auxiliary
/// vector, without libc; 100 on every Linux this runs on).
#[cfg(target_os = "linux")]
fn clock_ticks() -> f64 {
    const AT_CLKTCK: u64 = 17;
    let auxv = std::fs::read("/proc/self/auxv").unwrap_or_default();
    auxv.chunks_exact(16)
        .map(|p| {
            let word = |b: &[u8]| u64::from_ne_bytes(b.try_into().unwrap());
            (word(&p[..8]), word(&p[8..]))
        })
        .find(|&(k, _)| k == AT_CLKTCK)
        .map_or(100.0, |(_, v)| v as f64)
}

/// Runs the program with `args`, sampling its threads in
/// `/proc/PID/task` every few ms until it exits; its CPU time is read from
/// `/proc/PID/stat` once it is a zombie (exited, not yet reaped: the
/// counters then hold every thread's time, the exited ones' included).
#[cfg(target_os = "linux")]
fn watch(args: &[&str]) -> Watched {
    use std::process::Stdio;
    let err = tempfile::tempfile().unwrap();
    let t0 = std::time::Instant::now();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_shearzone"));
    cmd.args(args)
        .env_remove(shearzone::threads::SLURM_CPUS_PER_TASK)
        .stdout(Stdio::null())
        .stderr(err.try_clone().unwrap());
    let mut child = cmd.spawn().expect("binary runs");
    let proc = std::path::PathBuf::from(format!("/proc/{}", child.id()));
    let (mut pool_max, mut tasks_max) = (0, 0);
    let (mut runnable, mut samples) = (0usize, 0usize);
    let mut names = std::collections::BTreeSet::new();
    let ticks = loop {
        let stat = std::fs::read_to_string(proc.join("stat")).unwrap();
        // After the command's name in parentheses: state is field 3, utime
        // and stime fields 14 and 15.
        let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
        if fields[0] == "Z" {
            let t: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
            break t;
        }
        let (mut pool, mut tasks) = (0, 0);
        for t in std::fs::read_dir(proc.join("task")).into_iter().flatten() {
            let Ok(t) = t else { continue };
            let (Ok(name), Ok(stat)) = (
                std::fs::read_to_string(t.path().join("comm")),
                std::fs::read_to_string(t.path().join("stat")),
            ) else {
                continue;
            };
            let name = name.trim_end().to_string();
            tasks += 1;
            runnable += usize::from(stat[stat.rfind(')').unwrap() + 2..].starts_with('R'));
            pool += usize::from(name.starts_with(shearzone::threads::THREAD_PREFIX));
            names.insert(name);
        }
        pool_max = pool_max.max(pool);
        tasks_max = tasks_max.max(tasks);
        samples += 1;
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    let wall_s = t0.elapsed().as_secs_f64();
    let status = child.wait().unwrap();
    let mut stderr = String::new();
    use std::io::{Read, Seek};
    let mut err = err;
    err.rewind().unwrap();
    err.read_to_string(&mut stderr).unwrap();
    Watched {
        pool_max,
        tasks_max,
        names,
        runnable_mean: runnable as f64 / samples.max(1) as f64,
        cpu_s: ticks as f64 / clock_ticks(),
        wall_s,
        status,
        stderr,
    }
}

/// A CPU run of about two seconds on one thread that draws a new lattice
/// for every realization: the lattice builders and the solver both busy.
#[cfg(target_os = "linux")]
const REDRAWN: [&str; 14] = [
    "--preset",
    "refraction",
    "--quiet",
    "--backend",
    "cpu",
    "--set",
    "ensemble.realizations=150",
    "--set",
    "ensemble.batches=3",
    "--set",
    "cell.height_cm=3.0",
    "--set",
    "lattice.redraw_every=1",
    "--checkpoint-every=0",
];

/// The program's threads that are not the pool's, and compute nothing:
/// the main thread (it waits for the pool while a run computes, and
/// writes the files after) and the signal watcher (waits for SIGINT and
/// SIGTERM).
#[cfg(target_os = "linux")]
const WAITING_THREADS: usize = 2;

/// `--threads N` is the number of threads that compute, solver and lattice
/// builders together: the pool has N threads, the process N + the two that
/// wait, and on average at most N + 0.15 of them want a core at once — for
/// a run, and for a sweep (two points open at once, each finished point's
/// folder written).
#[cfg(target_os = "linux")]
#[test]
fn threads_n_is_the_number_of_threads_that_compute() {
    let tmp = tempfile::tempdir().unwrap();
    for n in [1usize, 2] {
        let threads = n.to_string();
        let run = tmp.path().join(format!("run{n}"));
        let mut args = vec!["run", "--threads", &threads];
        args.extend_from_slice(&REDRAWN);
        args.extend_from_slice(&["--out", run.to_str().unwrap()]);
        let sweep = tmp.path().join(format!("sweep{n}"));
        let sweep_args = [
            "sweep",
            "--preset",
            "refraction",
            "--values",
            "50,60,70",
            "--gravity",
            "off",
            "--realizations",
            "60",
            "--set",
            "ensemble.batches=3",
            "--set",
            "lattice.redraw_every=1",
            "--set",
            "cell.height_cm=3.0",
            "--keep-points",
            "--quiet",
            "--backend",
            "cpu",
            "--threads",
            &threads,
            "--out",
            sweep.to_str().unwrap(),
        ];
        for (what, args) in [("run", &args[..]), ("sweep", &sweep_args[..])] {
            let w = watch(args);
            assert!(w.status.success(), "{}", w.stderr);
            eprintln!(
                "{what} --threads {n}: pool threads {}, all threads {} {:?}, runnable {:.3} \
                 on average, cpu {:.2} s / wall {:.2} s",
                w.pool_max, w.tasks_max, w.names, w.runnable_mean, w.cpu_s, w.wall_s
            );
            assert_eq!(w.pool_max, n, "{what}: pool threads {:?}", w.names);
            assert!(
                w.tasks_max <= n + WAITING_THREADS,
                "{what}: {} threads at once for --threads {n}: {:?}",
                w.tasks_max,
                w.names
            );
            assert!(
                w.runnable_mean <= n as f64 + 0.15,
                "{what}: {:.3} threads want a core on average with --threads {n}",
                w.runnable_mean
            );
        }
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["threads"], n);
        assert_eq!(
            s["thread_budget"],
            serde_json::json!({"count": n, "source": "--threads"})
        );
    }
}

/// `--threads 1` uses one core: CPU time over wall time at most 1.15 for a
/// run that draws a new lattice per realization (before the one budget the
/// builders ran on every core beside the solver: ~1.9 on two idle cores).
/// Load from other tests only lowers the ratio, so the test also bounds
/// the threads that want a core (running or runnable), which load does not
/// change.
#[cfg(target_os = "linux")]
#[test]
fn threads_1_uses_one_core_with_a_lattice_per_realization() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("one");
    let mut args = vec!["run", "--threads", "1"];
    args.extend_from_slice(&REDRAWN);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    let w = watch(&args);
    assert!(w.status.success(), "{}", w.stderr);
    let ratio = w.cpu_s / w.wall_s;
    eprintln!(
        "--threads 1: cpu {:.2} s, wall {:.2} s, cpu/wall {ratio:.3}, runnable {:.3} on average",
        w.cpu_s, w.wall_s, w.runnable_mean
    );
    assert!(w.wall_s > 0.5, "too short to measure: {:.2} s", w.wall_s);
    assert!(ratio <= 1.15, "cpu/wall {ratio:.3} with --threads 1");
    assert!(
        w.runnable_mean <= 1.15,
        "{:.3} threads want a core on average with --threads 1",
        w.runnable_mean
    );
}

/// Without `--threads`, `SLURM_CPUS_PER_TASK` sets the budget (at most the
/// CPUs this process may use) and `summary.json` says so; a malformed value
/// exits 2 naming the variable; `--threads` wins over it.
#[test]
fn slurm_cpus_per_task_sets_the_default_and_threads_wins() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, threads: Option<&str>, slurm: Option<&str>| {
        let out = tmp.path().join(name);
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_shearzone"));
        cmd.args([
            "run",
            "--preset",
            "homogeneous",
            "--quiet",
            "--backend",
            "cpu",
        ])
        .args([
            "--set",
            "ensemble.realizations=40",
            "--set",
            "ensemble.batches=2",
        ])
        .args([
            "--set",
            "cell.height_cm=2.0",
            "--out",
            out.to_str().unwrap(),
        ])
        .env_remove(shearzone::threads::SLURM_CPUS_PER_TASK);
        if let Some(t) = threads {
            cmd.args(["--threads", t]);
        }
        if let Some(s) = slurm {
            cmd.env(shearzone::threads::SLURM_CPUS_PER_TASK, s);
        }
        let o = cmd.output().unwrap();
        let summary = o.status.success().then(|| {
            serde_json::from_slice::<serde_json::Value>(
                &std::fs::read(out.join("summary.json")).unwrap(),
            )
            .unwrap()
        });
        (o, summary)
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (o, s) = run("slurm", None, Some("1"));
    let s = s.unwrap_or_else(|| panic!("{}", String::from_utf8_lossy(&o.stderr)));
    assert_eq!(
        s["thread_budget"],
        serde_json::json!({"count": 1, "source": "SLURM_CPUS_PER_TASK"})
    );
    assert_eq!(s["threads"], 1);
    let (_, s) = run("many", None, Some("100000"));
    assert_eq!(
        s.unwrap()["thread_budget"],
        serde_json::json!({"count": cores, "source": "available_parallelism"})
    );
    let (_, s) = run("flag", Some("2"), Some("1"));
    assert_eq!(
        s.unwrap()["thread_budget"],
        serde_json::json!({"count": 2, "source": "--threads"})
    );
    let (o, s) = run("bad", None, Some("eight"));
    assert!(s.is_none());
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("SLURM_CPUS_PER_TASK") && err.contains("eight"),
        "{err}"
    );
    assert!(!tmp.path().join("bad").exists(), "nothing written");
}
