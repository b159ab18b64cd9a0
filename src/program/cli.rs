//! Command line: clap definitions only. Flags are turned into library calls
//! by `commands.rs`; nothing here touches the stages. The library has no
//! clap types: the value enums here mirror the library's and convert into
//! them.

use std::path::PathBuf;

use crate::figure::FigureFormat;
use crate::study::{BackendChoice, EngineSpec, sweep::Gravity};
use clap::{Parser, Subcommand, ValueEnum};

/// `shearzone --version`: the package version and the git commit it was
/// built from (`unknown` outside a git checkout).
pub const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("SHEARZONE_GIT_COMMIT"),
    ")"
);

/// Ensembles of optimal slip lines (shear zones) in layered granular media.
#[derive(Debug, Parser)]
#[command(name = "shearzone", version = VERSION, about, long_about = None)]
pub struct Cli {
    /// More detail in the text reports (e.g. a run's crossing, Snell ratio
    /// and noise-free exit).
    #[arg(short, long, global = true)]
    pub verbose: bool,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// `--json`: the result as JSON on stdout instead of text.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct JsonArg {
    /// Print the result as JSON on stdout (notices stay on stderr).
    #[arg(long)]
    pub json: bool,
}

/// Scenario selection shared by several commands.
#[derive(Debug, clap::Args)]
pub struct ScenarioArgs {
    /// Scenario file (TOML). Without it and without --preset, the
    /// `refraction` preset is used.
    pub scenario: Option<PathBuf>,
    /// A built-in scenario (see `shearzone presets`).
    #[arg(long, conflicts_with = "scenario")]
    pub preset: Option<String>,
    /// Override a scenario value, e.g. --set noise.delta=0.3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run an ensemble and write a result directory.
    Run(RunArgs),
    /// Continue an interrupted run from its checkpoint and finish it.
    Resume(ResumeArgs),
    /// Merge result folders of parts of one ensemble (shards, extensions)
    /// into the result of the whole, byte-identical to a single run.
    Merge(MergeArgs),
    /// Recompute the analysis, summary, figures and result.nc of a result
    /// folder from its stored integers (e.g. another Snell method), without
    /// solving a realization.
    Analyse(AnalyseArgs),
    /// The noise-free (continuum) zone of a scenario: exit, angles, path.
    Continuum(ContinuumArgs),
    /// Run one scenario per parameter value and measure the Snell ratio.
    Sweep(SweepArgs),
    /// Find the fluctuation amplitude Δ that gives a top-surface width.
    Calibrate(CalibrateArgs),
    /// Reproduce a figure of the paper.
    Figure(FigureArgs),
    /// List the GPU adapters wgpu can see, with their key limits.
    Devices(DevicesArgs),
    /// List the built-in scenarios, or print one as TOML.
    Presets(PresetsArgs),
    /// Measure throughput (realizations per second).
    Bench(BenchArgs),
    /// Write a study folder that runs one ensemble as a Slurm job array of
    /// shards and merges them (submit it with STUDY/submit.sh).
    Slurm(SlurmArgs),
    /// Print a shell completion script (see docs/commands.md for where it goes).
    Completions(CompletionsArgs),
    /// Print the manual page (roff), or write one per command into --out.
    Man(ManArgs),
}

/// Arguments of `shearzone completions`.
#[derive(Debug, clap::Args)]
pub struct CompletionsArgs {
    /// The shell.
    #[arg(value_enum)]
    pub shell: clap_complete::Shell,
}

/// Arguments of `shearzone man`.
#[derive(Debug, clap::Args)]
pub struct ManArgs {
    /// Write shearzone.1 and shearzone-COMMAND.1 for every command into DIR
    /// instead of printing shearzone.1.
    #[arg(short, long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Arguments of `shearzone run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Scenario selection.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Number of realizations (overrides ensemble.realizations).
    #[arg(short = 'n', long)]
    pub realizations: Option<u64>,
    /// Master seed (overrides ensemble.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory (default: results/NAME, NAME = the scenario name).
    #[arg(short, long)]
    pub out: Option<PathBuf>,
    /// Replace an existing shearzone output folder (never any other folder),
    /// discarding the checkpoint of an interrupted run into it.
    #[arg(long)]
    pub force: bool,
    /// Figure file format: png (300 dpi), svg or pdf.
    #[arg(long, value_name = "FORMAT", default_value = "png", value_parser = figure_format())]
    pub figure_format: FigureFormat,
    /// Checkpoint interval.
    #[command(flatten)]
    pub checkpoint: CheckpointArgs,
    /// Compute only shard I of K (0-based, e.g. $SLURM_ARRAY_TASK_ID/K):
    /// contiguous whole blocks of realizations; `merge` joins the shards.
    #[arg(long, value_name = "I/K", conflicts_with = "range")]
    pub shard: Option<String>,
    /// Compute only realizations A..B (e.g. the missing part of a result to
    /// extend with `merge`).
    #[arg(long, value_name = "A:B")]
    pub range: Option<String>,
    /// JSON output: the run's summary.json (with `out`) on stdout.
    #[command(flatten)]
    pub json: JsonArg,
    /// Backend, adapter, threads, quiet.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// Arguments of `shearzone slurm`.
#[derive(Debug, clap::Args)]
pub struct SlurmArgs {
    /// Scenario selection.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Number of realizations (overrides ensemble.realizations).
    #[arg(short = 'n', long)]
    pub realizations: Option<u64>,
    /// Master seed (overrides ensemble.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Tasks of the job array: the ensemble is cut into this many shards.
    #[arg(long, value_name = "K")]
    pub shards: u64,
    /// The study folder to write (scripts, scenario; later logs, shards and
    /// the merged result).
    #[arg(short, long, value_name = "STUDY")]
    pub out: PathBuf,
    /// Slurm partition of every job.
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit of each task, HH:MM:SS or D-HH:MM:SS.
    #[arg(long, value_name = "HH:MM:SS")]
    pub time: Option<String>,
    /// CPUs of each task; the task runs that many host threads.
    #[arg(long, default_value_t = 1, value_name = "C")]
    pub cpus_per_task: u32,
    /// GPUs of each task (0 or 1); each task then runs on the GPU Slurm
    /// assigned it, found by PCI bus id.
    #[arg(long, default_value_t = 0, value_name = "G")]
    pub gpus_per_task: u32,
    /// Replace an existing shearzone output folder at STUDY (never any
    /// other folder).
    #[arg(long)]
    pub force: bool,
    /// Each task saves its state every SECONDS (default: as `run`).
    #[arg(long, value_name = "SECONDS")]
    pub checkpoint_every: Option<f64>,
    /// Backend of each task (with --gpus-per-task, auto means gpu).
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// GPU adapter filter of each task, as for `run` (not with
    /// --gpus-per-task).
    #[arg(long)]
    pub adapter: Option<String>,
    /// GPU: generate the bond weights in the kernel.
    #[arg(long)]
    pub device_weights: bool,
    /// JSON output: the study folder, its scripts and what they run.
    #[command(flatten)]
    pub json: JsonArg,
}

/// Arguments of `shearzone merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Result folders of parts of one ensemble (shards, a result and its
    /// extension, partial results).
    #[arg(required = true, num_args = 1..)]
    pub dirs: Vec<PathBuf>,
    /// The merged result folder.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Replace an existing shearzone output folder.
    #[arg(long)]
    pub force: bool,
    /// No notices.
    #[arg(short, long)]
    pub quiet: bool,
    /// JSON output.
    #[command(flatten)]
    pub json: JsonArg,
}

/// Arguments of `shearzone analyse`.
#[derive(Debug, clap::Args)]
pub struct AnalyseArgs {
    /// The result folder; rewritten in place (atomically) unless --out.
    pub dir: PathBuf,
    /// Change an analysis key: snell.method, snell.margin_cm or name
    /// (repeatable); keys that change the integers are refused.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Write the new result here instead of rewriting DIR.
    #[arg(short, long, value_name = "NEW")]
    pub out: Option<PathBuf>,
    /// Let --out replace an existing shearzone output folder.
    #[arg(long, requires = "out")]
    pub force: bool,
    /// `--json`.
    #[command(flatten)]
    pub json: JsonArg,
    /// No notices.
    #[arg(short, long)]
    pub quiet: bool,
}

/// `--checkpoint-every`, shared by `run` and `resume`.
#[derive(Debug, clap::Args)]
pub struct CheckpointArgs {
    /// Save the in-progress state every SECONDS (0: only when interrupted),
    /// so that `shearzone resume` can continue after a crash.
    #[arg(long, value_name = "SECONDS", default_value_t = crate::study::run::DEFAULT_CHECKPOINT_SECONDS as f64)]
    pub checkpoint_every: f64,
}

/// Arguments of `shearzone resume`. A run resumes with the settings it was
/// started with (kept in its checkpoint): each flag given here replaces
/// one; `--backend`, `--adapter` and `--device` replace all three.
#[derive(Debug, clap::Args)]
pub struct ResumeArgs {
    /// The output folder of the interrupted run (its checkpoint is beside it).
    pub out: PathBuf,
    /// Figure file format: png (300 dpi), svg or pdf (default: the format
    /// the run or sweep was started with).
    #[arg(long, value_name = "FORMAT", value_parser = figure_format())]
    pub figure_format: Option<FigureFormat>,
    /// Save the in-progress state every SECONDS, 0: only when interrupted
    /// (default: the interrupted run's interval).
    #[arg(long, value_name = "SECONDS")]
    pub checkpoint_every: Option<f64>,
    /// JSON output: the result's summary.json or sweep.json (with `out`).
    #[command(flatten)]
    pub json: JsonArg,
    /// Backend (default: the interrupted run's; a sweep: auto).
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// GPU adapter filter, as for `run` (default: the interrupted run's).
    #[arg(long, conflicts_with = "device")]
    pub adapter: Option<String>,
    /// Several devices side by side, as for `run` (default: the interrupted
    /// run's list; one this machine does not have falls back to auto).
    #[arg(long, value_name = "LIST")]
    pub device: Option<String>,
    /// Threads that compute (default: the interrupted run's; 0: all).
    #[arg(short = 'j', long)]
    pub threads: Option<usize>,
    /// GPU: generate the bond weights in the kernel (kept when the
    /// interrupted run did).
    #[arg(long)]
    pub device_weights: bool,
    /// No progress bar, no notices.
    #[arg(short, long)]
    pub quiet: bool,
}

impl ResumeArgs {
    /// The flags given, `None` where the interrupted run's setting is kept.
    pub fn choices(&self) -> crate::Result<crate::study::ResumeChoices> {
        Ok(crate::study::ResumeChoices {
            backend: self.backend.map(Into::into),
            adapter: self.adapter.clone(),
            devices: self.device.clone(),
            threads: self.threads,
            device_weights: self.device_weights,
            figure_format: self.figure_format,
            checkpoint_every: self.checkpoint_every.map(every).transpose()?,
        })
    }

    /// The engine flags as `run` reads them, defaults where not given (a
    /// sweep's resume).
    pub fn engine(&self) -> EngineArgs {
        EngineArgs {
            backend: self.backend.unwrap_or(BackendArg::Auto),
            adapter: self.adapter.clone(),
            device: self.device.clone(),
            threads: self.threads.unwrap_or(0),
            device_weights: self.device_weights,
            quiet: self.quiet,
        }
    }
}

/// Arguments of `shearzone continuum`.
#[derive(Debug, clap::Args)]
pub struct ContinuumArgs {
    /// Scenario selection.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// JSON output.
    #[command(flatten)]
    pub json: JsonArg,
}

/// Arguments of `shearzone sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Scenario selection.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Dotted scenario key to vary (default: the interface inclination).
    #[arg(long, default_value = "layout.regions.0.phi_deg")]
    pub param: String,
    /// Values: A:B:STEP (inclusive) or a comma-separated list.
    #[arg(long)]
    pub values: String,
    /// Pressure laws to run.
    #[arg(long, value_enum, default_value_t = GravityArg::Both)]
    pub gravity: GravityArg,
    /// Keep the scenario's interface position and width for every φ
    /// (default: place the crossing well inside the cell).
    #[arg(long)]
    pub fixed_geometry: bool,
    /// Realizations per point (overrides ensemble.realizations).
    #[arg(short = 'n', long)]
    pub realizations: Option<u64>,
    /// Compute only shard I of K of the sweep's points (0-based); `merge`
    /// joins the shards.
    #[arg(long, value_name = "I/K")]
    pub shard: Option<String>,
    /// Output directory (default: results/sweep-NAME, NAME = the scenario name).
    #[arg(short, long)]
    pub out: Option<PathBuf>,
    /// Replace a non-empty output directory.
    #[arg(long)]
    pub force: bool,
    /// Figure file format: png (300 dpi), svg or pdf.
    #[arg(long, value_name = "FORMAT", default_value = "png", value_parser = figure_format())]
    pub figure_format: FigureFormat,
    /// Keep each point's full result folder (maps, summary.json, …) under
    /// OUT/points/<i>-<value>/.
    #[arg(long)]
    pub keep_points: bool,
    /// JSON output: sweep.json (with `out`) on stdout.
    #[command(flatten)]
    pub json: JsonArg,
    /// Backend, adapter, threads, quiet.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// Arguments of `shearzone calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Scenario selection.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// The requested top width: std of the exit position (cm).
    #[arg(long)]
    pub target_top_width: f64,
    /// Bracketing steps after the two ends.
    #[arg(long, default_value_t = 6)]
    pub iterations: u32,
    /// Δ values evaluated together per step (1 to 16): 1 takes a secant
    /// step, K > 1 splits the bracket into K+1 equal parts with K ensembles
    /// run as one stream of work (fills a GPU's dispatches).
    #[arg(long, default_value_t = 1, value_name = "K")]
    pub per_step: u32,
    /// JSON output: Δ, its uncertainty and every evaluation.
    #[command(flatten)]
    pub json: JsonArg,
    /// Realizations per evaluation (overrides ensemble.realizations).
    #[arg(short = 'n', long)]
    pub realizations: Option<u64>,
    /// Backend, adapter, threads, quiet.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// Arguments of `shearzone figure`.
#[derive(Debug, clap::Args)]
pub struct FigureArgs {
    /// Which figure.
    #[arg(value_enum)]
    pub name: FigureName,
    /// Output directory (default: results/FIGURE, e.g. results/fig5).
    #[arg(short, long)]
    pub out: Option<PathBuf>,
    /// Realizations per panel (default: the presets' 10 000).
    #[arg(short = 'n', long)]
    pub realizations: Option<u64>,
    /// Replace a non-empty output directory.
    #[arg(long)]
    pub force: bool,
    /// Figure file format: png (300 dpi), svg or pdf.
    #[arg(long, value_name = "FORMAT", default_value = "png", value_parser = figure_format())]
    pub figure_format: FigureFormat,
    /// JSON output: the panels' numbers (as fig5.json) with `out`.
    #[command(flatten)]
    pub json: JsonArg,
    /// Backend, adapter, threads, quiet.
    #[command(flatten)]
    pub engine: EngineArgs,
}

/// Arguments of `shearzone devices`.
#[derive(Debug, clap::Args)]
pub struct DevicesArgs {
    /// JSON output: the adapters as an array.
    #[command(flatten)]
    pub json: JsonArg,
}

/// Arguments of `shearzone presets`.
#[derive(Debug, clap::Args)]
pub struct PresetsArgs {
    /// `show NAME` prints the preset.
    #[command(subcommand)]
    pub action: Option<PresetAction>,
    /// Print JSON on stdout: the list as an array of `{name, description}`;
    /// with `show`, `{name, description, toml}`.
    #[arg(long, global = true)]
    pub json: bool,
}

/// Arguments of `shearzone bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Scenario selection (default: square8 128x128 and the refraction preset).
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Benchmark a plain lattice instead of a scenario: its kind.
    #[arg(long, requires = "size", conflicts_with_all = ["scenario", "preset", "set"])]
    pub lattice: Option<String>,
    /// Lattice size in nodes, WxH (e.g. 128x128).
    #[arg(long, requires = "lattice")]
    pub size: Option<String>,
    /// Backend(s).
    #[arg(long, value_enum, default_value_t = BenchBackend::Cpu)]
    pub backend: BenchBackend,
    /// GPU adapter whose name contains this text, or pci:BUSID.
    #[arg(long)]
    pub adapter: Option<String>,
    /// Host threads; a comma-separated list runs each (e.g. 1,2).
    #[arg(short = 'j', long, value_delimiter = ',', default_value = "0")]
    pub threads: Vec<usize>,
    /// GPU: generate the bond weights in the kernel instead of uploading.
    #[arg(long)]
    pub device_weights: bool,
    /// Realizations to time.
    #[arg(short = 'n', long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
    pub realizations: u64,
    /// JSON output: one JSON object per measured configuration and line
    /// (JSON Lines), printed as each finishes.
    #[command(flatten)]
    pub json: JsonArg,
    /// Model instead of measure: the CPU twin of the kernel counts its work
    /// per realization (mean over the first min(N, 8) realizations) and
    /// estimates the throughput on each --device (docs/gpu.md §10).
    #[arg(long, conflicts_with_all = ["backend", "threads", "adapter", "device_weights"])]
    pub model: bool,
    /// With --model: devices of the model's table, comma-separated
    /// (h100, h200, rtx4090, m2max, lavapipe).
    #[arg(
        long = "device",
        value_delimiter = ',',
        default_value = "h100",
        requires = "model"
    )]
    pub devices: Vec<String>,
    /// With --model: also the alternatives (weights in CSR order, arcs
    /// dealt over lanes, other Δ factors and workgroup sizes).
    #[arg(long, requires = "model")]
    pub alternatives: bool,
    /// With --model: the host threads of the modelled workstation, which
    /// build lattice draws and generate host weights at this machine's
    /// measured per-thread rates (default: each device's own, 16 for the
    /// NVIDIA cards).
    #[arg(long, requires = "model", value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub host_threads: Option<u32>,
}

/// Backend selection shared by the science commands.
#[derive(Debug, clap::Args)]
pub struct EngineArgs {
    /// Backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// GPU adapter whose name contains this text (e.g. llvmpipe), `#N` for
    /// adapter N of `shearzone devices`, or pci:BUSID for the one at that PCI
    /// bus address (e.g. pci:0000:3b:00.0, as `shearzone devices` or
    /// `nvidia-smi --query-gpu=pci.bus_id` print it).
    #[arg(long, conflicts_with = "device")]
    pub adapter: Option<String>,
    /// Several devices side by side, work dealt dynamically: adapter numbers
    /// from `shearzone devices`, `all` (every hardware GPU), `cpu` (the CPU
    /// backend as one more worker), e.g. --device 0,1,cpu.
    #[arg(long, value_name = "LIST")]
    pub device: Option<String>,
    /// Threads that compute, solver and lattice builders together
    /// (default: SLURM_CPUS_PER_TASK, at most the CPUs this process may
    /// use; else those CPUs).
    #[arg(short = 'j', long, default_value_t = 0)]
    pub threads: usize,
    /// GPU: generate the bond weights in the kernel (same Philox, same bits)
    /// instead of uploading them from the host.
    #[arg(long)]
    pub device_weights: bool,
    /// No progress bar, no notices.
    #[arg(short, long)]
    pub quiet: bool,
}

impl EngineArgs {
    /// The backend these flags ask for.
    pub fn spec(&self) -> crate::Result<EngineSpec> {
        Ok(EngineSpec {
            choice: self.backend.into(),
            threads: self.threads,
            adapter: self.adapter.clone(),
            device_weights: self.device_weights,
            devices: self
                .device
                .as_deref()
                .map(crate::study::parse_devices)
                .transpose()?,
        })
    }
}

/// `--backend` of the science commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// A hardware GPU when there is one, else the CPU.
    Auto,
    /// CPU Dijkstra on all (or `--threads`) cores.
    Cpu,
    /// The GPU (fails when none can be opened).
    Gpu,
}

impl From<BackendArg> for BackendChoice {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Auto => BackendChoice::Auto,
            BackendArg::Cpu => BackendChoice::Cpu,
            BackendArg::Gpu => BackendChoice::Gpu,
        }
    }
}

/// `sweep --gravity`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum GravityArg {
    /// Hydrostatic pressure only.
    On,
    /// Uniform pressure only.
    Off,
    /// Both, one after the other.
    Both,
}

impl From<GravityArg> for Gravity {
    fn from(g: GravityArg) -> Self {
        match g {
            GravityArg::On => Gravity::On,
            GravityArg::Off => Gravity::Off,
            GravityArg::Both => Gravity::Both,
        }
    }
}

/// Figures that `shearzone figure` can make.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FigureName {
    /// The paper's Fig. 5: strain maps of the refraction and deflection
    /// presets with the noise-free paths, and their top profiles.
    Fig5,
}

/// Backends for `bench`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BenchBackend {
    /// CPU Dijkstra.
    Cpu,
    /// The GPU.
    Gpu,
    /// Both.
    All,
}

/// `presets` actions.
#[derive(Debug, Subcommand)]
pub enum PresetAction {
    /// Print a preset as TOML.
    Show {
        /// Preset name.
        name: String,
    },
}

/// Parses `--figure-format`, listing the values in `--help`.
fn figure_format() -> impl clap::builder::TypedValueParser<Value = FigureFormat> {
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(["png", "svg", "pdf"])
        .try_map(|s: String| FigureFormat::parse(&s))
}

/// `--checkpoint-every SECONDS`; 0 saves only when interrupted.
pub fn every(seconds: f64) -> crate::Result<Option<std::time::Duration>> {
    if !(seconds.is_finite() && (0.0..=1e7).contains(&seconds)) {
        return Err(crate::Error::scenario(
            "--checkpoint-every",
            seconds,
            "seconds between checkpoints, 0 (only when interrupted) to 1e7",
        ));
    }
    Ok((seconds > 0.0).then(|| std::time::Duration::from_secs_f64(seconds)))
}
