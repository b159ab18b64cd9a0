//! Device check: what a GPU machine can do with the GPU backend, as JSON lines.
//!
//! Input: command-line options (below). Output on stdout, one JSON object per
//! line:
//! - `{"kind":"adapters", ...}`: every adapter wgpu sees, with key limits;
//! - `{"kind":"adapter", ...}`: the one chosen;
//! - `{"kind":"parity", ...}`: GPU against CPU on the paper-scale isotropic
//!   lattice (identical counts, exits and flags required; exit code 1 if not);
//! - `{"kind":"bench", ...}`: realizations_per_s, us_per_realization and the
//!   time split (generate / upload / solve / wait / readback) per
//!   configuration: the paper-scale lattice and L×L square8 lattices, GPU in
//!   each memory variant that fits (host-generated weights) and with
//!   device-generated weights, plus the CPU path for comparison.
//!
//! Options: `--adapter NAME` (substring; default: best hardware adapter),
//! `--parity N` (realizations, default 256), `--seconds S` (target time per
//! GPU measurement, default 4), `--cpu-seconds S` (default 2), `--sizes
//! 64,128,256`, `--max N` (cap per measurement, default 1000000), `--batch N`,
//! `--delta F` (Δ in mean bond costs), `--no-paper`, `--no-cpu`.
//! Sizes are chosen from a warm-up run, so a slow adapter (lavapipe) finishes
//! quickly with small counts: `--parity 4 --seconds 1 --sizes 16`.

use std::process::ExitCode;
use std::time::Instant;

use serde_json::{Value, json};
use shearzone::backend::gpu::{
    DEFAULT_DELTA_FACTOR, GpuBackend, GpuError, GpuOptions, MemoryVariant, list_adapters,
};
use shearzone::backend::{Backend, CpuBackend, Job};
use shearzone::ensemble::{Accumulator, EnsembleResult};
use shearzone::lattice::Lattice;
use shearzone::medium::Medium;
use shearzone::raster::{Crossings, Grid};
use shearzone::{Error, Result, Scenario};

struct Args {
    adapter: Option<String>,
    parity: u64,
    seconds: f64,
    cpu_seconds: f64,
    sizes: Vec<usize>,
    max: u64,
    batch: Option<u32>,
    delta: Option<f64>,
    paper: bool,
    cpu: bool,
}

fn parse_args() -> std::result::Result<Args, String> {
    let mut a = Args {
        adapter: None,
        parity: 256,
        seconds: 4.0,
        cpu_seconds: 2.0,
        sizes: vec![64, 128, 256],
        max: 1_000_000,
        batch: None,
        delta: None,
        paper: true,
        cpu: true,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        let bad = |v: &str| format!("bad value for {flag}: {v}");
        match flag.as_str() {
            "--adapter" => a.adapter = Some(value()?),
            "--parity" => a.parity = value()?.parse().map_err(|_| bad("parity"))?,
            "--seconds" => a.seconds = value()?.parse().map_err(|_| bad("seconds"))?,
            "--cpu-seconds" => a.cpu_seconds = value()?.parse().map_err(|_| bad("seconds"))?,
            "--max" => a.max = value()?.parse().map_err(|_| bad("max"))?,
            "--batch" => a.batch = Some(value()?.parse().map_err(|_| bad("batch"))?),
            "--delta" => a.delta = Some(value()?.parse().map_err(|_| bad("delta"))?),
            "--sizes" => {
                let v = value()?;
                a.sizes = if v.is_empty() {
                    Vec::new()
                } else {
                    v.split(',')
                        .map(|s| s.trim().parse().map_err(|_| bad(&v)))
                        .collect::<std::result::Result<_, _>>()?
                };
            }
            "--no-paper" => a.paper = false,
            "--no-cpu" => a.cpu = false,
            "-h" | "--help" => {
                return Err("see the module docs of examples/device_check.rs".into());
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    Ok(a)
}

/// A benchmark configuration: a scenario and its lattice 0.
struct Config {
    name: String,
    sc: Scenario,
    lattice: Lattice,
    grid: Grid,
    crossings: Crossings,
    medium: Medium,
}

impl Config {
    fn new(name: &str, overrides: &[String]) -> Result<Self> {
        let sc = Scenario::preset("refraction", overrides)?;
        let lattice = Lattice::build(&sc, 0);
        let grid = Grid::new(&sc);
        let crossings = Crossings::new(&lattice, &grid);
        let medium = Medium::new(&sc);
        Ok(Config {
            name: name.to_string(),
            sc,
            lattice,
            grid,
            crossings,
            medium,
        })
    }

    fn job(&self) -> Job<'_> {
        Job {
            lattice: &self.lattice,
            crossings: &self.crossings,
            medium: &self.medium,
        }
    }

    /// An accumulator for realizations 0..n (10 error-bar batches).
    fn accumulator(&self, n: u64) -> Accumulator {
        let sc = self
            .sc
            .derive(|s| {
                s.ensemble.realizations = n.max(1);
                s.ensemble.batches = 10.min(n.max(1) as u32);
            })
            .expect("a realization count of a valid scenario is valid");
        Accumulator::new(&sc, self.grid)
    }
}

fn emit(v: Value) {
    println!("{v}");
}

fn solve(b: &mut dyn Backend, c: &Config, n: u64) -> Result<(EnsembleResult, f64)> {
    let acc = c.accumulator(n);
    let t0 = Instant::now();
    b.run(c.job(), 0..n, &acc, &|_| {})?;
    Ok((acc.finish(), t0.elapsed().as_secs_f64()))
}

/// CPU: a warm-up, then a measurement sized to take about `seconds`.
fn measure(
    b: &mut dyn Backend,
    c: &Config,
    warm: u64,
    seconds: f64,
    max: u64,
) -> Result<(u64, f64)> {
    let (_, t) = solve(b, c, warm)?;
    let rate = warm as f64 / t.max(1e-6);
    let n = ((rate * seconds) as u64).clamp(warm, max.max(warm));
    let (_, t) = solve(b, c, n)?;
    Ok((n, t))
}

fn same(a: &EnsembleResult, b: &EnsembleResult) -> Option<String> {
    let bits = |r: &EnsembleResult| {
        r.exits
            .as_ref()
            .map(|e| e.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
    };
    if a.right_counts != b.right_counts {
        Some("counts differ".into())
    } else if bits(a) != bits(b) {
        Some("exits differ".into())
    } else if a.flagged != b.flagged {
        Some(format!(
            "flagged differ: cpu {:?}, gpu {:?}",
            a.flagged, b.flagged
        ))
    } else {
        None
    }
}

fn gpu_bench(gpu: &mut GpuBackend, c: &Config, args: &Args, variant: &str) -> Result<()> {
    let warm = u64::from(gpu.plan().map_or(64, |p| p.batch)).clamp(2, 4096);
    let (_, t) = solve(gpu, c, warm)?;
    let plan = gpu.plan();
    let batch = u64::from(plan.as_ref().map_or(1, |p| p.batch));
    let rate = warm as f64 / t.max(1e-6);
    // At least two chunks so that the double buffering is exercised.
    let n = ((rate * args.seconds) as u64).clamp(warm.min(2 * batch).max(2), args.max.max(2));
    gpu.reset_timings();
    let (_, t) = solve(gpu, c, n)?;
    let tm = gpu.timings();
    emit(json!({
        "kind": "bench",
        "config": c.name,
        "backend": "gpu",
        "adapter": gpu.adapter().name,
        "memory": variant,
        "in_workgroup": plan.as_ref().map(|p| p.in_workgroup),
        "device_weights": plan.as_ref().map(|p| p.device_weights),
        "batch": batch,
        "delta": plan.as_ref().map(|p| p.delta),
        "nodes": c.lattice.nodes(),
        "bonds": c.lattice.bonds.len(),
        "realizations": n,
        "seconds": t,
        "realizations_per_s": n as f64 / t,
        "us_per_realization": t / n as f64 * 1e6,
        "mean_rounds": tm.rounds as f64 / tm.realizations.max(1) as f64,
        "gpu_memory_bytes": gpu.memory_bytes(),
        "host_threads": gpu.threads(),
        "timings": tm,
    }));
    Ok(())
}

fn cpu_bench(cpu: &mut CpuBackend, c: &Config, args: &Args) -> Result<()> {
    let (n, t) = measure(cpu, c, 64, args.cpu_seconds, args.max)?;
    emit(json!({
        "kind": "bench",
        "config": c.name,
        "backend": "cpu",
        "threads": cpu.threads(),
        "nodes": c.lattice.nodes(),
        "bonds": c.lattice.bonds.len(),
        "realizations": n,
        "seconds": t,
        "realizations_per_s": n as f64 / t,
        "us_per_realization": t / n as f64 * 1e6,
    }));
    Ok(())
}

fn run(args: &Args) -> Result<bool> {
    emit(json!({ "kind": "adapters", "adapters": list_adapters() }));
    let opts = |memory, device_weights| GpuOptions {
        adapter: args.adapter.clone(),
        memory,
        batch: args.batch,
        delta_factor: args.delta.unwrap_or(DEFAULT_DELTA_FACTOR),
        device_weights,
        ..GpuOptions::default()
    };
    let mut gpu = GpuBackend::new(&opts(MemoryVariant::Auto, false))?;
    let mut storage = GpuBackend::new(&opts(MemoryVariant::Storage, false))?;
    // Stretch mode: Philox in the kernel, no weight upload.
    let mut devw = GpuBackend::new(&opts(MemoryVariant::Auto, true))?;
    emit(json!({ "kind": "adapter", "adapter": gpu.adapter() }));
    let mut cpu = CpuBackend::new(0)?;

    let mut ok = true;
    let mut configs = Vec::new();
    if args.paper {
        configs.push(Config::new("paper-isotropic", &[])?);
    }
    for &l in &args.sizes {
        configs.push(Config::new(
            &format!("square8-{l}x{l}"),
            &shearzone::bench::lattice_overrides(
                shearzone::scenario::LatticeKind::Square8,
                l,
                l,
                0.05,
            ),
        )?);
    }

    if args.paper && args.parity > 0 {
        let c = &configs[0];
        let n = args.parity;
        let (want, tc) = solve(&mut cpu, c, n)?;
        for (name, b) in [
            ("auto", &mut gpu),
            ("storage", &mut storage),
            ("auto+device-weights", &mut devw),
        ] {
            let (got, tg) = solve(b, c, n)?;
            let diff = same(&want, &got);
            ok &= diff.is_none();
            emit(json!({
                "kind": "parity",
                "config": c.name,
                "memory": name,
                "in_workgroup": b.plan().map(|p| p.in_workgroup),
                "realizations": n,
                "flagged": got.flagged.len(),
                "identical": diff.is_none(),
                "difference": diff,
                "cpu_s": tc,
                "gpu_s": tg,
            }));
        }
    }

    for c in &configs {
        gpu_bench(&mut gpu, c, args, "auto")?;
        // The storage variant too where auto chose workgroup memory.
        if gpu.plan().is_some_and(|p| p.in_workgroup) {
            gpu_bench(&mut storage, c, args, "storage")?;
        }
        gpu_bench(&mut devw, c, args, "auto+device-weights")?;
        if args.cpu {
            cpu_bench(&mut cpu, c, args)?;
        }
    }
    Ok(ok)
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("device_check: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("device_check: GPU and CPU results differ");
            ExitCode::from(1)
        }
        Err(e) => {
            let code = if matches!(e, Error::Gpu(GpuError::NoAdapter { .. })) {
                3
            } else {
                1
            };
            eprintln!("device_check: {e}");
            ExitCode::from(code)
        }
    }
}
