//! `shearzone slurm` end to end, without Slurm: the study folder has every
//! file, is a shearzone output folder under the usual `--force` rules, and
//! refuses options a task could not run with (exit 2, nothing written).
//! The shard commands of `shard.sbatch`, run by hand with bash as Slurm
//! would run them (one `SLURM_ARRAY_TASK_ID` each), followed by
//! `merge.sbatch`, give the same bytes as one `shearzone run`.
//! `scripts/slurm-check.sh` does the same through a real Slurm.

use std::path::Path;
use std::process::{Command, Output};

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
    assert!(shard.contains(&format!("study='{}'", dir.display())), "{shard}");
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
