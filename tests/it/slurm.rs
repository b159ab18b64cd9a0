//! `shearzone slurm` end to end, without Slurm: the study folder has every
//! file, is a shearzone output folder under the usual `--force` rules, and
//! refuses options a task could not run with (exit 2, nothing written).
//! The shard commands of `shard.sbatch`, run by hand with bash as Slurm
//! would run them (one `SLURM_ARRAY_TASK_ID` each), followed by
//! `merge.sbatch`, give the same bytes as one `shearzone run`.
//! `scripts/slurm-check.sh` does the same through a real Slurm.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn shearzone(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shearzone"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A small ensemble: the homogeneous cell, 4 blocks of 100 realizations.
const SMALL: [&str; 10] = [
    "--preset",
    "homogeneous",
    "--set",
    "cell.height_cm=2.0",
    "--set",
    "cell.width_cm=2.0",
    "--set",
    "lattice.redraw_every=100",
    "--realizations",
    "400",
];

fn study(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["slurm"];
    args.extend_from_slice(&SMALL);
    args.extend_from_slice(&["--shards", "4", "--backend", "cpu"]);
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    shearzone(&args)
}

#[test]
fn a_study_folder_has_every_file_and_follows_the_output_rules() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("my studies").join("small");
    let out = study(&dir, &["--partition", "debug", "--time", "00:30:00"]);
    ok(&out);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("submit.sh"), "{said}");
    for f in [
        "scenario.toml",
        "shard.sbatch",
        "merge.sbatch",
        "submit.sh",
        "README.txt",
        ".shearzone-output",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    for d in ["logs", "shards"] {
        assert!(dir.join(d).is_dir(), "{d}/ missing");
    }
    use std::os::unix::fs::PermissionsExt;
    for f in ["shard.sbatch", "merge.sbatch", "submit.sh"] {
        let mode = std::fs::metadata(dir.join(f)).unwrap().permissions().mode();
        assert_eq!(mode & 0o111, 0o111, "{f} is not executable");
    }
    let marker = std::fs::read_to_string(dir.join(".shearzone-output")).unwrap();
    assert!(marker.contains("\"study\""), "{marker}");
    // The scenario is the validated one, with the overrides folded in.
    let toml = std::fs::read_to_string(dir.join("scenario.toml")).unwrap();
    let sc = shearzone::Scenario::from_toml(&toml, None, &[]).unwrap();
    assert_eq!(sc.ensemble.realizations, 400);
    assert_eq!(sc.cell.height_cm, 2.0);
    // The scripts name this binary and this folder, absolutely.
    let shard = std::fs::read_to_string(dir.join("shard.sbatch")).unwrap();
    let bin = std::fs::canonicalize(env!("CARGO_BIN_EXE_shearzone")).unwrap();
    assert!(
        shard.contains(&format!("shearzone={}", bin.display()))
            || shard.contains(&format!("shearzone='{}'", bin.display())),
        "{shard}"
    );
    assert!(
        shard.contains(&format!("study='{}'", dir.display())),
        "{shard}"
    );
    assert!(shard.contains("#SBATCH --array=0-3\n"));
    // Again without --force: refused, untouched; with it: replaced.
    let again = study(&dir, &[]);
    assert_eq!(again.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("--force"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    ok(&study(&dir, &["--force"]));
    let shard = std::fs::read_to_string(dir.join("shard.sbatch")).unwrap();
    assert!(!shard.contains("--partition"), "{shard}");
    // A folder that is no shearzone output is never replaced.
    let other = tmp.path().join("precious");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "x").unwrap();
    let refused = study(&other, &["--force"]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(other.join("notes.txt").exists() && !other.join("submit.sh").exists());
}

#[test]
fn options_a_task_could_not_run_with_exit_2_and_write_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    for (extra, needle) in [
        (&["--time", "90"][..], "--time"),
        (&["--gpus-per-task", "2"][..], "--gpus-per-task"),
        (&["--partition", "a;b"][..], "--partition"),
        (&["--cpus-per-task", "0"][..], "--cpus-per-task"),
        (&["--device-weights"][..], "GPU backend only"),
    ] {
        let out = study(&dir, extra);
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{extra:?}: {err}");
        assert!(!dir.exists(), "{extra:?} wrote {}", dir.display());
    }
    let left: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().flatten().collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Runs a study script with bash as Slurm would, task `task` of the array.
fn script(dir: &Path, name: &str, task: Option<u64>) -> Command {
    let mut c = Command::new("bash");
    c.arg(dir.join(name))
        .stdin(Stdio::null())
        .env("SLURM_CPUS_PER_TASK", "1")
        .env_remove("SLURM_ARRAY_TASK_ID");
    if let Some(i) = task {
        c.env("SLURM_ARRAY_TASK_ID", i.to_string());
    }
    c
}

/// The integer outputs that must be byte-identical to one run's.
const EXACT: [&str; 5] = [
    "counts.npy",
    "batch_counts.npy",
    "exits.npy",
    "exit_histogram.npy",
    "ensemble.bin",
];

fn assert_same_bytes(a: &Path, b: &Path) {
    for f in EXACT {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{f} of {} differs from {}",
            a.display(),
            b.display()
        );
    }
}

/// One `shearzone run` of the study's scenario.toml (or one shard of it).
fn single(dir: &Path, out: &Path, shard: Option<&str>) {
    let toml = dir.join("scenario.toml");
    let mut args = vec![
        "run",
        toml.to_str().unwrap(),
        "--backend",
        "cpu",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    if let Some(s) = shard {
        args.extend_from_slice(&["--shard", s]);
    }
    ok(&shearzone(&args));
}

#[test]
fn the_shard_and_merge_scripts_run_by_hand_equal_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("a study").join("small");
    ok(&study(&dir, &[]));
    // Without Slurm's task id the shard script refuses, and says why.
    let o = script(&dir, "shard.sbatch", None).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("SLURM_ARRAY_TASK_ID"));
    for i in 0..4 {
        ok(&script(&dir, "shard.sbatch", Some(i)).output().unwrap());
        assert!(dir.join(format!("shards/shard-{i}/counts.npy")).is_file());
    }
    ok(&script(&dir, "merge.sbatch", None).output().unwrap());
    let reference = tmp.path().join("single");
    single(&dir, &reference, None);
    assert_same_bytes(&dir.join("result"), &reference);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("result/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["realizations"], 400);
    assert_eq!(summary["complete"], true);
    // The merge is idempotent: run again (a resubmitted merge job), same bytes.
    ok(&script(&dir, "merge.sbatch", None).output().unwrap());
    assert_same_bytes(&dir.join("result"), &reference);
}

/// `.NAME.lock` beside a shard folder: the task's run has claimed it.
fn locked(out: &Path) -> bool {
    let lock: PathBuf = out.parent().unwrap().join(format!(
        ".{}.lock",
        out.file_name().unwrap().to_str().unwrap()
    ));
    lock.exists()
}

#[test]
fn a_task_stopped_by_its_time_limit_resumes_when_resubmitted() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("study");
    // Two shards of 3 000 realizations of the full homogeneous cell: a few
    // seconds each on one thread, long enough to be stopped part way.
    let out = shearzone(&[
        "slurm",
        "--preset",
        "homogeneous",
        "--realizations",
        "6000",
        "--shards",
        "2",
        "--backend",
        "cpu",
        "--out",
        dir.to_str().unwrap(),
    ]);
    ok(&out);
    let shard = dir.join("shards/shard-0");
    let mut child = script(&dir, "shard.sbatch", Some(0))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !locked(&shard) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the task never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(800));
    // What Slurm sends at the time limit. The script exec'd shearzone, so
    // the task's process is shearzone itself.
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    assert_eq!(
        status.code(),
        Some(143),
        "the task was not stopped part way"
    );
    assert!(dir.join("shards/.shard-0.partial").is_dir());
    // Resubmitted (`sbatch --array=0 shard.sbatch`): it continues.
    let o = script(&dir, "shard.sbatch", Some(0)).output().unwrap();
    ok(&o);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("shard 0: continuing from its checkpoint"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(!dir.join("shards/.shard-0.partial").exists());
    let reference = tmp.path().join("shard-0");
    single(&dir, &reference, Some("0/2"));
    assert_same_bytes(&shard, &reference);
}
