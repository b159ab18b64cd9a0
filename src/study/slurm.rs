//! Slurm: one ensemble as a Slurm job array. `shearzone slurm` writes a study
//! folder STUDY that a cluster runs without further input:
//!
//! - `scenario.toml`: the validated scenario, the one file every task reads;
//! - `shard.sbatch`: a job array of K tasks; task I runs
//!   `shearzone run STUDY/scenario.toml --shard I/K --out STUDY/shards/shard-I`
//!   (or `shearzone resume` when a checkpoint of that shard exists, so a
//!   requeued or resubmitted task continues where it stopped);
//! - `merge.sbatch`: `shearzone merge STUDY/shards/shard-* --out STUDY/result`;
//! - `submit.sh`: submits the array, then the merge with
//!   `--dependency=afterok:ARRAY`, and prints both job ids;
//! - `README.txt`, and the folders `logs/` (one log per task) and `shards/`.
//!
//! Input: a [`Scenario`] and [`SlurmOptions`]. Output: the script texts
//! ([`scripts`], pure, unit-tested here) or the folder ([`write_study`], a
//! [`Claim`]ed shearzone output, so the pre-flight and `--force` rules of every
//! other output apply).
//!
//! Every path in the scripts is absolute (the binary's too: nodes need not
//! have shearzone on their `PATH`) and quoted for the shell, and for sbatch's
//! own parser in `#SBATCH` lines, so a STUDY path with spaces works.
//!
//! GPUs: a task that requests one finds its PCI bus id (`nvidia-smi -i` of
//! the first entry of `CUDA_VISIBLE_DEVICES`, else `SLURM_STEP_GPUS` or
//! `SLURM_JOB_GPUS`) and passes `--adapter pci:BUSID`, because NVIDIA's Vulkan
//! driver may not honour `CUDA_VISIBLE_DEVICES` and wgpu would then see every
//! GPU of the node.

use std::fs;
use std::path::{Path, PathBuf};

use super::BackendChoice;
use crate::error::{Error, Result};
use crate::observer::Observer;
use crate::output::{Claim, OutputKind};
use crate::scenario::Scenario;

/// How the study's tasks are scheduled and what each runs.
#[derive(Clone, Debug, PartialEq)]
pub struct SlurmOptions {
    /// Tasks of the job array (shards of the ensemble), K ≥ 1.
    pub shards: u64,
    /// `#SBATCH --partition` (a name or a comma-separated list); `None`: the
    /// cluster's default.
    pub partition: Option<String>,
    /// `#SBATCH --time` of each task, `[D-]HH:MM:SS`; `None`: the
    /// partition's default.
    pub time: Option<String>,
    /// `#SBATCH --cpus-per-task`; each task runs that many host threads.
    pub cpus_per_task: u32,
    /// GPUs per task: 0 or 1 (`#SBATCH --gres=gpu:1`); a shard uses one GPU.
    pub gpus_per_task: u32,
    /// `--backend` of each task; with a GPU, `Auto` becomes `Gpu` (a task
    /// that was given a GPU must not fall back to the CPU unnoticed).
    pub backend: BackendChoice,
    /// `--adapter` of each task (not with `gpus_per_task`: then the task
    /// names the GPU Slurm gave it by its PCI bus id).
    pub adapter: Option<String>,
    /// `--device-weights` for each task.
    pub device_weights: bool,
    /// `--checkpoint-every SECONDS` for each task; `None`: the default.
    pub checkpoint_every: Option<f64>,
    /// The absolute path of the shearzone binary the tasks run.
    pub binary: PathBuf,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        SlurmOptions {
            shards: 1,
            partition: None,
            time: None,
            cpus_per_task: 1,
            gpus_per_task: 0,
            backend: BackendChoice::Auto,
            adapter: None,
            device_weights: false,
            checkpoint_every: None,
            binary: PathBuf::from("/usr/local/bin/shearzone"),
        }
    }
}

/// The text of each file of a study folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StudyScripts {
    /// `scenario.toml`.
    pub scenario: String,
    /// `shard.sbatch`.
    pub shard: String,
    /// `merge.sbatch`.
    pub merge: String,
    /// `submit.sh`.
    pub submit: String,
    /// `README.txt`.
    pub readme: String,
}

/// Bytes a study folder needs at most (the scripts and the scenario).
const STUDY_BYTES: u64 = 1 << 20;

/// Writes the study folder `study` for `sc` (see the module documentation)
/// and returns its absolute path. `study` is claimed like any output folder:
/// an existing shearzone output there is replaced only with `force`,
/// anything else never.
pub fn write_study(
    sc: &Scenario,
    study: &Path,
    opts: &SlurmOptions,
    force: bool,
    obs: &dyn Observer,
) -> Result<PathBuf> {
    // Check everything before touching the file system.
    let planned = std::path::absolute(study).map_err(|e| Error::io(study, e))?;
    scripts(sc, &planned, opts)?;
    let claim = Claim::acquire(study, force, OutputKind::Study, STUDY_BYTES, obs)?;
    // The claim follows a symlinked STUDY to its target: name that in the
    // scripts, so they do not depend on the link.
    let dir = std::path::absolute(claim.out()).map_err(|e| Error::io(claim.out(), e))?;
    let text = scripts(sc, &dir, opts)?;
    claim.commit(obs, |tmp| {
        let write = |name: &str, body: &str, mode: u32| -> Result<()> {
            let p = tmp.join(name);
            fs::write(&p, body).map_err(|e| Error::io(&p, e))?;
            set_mode(&p, mode)
        };
        write("scenario.toml", &text.scenario, 0o644)?;
        write("shard.sbatch", &text.shard, 0o755)?;
        write("merge.sbatch", &text.merge, 0o755)?;
        write("submit.sh", &text.submit, 0o755)?;
        write("README.txt", &text.readme, 0o644)?;
        for d in ["logs", "shards"] {
            let p = tmp.join(d);
            fs::create_dir(&p).map_err(|e| Error::io(&p, e))?;
        }
        Ok(())
    })?;
    Ok(dir)
}

#[cfg(unix)]
fn set_mode(p: &Path, mode: u32) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    fs::set_permissions(p, fs::Permissions::from_mode(mode)).map_err(|e| Error::io(p, e))
}

#[cfg(not(unix))]
fn set_mode(_: &Path, _: u32) -> Result<()> {
    Ok(())
}

/// The files of the study folder at the absolute path `study` (pure: nothing
/// is read or written). Fails, naming the flag, for options a task could not
/// run with.
pub fn scripts(sc: &Scenario, study: &Path, opts: &SlurmOptions) -> Result<StudyScripts> {
    validate(sc, opts)?;
    let study_s = path_text("STUDY", study)?;
    let binary = path_text("the shearzone binary", &opts.binary)?;
    if !study.is_absolute() || !opts.binary.is_absolute() {
        return Err(Error::Usage(format!(
            "the study folder and the binary must be absolute paths (got {study_s} and {binary})"
        )));
    }
    let k = opts.shards;
    let job = format!("shearzone-{}", sc.name);
    let version = env!("CARGO_PKG_VERSION");
    let gpu = opts.gpus_per_task > 0;

    let output = |file: &str| {
        format!(
            "#SBATCH --output={}",
            sbatch_quote(&format!("{}/logs/{file}", slurm_pattern(&study_s)))
        )
    };
    let mut placement = Vec::new();
    if let Some(p) = &opts.partition {
        placement.push(format!("#SBATCH --partition={p}"));
    }
    if let Some(t) = &opts.time {
        placement.push(format!("#SBATCH --time={t}"));
    }
    let mut shard_lines = vec![
        "#!/bin/bash".to_string(),
        format!("#SBATCH --job-name={job}"),
        format!("#SBATCH --array=0-{}", k - 1),
        output("shard-%a.out"),
        "#SBATCH --ntasks=1".into(),
        format!("#SBATCH --cpus-per-task={}", opts.cpus_per_task),
    ];
    shard_lines.extend(placement.iter().cloned());
    if gpu {
        shard_lines.push(format!("#SBATCH --gres=gpu:{}", opts.gpus_per_task));
    }
    // The merge reads K small folders: one CPU, no GPU.
    let mut merge_lines = vec![
        "#!/bin/bash".to_string(),
        format!("#SBATCH --job-name={job}-merge"),
        output("merge.out"),
        "#SBATCH --ntasks=1".into(),
        "#SBATCH --cpus-per-task=1".into(),
    ];
    merge_lines.extend(placement);

    let engine = engine_args(opts);
    let mut shard = shard_lines.join("\n");
    shard.push_str(&format!(
        "
# Written by shearzone {version} (`shearzone slurm`): task I of this array
# computes shard I of {k} of the ensemble in {scenario} into
# {shards}/shard-I. Submit with submit.sh (it also queues the merge).
set -euo pipefail
study={study_q}
shearzone={binary_q}
task=\"${{SLURM_ARRAY_TASK_ID:?not set: submit this script with sbatch (it is a job array)}}\"
out=\"$study/shards/shard-$task\"
threads=\"${{SLURM_CPUS_PER_TASK:-0}}\"
",
        scenario = format_args!("{study_s}/scenario.toml"),
        shards = format_args!("{study_s}/shards"),
        study_q = sh_quote(&study_s),
        binary_q = sh_quote(&binary),
    ));
    let adapter = if gpu {
        shard.push_str(
            "
# The GPU Slurm gave this task, by PCI bus id: NVIDIA's Vulkan driver may not
# honour CUDA_VISIBLE_DEVICES, so shearzone selects its adapter by bus id.
gpu=\"${CUDA_VISIBLE_DEVICES:-${SLURM_STEP_GPUS:-${SLURM_JOB_GPUS:-}}}\"
gpu=\"${gpu%%,*}\"
if [ -z \"$gpu\" ]; then
  echo \"shard $task: Slurm assigned no GPU (CUDA_VISIBLE_DEVICES, SLURM_STEP_GPUS and SLURM_JOB_GPUS are empty)\" >&2
  exit 1
fi
if ! command -v nvidia-smi >/dev/null 2>&1; then
  echo \"shard $task: nvidia-smi not found: it is needed to match Slurm's GPU $gpu to a Vulkan adapter by PCI bus id\" >&2
  exit 1
fi
bus_id=$(nvidia-smi --query-gpu=pci.bus_id --format=csv,noheader -i \"$gpu\" | head -n 1)
bus_id=\"${bus_id//[[:space:]]/}\"
if [ -z \"$bus_id\" ]; then
  echo \"shard $task: nvidia-smi reports no PCI bus id for GPU $gpu\" >&2
  exit 1
fi
echo \"shard $task: GPU $gpu at PCI bus id $bus_id\"
",
        );
        " --adapter \"pci:$bus_id\""
    } else {
        ""
    };
    shard.push_str(&format!(
        "
# A checkpoint of this shard means an earlier try stopped part way (time
# limit, node failure, requeue): continue it instead of starting over.
if [ -d \"$study/shards/.shard-$task.partial\" ]; then
  echo \"shard $task: continuing from its checkpoint\"
  exec \"$shearzone\" resume \"$out\" --threads \"$threads\"{engine}{adapter}
fi
exec \"$shearzone\" run \"$study/scenario.toml\" --shard \"$task/{k}\" --threads \"$threads\" --out \"$out\"{engine}{adapter}
"
    ));

    let mut merge = merge_lines.join("\n");
    merge.push_str(&format!(
        "
# Written by shearzone {version} (`shearzone slurm`): merges the {k} shards
# into {study_s}/result, byte-identical to a single run. It refuses (exit 2)
# shards of another scenario or version, overlaps and gaps.
set -euo pipefail
study={study_q}
shearzone={binary_q}
exec \"$shearzone\" merge \"$study\"/shards/shard-* --out \"$study/result\" --force
",
        study_q = sh_quote(&study_s),
        binary_q = sh_quote(&binary),
    ));

    let submit = format!(
        "#!/bin/bash
# Written by shearzone {version} (`shearzone slurm`): submits the {k} shard
# tasks, then the merge, which starts when every task has succeeded (and is
# cancelled if one fails). Options given to this script (e.g. --account=A)
# are passed to both sbatch calls.
set -euo pipefail
study={study_q}
array=$(sbatch --parsable \"$@\" \"$study/shard.sbatch\")
array=\"${{array%%;*}}\"
merge=$(sbatch --parsable \"$@\" --dependency=afterok:\"$array\" --kill-on-invalid-dep=yes \"$study/merge.sbatch\")
merge=\"${{merge%%;*}}\"
echo \"shard array job: $array ({k} tasks, logs in $study/logs/shard-*.out)\"
echo \"merge job: $merge (after every shard succeeded; result in $study/result)\"
",
        study_q = sh_quote(&study_s),
    );

    let readme = readme(sc, &study_s, opts);
    Ok(StudyScripts {
        scenario: sc.to_toml(),
        shard,
        merge,
        submit,
        readme,
    })
}

/// The study's `README.txt`.
fn readme(sc: &Scenario, study: &str, opts: &SlurmOptions) -> String {
    let k = opts.shards;
    let last = k - 1;
    let q = sh_quote(study);
    let bin = sh_quote(&opts.binary.display().to_string());
    let gpu = if opts.gpus_per_task > 0 {
        "\nEach task requests one GPU and runs on the one Slurm assigned it, named\n\
         by its PCI bus id (nvidia-smi --query-gpu=pci.bus_id; the task's log\n\
         prints it), because NVIDIA's Vulkan driver may ignore CUDA_VISIBLE_DEVICES.\n"
    } else {
        ""
    };
    format!(
        "shearzone study `{name}`: {n} realizations in {k} Slurm array tasks
(written by shearzone {version}, `shearzone slurm`)

Files
  scenario.toml   the validated scenario; every task reads it
  shard.sbatch    the job array: task I (0..{last}) computes shard I of {k}
                  into shards/shard-I
  merge.sbatch    merges shards/shard-* into result/
  submit.sh       submits shard.sbatch, then merge.sbatch with
                  --dependency=afterok on the array; prints both job ids
  logs/           shard-I.out per task, merge.out
  shards/         the shard result folders
{gpu}
Submit
  {q}/submit.sh

  Watch with `squeue --me`. The merged result appears in {q}/result
  (counts.npy, summary.json, ... byte-identical to one `shearzone run` of
  scenario.toml).

A task that died
  A task stopped by its time limit, a signal or a lost GPU writes a partial
  result and a checkpoint; the merge job is then cancelled. Finish the shard
  by hand:
    {bin} resume {q}/shards/shard-I
  or resubmit only that task, which continues from its checkpoint:
    sbatch --array=I {q}/shard.sbatch
  and then merge:
    sbatch {q}/merge.sbatch
  A task killed outright (kill -9, a node crash) continues from its last
  checkpoint (saved every 60 s by default), or starts over without one.
",
        name = sc.name,
        n = sc.ensemble.realizations,
        version = env!("CARGO_PKG_VERSION"),
    )
}

/// The task's backend flags after `--threads`.
fn engine_args(opts: &SlurmOptions) -> String {
    let backend = match (opts.backend, opts.gpus_per_task > 0) {
        (BackendChoice::Cpu, _) => "cpu",
        (BackendChoice::Gpu, _) | (BackendChoice::Auto, true) => "gpu",
        (BackendChoice::Auto, false) => "auto",
    };
    let mut s = format!(" --backend {backend}");
    if let Some(a) = &opts.adapter {
        s.push_str(&format!(" --adapter {}", sh_quote(a)));
    }
    if opts.device_weights {
        s.push_str(" --device-weights");
    }
    if let Some(every) = opts.checkpoint_every {
        s.push_str(&format!(" --checkpoint-every {every}"));
    }
    s
}

/// Checks the options a task would fail on, before anything is written.
fn validate(sc: &Scenario, opts: &SlurmOptions) -> Result<()> {
    let usage = |flag: &str, value: &dyn std::fmt::Display, why: &str| {
        Err(Error::Usage(format!("{flag} {value}: {why}")))
    };
    // The rule of `run --shard I/K` (`run::shard_range`): whole blocks of
    // `lattice.redraw_every` realizations, at most one shard per block.
    let (n, block) = (sc.ensemble.realizations, sc.redraw_every());
    let blocks = n.div_ceil(block);
    if opts.shards == 0 || opts.shards > blocks {
        return usage(
            "--shards",
            &opts.shards,
            &format!(
                "the number of array tasks, 1 to {blocks}: a shard holds whole blocks of \
                 lattice.redraw_every = {block} realizations, and the {n} realizations make \
                 {blocks} blocks"
            ),
        );
    }
    if opts.cpus_per_task == 0 {
        return usage("--cpus-per-task", &0, "at least 1");
    }
    if opts.gpus_per_task > 1 {
        return usage(
            "--gpus-per-task",
            &opts.gpus_per_task,
            "0 or 1: a shard runs on one GPU (use more shards to use more GPUs)",
        );
    }
    if opts.gpus_per_task > 0 && opts.backend == BackendChoice::Cpu {
        return Err(Error::Usage(
            "--gpus-per-task with --backend cpu: the GPU would sit idle".into(),
        ));
    }
    if opts.gpus_per_task > 0
        && let Some(a) = &opts.adapter
    {
        return usage(
            "--adapter",
            a,
            "not with --gpus-per-task: each task selects the GPU Slurm assigned it by PCI bus id",
        );
    }
    if opts.backend == BackendChoice::Cpu && (opts.adapter.is_some() || opts.device_weights) {
        return Err(Error::Usage(
            "--adapter and --device-weights apply to the GPU backend only".into(),
        ));
    }
    if let Some(a) = &opts.adapter
        && (a.is_empty() || a.chars().any(char::is_control))
    {
        return usage(
            "--adapter",
            &format!("{a:?}"),
            "a non-empty name without control characters",
        );
    }
    #[cfg(feature = "gpu")]
    if let Some(a) = &opts.adapter
        && let Err(crate::backend::gpu::GpuError::InvalidOption { allowed, .. }) =
            crate::backend::gpu::adapter::check_filter(a)
    {
        return usage("--adapter", a, &allowed);
    }
    if !cfg!(feature = "gpu") && (opts.backend == BackendChoice::Gpu || opts.gpus_per_task > 0) {
        return Err(Error::Usage(
            "this build of shearzone has no GPU backend (rebuild with the `gpu` feature)".into(),
        ));
    }
    if let Some(p) = &opts.partition
        && (p.is_empty()
            || !p
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_.,-".contains(c)))
    {
        return usage(
            "--partition",
            &format!("{p:?}"),
            "a partition name (letters, digits, _ . -) or a comma-separated list",
        );
    }
    if let Some(t) = &opts.time
        && !valid_time(t)
    {
        return usage(
            "--time",
            &format!("{t:?}"),
            "HH:MM:SS or D-HH:MM:SS (minutes and seconds below 60)",
        );
    }
    if let Some(e) = opts.checkpoint_every
        && !(e.is_finite() && (0.0..=1e7).contains(&e))
    {
        return usage(
            "--checkpoint-every",
            &e,
            "seconds between checkpoints, 0 (only when interrupted) to 1e7",
        );
    }
    Ok(())
}

/// `HH:MM:SS` or `D-HH:MM:SS`: hours of up to 6 digits (Slurm accepts
/// `100:00:00`) or, after days, below 24; minutes and seconds two digits
/// below 60.
fn valid_time(t: &str) -> bool {
    let number = |s: &str, max_len: usize| {
        (!s.is_empty() && s.len() <= max_len && s.bytes().all(|b| b.is_ascii_digit()))
            .then(|| s.parse::<u32>().ok())
            .flatten()
    };
    let (days, hms) = match t.split_once('-') {
        Some((d, rest)) => (Some(d), rest),
        None => (None, t),
    };
    if days.is_some_and(|d| number(d, 4).is_none()) {
        return false;
    }
    let [h, m, s] = hms.split(':').collect::<Vec<_>>()[..] else {
        return false;
    };
    let two_below_60 = |x: &str| x.len() == 2 && number(x, 2).is_some_and(|v| v < 60);
    let hours_ok = match days {
        Some(_) => number(h, 2).is_some_and(|v| v < 24),
        None => number(h, 6).is_some(),
    };
    hours_ok && two_below_60(m) && two_below_60(s)
}

/// A path as text for the scripts: UTF-8, no control characters (a newline
/// would end a script line), no backslash (in an `#SBATCH --output` it turns
/// off Slurm's `%a`).
fn path_text(what: &str, p: &Path) -> Result<String> {
    let s = p.to_str().ok_or_else(|| {
        Error::Usage(format!(
            "{what} {}: not valid UTF-8, which a batch script cannot name reliably",
            p.display()
        ))
    })?;
    if s.chars().any(|c| c.is_control() || c == '\\') {
        return Err(Error::Usage(format!(
            "{what} {s:?}: a path with control characters or a backslash cannot be \
             written safely into a batch script; choose another"
        )));
    }
    Ok(s.to_string())
}

/// `s` as one shell word: unchanged when it holds only characters the shell
/// leaves alone, else in single quotes (a `'` becomes `'\''`).
pub fn sh_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_./:=@%+,-".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// `s` as one argument of an `#SBATCH` line: sbatch splits those lines at
/// white space and ends them at `#` unless quoted, and inside double quotes
/// a backslash escapes the next character.
fn sbatch_quote(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', r"\\").replace('"', "\\\""))
}

/// A literal path inside a Slurm file name pattern: `%` is written `%%`.
fn slurm_pattern(s: &str) -> String {
    s.replace('%', "%%")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    /// The homogeneous preset with N realizations in blocks of 10.
    fn sc(n: u64) -> Scenario {
        Scenario::preset(
            "homogeneous",
            &[
                format!("ensemble.realizations={n}"),
                "lattice.redraw_every=10".into(),
            ],
        )
        .unwrap()
    }

    fn opts(k: u64) -> SlurmOptions {
        SlurmOptions {
            shards: k,
            binary: PathBuf::from("/opt/shearzone/bin/shearzone"),
            ..SlurmOptions::default()
        }
    }

    fn lines<'a>(text: &'a str, prefix: &str) -> Vec<&'a str> {
        text.lines().filter(|l| l.starts_with(prefix)).collect()
    }

    /// sbatch's reading of one `#SBATCH` argument (`_get_argument` in
    /// src/sbatch/opt.c): quotes group, a backslash escapes, an unquoted
    /// `#` or white space ends it.
    fn sbatch_unquote(arg: &str) -> String {
        let (mut out, mut quote, mut escape) = (String::new(), None, false);
        for c in arg.chars() {
            if escape {
                escape = false;
            } else if c == '\\' {
                escape = true;
                continue;
            } else if let Some(q) = quote {
                if c == q {
                    quote = None;
                    continue;
                }
            } else if c == '"' || c == '\'' {
                quote = Some(c);
                continue;
            } else if c == '#' || c.is_whitespace() {
                break;
            }
            out.push(c);
        }
        out
    }

    #[test]
    fn the_array_covers_every_shard_once() {
        for k in [1, 4, 37] {
            let s = scripts(&sc(1000), Path::new("/data/study"), &opts(k)).unwrap();
            assert_eq!(
                lines(&s.shard, "#SBATCH --array="),
                [format!("#SBATCH --array=0-{}", k - 1)]
            );
            let run = lines(&s.shard, "exec \"$shearzone\" run ");
            assert_eq!(run.len(), 1, "{}", s.shard);
            assert!(
                run[0].contains(&format!("--shard \"$task/{k}\"")),
                "{}",
                run[0]
            );
            assert!(s.readme.contains(&format!("0..{}", k - 1)));
        }
    }

    #[test]
    fn the_shard_count_follows_the_rule_of_run_shard() {
        // 995 realizations in blocks of 10: 100 blocks, the last one short.
        let sc = sc(995);
        for k in [1, 7, 99, 100, 101, 1000] {
            let ours = scripts(&sc, Path::new("/data/study"), &opts(k)).is_ok();
            let runs = (0..k).all(|i| crate::study::run::shard_range(&sc, i, k).is_ok());
            assert_eq!(ours, runs, "K = {k}");
        }
    }

    #[test]
    fn the_shard_script_runs_the_scenario_with_the_slurm_task_id() {
        let mut o = opts(4);
        o.backend = BackendChoice::Cpu;
        o.checkpoint_every = Some(30.0);
        o.partition = Some("debug".into());
        o.time = Some("02:00:00".into());
        o.cpus_per_task = 8;
        let s = scripts(&sc(1000), Path::new("/data/study"), &o).unwrap();
        let sh = &s.shard;
        assert!(sh.starts_with("#!/bin/bash\n"), "{sh}");
        assert!(sh.contains("\nset -euo pipefail\n"));
        for l in [
            "#SBATCH --job-name=shearzone-homogeneous",
            "#SBATCH --output=\"/data/study/logs/shard-%a.out\"",
            "#SBATCH --cpus-per-task=8",
            "#SBATCH --partition=debug",
            "#SBATCH --time=02:00:00",
            "study=/data/study",
            "shearzone=/opt/shearzone/bin/shearzone",
            "task=\"${SLURM_ARRAY_TASK_ID:?not set: submit this script with sbatch (it is a job array)}\"",
            "out=\"$study/shards/shard-$task\"",
            "threads=\"${SLURM_CPUS_PER_TASK:-0}\"",
            "exec \"$shearzone\" run \"$study/scenario.toml\" --shard \"$task/4\" --threads \"$threads\" --out \"$out\" --backend cpu --checkpoint-every 30",
            "  exec \"$shearzone\" resume \"$out\" --threads \"$threads\" --backend cpu --checkpoint-every 30",
        ] {
            assert!(sh.lines().any(|x| x == l), "missing {l:?} in\n{sh}");
        }
        // Every #SBATCH line comes before the first command (sbatch stops
        // reading directives there).
        let first_cmd = sh.lines().position(|l| l == "set -euo pipefail").unwrap();
        assert!(
            sh.lines()
                .enumerate()
                .all(|(i, l)| !l.starts_with("#SBATCH") || i < first_cmd)
        );
        assert!(!sh.contains("gres") && !sh.contains("nvidia-smi"));
        assert!(lines(&s.merge, "#SBATCH --time=02:00:00").len() == 1);
        assert!(lines(&s.merge, "#SBATCH --cpus-per-task=1").len() == 1);
        assert_eq!(s.scenario, sc(1000).to_toml());
    }

    #[test]
    fn submit_queues_the_merge_after_the_array() {
        let s = scripts(&sc(1000), Path::new("/data/study"), &opts(4)).unwrap();
        let sub = &s.submit;
        assert!(sub.contains("array=$(sbatch --parsable \"$@\" \"$study/shard.sbatch\")\n"));
        assert!(sub.contains(
            "merge=$(sbatch --parsable \"$@\" --dependency=afterok:\"$array\" \
             --kill-on-invalid-dep=yes \"$study/merge.sbatch\")\n"
        ));
        // `--parsable` prints `jobid[;cluster]`.
        assert!(sub.contains("array=\"${array%%;*}\""));
        assert_eq!(lines(sub, "echo ").len(), 2);
        assert!(s.merge.contains(
            "exec \"$shearzone\" merge \"$study\"/shards/shard-* --out \"$study/result\" --force\n"
        ));
        assert_eq!(
            lines(&s.merge, "#SBATCH --output="),
            ["#SBATCH --output=\"/data/study/logs/merge.out\""]
        );
    }

    #[test]
    fn paths_with_spaces_quotes_and_percent_signs_survive_shell_and_sbatch() {
        let study = Path::new("/data/my study/it's 100% #1");
        let mut o = opts(2);
        o.binary = PathBuf::from("/opt/my tools/shearzone");
        let s = scripts(&sc(100), study, &o).unwrap();
        let out = lines(&s.shard, "#SBATCH --output=")[0];
        let arg = out.strip_prefix("#SBATCH --output=").unwrap();
        assert_eq!(
            sbatch_unquote(arg),
            "/data/my study/it's 100%% #1/logs/shard-%a.out"
        );
        // The shell reads back exactly the paths, and the glob of the merge
        // stays outside the quotes.
        for (script, var, want) in [
            (&s.shard, "study", study.to_str().unwrap()),
            (&s.shard, "shearzone", "/opt/my tools/shearzone"),
            (&s.merge, "study", study.to_str().unwrap()),
            (&s.submit, "study", study.to_str().unwrap()),
        ] {
            let assign = lines(script, &format!("{var}="))[0];
            let got = Command::new("bash")
                .arg("-c")
                .arg(format!("{assign}; printf %s \"${var}\""))
                .output()
                .unwrap();
            assert_eq!(String::from_utf8_lossy(&got.stdout), want, "{assign}");
        }
        for text in [&s.shard, &s.merge, &s.submit] {
            let check = Command::new("bash")
                .arg("-n")
                .arg("-c")
                .arg(text)
                .output()
                .unwrap();
            assert!(
                check.status.success(),
                "{}\n{text}",
                String::from_utf8_lossy(&check.stderr)
            );
        }
        for bad in ["/data/a\nb", "/data/a\\b", "/data/\u{7}"] {
            let e = scripts(&sc(100), Path::new(bad), &o).unwrap_err();
            assert!(e.is_input_error() && e.to_string().contains("STUDY"), "{e}");
        }
        let e = scripts(&sc(100), Path::new("relative/study"), &o).unwrap_err();
        assert!(e.to_string().contains("absolute"), "{e}");
    }

    #[test]
    fn a_gpu_task_names_its_gpu_by_pci_bus_id() {
        let mut o = opts(4);
        o.gpus_per_task = 1;
        o.device_weights = true;
        let s = scripts(&sc(1000), Path::new("/data/study"), &o).unwrap();
        let sh = &s.shard;
        assert_eq!(lines(sh, "#SBATCH --gres="), ["#SBATCH --gres=gpu:1"]);
        assert!(sh.contains(
            "if ! command -v nvidia-smi >/dev/null 2>&1; then
  echo \"shard $task: nvidia-smi not found: it is needed to match Slurm's GPU $gpu to a Vulkan adapter by PCI bus id\" >&2
  exit 1
fi
bus_id=$(nvidia-smi --query-gpu=pci.bus_id --format=csv,noheader -i \"$gpu\" | head -n 1)"
        ));
        assert!(
            sh.contains("gpu=\"${CUDA_VISIBLE_DEVICES:-${SLURM_STEP_GPUS:-${SLURM_JOB_GPUS:-}}}\"")
        );
        // `auto` becomes `gpu`: a task given a GPU must not quietly run on the CPU.
        let run = lines(sh, "exec \"$shearzone\" run ")[0];
        assert!(
            run.ends_with("--backend gpu --device-weights --adapter \"pci:$bus_id\""),
            "{run}"
        );
        assert!(!s.merge.contains("gres"));
        assert!(s.readme.contains("PCI bus id"));
        // The script's GPU lookup, with a fake nvidia-smi that prints what
        // the real one does.
        let dir = tempfile::tempdir().unwrap();
        let smi = dir.path().join("nvidia-smi");
        fs::write(
            &smi,
            "#!/bin/sh\n[ \"$4\" = 2 ] && echo '00000000:3B:00.0' || exit 6\n",
        )
        .unwrap();
        set_mode(&smi, 0o755).unwrap();
        let start = sh.find("gpu=\"${CUDA").unwrap();
        let end = sh.find("echo \"shard $task: GPU").unwrap();
        let lookup = &sh[start..end];
        let run = |env: &[(&str, &str)]| {
            let mut c = Command::new("bash");
            c.arg("-c")
                .arg(format!(
                    "set -euo pipefail; task=0; {lookup} printf %s \"$bus_id\""
                ))
                .env("PATH", format!("{}:/usr/bin:/bin", dir.path().display()))
                .env_remove("CUDA_VISIBLE_DEVICES")
                .env_remove("SLURM_STEP_GPUS")
                .env_remove("SLURM_JOB_GPUS");
            for (k, v) in env {
                c.env(k, v);
            }
            c.output().unwrap()
        };
        let o = run(&[("CUDA_VISIBLE_DEVICES", "2,3")]);
        assert_eq!(String::from_utf8_lossy(&o.stdout), "00000000:3B:00.0");
        let o = run(&[("SLURM_JOB_GPUS", "2")]);
        assert_eq!(String::from_utf8_lossy(&o.stdout), "00000000:3B:00.0");
        let o = run(&[]);
        assert!(!o.status.success());
        assert!(String::from_utf8_lossy(&o.stderr).contains("Slurm assigned no GPU"));
        let o = run(&[("CUDA_VISIBLE_DEVICES", "0")]);
        assert!(!o.status.success(), "nvidia-smi failed, the task must fail");
    }

    #[test]
    fn options_a_task_could_not_run_with_are_refused() {
        let bad = |change: &dyn Fn(&mut SlurmOptions), needle: &str| {
            let mut o = opts(4);
            change(&mut o);
            let e = scripts(&sc(1000), Path::new("/data/study"), &o).unwrap_err();
            assert!(e.is_input_error(), "{e}");
            assert!(e.to_string().contains(needle), "{needle}: {e}");
        };
        bad(&|o| o.shards = 0, "--shards");
        bad(&|o| o.shards = 101, "--shards");
        bad(&|o| o.cpus_per_task = 0, "--cpus-per-task");
        bad(&|o| o.gpus_per_task = 2, "--gpus-per-task");
        bad(
            &|o| {
                o.gpus_per_task = 1;
                o.backend = BackendChoice::Cpu;
            },
            "--backend cpu",
        );
        bad(
            &|o| {
                o.gpus_per_task = 1;
                o.adapter = Some("H100".into());
            },
            "--adapter",
        );
        bad(
            &|o| {
                o.backend = BackendChoice::Cpu;
                o.device_weights = true;
            },
            "GPU backend only",
        );
        #[cfg(feature = "gpu")]
        bad(&|o| o.adapter = Some("pci:GPU-12".into()), "pci:BUSID");
        bad(&|o| o.partition = Some("a b".into()), "--partition");
        bad(
            &|o| o.partition = Some("x\n#SBATCH --foo".into()),
            "--partition",
        );
        for t in ["1:00", "01:60:00", "1-24:00:00", "abc", "01:00:00 ", ""] {
            bad(&|o| o.time = Some(t.into()), "--time");
        }
        bad(&|o| o.checkpoint_every = Some(-1.0), "--checkpoint-every");
        bad(
            &|o| o.binary = PathBuf::from("target/release/shearzone"),
            "absolute",
        );
        for t in ["00:30:00", "100:00:00", "2-12:00:00", "0-00:00:59"] {
            assert!(valid_time(t), "{t}");
        }
        let mut o = opts(4);
        o.adapter = Some("NVIDIA A100".into());
        let s = scripts(&sc(1000), Path::new("/data/study"), &o).unwrap();
        assert!(
            s.shard
                .contains(" --backend auto --adapter 'NVIDIA A100'\n")
        );
    }

    #[test]
    fn sh_quote_keeps_plain_words_and_quotes_the_rest() {
        assert_eq!(sh_quote("/a/b-c_d.e"), "/a/b-c_d.e");
        assert_eq!(sh_quote("a b"), "'a b'");
        assert_eq!(sh_quote("it's"), r"'it'\''s'");
        assert_eq!(sh_quote("$HOME"), "'$HOME'");
        assert_eq!(sh_quote(""), "''");
    }
}
