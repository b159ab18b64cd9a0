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
        /// Backend.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// GPU adapter whose name contains this text (e.g. llvmpipe).
        #[arg(long)]
        adapter: Option<String>,
        /// Host threads (default: all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Output directory (default: results/<scenario name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace a non-empty output directory.
        #[arg(long)]
        force: bool,
        /// No progress bar, no notices.
        #[arg(long)]
        quiet: bool,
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
        #[arg(long, requires = "size")]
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
        /// Realizations to time.
        #[arg(long, default_value_t = 2000)]
        realizations: u64,
        /// One JSON object per line instead of a table.
        #[arg(long)]
        json: bool,
    },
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
