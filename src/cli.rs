//! Command line: clap definitions only. Flags are turned into library calls
//! by `main.rs`; nothing here touches the stages.

use std::path::PathBuf;

use clap::{Parser, Subcommand};

use crate::app::BackendChoice;

/// Ensembles of optimal slip lines (shear zones) in layered granular media.
#[derive(Debug, Parser)]
#[command(name = "shearzone", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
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
    Run {
        /// Scenario selection.
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Number of realizations (overrides ensemble.realizations).
        #[arg(long)]
        realizations: Option<u64>,
        /// Master seed (overrides ensemble.seed).
        #[arg(long)]
        seed: Option<u64>,
        /// Output directory (default: `results/<scenario name>`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace a non-empty output directory.
        #[arg(long)]
        force: bool,
        /// Backend, adapter, threads, quiet.
        #[command(flatten)]
        engine: EngineArgs,
    },
    /// The noise-free (continuum) zone of a scenario: exit, angles, path.
    Continuum {
        /// Scenario selection.
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Print JSON instead of a summary.
        #[arg(long)]
        json: bool,
    },
    /// Run one scenario per parameter value and measure the Snell ratio.
    Sweep {
        /// Scenario selection.
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Dotted scenario key to vary (default: the interface inclination).
        #[arg(long, default_value = "layout.regions.0.phi_deg")]
        param: String,
        /// Values: A:B:STEP (inclusive) or a comma-separated list.
        #[arg(long)]
        values: String,
        /// Pressure laws to run.
        #[arg(long, value_enum, default_value_t = crate::app::sweep::Gravity::Both)]
        gravity: crate::app::sweep::Gravity,
        /// Keep the scenario's interface position and width for every φ
        /// (default: place the crossing well inside the cell).
        #[arg(long)]
        fixed_geometry: bool,
        /// Realizations per point (overrides ensemble.realizations).
        #[arg(long)]
        realizations: Option<u64>,
        /// Output directory (default: `results/sweep-<scenario name>`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace a non-empty output directory.
        #[arg(long)]
        force: bool,
        /// Backend, adapter, threads, quiet.
        #[command(flatten)]
        engine: EngineArgs,
    },
    /// Find the fluctuation amplitude Δ that gives a top-surface width.
    Calibrate {
        /// Scenario selection.
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// The requested top width: std of the exit position (cm).
        #[arg(long)]
        target_top_width: f64,
        /// Bisection steps after the two ends.
        #[arg(long, default_value_t = 6)]
        iterations: u32,
        /// Realizations per evaluation (overrides ensemble.realizations).
        #[arg(long)]
        realizations: Option<u64>,
        /// Backend, adapter, threads, quiet.
        #[command(flatten)]
        engine: EngineArgs,
    },
    /// Reproduce a figure of the paper.
    Figure {
        /// Which figure.
        #[arg(value_enum)]
        name: FigureName,
        /// Output directory (default: `results/<figure>`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Realizations per panel (default: the presets' 10 000).
        #[arg(long)]
        realizations: Option<u64>,
        /// Replace a non-empty output directory.
        #[arg(long)]
        force: bool,
        /// Backend, adapter, threads, quiet.
        #[command(flatten)]
        engine: EngineArgs,
    },
    /// List the GPU adapters wgpu can see, with their key limits.
    Devices {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// List the built-in scenarios, or print one as TOML.
    Presets {
        /// `show NAME` prints the preset.
        #[command(subcommand)]
        action: Option<PresetAction>,
    },
    /// Measure throughput (realizations per second).
    Bench {
        /// Scenario selection (default: square8 128x128 and the refraction preset).
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Benchmark a plain lattice instead of a scenario: its kind.
        #[arg(long, requires = "size", conflicts_with_all = ["scenario", "preset", "set"])]
        lattice: Option<String>,
        /// Lattice size in nodes, WxH (e.g. 128x128).
        #[arg(long, requires = "lattice")]
        size: Option<String>,
        /// Backend(s).
        #[arg(long, value_enum, default_value_t = BenchBackend::Cpu)]
        backend: BenchBackend,
        /// GPU adapter whose name contains this text.
        #[arg(long)]
        adapter: Option<String>,
        /// Host threads; a comma-separated list runs each (e.g. 1,2).
        #[arg(long, value_delimiter = ',', default_value = "0")]
        threads: Vec<usize>,
        /// GPU: generate the bond weights in the kernel instead of uploading.
        #[arg(long)]
        device_weights: bool,
        /// Realizations to time.
        #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(1..))]
        realizations: u64,
        /// One JSON object per line instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Backend selection shared by the science commands.
#[derive(Debug, clap::Args)]
pub struct EngineArgs {
    /// Backend.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// GPU adapter whose name contains this text (e.g. llvmpipe).
    #[arg(long)]
    pub adapter: Option<String>,
    /// Host threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// GPU: generate the bond weights in the kernel (same Philox, same bits)
    /// instead of uploading them from the host.
    #[arg(long)]
    pub device_weights: bool,
    /// No progress bar, no notices.
    #[arg(long)]
    pub quiet: bool,
}

impl EngineArgs {
    /// The backend these flags ask for.
    pub fn spec(&self) -> crate::app::EngineSpec {
        crate::app::EngineSpec {
            choice: self.backend,
            threads: self.threads,
            adapter: self.adapter.clone(),
            device_weights: self.device_weights,
            quiet: self.quiet,
        }
    }
}

/// Figures that `shearzone figure` can make.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FigureName {
    /// The paper's Fig. 5: strain maps of the refraction and deflection
    /// presets with the noise-free paths, and their top profiles.
    Fig5,
}

/// Backends for `bench`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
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
