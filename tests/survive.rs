//! Runs that survive: the binary killed with SIGKILL at several points and
//! resumed, stopped by SIGINT and SIGTERM (CPU and GPU backends), a second
//! run into a folder that is being written, names that are paths, a full
//! file system, an unwritable --out, and bounds on N and --threads. The
//! final files of every interrupted-and-resumed run must equal, byte for
//! byte, those of a run that was never interrupted.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The files that must be byte-identical after any interruptions.
const EXACT: [&str; 4] = [
    "counts.npy",
    "batch_counts.npy",
    "exits.npy",
    "exit_histogram.npy",
];

/// summary.json fields that may differ between sessions of one run.
const TIMING: [&str; 8] = [
    "elapsed_s",
    "realizations_per_s",
    "backend",
    "backend_detail",
    "backend_info",
    "threads",
    "lattice_draws_built",
    "thread_budget",
];

/// A scenario of a few seconds on one thread.
const SCENARIO: [&str; 8] = [
    "--preset",
    "homogeneous",
    "--set",
    "ensemble.realizations=4000",
    "--set",
    "ensemble.batches=4",
    "--set",
    "cell.height_cm=3.0",
];

/// One test at a time: each starts processes that use every core, and the
/// stop-time bounds must not measure another test's load.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_shearzone"));
    c.stdin(Stdio::null());
    c
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("binary runs")
}

fn spawn(args: &[&str]) -> Child {
    bin()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("binary starts")
}

/// A tmpfs the test mounted (it needs root), unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    /// Mounts a tmpfs of `size` (e.g. "96m") at `dir` (created), or `None`
    /// where this machine does not let the test mount one.
    fn mount(dir: &Path, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(dir.to_owned()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// Waits for `cond` up to `limit`; false on time-out.
fn wait_for(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < limit {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// Starts a run of `args` and waits until it holds its output folder `out`
/// (its lock exists), i.e. until it has passed the pre-flight.
fn spawn_claimed(args: &[&str], out: &Path) -> Child {
    let child = spawn(args);
    assert!(
        wait_for(Duration::from_secs(60), || !siblings(out, "lock")
            .is_empty()),
        "the run never claimed its folder"
    );
    child
}

/// Waits for the child to exit within `limit`, killing it otherwise.
fn finish(mut child: Child, limit: Duration) -> (Output, Duration) {
    let t = Instant::now();
    if !wait_for(limit, || child.try_wait().ok().flatten().is_some()) {
        let _ = child.kill();
        panic!("the run did not stop within {limit:?}");
    }
    (child.wait_with_output().unwrap(), t.elapsed())
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill runs")
        .success();
    assert!(ok, "kill {sig} failed");
}

/// `done` of the checkpoint beside `out`, if one is saved.
fn checkpoint_done(out: &Path) -> Option<u64> {
    let m = out.parent()?.join(format!(
        ".{}.partial/manifest.json",
        out.file_name()?.to_str()?
    ));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(m).ok()?).ok()?;
    v["done"].as_u64()
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap()
}

/// Files beside `out` whose names start with `.NAME.` and contain `what`.
fn siblings(out: &Path, what: &str) -> Vec<PathBuf> {
    let prefix = format!(".{}.", out.file_name().unwrap().to_str().unwrap());
    std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with(&prefix) && n.contains(what)
        })
        .collect()
}

/// The uninterrupted reference of [`SCENARIO`].
fn reference(dir: &Path) -> PathBuf {
    let out = dir.join("reference");
    let mut args = vec!["run", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(&SCENARIO);
    let o = run(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn assert_same_result(a: &Path, b: &Path) {
    for f in EXACT {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    let (mut sa, mut sb) = (summary(a), summary(b));
    for k in TIMING {
        sa.as_object_mut().unwrap().remove(k);
        sb.as_object_mut().unwrap().remove(k);
    }
    assert_eq!(
        sa, sb,
        "summary.json differs beyond timing and backend fields"
    );
    assert_eq!(
        std::fs::read(a.join("scenario.toml")).unwrap(),
        std::fs::read(b.join("scenario.toml")).unwrap()
    );
}

#[test]
fn killed_twice_and_resumed_gives_the_same_bytes() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let reference = reference(tmp.path());
    let out = tmp.path().join("r");
    let o = out.to_str().unwrap();
    let mut first = vec![
        "run",
        "--quiet",
        "--threads",
        "1",
        "--checkpoint-every",
        "0.2",
        "--out",
        o,
    ];
    first.extend_from_slice(&SCENARIO);
    let resume = [
        "resume",
        o,
        "--quiet",
        "--threads",
        "1",
        "--checkpoint-every",
        "0.2",
    ];
    // Kill 1: during the run, once a checkpoint exists.
    let mut child = spawn(&first);
    assert!(
        wait_for(Duration::from_secs(60), || checkpoint_done(&out).is_some()),
        "no checkpoint appeared"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let at_first = checkpoint_done(&out).unwrap();
    assert!(!out.exists(), "a killed run wrote no result");
    // A fresh run into the same folder is refused: there is something to resume.
    let o2 = run(&first);
    assert_eq!(o2.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o2.stderr).contains("shearzone resume"));
    // Kill 2: during the resume, once the checkpoint moved on.
    let mut child = spawn(&resume);
    assert!(
        wait_for(Duration::from_secs(60), || checkpoint_done(&out)
            .is_some_and(|d| d > at_first)),
        "the resumed run saved no newer checkpoint"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    // The last resume finishes; the checkpoint and every temporary go away.
    let o3 = run(&resume);
    assert!(
        o3.status.success(),
        "{}",
        String::from_utf8_lossy(&o3.stderr)
    );
    assert_same_result(&reference, &out);
    assert_eq!(summary(&out)["complete"], true);
    // The two killed processes left their lock and temporaries: the
    // resumes' pre-flight removed them.
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".r."))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Interrupts a run of `args` into `out` with `sig` once it has worked for
/// a second; checks the exit code, the speed of the stop and the partial
/// result.
fn interrupt(args: &[&str], out: &Path, sig: &str, code: i32) {
    let child = spawn_claimed(args, out);
    std::thread::sleep(Duration::from_millis(1200));
    stopped_with_partial_result(child, out, sig, code);
}

/// [`interrupt`], but the signal is sent once the run's checkpoint holds
/// realizations (`args` must checkpoint often, e.g. `--checkpoint-every
/// 0.1`), not after a fixed second: a GPU backend that is slow to open
/// under load (a software adapter compiling its pipelines) would otherwise
/// be stopped before its first realization, with nothing to write. The
/// checkpoint is saved only while realizations remain, so the signal
/// lands while the run computes.
fn interrupt_computing(args: &[&str], out: &Path, sig: &str, code: i32) {
    let mut child = spawn_claimed(args, out);
    let mut exited = false;
    assert!(
        wait_for(Duration::from_secs(120), || {
            exited = child.try_wait().ok().flatten().is_some();
            exited || checkpoint_done(out).is_some_and(|d| d > 0)
        }),
        "no realization finished in 120 s"
    );
    assert!(
        !exited,
        "the run ended before it could be stopped (too small for this device?)"
    );
    stopped_with_partial_result(child, out, sig, code);
}

/// Stops `child` with `sig` (see [`stop`]) and checks the partial result
/// it wrote into `out` and its checkpoint.
fn stopped_with_partial_result(child: Child, out: &Path, sig: &str, code: i32) {
    let err = stop(child, sig, code);
    assert!(
        err.contains(&format!("shearzone resume {}", out.display())),
        "{err}"
    );
    let s = summary(out);
    assert_eq!(s["complete"], false);
    let done = s["completed_ranges"][0][1].as_u64().unwrap();
    assert!(done > 0 && s["completed_ranges"][0][0] == 0, "{s}");
    assert_eq!(checkpoint_done(out), Some(done));
    assert!(siblings(out, "tmp-").is_empty() && siblings(out, "lock").is_empty());
}

#[test]
fn sigint_and_sigterm_stop_a_cpu_run_that_resumes_exactly() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let reference = reference(tmp.path());
    for (sig, code) in [("-INT", 130), ("-TERM", 143)] {
        let out = tmp.path().join(format!("r{code}"));
        let o = out.to_str().unwrap();
        let mut args = vec!["run", "--quiet", "--threads", "1", "--out", o];
        args.extend_from_slice(&SCENARIO);
        interrupt(&args, &out, sig, code);
        let r = run(&["resume", o, "--quiet"]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        assert_same_result(&reference, &out);
        assert!(
            checkpoint_done(&out).is_none(),
            "the checkpoint outlived the run"
        );
    }
}

#[test]
fn sigterm_stops_a_gpu_run_and_the_cpu_finishes_it() {
    let _serial = serial();
    let adapters = run(&["devices", "--json"]);
    let list: serde_json::Value = serde_json::from_slice(&adapters.stdout).unwrap_or_default();
    if list.as_array().is_none_or(|a| a.is_empty()) {
        assert!(
            std::env::var_os("SHEARZONE_REQUIRE_GPU").is_none_or(|v| v != "1"),
            "SHEARZONE_REQUIRE_GPU=1 but no GPU adapter was found"
        );
        eprintln!("skipping: no GPU adapter (install a Vulkan driver, e.g. mesa-vulkan-drivers)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let adapter = std::env::var("SHEARZONE_ADAPTER").unwrap_or_default();
    // A small square lattice: a software adapter does a few hundred per second.
    let scenario = [
        "--preset",
        "homogeneous",
        "--set",
        "lattice.kind=\"square8\"",
        "--set",
        "lattice.spacing_cm=0.1",
        "--set",
        "ensemble.realizations=20000",
        "--set",
        "ensemble.batches=5",
    ];
    let cpu_ref = tmp.path().join("cpu");
    let mut args = vec!["run", "--quiet", "--backend", "cpu", "--out"];
    args.push(cpu_ref.to_str().unwrap());
    args.extend_from_slice(&scenario);
    assert!(run(&args).status.success());
    let out = tmp.path().join("gpu");
    let mut args = vec!["run", "--quiet", "--backend", "gpu", "--adapter", &adapter];
    args.extend_from_slice(&["--checkpoint-every", "0.1"]);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    args.extend_from_slice(&scenario);
    interrupt_computing(&args, &out, "-TERM", 143);
    assert_eq!(summary(&out)["backend"], "gpu");
    let r = run(&[
        "resume",
        out.to_str().unwrap(),
        "--quiet",
        "--backend",
        "cpu",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_same_result(&cpu_ref, &out);
}

/// Random lattices redrawn every 7 realizations: a GPU piece spans many
/// draws built ahead, chunks mix them; stopped with SIGTERM and resumed on
/// the GPU, the result equals the CPU's byte for byte.
#[test]
fn a_gpu_run_of_many_draws_resumes_exactly() {
    let _serial = serial();
    let adapters = run(&["devices", "--json"]);
    let list: serde_json::Value = serde_json::from_slice(&adapters.stdout).unwrap_or_default();
    if list.as_array().is_none_or(|a| a.is_empty()) {
        assert!(
            std::env::var_os("SHEARZONE_REQUIRE_GPU").is_none_or(|v| v != "1"),
            "SHEARZONE_REQUIRE_GPU=1 but no GPU adapter was found"
        );
        eprintln!("skipping: no GPU adapter (install a Vulkan driver, e.g. mesa-vulkan-drivers)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let adapter = std::env::var("SHEARZONE_ADAPTER").unwrap_or_default();
    let scenario = [
        "--preset",
        "homogeneous",
        "--set",
        "lattice.kind=\"isotropic\"",
        "--set",
        "lattice.spacing_cm=0.1",
        "--set",
        "lattice.redraw_every=7",
        "--set",
        "ensemble.realizations=1200",
        "--set",
        "ensemble.batches=4",
    ];
    let cpu_ref = tmp.path().join("cpu");
    let mut args = vec!["run", "--quiet", "--backend", "cpu", "--out"];
    args.push(cpu_ref.to_str().unwrap());
    args.extend_from_slice(&scenario);
    assert!(run(&args).status.success());
    let out = tmp.path().join("gpu");
    let gpu_args = ["--backend", "gpu", "--adapter", &adapter];
    let mut args = vec!["run", "--quiet", "--checkpoint-every", "0.1"];
    args.extend_from_slice(&gpu_args);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    args.extend_from_slice(&scenario);
    interrupt_computing(&args, &out, "-TERM", 143);
    let s = summary(&out);
    let timings = &s["backend_info"]["timings"];
    assert!(
        timings["max_chunk_graphs"].as_u64() > Some(1),
        "a dispatch held several draws: {timings}"
    );
    let mut args = vec!["resume", out.to_str().unwrap(), "--quiet"];
    args.extend_from_slice(&gpu_args);
    let r = run(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_same_result(&cpu_ref, &out);
}

#[test]
fn a_second_interrupt_aborts_at_once_and_leaves_no_temporary() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let mut args = vec!["run", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(&SCENARIO);
    args.extend_from_slice(&["--set", "ensemble.realizations=100000000"]);
    let child = spawn_claimed(&args, &out);
    std::thread::sleep(Duration::from_millis(500));
    signal(&child, "-INT");
    signal(&child, "-INT");
    let (o, took) = finish(child, Duration::from_secs(10));
    assert_eq!(o.status.code(), Some(130));
    assert!(took < Duration::from_secs(2), "{took:?}");
    assert!(siblings(&out, "tmp-").is_empty() && siblings(&out, "lock").is_empty());
}

#[test]
fn a_second_run_into_a_folder_being_written_stops_at_once() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let mut args = vec!["run", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(&SCENARIO);
    args.extend_from_slice(&["--set", "ensemble.realizations=100000000"]);
    let first = spawn_claimed(&args, &out);
    let t = Instant::now();
    let second = run(&args);
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(t.elapsed() < Duration::from_secs(5));
    assert!(err.contains(&format!("pid {}", first.id())), "{err}");
    signal(&first, "-INT");
    let (o, _) = finish(first, Duration::from_secs(20));
    assert_eq!(o.status.code(), Some(130));
}

#[test]
fn a_name_is_never_a_path() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let cwd = tmp.path().join("work");
    std::fs::create_dir(&cwd).unwrap();
    let o = bin()
        .current_dir(&cwd)
        .args([
            "run",
            "--quiet",
            "--preset",
            "homogeneous",
            "--realizations",
            "10",
            "--set",
            "name=\"../../victim\"",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("`name`"));
    let made: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().flatten().collect();
    assert_eq!(made.len(), 1, "{made:?}");
    assert_eq!(std::fs::read_dir(&cwd).unwrap().count(), 0);
}

#[test]
fn bad_folders_and_bounds_are_refused_before_any_work() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let t = Instant::now();
    for (args, field) in [
        (
            vec!["--out", "/proc/shearzone-cannot/r"],
            "/proc/shearzone-cannot",
        ),
        (vec!["--threads", "100000"], "--threads"),
        (vec!["--checkpoint-every=-1"], "--checkpoint-every"),
    ] {
        let mut a = vec!["run", "--quiet", "--preset", "refraction"];
        let default_out = tmp.path().join("x");
        if !args.contains(&"--out") {
            a.extend_from_slice(&["--out", default_out.to_str().unwrap()]);
        }
        a.extend_from_slice(&args);
        let o = run(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(field), "{args:?}: {err}");
    }
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
}

#[test]
fn a_huge_ensemble_starts_and_stops_cleanly() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("huge");
    let args = [
        "run",
        "--quiet",
        "--preset",
        "homogeneous",
        "--realizations",
        "1000000000000000000",
        "--out",
        out.to_str().unwrap(),
    ];
    interrupt(&args, &out, "-INT", 130);
    assert!(
        !out.join("exits.npy").exists(),
        "exits are kept only up to 10^6"
    );
}

#[test]
fn a_full_file_system_is_refused_before_any_work() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let mnt = tmp.path().join("small");
    let Some(fs) = Tmpfs::mount(&mnt, "1m") else {
        eprintln!("skipping: cannot mount a 1 MiB tmpfs here (needs root)");
        return;
    };
    let out = mnt.join("r");
    let o = run(&[
        "run",
        "--quiet",
        "--preset",
        "refraction",
        "--out",
        out.to_str().unwrap(),
    ]);
    let left: Vec<_> = std::fs::read_dir(&mnt).unwrap().flatten().collect();
    drop(fs);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("MiB free"), "{err}");
    assert!(left.is_empty(), "{left:?}");
}

/// Runs the sweep `args_for(DIR/reference)` to its end, then starts the
/// same sweep into `DIR/s`: the reference, the folder and the process.
fn reference_and_started(
    dir: &Path,
    args_for: impl Fn(&Path) -> Vec<String>,
) -> (PathBuf, PathBuf, Child) {
    let reference = dir.join("reference");
    let a = args_for(&reference);
    let o = run(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.join("s");
    let a = args_for(&out);
    let child = spawn(&a.iter().map(String::as_str).collect::<Vec<_>>());
    (reference, out, child)
}

#[test]
fn an_interrupted_sweep_resumes_point_by_point() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let sweep = |out: &Path| -> Vec<String> {
        [
            "sweep",
            "--quiet",
            "--preset",
            "refraction",
            "--values",
            "50,60,70",
            "--gravity",
            "off",
            "--realizations",
            "1500",
            "--threads",
            "1",
            "--keep-points",
            "--out",
            out.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };
    let (reference, out, child) = reference_and_started(tmp.path(), sweep);
    let cp = tmp.path().join(".s.partial/sweep.json");
    assert!(
        wait_for(Duration::from_secs(120), || cp.is_file()),
        "no point finished"
    );
    signal(&child, "-INT");
    let (o, _) = finish(child, Duration::from_secs(20));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(err.contains("shearzone resume"), "{err}");
    assert!(!out.exists());
    let r = run(&["resume", out.to_str().unwrap(), "--quiet"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for f in ["sweep.csv", "sweep.json"] {
        assert_eq!(
            std::fs::read(reference.join(f)).unwrap(),
            std::fs::read(out.join(f)).unwrap(),
            "{f}"
        );
    }
    // --keep-points: the points finished before the interrupt were kept in
    // the checkpoint and equal the uninterrupted sweep's, bit for bit.
    for (i, v) in ["50", "60", "70"].iter().enumerate() {
        let name = format!("points/{i}-{v}");
        for f in ["counts.npy", "ensemble.bin", "scenario.toml"] {
            assert_eq!(
                std::fs::read(reference.join(&name).join(f)).unwrap(),
                std::fs::read(out.join(&name).join(f)).unwrap(),
                "{name}/{f}"
            );
        }
    }
    assert!(!tmp.path().join(".s.partial").exists());
}

/// The real limits of a cluster, where this machine can set them: an
/// address-space limit (prlimit, as `ulimit -v` or h_vmem would) and a
/// memory limit on a *parent* cgroup (cgroup v1, as root: a Slurm job's
/// limit sits on `job_N` above the step). A run that does not fit is exit
/// 2 before any realization, naming the limit; nothing is written. Where
/// the machine cannot set a limit the test says so on stderr.
#[test]
fn limits_that_do_not_fit_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_shearzone");
    // About 1.1 GiB of accumulators: fits the machine, not 1 GiB of address space.
    let big = |out: &Path| {
        vec![
            "run".to_string(),
            "--preset".into(),
            "refraction".into(),
            "--set".into(),
            "grid.cell_cm=0.002".into(),
            "-n".into(),
            "100".into(),
            "--backend".into(),
            "cpu".into(),
            "-o".into(),
            out.to_str().unwrap().into(),
        ]
    };
    if Command::new("prlimit").arg("--version").output().is_ok() {
        let out = tmp.path().join("as");
        let o = Command::new("prlimit")
            .arg(format!("--as={}", 1u64 << 30))
            .arg(bin)
            .args(big(&out))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("RLIMIT_AS") && err.contains("GiB"), "{err}");
        assert!(!out.exists(), "nothing is written");
    } else {
        eprintln!("limits: no prlimit here, RLIMIT_AS not tried");
    }
    // cgroup v1: our memory cgroup, a limited parent below it and an
    // unlimited step inside that, which the run is moved into.
    let cg = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
    let path = cg.lines().find_map(|l| {
        let mut f = l.splitn(3, ':');
        let (_, ctl, p) = (f.next()?, f.next()?, f.next()?);
        ctl.split(',').any(|c| c == "memory").then(|| p.to_owned())
    });
    let base = path.map(|p| PathBuf::from(format!("/sys/fs/cgroup/memory{p}")));
    let Some(base) = base.filter(|b| b.join("memory.limit_in_bytes").is_file()) else {
        eprintln!("limits: no cgroup v1 memory controller here, the parent-cgroup limit not tried");
        return;
    };
    let job = base.join(format!("shearzone-test-{}", std::process::id()));
    if std::fs::create_dir(&job).is_err() {
        eprintln!("limits: cannot create a cgroup under {base:?} (not root?), not tried");
        return;
    }
    let step = job.join("step");
    std::fs::create_dir(&step).unwrap();
    std::fs::write(
        job.join("memory.limit_in_bytes"),
        (400u64 << 20).to_string(),
    )
    .unwrap();
    // ~360 MiB estimated: over half of the job's 400 MiB.
    let out = tmp.path().join("cg");
    let mut args = big(&out);
    args[4] = "grid.cell_cm=0.005".into();
    args.extend(["--set".into(), "ensemble.batches=20".into()]);
    let script = format!(
        "echo $$ > {}/cgroup.procs && exec \"$0\" \"$@\"",
        step.display()
    );
    let o = Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg(bin)
        .args(&args)
        .output()
        .unwrap();
    let _ = std::fs::remove_dir(&step);
    let _ = std::fs::remove_dir(&job);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let name = job.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        err.contains("cgroup v1 memory.limit_in_bytes") && err.contains(&name),
        "the parent's limit is named: {err}"
    );
    assert!(!out.exists(), "nothing is written");
}

/// The memory estimate of the pre-flight holds the measured peak: for two
/// grid sizes and two batch counts the peak resident size of a whole run
/// (its final write included) lies between half the estimate and the
/// estimate. The peak is the child's `ru_maxrss`, read by Python's
/// `resource` module (Rust's std has no getrusage).
#[test]
fn the_memory_estimate_holds_the_measured_peak() {
    let bin = env!("CARGO_BIN_EXE_shearzone");
    let probe = "import resource, subprocess, sys\n\
                 subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)\n\
                 print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024)";
    for (cell, batches) in [("0.005", "10"), ("0.003", "20")] {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("r");
        let sets = [
            format!("grid.cell_cm={cell}"),
            format!("ensemble.batches={batches}"),
        ];
        let o = match Command::new("python3")
            .args([
                "-c",
                probe,
                bin,
                "run",
                "--preset",
                "refraction",
                "-n",
                "40",
            ])
            .args(["--backend", "cpu", "--quiet", "-o", out.to_str().unwrap()])
            .args(["--set", &sets[0], "--set", &sets[1]])
            .output()
        {
            Ok(o) => o,
            Err(e) => {
                eprintln!("memory peak: no python3 to read the child's peak ({e}), not tried");
                return;
            }
        };
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let peak: f64 = String::from_utf8_lossy(&o.stdout).trim().parse().unwrap();
        let sc = shearzone::scenario::Scenario::preset("refraction", &sets).unwrap();
        let est = shearzone::study::budget::memory_estimate_bytes(&sc);
        eprintln!(
            "memory peak, cell {cell} cm, {batches} batches: {peak:.3e} B, estimate {est:.3e} B"
        );
        assert!(
            est >= peak && est <= 2.0 * peak,
            "peak {peak:.3e}, estimate {est:.3e}"
        );
    }
}

/// In a log (stderr not a terminal) the progress lines come from a timer:
/// at least one per period while the run lives, however long a piece of
/// work takes. With a period of 0.3 s a run of a few seconds writes several.
#[test]
fn a_log_gets_progress_lines_from_a_timer() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let t = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_shearzone"))
        .args([
            "run",
            "--preset",
            "refraction",
            "-n",
            "300",
            "--backend",
            "cpu",
        ])
        .args(["--threads", "1", "--set", "lattice.redraw_every=1"])
        .args(["-o", out.to_str().unwrap()])
        .env("SHEARZONE_PROGRESS_EVERY", "0.3")
        .stdout(Stdio::null())
        .output()
        .unwrap();
    let secs = t.elapsed().as_secs_f64();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let lines = err.lines().filter(|l| l.starts_with("progress: ")).count();
    // One per 0.3 s, less the start-up before `begin`, and the last one.
    let want = ((secs - 1.0) / 0.3 * 0.5).floor().max(2.0) as usize;
    assert!(
        lines >= want,
        "{lines} progress lines in {secs:.1} s (want ≥ {want}):\n{err}"
    );
}

/// The disk estimate counts every file: a written result folder takes
/// between half the estimate and the estimate, for two grid sizes.
#[test]
fn the_disk_estimate_counts_every_file() {
    let _one = serial();
    for cell in ["0.01", "0.005"] {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("r");
        let set = format!("grid.cell_cm={cell}");
        let o = run(&[
            "run",
            "--preset",
            "refraction",
            "-n",
            "40",
            "--backend",
            "cpu",
            "--quiet",
            "--set",
            &set,
            "-o",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let size: u64 = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().metadata().unwrap().len())
            .sum();
        let sc = shearzone::scenario::Scenario::preset("refraction", &[set]).unwrap();
        let est = shearzone::output::run_bytes(&sc);
        assert!(
            size <= est && 2 * size >= est,
            "cell {cell}: {size} B written, {est} B estimated"
        );
    }
}

/// A full disk is answered before the work, for `run` and for `resume`:
/// on a small tmpfs (mounted by the test, as root) both exit 2 naming the
/// free space, and a resume refused keeps its checkpoint. Where tmpfs
/// cannot be mounted the test says so.
#[test]
fn a_full_disk_is_refused_before_the_work_at_run_and_resume() {
    let _one = serial();
    let tmp = tempfile::tempdir().unwrap();
    let small = tmp.path().join("small");
    let Some(_fs) = Tmpfs::mount(&small, "96m") else {
        eprintln!("disk: cannot mount a tmpfs here (not root?), the full-disk case not tried");
        return;
    };
    // run: about 210 MB of result and checkpoint do not fit in 96 MiB.
    let out = small.join("r");
    let o = run(&[
        "run",
        "--preset",
        "refraction",
        "-n",
        "40",
        "--backend",
        "cpu",
        "--quiet",
        "--set",
        "grid.cell_cm=0.01",
        "-o",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("MiB free"), "{err}");
    assert!(!out.exists());
    // resume: an interrupted run on a big disk, its folder and checkpoint
    // moved to the small one, where the rest of the result cannot fit.
    let big = tmp.path().join("big");
    let args = [
        "run",
        "--preset",
        "refraction",
        "-n",
        "100000",
        "--backend",
        "cpu",
        "--threads",
        "1",
        "--set",
        "grid.cell_cm=0.01",
        "--checkpoint-every",
        "0.2",
        "-o",
        big.to_str().unwrap(),
    ];
    let child = spawn_claimed(&args, &big);
    assert!(
        wait_for(Duration::from_secs(60), || siblings(&big, "partial")
            .iter()
            .any(|p| p.join("manifest.json").is_file())),
        "no checkpoint"
    );
    signal(&child, "-INT");
    let (o, _) = finish(child, Duration::from_secs(60));
    assert_eq!(
        o.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let moved = small.join("big");
    let copy = |from: &Path, to: &Path| {
        assert!(
            Command::new("cp")
                .arg("-a")
                .arg(from)
                .arg(to)
                .status()
                .unwrap()
                .success()
        );
    };
    copy(&big, &moved);
    for p in siblings(&big, "partial") {
        copy(&p, &small.join(p.file_name().unwrap()));
    }
    let o = run(&["resume", moved.to_str().unwrap(), "--quiet"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("MiB free"), "{err}");
    assert!(
        siblings(&moved, "partial")
            .iter()
            .any(|p| p.join("manifest.json").is_file()),
        "the checkpoint is kept"
    );
}

/// Every file of `dir`, by name, with its bytes.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

/// `--force` replaces a complete result only with a complete one: a forced
/// run stopped by SIGINT leaves the earlier result byte for byte and keeps
/// its own state in the checkpoint beside it; a plain run says how to
/// finish it, and `resume` does, replacing the earlier result with the
/// uninterrupted bytes.
#[test]
fn an_interrupted_force_run_keeps_the_complete_result() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let reference = reference(tmp.path());
    let out = tmp.path().join("r");
    let o = out.to_str().unwrap();
    // The earlier result: the same scenario with fewer realizations.
    let mut args = vec!["run", "--quiet", "--out", o];
    args.extend_from_slice(&SCENARIO);
    args.extend_from_slice(&["--set", "ensemble.realizations=100"]);
    let r = run(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let before = files(&out);
    let mut forced = vec!["run", "--quiet", "--force", "--threads", "1", "--out", o];
    forced.extend_from_slice(&SCENARIO);
    let child = spawn_claimed(&forced, &out);
    std::thread::sleep(Duration::from_millis(1200));
    signal(&child, "-INT");
    let (r, took) = finish(child, Duration::from_secs(20));
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(130), "{err}");
    assert!(took < Duration::from_secs(4), "stopping took {took:?}");
    assert!(err.contains("keeps what it held before"), "{err}");
    assert!(err.contains(&format!("shearzone resume {o}")), "{err}");
    assert!(files(&out) == before, "the earlier result changed");
    assert!(checkpoint_done(&out).is_some_and(|d| d > 0 && d < 4000));
    assert!(siblings(&out, "tmp-").is_empty() && siblings(&out, "lock").is_empty());
    // A plain run neither replaces nor discards it, and says so.
    let mut plain = vec!["run", "--quiet", "--out", o];
    plain.extend_from_slice(&SCENARIO);
    let r = run(&plain);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("shearzone resume") && err.contains("--force"),
        "{err}"
    );
    let r = run(&["resume", o, "--quiet"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_same_result(&reference, &out);
    assert!(checkpoint_done(&out).is_none());
}

/// SIGINT while a large result is written (a fine grid: 214 MB, written
/// for about a second here) is answered at once: the write stops, OUT is
/// not written, the checkpoint holds every realization, and `resume` only
/// writes, the bytes of a run that was never stopped.
#[test]
fn a_signal_during_the_final_write_stops_it_and_keeps_every_realization() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let mut scenario = FINE.to_vec();
    scenario.extend_from_slice(&["--checkpoint-every", "0"]);
    let reference = tmp.path().join("reference");
    let mut args = vec!["run", "--out", reference.to_str().unwrap()];
    args.extend_from_slice(&scenario);
    let r = run(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let out = tmp.path().join("r");
    let o = out.to_str().unwrap();
    let mut args = vec!["run", "--out", o];
    args.extend_from_slice(&scenario);
    let child = spawn_claimed(&args, &out);
    // The write has begun once the temporary holds its first file.
    assert!(writing(&out, "summary.json"), "the final write never began");
    let err = stop(child, "-INT", 130);
    assert!(err.contains("was not written"), "{err}");
    // The first signal's message says what it does in this phase.
    assert!(
        err.contains("stopping the write of the result") && !err.contains("keeping what is"),
        "{err}"
    );
    assert!(!out.exists());
    assert_eq!(checkpoint_done(&out), Some(200));
    assert!(siblings(&out, "tmp-").is_empty() && siblings(&out, "lock").is_empty());
    resumes_to(
        &out,
        &reference,
        &[
            "ensemble.bin",
            "counts.npy",
            "batch_counts.npy",
            "exits.npy",
        ],
    );
    assert_eq!(summary(&out)["lattice"], summary(&reference)["lattice"]);
    assert!(checkpoint_done(&out).is_none());
}

/// `shearzone resume OUT` succeeds and gives `files` byte for byte as in
/// `reference`.
fn resumes_to(out: &Path, reference: &Path, files: &[&str]) {
    let r = run(&["resume", out.to_str().unwrap(), "--quiet"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for f in files {
        assert!(
            std::fs::read(reference.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap(),
            "{f} differs"
        );
    }
}

/// `resume` keeps the interrupted run's settings: its figure format,
/// backend, threads and checkpoint interval, unless given again; a device
/// list this machine does not have falls back to `auto` with a notice.
#[test]
fn resume_keeps_the_runs_settings() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let o = out.to_str().unwrap();
    let mut args = vec![
        "run",
        "--quiet",
        "--backend",
        "cpu",
        "--threads",
        "1",
        "--figure-format",
        "svg",
        "--checkpoint-every",
        "0.25",
        "--out",
        o,
    ];
    args.extend_from_slice(&SCENARIO);
    interrupt(&args, &out, "-INT", 130);
    let manifest = out.parent().unwrap().join(".r.partial/manifest.json");
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    let s = &m["settings"];
    assert_eq!(
        (
            &s["backend"],
            &s["threads"],
            &s["figure_format"],
            &s["checkpoint_every_s"]
        ),
        (
            &"cpu".into(),
            &1.into(),
            &"svg".into(),
            &serde_json::json!(0.25)
        ),
        "{m}"
    );
    // Resumed without a flag: svg maps, the CPU on one thread.
    let r = run(&["resume", o, "--quiet"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(out.join("strain.svg").is_file() && !out.join("strain.png").exists());
    let s = summary(&out);
    assert_eq!(s["backend"], "cpu", "{s}");
    assert_eq!(s["thread_budget"]["count"], 1, "{s}");
    // Given again, a flag wins: interrupted once more into a fresh folder,
    // resumed with --figure-format png.
    let out2 = tmp.path().join("q");
    let o2 = out2.to_str().unwrap();
    let mut args2 = args.clone();
    let at = args2.iter().position(|a| *a == o).unwrap();
    args2[at] = o2;
    interrupt(&args2, &out2, "-INT", 130);
    // A device list this machine lacks (adapter 97) falls back to auto.
    let manifest = out2.parent().unwrap().join(".q.partial/manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    m["settings"]["backend"] = "gpu".into();
    m["settings"]["devices"] = "97,cpu".into();
    std::fs::write(&manifest, serde_json::to_vec(&m).unwrap()).unwrap();
    let r = run(&["resume", o2, "--figure-format", "png"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    assert!(
        err.contains("--device 97,cpu") && err.contains("resuming with --backend auto"),
        "{err}"
    );
    assert!(out2.join("strain.png").is_file() && !out2.join("strain.svg").exists());
}

/// The fine grid of the final-write tests: 214 MB of result for 200
/// realizations, written for about a second here.
const FINE: [&str; 11] = [
    "--preset",
    "homogeneous",
    "--backend",
    "cpu",
    "-n",
    "200",
    "--set",
    "grid.cell_cm=0.005",
    "--set",
    "ensemble.batches=10",
    "--quiet",
];

/// Sends `sig` to `child` and waits for it: it must exit with `code`
/// within 4 s (a loaded 2-core machine); returns its stderr.
fn stop(child: Child, sig: &str, code: i32) -> String {
    signal(&child, sig);
    let (o, took) = finish(child, Duration::from_secs(30));
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "{err}");
    assert!(took < Duration::from_secs(4), "stopping took {took:?}");
    err
}

/// Waits until a temporary beside `out` holds `file` (the write began).
fn writing(out: &Path, file: &str) -> bool {
    wait_for(Duration::from_secs(60), || {
        siblings(out, "tmp-").iter().any(|t| t.join(file).is_file())
    })
}

/// A merge and an analysis stopped during their write say so — not
/// "stopped before any realization finished" — write nothing and exit
/// 130; the first signal's message says what a stop of each does.
#[test]
fn a_stopped_merge_or_analysis_says_what_it_stopped() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let part = tmp.path().join("part");
    let mut args = vec!["run", "--out", part.to_str().unwrap()];
    args.extend_from_slice(&FINE);
    let r = run(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for (what, says, stopped) in [
        ("merge", "stopping the merge", "the merge was not written"),
        (
            "analyse",
            "stopping the analysis",
            "the analysis was not written",
        ),
    ] {
        let out = tmp.path().join(what);
        let (p, o) = (part.to_str().unwrap(), out.to_str().unwrap());
        let args = match what {
            "merge" => vec!["merge", p, "--out", o, "--quiet"],
            _ => vec!["analyse", p, "--out", o, "--quiet"],
        };
        let child = spawn(&args);
        assert!(
            writing(&out, "summary.json"),
            "the {what} never began to write"
        );
        let err = stop(child, "-INT", 130);
        assert!(err.contains(says) && err.contains(stopped), "{err}");
        assert!(!err.contains("realization finished"), "{err}");
        assert!(!out.exists(), "{what} wrote {}", out.display());
        assert!(siblings(&out, "tmp-").is_empty() && siblings(&out, "lock").is_empty());
    }
}

/// A signal while a sweep writes a kept point folder (--keep-points, a
/// fine grid) stops that write at once, like a run's final write: the
/// point is not recorded (the one before it is), the half-written folder
/// has no marker, and `resume` runs the point again to the bytes of a
/// sweep never stopped.
#[test]
fn a_signal_during_a_sweeps_point_folder_stops_the_write() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let sweep = |out: &Path| -> Vec<String> {
        let mut a: Vec<String> = [
            "sweep",
            "--param",
            "noise.delta",
            "--values",
            "0.4,0.5",
            "--gravity",
            "on",
            "--keep-points",
            "--out",
            out.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec();
        a.extend(FINE.iter().map(|s| s.to_string()));
        a
    };
    let (reference, out, child) = reference_and_started(tmp.path(), sweep);
    // The second point's folder: the first point is in the checkpoint.
    let point = tmp.path().join(".s.partial/points/1-0.5");
    assert!(
        wait_for(Duration::from_secs(60), || point
            .join("summary.json")
            .is_file()),
        "the second point's folder was never written"
    );
    let err = stop(child, "-INT", 130);
    assert!(err.contains("1 of 2 sweep points"), "{err}");
    assert!(
        !point.join(".shearzone-output").exists(),
        "the point folder's write ran to its end"
    );
    assert!(!out.exists());
    resumes_to(
        &out,
        &reference,
        &[
            "sweep.csv",
            "sweep.json",
            "points/0-0.4/counts.npy",
            "points/0-0.4/ensemble.bin",
            "points/1-0.5/batch_counts.npy",
        ],
    );
    assert!(!tmp.path().join(".s.partial").exists());
}

/// Out of memory for the big buffers is an error, never an abort
/// (`SHEARZONE_REFUSE_RESERVE` refuses a named buffer as the allocator
/// would): with the final counts refused, OUT is not written, exit 1, the
/// checkpoint holds every realization; with a lattice draw refused part
/// way, the partial result and the checkpoint are kept. Both resume to the
/// uninterrupted bytes — the first on a machine that lacks the adapter the
/// run named (its `--adapter` is edited into the checkpoint), which falls
/// back to `auto` with a notice.
#[test]
fn out_of_memory_keeps_the_checkpoint_and_a_missing_adapter_resumes_on_auto() {
    let _serial = serial();
    let tmp = tempfile::tempdir().unwrap();
    let reference = reference(tmp.path());
    let refused = |out: &Path, what: &str| -> Output {
        let mut args = vec!["run", "--quiet", "--backend", "cpu", "--out"];
        args.push(out.to_str().unwrap());
        args.extend_from_slice(&SCENARIO);
        bin()
            .args(&args)
            .env("SHEARZONE_REFUSE_RESERVE", what)
            .output()
            .unwrap()
    };
    // The counts of the finished ensemble.
    let out = tmp.path().join("counts");
    let r = refused(&out, "the ensemble's counts");
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cannot reserve") && err.contains("for the ensemble's counts"),
        "{err}"
    );
    assert!(err.contains("shearzone resume"), "{err}");
    assert!(!out.exists());
    assert_eq!(checkpoint_done(&out), Some(4000));
    let manifest = tmp.path().join(".counts.partial/manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    m["settings"]["backend"] = "gpu".into();
    m["settings"]["adapter"] = "no-such-adapter-anywhere".into();
    std::fs::write(&manifest, serde_json::to_vec(&m).unwrap()).unwrap();
    let r = run(&["resume", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    assert!(
        err.contains("--adapter no-such-adapter-anywhere, which matches no adapter here")
            && err.contains("resuming with --backend auto"),
        "{err}"
    );
    assert_same_result(&reference, &out);
    // A lattice draw built ahead, part way: the draws before it are kept.
    let out = tmp.path().join("draw");
    let r = refused(&out, "lattice draw");
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cannot reserve") && err.contains("lattice draw"),
        "{err}"
    );
    let s = summary(&out);
    assert_eq!(s["complete"], false, "{s}");
    let done = s["completed_ranges"][0][1].as_u64().unwrap();
    assert!(done > 0 && done < 4000, "{s}");
    assert_eq!(checkpoint_done(&out), Some(done));
    let r = run(&["resume", out.to_str().unwrap(), "--quiet"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_same_result(&reference, &out);
}
