//! The program's conventions end to end: every command that reports results
//! accepts `--json` and prints valid JSON on stdout (notices stay on
//! stderr); short flags; `--version` with the commit; completions and man
//! pages; `--set materials.X.friction` replacing `repose_deg` and a friction
//! sweep with each point's own friction ratio; warnings for likely unit
//! slips; no "error:" line from a successful run in a headless shell.

use std::path::Path;
use std::process::{Command, Output};

fn shearzone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shearzone"))
        .args(args)
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .expect("binary runs")
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout.clone()).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Parses stdout as one JSON document (nothing else may be printed there).
fn json_of(o: &Output) -> serde_json::Value {
    let text = ok(o);
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON ({e}):\n{text}"))
}

/// A small, fast version of the refraction cell.
const SMALL: [&str; 6] = [
    "--set",
    "ensemble.batches=4",
    "--set",
    "cell.height_cm=3.0",
    "--set",
    "lattice.redraw_every=50",
];

fn small(mut args: Vec<&str>) -> Vec<&str> {
    args.extend_from_slice(&SMALL);
    args
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn run_merge_and_resume_print_their_summary_as_json() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, m) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("m"),
    );
    let run = |out: &Path, range: &str| {
        shearzone(&small(vec![
            "run",
            "-n",
            "200",
            "-j",
            "1",
            "-q",
            "--backend",
            "cpu",
            "--range",
            range,
            "--json",
            "-o",
            p(out),
        ]))
    };
    let va = json_of(&run(&a, "0:100"));
    assert_eq!(va["realizations"], 100);
    assert_eq!(va["out"], p(&a));
    assert_eq!(va["complete"], true);
    let on_disk: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("summary.json")).unwrap()).unwrap();
    assert_eq!(va["top_center_cm"], on_disk["top_center_cm"]);
    json_of(&run(&b, "100:200"));
    let vm = json_of(&shearzone(&[
        "merge",
        p(&a),
        p(&b),
        "-o",
        p(&m),
        "-q",
        "--json",
    ]));
    assert_eq!(vm["realizations"], 200);
    assert_eq!(vm["out"], p(&m));
    // analyse: the same summary recomputed from the integers, with `out`.
    let n = tmp.path().join("n");
    let vn = json_of(&shearzone(&[
        "analyse",
        p(&m),
        "--set",
        "snell.method=\"straight\"",
        "-o",
        p(&n),
        "-q",
        "--json",
    ]));
    assert_eq!(vn["realizations"], 200);
    assert_eq!(vn["out"], p(&n));
    assert_eq!(vn["top_center_cm"], vm["top_center_cm"]);
    // `resume` of a finished run has nothing to continue: a clean error,
    // and stdout stays empty.
    let o = shearzone(&["resume", p(&m), "-q", "--json", "--backend", "cpu"]);
    assert!(!o.status.success());
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

#[test]
fn the_other_reporting_commands_print_json() {
    let tmp = tempfile::tempdir().unwrap();
    // continuum
    let v = json_of(&shearzone(&[
        "continuum",
        "--preset",
        "refraction",
        "--json",
    ]));
    assert_eq!(v["crossing"], "refracted");
    // presets: the list and one preset.
    let v = json_of(&shearzone(&["presets", "--json"]));
    let names: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"refraction") && names.contains(&"couette"),
        "{v}"
    );
    assert!(v[0]["description"].as_str().is_some_and(|d| !d.is_empty()));
    let v = json_of(&shearzone(&["presets", "show", "lens", "--json"]));
    assert_eq!(v["name"], "lens");
    assert!(v["toml"].as_str().unwrap().contains("[layout]"), "{v}");
    // calibrate: text by default, JSON with --json.
    let cal = |json: bool| {
        let mut args = small(vec![
            "calibrate",
            "--preset",
            "homogeneous",
            "--target-top-width",
            "0.2",
            "--set",
            "cell.width_cm=3.0",
            "-n",
            "100",
            "--iterations",
            "1",
            "-q",
            "--backend",
            "cpu",
        ]);
        if json {
            args.push("--json");
        }
        shearzone(&args)
    };
    let v = json_of(&cal(true));
    assert_eq!(v["evaluations"].as_array().unwrap().len(), 3);
    let text = ok(&cal(false));
    assert!(text.starts_with("Δ = "), "{text}");
    assert!(serde_json::from_str::<serde_json::Value>(&text).is_err());
    // sweep
    let sw = tmp.path().join("sw");
    let v = json_of(&shearzone(&small(vec![
        "sweep",
        "--preset",
        "refraction",
        "--values",
        "60,70",
        "--gravity",
        "off",
        "-n",
        "100",
        "-q",
        "--backend",
        "cpu",
        "-o",
        p(&sw),
        "--json",
    ])));
    assert_eq!(v["rows"].as_array().unwrap().len(), 2);
    assert_eq!(v["out"], p(&sw));
    assert_eq!(v["param"], "layout.regions.0.phi_deg");
    // figure
    let f5 = tmp.path().join("f5");
    let v = json_of(&shearzone(&[
        "figure",
        "fig5",
        "-n",
        "20",
        "-q",
        "--backend",
        "cpu",
        "-o",
        p(&f5),
        "--json",
    ]));
    assert_eq!(v["panels"].as_array().unwrap().len(), 2);
    assert_eq!(v["panels"][0]["realizations"], 20);
    // slurm
    let st = tmp.path().join("study");
    let v = json_of(&shearzone(&[
        "slurm",
        "--preset",
        "refraction",
        "-n",
        "400",
        "--shards",
        "2",
        "-o",
        p(&st),
        "--json",
    ]));
    assert_eq!(v["shards"], 2);
    assert!(Path::new(v["submit"].as_str().unwrap()).is_file());
    // devices: an array (empty without a Vulkan driver).
    assert!(json_of(&shearzone(&["devices", "--json"])).is_array());
    // bench: JSON Lines, one object per configuration.
    let text = ok(&shearzone(&[
        "bench",
        "--lattice",
        "square8",
        "--size",
        "24x24",
        "-j",
        "1,2",
        "-n",
        "20",
        "--json",
    ]));
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
}

#[test]
fn text_output_spells_enums_as_json_does_and_groups_numbers() {
    let text = ok(&shearzone(&["continuum", "--preset", "refraction"]));
    assert!(text.contains("crossing   refracted"), "{text}");
    let text = ok(&shearzone(&[
        "bench",
        "--lattice",
        "square8",
        "--size",
        "24x24",
        "-j",
        "1",
        "-n",
        "20",
    ]));
    let row = text.lines().nth(1).unwrap();
    assert!(row.contains("1 thread)"), "{row}");
    assert!(row.contains(" /s"), "{row}");
    // No rate with four decimals (the old "262.4865/s").
    assert!(
        !row.split_whitespace()
            .any(|w| w.len() > 6 && w.contains('.') && w.ends_with("/s"))
    );
}

#[test]
fn short_flags_and_verbose_work() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let o = shearzone(&small(vec![
        "run",
        "-n",
        "100",
        "-j",
        "1",
        "-q",
        "-v",
        "--backend",
        "cpu",
        "-o",
        p(&out),
    ]));
    let text = ok(&o);
    assert!(stderr(&o).is_empty(), "-q: {}", stderr(&o));
    assert!(
        text.contains("100 realizations on cpu (Dijkstra/Dial, 1 thread)"),
        "{text}"
    );
    assert!(
        text.contains("noise-free exit") && text.contains("crossing "),
        "{text}"
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["realizations"], 100);
    assert_eq!(s["threads"], 1);
}

#[test]
fn version_names_the_git_commit() {
    let text = ok(&shearzone(&["--version"]));
    assert_eq!(
        text.trim(),
        format!(
            "shearzone {} (commit {})",
            env!("CARGO_PKG_VERSION"),
            shearzone::GIT_COMMIT
        )
    );
    let c = shearzone::GIT_COMMIT;
    assert!(
        c == "unknown" || (c.len() >= 7 && c.chars().all(|x| x.is_ascii_hexdigit())),
        "{c}"
    );
    // Built from a checkout, it is that checkout's HEAD.
    if let Ok(o) = Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        && o.status.success()
    {
        let head = String::from_utf8(o.stdout).unwrap();
        assert!(head.starts_with(c), "built from {c}, HEAD is {head}");
    }
}

#[test]
fn completions_and_man_pages() {
    for shell in ["bash", "zsh", "fish", "elvish", "powershell"] {
        let text = ok(&shearzone(&["completions", shell]));
        assert!(text.contains("shearzone"), "{shell}");
        assert!(
            text.contains("keep-points"),
            "{shell} lacks sweep's --keep-points"
        );
    }
    let o = shearzone(&["completions", "tcsh"]);
    assert_eq!(o.status.code(), Some(2));
    let page = ok(&shearzone(&["man"]));
    assert!(page.contains(".TH shearzone 1"), "{page}");
    assert!(page.contains("completions"));
    let tmp = tempfile::tempdir().unwrap();
    ok(&shearzone(&["man", "-o", p(tmp.path())]));
    for f in ["shearzone.1", "shearzone-run.1", "shearzone-sweep.1"] {
        let t = std::fs::read_to_string(tmp.path().join(f)).unwrap();
        assert!(t.contains(".TH"), "{f}");
    }
    let sweep = std::fs::read_to_string(tmp.path().join("shearzone-sweep.1")).unwrap();
    assert!(sweep.contains("keep\\-points"), "{sweep}");
}

/// μ of the refraction preset's corundum (the split side): tan 33.2°.
fn mu_corundum() -> f64 {
    33.2f64.to_radians().tan()
}

#[test]
fn friction_can_be_set_on_a_preset_and_replaces_repose() {
    let v = json_of(&shearzone(&[
        "continuum",
        "--preset",
        "refraction",
        "--set",
        "materials.glass.friction=0.45",
        "--json",
    ]));
    let (a, b) = (
        v["alpha_deg"].as_f64().unwrap().to_radians(),
        v["beta_deg"].as_f64().unwrap().to_radians(),
    );
    // The noise-free path obeys Snell with the new ratio.
    assert!((a.sin() / b.sin() - mu_corundum() / 0.45).abs() < 1e-6);
}

#[test]
fn a_friction_sweep_records_each_points_own_ratio_and_keeps_points() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("fs");
    // Glass frictions that make μ_corundum / μ_glass = 1.80 and 1.40.
    let targets = [1.80, 1.40];
    let mus: Vec<f64> = targets.iter().map(|r| mu_corundum() / r).collect();
    let values = format!("{},{}", mus[0], mus[1]);
    let o = shearzone(&[
        "sweep",
        "--preset",
        "refraction",
        "--param",
        "materials.glass.friction",
        "--values",
        &values,
        "--gravity",
        "off",
        "-n",
        "400",
        "--set",
        "ensemble.batches=4",
        "-q",
        "--backend",
        "cpu",
        "--keep-points",
        "-o",
        p(&out),
    ]);
    let text = ok(&o);
    assert!(
        text.contains("μ ratio 1.8000") && text.contains("μ ratio 1.4000"),
        "{text}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("sweep.json")).unwrap()).unwrap();
    // The points differ: no single reference.
    assert!(json["friction_ratio"].is_null());
    let rows = json["rows"].as_array().unwrap();
    let mut rdr = csv::Reader::from_path(out.join("sweep.csv")).unwrap();
    let head = rdr.headers().unwrap().clone();
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let recs: Vec<csv::StringRecord> = rdr.records().map(Result::unwrap).collect();
    assert_eq!(recs.len(), 2);
    for (i, target) in targets.iter().enumerate() {
        let fr = rows[i]["friction_ratio"].as_f64().unwrap();
        assert!((fr - target).abs() < 1e-12, "point {i}: {fr} vs {target}");
        let fr_csv: f64 = recs[i][col("friction_ratio")].parse().unwrap();
        assert_eq!(fr_csv, fr);
        // The measured ratio follows its own point's reference, not the
        // preset's 1.628.
        let measured = rows[i]["ratio"].as_f64().unwrap();
        assert!(
            (measured - target).abs() < (measured - 1.628).abs(),
            "point {i}: measured {measured}, own reference {target}"
        );
        // --keep-points: the point's own result folder.
        let dir = out.join("points").join(format!("{i}-{}", mus[i]));
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(s["realizations"], 400);
        assert_eq!(s["scenario"]["materials"]["glass"]["friction"], mus[i]);
        assert!(s["scenario"]["materials"]["glass"]["repose_deg"].is_null());
        assert_eq!(s["top_center_cm"], rows[i]["top_center_cm"]);
        for f in [
            "strain.png",
            "counts.npy",
            "ensemble.bin",
            ".shearzone-output",
        ] {
            assert!(dir.join(f).is_file(), "{f}");
        }
    }
    assert!(out.join("snell.png").is_file());
    // Without --keep-points there is no points/ folder.
    let plain = tmp.path().join("plain");
    ok(&shearzone(&small(vec![
        "sweep",
        "--preset",
        "refraction",
        "--values",
        "70",
        "--gravity",
        "off",
        "-n",
        "50",
        "-q",
        "--backend",
        "cpu",
        "-o",
        p(&plain),
    ])));
    assert!(!plain.join("points").exists());
}

#[test]
fn likely_unit_slips_are_warned_about_on_stderr() {
    for (set, expect) in [
        (
            "materials.glass.friction=26.5",
            "warning: materials.glass.friction = 26.5",
        ),
        (
            "materials.glass.repose_deg=0.38",
            "warning: materials.glass.repose_deg = 0.38",
        ),
        (
            "layout.regions.0.phi_deg=1.4",
            "warning: layout.regions[0].phi_deg = 1.4",
        ),
        ("cell.width_cm=150", "warning: cell.width_cm = 150"),
        (
            "cell.width_cm=42",
            "warning: cell.width_cm = 42 is 9.3 times",
        ),
    ] {
        let o = shearzone(&[
            "continuum",
            "--preset",
            "refraction",
            "--set",
            set,
            "--json",
        ]);
        // A warning, not an error: the command succeeds and stdout stays JSON.
        json_of(&o);
        let err = stderr(&o);
        assert!(err.contains(expect), "{set}: {err}");
        assert_eq!(err.lines().count(), 1, "{set}: {err}");
    }
    let o = shearzone(&["continuum", "--preset", "refraction", "--json"]);
    assert!(stderr(&o).is_empty(), "{}", stderr(&o));
}

#[test]
fn a_layer_past_h_warns_and_a_multi_region_layout_says_why_there_is_no_snell_fit() {
    let tmp = tempfile::tempdir().unwrap();
    let text = shearzone::scenario::preset_text("refraction")
        .unwrap()
        .to_owned()
        + "\n[[layout.regions]]\nkind = \"layer\"\nmaterial = \"glass\"\nz_min_cm = 4.0\nz_max_cm = 6.0\n";
    let file = tmp.path().join("layered.toml");
    std::fs::write(&file, text).unwrap();
    let out = tmp.path().join("r");
    let o = shearzone(&[
        "run",
        p(&file),
        "-n",
        "40",
        "--set",
        "ensemble.batches=2",
        "--backend",
        "cpu",
        "-o",
        p(&out),
        "--json",
    ]);
    let v = json_of(&o);
    assert!(v["continuum_top_cm"].is_null() && v["snell"].is_null());
    let err = stderr(&o);
    assert!(
        err.contains("warning: layout.regions[1]") && err.contains("reaches past"),
        "{err}"
    );
    assert!(
        err.contains("no noise-free solution and no Snell fit") && err.contains("2 region(s)"),
        "{err}"
    );
    // `continuum` gives the same reason as its error.
    let o = shearzone(&["continuum", p(&file)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("2 region(s)"), "{}", stderr(&o));
}

#[test]
fn a_successful_run_in_a_headless_shell_prints_no_error_line() {
    let tmp = tempfile::tempdir().unwrap();
    // `auto` probes the GPU adapters (Vulkan and GL), where Mesa's layers
    // look for a display session that a headless shell does not have.
    let out = tmp.path().join("h");
    let run = small(vec!["run", "-n", "50", "--backend", "auto", "-o", p(&out)]);
    for args in [run, vec!["devices"], vec!["devices", "--json"]] {
        let o = shearzone(&args);
        ok(&o);
        for line in stderr(&o)
            .lines()
            .chain(String::from_utf8_lossy(&o.stdout).lines())
        {
            assert!(!line.starts_with("error:"), "{args:?}: {line}");
        }
    }
}

/// docs/ARCHITECTURE.md names every file of src/, shaders/, tests/,
/// scripts/ and examples/ (in backticks, with its path), and every path it
/// names exists: the map of the code cannot drift from the code.
#[test]
fn architecture_names_every_file_and_only_existing_ones() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let doc = std::fs::read_to_string(root.join("docs/ARCHITECTURE.md")).unwrap();
    fn walk(dir: &Path, root: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.starts_with('.') || name == "__pycache__" {
                continue;
            }
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    let mut files = Vec::new();
    for d in ["src", "shaders", "tests", "scripts", "examples"] {
        walk(&root.join(d), root, &mut files);
    }
    let named: Vec<&str> = doc
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| {
            ["src/", "shaders/", "tests/", "scripts/", "examples/"]
                .iter()
                .any(|d| s.starts_with(d))
        })
        .collect();
    let missing: Vec<&String> = files
        .iter()
        .filter(|f| !named.contains(&f.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "not named in docs/ARCHITECTURE.md: {missing:?}"
    );
    let stale: Vec<&&str> = named
        .iter()
        .filter(|s| !s.contains(['*', ' ']) && !root.join(s).exists())
        .collect();
    assert!(
        stale.is_empty(),
        "docs/ARCHITECTURE.md names files that do not exist: {stale:?}"
    );
}

/// The README is a front door: at most 300 lines, the rest lives in docs/.
#[test]
fn the_readme_stays_a_front_door() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let lines = text.lines().count();
    assert!(lines <= 300, "README.md has {lines} lines (at most 300)");
}

/// The library's layers import only downward, and no modules import each
/// other round in a circle. The layer order is the table in
/// docs/ARCHITECTURE.md ("The layers"); every `crate::…` and `super::…`
/// path under src/ (outside src/bin/) is an import of the module it names.
/// Test code (`#[cfg(test)]` items) may import sideways within a layer but
/// never upward; outside tests, modules at every depth form no cycle
/// (a module and its own submodules excepted).
#[test]
fn imports_go_down_the_layers_and_never_round_in_a_circle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let doc = std::fs::read_to_string(root.join("docs/ARCHITECTURE.md")).unwrap();
    let table = doc
        .split("<!-- layers -->")
        .nth(1)
        .expect("docs/ARCHITECTURE.md has no <!-- layers --> table");
    // `| rank | `module` `module` | … |` rows, lowest layer first.
    let mut rank = std::collections::BTreeMap::new();
    for line in table.lines().take_while(|l| !l.starts_with("<!--")) {
        let cols: Vec<&str> = line.split('|').map(str::trim).collect();
        let Some(r) = cols.get(1).and_then(|c| c.parse::<usize>().ok()) else {
            continue;
        };
        for m in cols[2].split('`').skip(1).step_by(2) {
            rank.insert(m.to_string(), r);
        }
    }
    let modules = layers::library_modules(root);
    let tops: std::collections::BTreeSet<&str> = modules
        .keys()
        .map(|m| m.split("::").next().unwrap())
        .collect();
    for t in &tops {
        assert!(
            rank.contains_key(*t),
            "module `{t}` is in no layer of docs/ARCHITECTURE.md"
        );
    }
    for m in rank.keys() {
        assert!(
            tops.contains(m.as_str()),
            "docs/ARCHITECTURE.md puts `{m}` in a layer, but src/ has no such module"
        );
    }
    let imports = layers::imports(root, &modules);
    // A parser that found nothing would pass everything below.
    assert!(
        imports.len() > 300 && imports.iter().any(|i| i.test),
        "only {} imports read from src/",
        imports.len()
    );
    let mut upward = Vec::new();
    for i in &imports {
        let (a, b) = (top(&i.from), top(&i.to));
        if rank[a] < rank[b] {
            upward.push(format!(
                "{}:{} `{}` imports `{}`",
                i.file, i.line, i.from, i.to
            ));
        }
    }
    assert!(
        upward.is_empty(),
        "imports from a lower layer to a higher one:\n{}",
        upward.join("\n")
    );
    let depth = modules.keys().map(|m| m.split("::").count()).max().unwrap();
    for level in 1..=depth {
        let cut = |m: &str| m.split("::").take(level).collect::<Vec<_>>().join("::");
        let mut edges: std::collections::BTreeMap<String, Vec<(String, String)>> =
            Default::default();
        for i in imports.iter().filter(|i| !i.test) {
            let (a, b) = (cut(&i.from), cut(&i.to));
            let nested = |x: &str, y: &str| x == y || y.starts_with(&format!("{x}::"));
            if nested(&a, &b) || nested(&b, &a) {
                continue;
            }
            edges
                .entry(a)
                .or_default()
                .push((b, format!("{}:{}", i.file, i.line)));
        }
        if let Some(cycle) = layers::find_cycle(&edges) {
            panic!("an import cycle between modules:\n{}", cycle.join("\n"));
        }
    }
}

fn top(m: &str) -> &str {
    m.split("::").next().unwrap()
}

/// Reading the library's module tree and its `crate::`/`super::` paths
/// from the source text, for the layer test.
mod layers {
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};

    /// One path from module `from` (file `file`, line `line`) naming module `to`.
    pub struct Import {
        pub from: String,
        pub to: String,
        pub file: String,
        pub line: usize,
        /// Inside a `#[cfg(test)]` item or a test-only file.
        pub test: bool,
    }

    /// Every module of the library (src/ except src/bin/ and lib.rs) by its
    /// path (`engine::lattice`), with its file.
    pub fn library_modules(root: &Path) -> BTreeMap<String, PathBuf> {
        fn walk(dir: &Path, src: &Path, out: &mut BTreeMap<String, PathBuf>) {
            for e in std::fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                let rel = p.strip_prefix(src).unwrap().to_string_lossy().into_owned();
                if rel == "bin" {
                    continue;
                }
                if p.is_dir() {
                    walk(&p, src, out);
                } else if rel.ends_with(".rs") && rel != "lib.rs" {
                    let mut parts: Vec<&str> = rel.trim_end_matches(".rs").split('/').collect();
                    if parts.last() == Some(&"mod") {
                        parts.pop();
                    }
                    out.insert(parts.join("::"), p);
                }
            }
        }
        let src = root.join("src");
        let mut out = BTreeMap::new();
        walk(&src, &src, &mut out);
        out
    }

    /// The source without comments and string literals (kept as `""`), so
    /// that a path in prose or in a message is not an import.
    fn code_of(text: &str) -> String {
        let b = text.as_bytes();
        let mut out = String::with_capacity(text.len());
        let mut i = 0;
        while i < b.len() {
            if b[i..].starts_with(b"//") {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            } else if b[i..].starts_with(b"/*") {
                let end = text[i + 2..].find("*/").map_or(b.len(), |k| i + 2 + k + 2);
                out.extend(text[i..end].chars().filter(|&c| c == '\n'));
                i = end;
            } else if b[i] == b'"' && (i == 0 || b[i - 1] != b'\'') {
                let raw = i > 0 && (b[i - 1] == b'r' || b[i - 1] == b'#');
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    if b[i] == b'\\' && !raw {
                        i += 1;
                    }
                    if b[i] == b'\n' {
                        out.push('\n');
                    }
                    i += 1;
                }
                i += 1;
                out.push_str("\"\"");
            } else {
                let c = text[i..].chars().next().unwrap();
                out.push(c);
                i += c.len_utf8();
            }
        }
        out
    }

    /// Byte ranges of `#[cfg(test)]` items, and the modules they declare
    /// with `mod name;` (test-only files).
    fn test_regions(code: &str) -> (Vec<(usize, usize)>, Vec<String>) {
        let mut regions = Vec::new();
        let mut files = Vec::new();
        let mut from = 0;
        while let Some(k) = code[from..].find("#[cfg(test)]") {
            let start = from + k;
            let rest = &code[start..];
            let semi = rest.find(';').unwrap_or(rest.len());
            let brace = rest.find('{').unwrap_or(rest.len());
            let end = if semi < brace {
                let item = rest[..semi].trim_end();
                if let Some(name) = item.rsplit_once("mod ").map(|(_, n)| n.trim()) {
                    files.push(name.to_string());
                }
                start + semi
            } else {
                let mut depth = 0;
                let mut end = code.len();
                for (j, c) in rest.char_indices().skip(brace) {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = start + j;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                end
            };
            regions.push((start, end));
            from = end.max(start + 1);
        }
        (regions, files)
    }

    /// The paths each `crate::a::b::{c, d::e}` or `super::x` names, each cut
    /// to the longest module prefix; a name the crate root re-exports
    /// (`crate::Error`) counts as its module (`reexports`).
    fn named_paths(
        code: &str,
        module: &str,
        modules: &BTreeMap<String, PathBuf>,
        reexports: &BTreeMap<String, String>,
    ) -> Vec<(usize, String)> {
        let mut out = Vec::new();
        // Expands a use tree at `s` below `base` into full paths.
        fn expand(s: &str, base: &str, out: &mut Vec<String>) {
            let s = s.trim_start();
            if let Some(inner) = s.strip_prefix('{') {
                let mut depth = 0;
                let mut item = String::new();
                for c in inner.chars() {
                    match c {
                        '{' => depth += 1,
                        '}' if depth == 0 => break,
                        '}' => depth -= 1,
                        ',' if depth == 0 => {
                            expand(&item, base, out);
                            item.clear();
                            continue;
                        }
                        _ => {}
                    }
                    item.push(c);
                }
                expand(&item, base, out);
                return;
            }
            let n = s
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .count();
            if n == 0 {
                return;
            }
            let name = &s[..n];
            let path = if name == "self" {
                base.to_string()
            } else {
                format!("{base}::{name}")
            };
            match s[n..].strip_prefix("::") {
                Some(rest) => expand(rest, &path, out),
                None => out.push(path),
            }
        }
        for (at, prefix) in [("crate::", ""), ("super::", "super")] {
            let mut from = 0;
            while let Some(k) = code[from..].find(at) {
                let start = from + k;
                from = start + at.len();
                if start > 0 {
                    let before = code.as_bytes()[start - 1];
                    if before.is_ascii_alphanumeric() || before == b'_' || before == b'$' {
                        continue;
                    }
                    if prefix == "super" && before == b':' {
                        continue; // the second `super` of `super::super::`
                    }
                }
                let mut base: Vec<&str> = if prefix.is_empty() {
                    vec![]
                } else {
                    let mut b: Vec<&str> = module.split("::").collect();
                    b.pop();
                    b
                };
                let mut rest = &code[from..];
                while let Some(r) = rest.strip_prefix("super::") {
                    base.pop();
                    rest = r;
                }
                let mut paths = Vec::new();
                expand(rest, &base.join("::"), &mut paths);
                for p in paths {
                    let p = p.trim_start_matches("::").to_string();
                    let parts: Vec<&str> = p.split("::").collect();
                    let known = (1..=parts.len())
                        .rev()
                        .map(|n| parts[..n].join("::"))
                        .find(|m| modules.contains_key(m));
                    let target = known.or_else(|| reexports.get(parts[0]).cloned());
                    if let Some(t) = target {
                        out.push((start, t));
                    }
                }
            }
        }
        out
    }

    /// The names the crate root re-exports (`pub use error::{Error,
    /// Result};` in src/lib.rs), each with the module it comes from.
    fn root_reexports(root: &Path) -> BTreeMap<String, String> {
        let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
        let mut out = BTreeMap::new();
        for l in lib
            .lines()
            .filter_map(|l| l.trim().strip_prefix("pub use "))
        {
            let (module, names) = l.split_once("::").unwrap_or((l, ""));
            for name in names
                .trim_end_matches(';')
                .trim_matches(['{', '}'])
                .split(',')
            {
                let name = name.rsplit("::").next().unwrap_or("").trim();
                if !name.is_empty() {
                    out.insert(name.to_string(), module.to_string());
                }
            }
        }
        out
    }

    pub fn imports(root: &Path, modules: &BTreeMap<String, PathBuf>) -> Vec<Import> {
        let mut test_only: Vec<String> = Vec::new();
        let mut parsed = Vec::new();
        for (m, file) in modules {
            let code = code_of(&std::fs::read_to_string(file).unwrap());
            let (regions, files) = test_regions(&code);
            test_only.extend(files.into_iter().map(|f| format!("{m}::{f}")));
            parsed.push((m.clone(), file.clone(), code, regions));
        }
        let reexports = root_reexports(root);
        let mut out = Vec::new();
        for (m, file, code, regions) in parsed {
            let whole_test = test_only
                .iter()
                .any(|t| m == *t || m.starts_with(&format!("{t}::")));
            for (at, to) in named_paths(&code, &m, modules, &reexports) {
                if to == m {
                    continue;
                }
                out.push(Import {
                    from: m.clone(),
                    to,
                    file: file.strip_prefix(root).unwrap().display().to_string(),
                    line: code[..at].matches('\n').count() + 1,
                    test: whole_test || regions.iter().any(|&(a, b)| a <= at && at < b),
                });
            }
        }
        out
    }

    /// A cycle in `edges` as the list of its imports, if there is one.
    pub fn find_cycle(edges: &BTreeMap<String, Vec<(String, String)>>) -> Option<Vec<String>> {
        // Depth-first search with colours; the stack holds (node, via).
        fn visit(
            n: &str,
            edges: &BTreeMap<String, Vec<(String, String)>>,
            state: &mut BTreeMap<String, u8>,
            stack: &mut Vec<(String, String)>,
        ) -> Option<Vec<String>> {
            state.insert(n.to_string(), 1);
            for (to, at) in edges.get(n).into_iter().flatten() {
                stack.push((format!("{n} -> {to}"), at.clone()));
                match state.get(to.as_str()) {
                    Some(1) => {
                        let from = stack
                            .iter()
                            .position(|(e, _)| e.starts_with(&format!("{to} -> ")))
                            .unwrap();
                        return Some(
                            stack[from..]
                                .iter()
                                .map(|(e, at)| format!("{e} ({at})"))
                                .collect(),
                        );
                    }
                    Some(_) => {}
                    None => {
                        if let Some(c) = visit(to, edges, state, stack) {
                            return Some(c);
                        }
                    }
                }
                stack.pop();
            }
            state.insert(n.to_string(), 2);
            None
        }
        let mut state = BTreeMap::new();
        for n in edges.keys() {
            if !state.contains_key(n)
                && let Some(c) = visit(n, edges, &mut state, &mut Vec::new())
            {
                return Some(c);
            }
        }
        None
    }
}
