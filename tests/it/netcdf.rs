//! `result.nc` and `shearzone analyse`: the NetCDF file holds exactly the
//! numbers of the `.npy`, `.csv` and `summary.json` files (read back with the
//! `netcdf3` crate, and with xarray + scipy in Python), `study::netcdf_bytes`
//! gives the file's bytes, and `analyse` recomputes a folder from its
//! integers alone.

use crate::common;

use std::path::Path;
use std::process::Command;

use common::scenario;
use ndarray::{Array1, Array2, Array3};
use ndarray_npy::read_npy;
use netcdf3::FileReader;
use shearzone::Scenario;
use shearzone::backend::CpuBackend;
use shearzone::observer::Silent;
use shearzone::study::{Provenance, RunOptions, netcdf_bytes, run_on};

/// A coarse refraction cell: an interface and a noise-free path, 3 batches.
fn quick(n: u64) -> Scenario {
    scenario(
        "refraction",
        &[
            &format!("ensemble.realizations={n}"),
            "ensemble.batches=3",
            "lattice.redraw_every=20",
            "lattice.spacing_cm=0.15",
            "grid.cell_cm=0.15",
        ],
    )
}

fn run_into(
    sc: &Scenario,
    out: &Path,
    part: Option<std::ops::Range<u64>>,
) -> (shearzone::study::Measured, shearzone::output::Summary) {
    let mut cpu = CpuBackend::new(1).unwrap();
    let opts = RunOptions {
        part,
        ..RunOptions::default()
    };
    run_on(sc, out, &opts, &mut cpu, &Silent).unwrap()
}

fn json(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Columns of a CSV of numbers with a header.
fn csv_columns(path: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let n = lines.next().unwrap().split(',').count();
    let mut cols = vec![Vec::new(); n];
    for l in lines {
        for (c, v) in l.split(',').enumerate() {
            cols[c].push(v.parse::<f64>().unwrap());
        }
    }
    cols
}

#[test]
fn result_nc_holds_exactly_the_numbers_of_the_other_files() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let sc = quick(120);
    let (m, summary) = run_into(&sc, &out, None);
    let mut r = FileReader::open(out.join("result.nc")).unwrap();
    let s = json(&out);
    let (nz, ny) = (
        s["grid"]["nz"].as_u64().unwrap() as usize,
        s["grid"]["ny"].as_u64().unwrap() as usize,
    );
    let (ds, version) = FileReader::open(out.join("result.nc")).unwrap().close();
    assert_eq!(version, netcdf3::Version::Offset64Bit);
    assert_eq!(ds.dim_size("z"), Some(nz));
    assert_eq!(ds.dim_size("y"), Some(ny));
    assert_eq!(ds.dim_size("batch"), Some(3));
    assert_eq!(ds.dim_size("realization"), Some(120));
    assert_eq!(ds.get_var_attr_as_string("y", "units").unwrap(), "cm");
    assert_eq!(
        ds.get_var_attr_as_string("strain", "units").unwrap(),
        "cm-1"
    );
    assert_eq!(
        ds.get_global_attr_as_string("Conventions").unwrap(),
        "CF-1.8"
    );
    // Coordinates: summary.json's cell centres, which start half a cell in.
    let y = r.read_var_f64("y").unwrap();
    assert_eq!(y, f64s(&s["grid"]["y_cm"]));
    assert_eq!(r.read_var_f64("z").unwrap(), f64s(&s["grid"]["z_cm"]));
    let (y0, dy) = (
        s["grid"]["y0_cm"].as_f64().unwrap(),
        s["grid"]["dy_cm"].as_f64().unwrap(),
    );
    assert_eq!(y0, -sc.cell.width_cm / 2.0);
    assert!((y[0] - (y0 + dy / 2.0)).abs() < 1e-12);
    // Fields, exactly.
    let counts: Array2<u64> = read_npy(out.join("counts.npy")).unwrap();
    let as_f64: Vec<f64> = counts.iter().map(|&c| c as f64).collect();
    assert_eq!(r.read_var_f64("counts").unwrap(), as_f64);
    assert!(as_f64.iter().any(|&c| c > 0.0) && as_f64.iter().any(|&c| c < 120.0));
    let d: Array2<f64> = read_npy(out.join("displacement.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("displacement").unwrap(),
        d.iter().copied().collect::<Vec<_>>()
    );
    let g: Array2<f64> = read_npy(out.join("strain.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("strain").unwrap(),
        g.iter().copied().collect::<Vec<_>>()
    );
    let bc: Array3<u64> = read_npy(out.join("batch_counts.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("batch_counts").unwrap(),
        bc.iter().map(|&c| c as f64).collect::<Vec<_>>()
    );
    let batch_n: Vec<f64> = s["batches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["realizations"].as_f64().unwrap())
        .collect();
    assert_eq!(r.read_var_f64("batch_realizations").unwrap(), batch_n);
    let ex: Array1<f32> = read_npy(out.join("exits.npy")).unwrap();
    assert_eq!(r.read_var_f32("exits").unwrap(), ex.to_vec());
    let h: Array1<u64> = read_npy(out.join("exit_histogram.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("exit_histogram").unwrap(),
        h.iter().map(|&c| c as f64).collect::<Vec<_>>()
    );
    // The top profile and the centre line, as their CSV files write them.
    let top = csv_columns(&out.join("top_profile.csv"));
    assert_eq!(r.read_var_f64("top_displacement").unwrap(), top[1]);
    assert_eq!(r.read_var_f64("top_strain").unwrap(), top[2]);
    let cl = csv_columns(&out.join("centerline.csv"));
    assert_eq!(r.read_var_f64("centerline_y").unwrap(), cl[1]);
    assert_eq!(r.read_var_f64("centerline_width").unwrap(), cl[2]);
    // Error bars: finite, positive inside the zone, batch means over 3 batches.
    let de = r.read_var_f64("top_displacement_stderr").unwrap();
    assert!(de.iter().all(|v| v.is_finite() && *v >= 0.0));
    assert!(de.iter().any(|v| *v > 0.0));
    assert_eq!(
        ds.get_var_attr_as_string("centerline_y_stderr", "error_method")
            .unwrap(),
        "batch_means"
    );
    // Geometry: the interface and the noise-free path of summary.json.
    let iface = &s["geometry"]["interfaces"];
    assert_eq!(iface.as_array().unwrap().len(), 1);
    let iy: Vec<f64> = iface[0]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p[0].as_f64().unwrap())
        .collect();
    assert_eq!(r.read_var_f64("interface_y").unwrap(), iy);
    assert_eq!(r.read_var_i32("interface_node_count").unwrap(), vec![2]);
    let path = s["continuum"]["path"].as_array().unwrap();
    assert!(path.len() > 10);
    let pz: Vec<f64> = path.iter().map(|p| p[1].as_f64().unwrap()).collect();
    assert_eq!(r.read_var_f64("noise_free_path_z").unwrap(), pz);
    assert_eq!(
        ds.get_var_attr_as_string("noise_free_path", "node_coordinates")
            .unwrap(),
        "noise_free_path_y noise_free_path_z"
    );
    // Provenance.
    let toml = std::fs::read_to_string(out.join("scenario.toml")).unwrap();
    assert_eq!(ds.get_global_attr_as_string("scenario_toml").unwrap(), toml);
    assert_eq!(ds.get_global_attr_as_string("seed").unwrap(), "1");
    assert_eq!(ds.get_global_attr_i32("format_version").unwrap(), &[2]);
    assert_eq!(s["format_version"], 2);
    let commit = ds.get_global_attr_as_string("git_commit").unwrap();
    assert!(
        commit == "unknown"
            || (commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit()))
    );
    let date = ds.get_global_attr_as_string("date_created").unwrap();
    assert!(
        date.len() == 20 && date.ends_with('Z') && date.as_bytes()[10] == b'T',
        "{date}"
    );
    // The in-memory bytes of the library call are the file's bytes.
    let prov = Provenance {
        command: None,
        date,
    };
    let bytes = netcdf_bytes(&sc, &m, &summary, &prov).unwrap();
    assert_eq!(bytes, std::fs::read(out.join("result.nc")).unwrap());
}

#[test]
fn a_partial_result_has_nan_exits_and_the_same_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("part");
    run_into(&quick(120), &out, Some(40..80));
    let mut r = FileReader::open(out.join("result.nc")).unwrap();
    let ex = r.read_var_f32("exits").unwrap();
    assert_eq!(ex.len(), 120);
    assert!(ex[..40].iter().chain(&ex[80..]).all(|v| v.is_nan()));
    assert!(ex[40..80].iter().all(|v| v.is_finite()));
    let counts: Array2<u64> = read_npy(out.join("counts.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("counts").unwrap(),
        counts.iter().map(|&c| c as f64).collect::<Vec<_>>()
    );
}

/// xarray (with scipy, no C NetCDF library) opens result.nc: dimensions,
/// coordinates with units, and the values of the .npy files.
#[test]
fn xarray_opens_result_nc() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    run_into(&quick(60), &out, None);
    let probe = Command::new("python3")
        .args(["-c", "import xarray, scipy, numpy"])
        .output();
    if !probe.map(|o| o.status.success()).unwrap_or(false) {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "python3 with xarray and scipy is required in CI (.ci/run installs them)"
        );
        eprintln!("skipping the xarray check: python3 with xarray and scipy not found");
        return;
    }
    let script = r#"
import json, sys
import numpy as np, xarray as xr
d = sys.argv[1]
s = json.load(open(d + "/summary.json"))
ds = xr.open_dataset(d + "/result.nc", engine="scipy")
nz, ny, b = s["grid"]["nz"], s["grid"]["ny"], len(s["batches"])
assert dict(ds.sizes)["z"] == nz and dict(ds.sizes)["y"] == ny and dict(ds.sizes)["batch"] == b, ds.sizes
assert ds.counts.dims == ("z", "y") and ds.batch_counts.dims == ("batch", "z", "y")
assert "z" in ds.coords and "y" in ds.coords and "exit_bin_y" in ds.coords
assert ds.y.attrs["units"] == "cm" and ds.z.attrs["units"] == "cm" and ds.z.attrs["positive"] == "up"
assert np.array_equal(ds.y.values, np.array(s["grid"]["y_cm"]))
assert np.array_equal(ds.counts.values, np.load(d + "/counts.npy").astype(float))
assert np.array_equal(ds.displacement.values, np.load(d + "/displacement.npy"))
assert np.array_equal(ds.strain.values, np.load(d + "/strain.npy"))
assert np.array_equal(ds.batch_counts.values, np.load(d + "/batch_counts.npy").astype(float))
assert np.array_equal(ds.exits.values, np.load(d + "/exits.npy"), equal_nan=True)
# The displacement's error bar is the batch-means standard error of batch_counts.
n_b = ds.batch_realizations.values
D_b = ds.batch_counts.values / n_b[:, None, None]
N = n_b.sum()
var = (n_b[:, None, None] * (D_b - ds.displacement.values) ** 2).sum(axis=0) / ((len(n_b) - 1) * N)
assert np.allclose(ds.displacement_stderr.values, np.sqrt(var), rtol=1e-12, atol=1e-15)
# Selecting by coordinate: the top row is the top profile.
top = ds.displacement.sel(z=ds.z.max())
assert np.array_equal(top.values, ds.top_displacement.values)
assert ds.attrs["Conventions"] == "CF-1.8" and ds.attrs["seed"] == str(s["seed"])
assert ds.attrs["scenario_toml"] == open(d + "/scenario.toml").read()
assert json.loads(ds.attrs["summary_json"])["top_center_cm"] == s["top_center_cm"]
assert ds.noise_free_path_y.size == len(s["continuum"]["path"])
print("ok")
"#;
    let o = Command::new("python3")
        .args(["-c", script, out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "xarray check failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn analyse(
    dir: &Path,
    sets: &[&str],
    out: Option<&Path>,
) -> shearzone::Result<(Scenario, shearzone::output::Summary)> {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    shearzone::study::analyse::analyse(dir, &sets, out, false, &Silent).map(|(sc, _, s, _)| (sc, s))
}

const INTEGERS: [&str; 5] = [
    "counts.npy",
    "batch_counts.npy",
    "exits.npy",
    "exit_histogram.npy",
    "ensemble.bin",
];

#[test]
fn analyse_recomputes_from_the_integers() {
    let tmp = tempfile::tempdir().unwrap();
    let d = |n: &str| tmp.path().join(n);
    let sc = quick(120);
    run_into(&sc, &d("a"), None);
    // Nothing changed: the same integers and the same analysis.
    analyse(&d("a"), &[], Some(&d("same"))).unwrap();
    for f in INTEGERS
        .iter()
        .chain(&["displacement.npy", "strain.npy", "centerline.csv"])
    {
        assert_eq!(
            std::fs::read(d("a").join(f)).unwrap(),
            std::fs::read(d("same").join(f)).unwrap(),
            "{f} differs"
        );
    }
    assert_eq!(json(&d("a")), json(&d("same")));
    // Another Snell method: the snell fields change, the integers do not,
    // and the result is what a run with that method from the start gives.
    let (sc2, s2) = analyse(&d("a"), &["snell.method=straight"], None).unwrap();
    assert_eq!(serde_json::to_value(sc2.snell.method).unwrap(), "straight");
    for f in INTEGERS {
        assert_eq!(
            std::fs::read(d("a").join(f)).unwrap(),
            std::fs::read(d("same").join(f)).unwrap(),
            "{f} changed in place"
        );
    }
    let (a, b) = (json(&d("same")), json(&d("a")));
    assert_eq!(b["snell"]["method"], "straight");
    assert_ne!(a["snell"]["ratio"], b["snell"]["ratio"]);
    assert_eq!(
        s2.snell.as_ref().unwrap().method,
        shearzone::measure::snell::SnellMethod::Straight
    );
    run_into(
        &sc.derive(|s| s.snell.method = sc2.snell.method).unwrap(),
        &d("fresh"),
        None,
    );
    let fresh = json(&d("fresh"));
    for k in [
        "snell",
        "snell_straight",
        "scenario",
        "top_center_cm",
        "crossing",
    ] {
        assert_eq!(fresh[k], b[k], "{k}");
    }
    assert!(
        std::fs::read_to_string(d("a").join("scenario.toml"))
            .unwrap()
            .contains("straight")
    );
    // A key that changes the integers is refused, naming it; nothing written.
    let before = std::fs::read(d("a").join("summary.json")).unwrap();
    let e = analyse(&d("a"), &["noise.delta=0.3"], Some(&d("no"))).unwrap_err();
    assert!(e.to_string().contains("noise.delta"), "{e}");
    assert!(e.is_input_error());
    assert!(!d("no").exists());
    assert_eq!(std::fs::read(d("a").join("summary.json")).unwrap(), before);
    // In place, a file shearzone did not write would be lost: refused.
    std::fs::write(d("a").join("notes.txt"), "mine").unwrap();
    let e = analyse(&d("a"), &["snell.margin_cm=0.3"], None).unwrap_err();
    assert!(e.to_string().contains("notes.txt"), "{e}");
    assert!(d("a").join("notes.txt").is_file());
}

#[test]
fn analyse_on_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("a");
    run_into(&quick(60), &dir, None);
    let bin = env!("CARGO_BIN_EXE_shearzone");
    let o = Command::new(bin)
        .args([
            "analyse",
            dir.to_str().unwrap(),
            "--set",
            "lattice.kind=square8",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("lattice.kind"));
    let o = Command::new(bin)
        .args([
            "analyse",
            dir.to_str().unwrap(),
            "--set",
            "snell.margin_cm=0.3",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(printed["scenario"]["snell"]["margin_cm"], 0.3);
    let mut r = FileReader::open(dir.join("result.nc")).unwrap();
    let cmd = r
        .data_set()
        .get_global_attr_as_string("command_line")
        .unwrap();
    assert!(
        cmd.contains("analyse") && cmd.contains("snell.margin_cm=0.3"),
        "{cmd}"
    );
    let counts: Array2<u64> = read_npy(dir.join("counts.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("counts").unwrap(),
        counts.iter().map(|&c| c as f64).collect::<Vec<_>>()
    );
}

/// A merged result gets its own result.nc, of the merged integers.
#[test]
fn a_merge_writes_result_nc_of_the_whole() {
    let tmp = tempfile::tempdir().unwrap();
    let d = |n: &str| tmp.path().join(n);
    let sc = quick(80);
    run_into(&sc, &d("p0"), Some(0..40));
    run_into(&sc, &d("p1"), Some(40..80));
    shearzone::study::merge::merge(&[d("p1"), d("p0")], &d("m"), false, &Silent).unwrap();
    let mut r = FileReader::open(d("m").join("result.nc")).unwrap();
    let counts: Array2<u64> = read_npy(d("m").join("counts.npy")).unwrap();
    assert_eq!(
        r.read_var_f64("counts").unwrap(),
        counts.iter().map(|&c| c as f64).collect::<Vec<_>>()
    );
    assert!(
        r.read_var_f32("exits")
            .unwrap()
            .iter()
            .all(|v| v.is_finite())
    );
    let (ds, _) = r.close();
    assert_eq!(ds.get_global_attr_f64("realizations").unwrap(), &[80.0]);
    assert_eq!(ds.get_global_attr_as_string("backend").unwrap(), "merge");
}

/// In place, a scenario change is refused while a resume checkpoint depends
/// on the folder's scenario.toml; with --out it goes ahead.
#[test]
fn analyse_in_place_keeps_a_checkpoint_resumable() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("a");
    let sc = quick(60);
    run_into(&sc, &dir, None);
    let ckpt = shearzone::study::checkpoint::Checkpoint::at(shearzone::output::claim::sibling_of(
        &dir, "partial",
    ));
    let acc = shearzone::engine::ensemble::Accumulator::new(
        &sc,
        shearzone::engine::raster::Grid::new(&sc),
    );
    ckpt.save(&sc, &acc, &(0..60), 0).unwrap();
    let e = analyse(&dir, &["snell.method=straight"], None).unwrap_err();
    assert!(e.to_string().contains("checkpoint"), "{e}");
    // Unchanged, the in-place rewrite is harmless to the checkpoint.
    analyse(&dir, &[], None).unwrap();
    let out = tmp.path().join("b");
    analyse(&dir, &["snell.method=straight"], Some(&out)).unwrap();
    assert_eq!(json(&out)["snell"]["method"], "straight");
    assert!(ckpt.exists());
}
