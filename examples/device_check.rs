//! Device check: what a GPU machine can do with the GPU backend, as JSON lines.
//!
//! Input: command-line options (below). Output on stdout, one JSON object per
//! line:
//! - `{"kind":"adapters", ...}`: every adapter wgpu sees, with key limits;
//! - `{"kind":"adapter", ...}`: the one chosen, with its plan rule
//!   (`rule`: the defaults the grid varies around, docs/gpu.md §11);
//! - `{"kind":"parity", ...}`: GPU against CPU in every mode — host and
//!   device weights × workgroup and storage memory (and workgroup size 64,
//!   and arcs dealt over lanes with device weights in both memories)
//!   on the paper-scale isotropic lattice, then the same six modes on a
//!   work list of isotropic draws redrawn every 7 realizations (`--mixed N`
//!   realizations in 3 batches, chunks of `--mixed-batch` that mix draws
//!   and batches, and once the automatic chunk size): identical counts,
//!   exits, exit statistics and flags required, exit code 1 if not;
//! - `{"kind":"bench", ...}`: realizations_per_s, us_per_realization and the
//!   time split (generate / upload / solve / wait / readback) per
//!   configuration of the grid — graph (the paper-scale lattice, L×L square8
//!   lattices) × workgroup size × Δ factor × memory variant × host/device
//!   weights × lane work (arcs by node, or dealt over lanes; the latter with
//!   device weights only unless `--arc-host`: with host weights the host's
//!   generation is the bound) — each with its index, and the device model's estimate for the
//!   same configuration (`model`, from the CPU twin's counters; null when the
//!   adapter is not in the model's table), plus the CPU path per graph;
//! - `{"kind":"host", ...}`: the host-weights ceiling of this machine for
//!   the first graph: weights per second generated and copied by one thread
//!   (the model's per-thread rate) and by all cores at once, and the
//!   realizations per second the latter allows (host weights cannot go
//!   faster, whatever the GPU); for an isotropic lattice also the draws
//!   built per second (points, triangulation, crossing table) on one thread
//!   and on all cores, and the realizations per second that allows at the
//!   scenario's `redraw_every` in either weights mode (the configurations
//!   below time one fixed draw, so this is the bound they leave out);
//! - `{"kind":"skip"|"timeout", ...}`: a configuration that does not fit,
//!   or that ran past `--config-timeout` (the process then exits with 4 and
//!   the script continues with `--from INDEX+1`).
//!
//! `--report FILE.jsonl` instead reads such lines and prints a markdown
//! table per graph, ranked by measured throughput, with the model's
//! estimate beside each measurement.
//!
//! Options: `--adapter NAME` (substring; default: best hardware adapter),
//! `--parity N` (realizations, default 256), `--seconds S` (target time per
//! GPU measurement, default 4), `--cpu-seconds S` (default 2), `--sizes
//! 64,128,256`, `--max N` (cap per measurement, default 1000000), `--batch N`,
//! `--delta F` (Δ in mean bond costs; the same as `--deltas F`), `--no-paper`,
//! `--no-paper-grid` (the paper lattice for parity only),
//! `--no-cpu`; the grid: `--wg 64,128,256`, `--deltas 1,2,4` (0.5 costs
//! rounds: docs/gpu.md §10.3), `--memories workgroup,storage`, `--weights
//! host,device`, `--lanes node,arc`, `--arc-host`,
//! `--config-timeout S` (default 20), `--from INDEX` (skip the first
//! configurations; parity only runs from 0), `--mixed N` (default 253; 0
//! skips), `--mixed-batch B` (default 64), `--mixed-set KEY=VALUE` (an
//! override of the mixed scenario, repeatable), `--tamper` (adds one to a
//! GPU count before comparing: a self-test that the check fails).
//! Sizes are chosen from a warm-up run, so a slow adapter (lavapipe) finishes
//! quickly with small counts: `--parity 4 --seconds 1 --sizes 16`.

use std::collections::HashMap;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde_json::{Value, json};
use shearzone::backend::gpu::{
    GpuBackend, GpuError, GpuOptions, LaneWork, MemoryVariant, list_adapters,
};
use shearzone::backend::twin::{TwinOptions, model};
use shearzone::backend::{Backend, CpuBackend, Job, Work};
use shearzone::engine::ensemble::{Accumulator, EnsembleResult};
use shearzone::engine::lattice::Lattice;
use shearzone::engine::medium::Medium;
use shearzone::engine::raster::{Crossings, Grid};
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
    paper_grid: bool,
    cpu: bool,
    wg: Vec<u32>,
    deltas: Vec<f64>,
    memories: Vec<MemoryVariant>,
    weights: Vec<bool>,
    lanes: Vec<LaneWork>,
    arc_host: bool,
    config_timeout: f64,
    from: usize,
    report: Option<String>,
    mixed: u64,
    mixed_batch: u32,
    mixed_overrides: Vec<String>,
    tamper: bool,
}

fn list<T>(v: &str, f: impl Fn(&str) -> Option<T>) -> std::result::Result<Vec<T>, String> {
    v.split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| f(s.trim()).ok_or(format!("bad list element {s:?} in {v:?}")))
        .collect()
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
        paper_grid: true,
        cpu: true,
        wg: vec![64, 128, 256],
        deltas: vec![1.0, 2.0, 4.0],
        memories: vec![MemoryVariant::Workgroup, MemoryVariant::Storage],
        weights: vec![false, true],
        lanes: vec![LaneWork::Node, LaneWork::Arc],
        arc_host: false,
        config_timeout: 20.0,
        from: 0,
        report: None,
        mixed: 253,
        mixed_batch: 64,
        mixed_overrides: Vec::new(),
        tamper: false,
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
            "--wg" => a.wg = list(&value()?, |s| s.parse().ok())?,
            "--deltas" => a.deltas = list(&value()?, |s| s.parse().ok())?,
            "--memories" => {
                a.memories = list(&value()?, |s| match s {
                    "workgroup" => Some(MemoryVariant::Workgroup),
                    "storage" => Some(MemoryVariant::Storage),
                    "auto" => Some(MemoryVariant::Auto),
                    _ => None,
                })?
            }
            "--weights" => {
                a.weights = list(&value()?, |s| match s {
                    "host" => Some(false),
                    "device" => Some(true),
                    _ => None,
                })?
            }
            "--lanes" => {
                a.lanes = list(&value()?, |s| match s {
                    "node" => Some(LaneWork::Node),
                    "arc" => Some(LaneWork::Arc),
                    _ => None,
                })?
            }
            "--arc-host" => a.arc_host = true,
            "--config-timeout" => {
                a.config_timeout = value()?.parse().map_err(|_| bad("config-timeout"))?
            }
            "--from" => a.from = value()?.parse().map_err(|_| bad("from"))?,
            "--mixed" => a.mixed = value()?.parse().map_err(|_| bad("mixed"))?,
            "--mixed-batch" => a.mixed_batch = value()?.parse().map_err(|_| bad("mixed-batch"))?,
            "--mixed-set" => a.mixed_overrides.push(value()?),
            "--tamper" => a.tamper = true,
            "--report" => a.report = Some(value()?),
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
            "--no-paper-grid" => a.paper_grid = false,
            "--no-cpu" => a.cpu = false,
            "-h" | "--help" => {
                return Err("see the module docs of examples/device_check.rs".into());
            }
            other => return Err(format!("unknown option {other}")),
        }
    }
    if let Some(d) = a.delta {
        a.deltas = vec![d];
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

/// The first field in which two ensembles differ (exits and exit
/// statistics compared as bits: a flagged realization's exit is NaN), or
/// `None` when they are identical.
fn same(a: &EnsembleResult, b: &EnsembleResult) -> Option<String> {
    let bits = |r: &EnsembleResult| {
        r.exits
            .as_ref()
            .map(|e| e.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
    };
    let stats = |r: &EnsembleResult| {
        r.batch_exits
            .iter()
            .chain([&r.exit])
            .map(|b| (b.n, b.mean_cm.to_bits(), b.std_cm.to_bits()))
            .collect::<Vec<_>>()
    };
    if a.realizations != b.realizations {
        Some(format!(
            "realizations differ: cpu {}, gpu {}",
            a.realizations, b.realizations
        ))
    } else if a.flagged != b.flagged {
        Some(format!(
            "flagged differ: cpu {:?}, gpu {:?}",
            a.flagged, b.flagged
        ))
    } else if a.right_counts != b.right_counts {
        Some("counts differ".into())
    } else if bits(a) != bits(b) {
        Some("exits differ".into())
    } else if a.exit_histogram != b.exit_histogram {
        Some("exit histograms differ".into())
    } else if stats(a) != stats(b) {
        Some("exit statistics differ".into())
    } else {
        None
    }
}

/// The mixed-chunk parity scenario: isotropic draws redrawn every 7
/// realizations, `n` realizations (not a multiple of 7) in 3 batches, so
/// that chunks mix lattice draws and accumulator regions.
const MIXED_REDRAW: u64 = 7;

/// Parity with the CPU in every mode: host and device weights × workgroup
/// and storage memory, on lattice 0 of the paper-scale scenario (one draw
/// per call, plus workgroup size 64) and on a work list of many draws in
/// chunks that mix draws and batches (a fixed chunk size that splits draws,
/// and the automatic one). Emits one `parity` line per mode; false when any
/// differs. A mode the adapter cannot hold (workgroup memory too small) is
/// a `skip` line, not a failure.
fn parity(
    gpu: &mut GpuBackend,
    cpu: &mut CpuBackend,
    args: &Args,
    opts: &dyn Fn(Point) -> GpuOptions,
    default: Point,
    paper: Option<&Config>,
    current: &Current,
) -> Result<bool> {
    let mut ok = true;
    let modes = [
        (MemoryVariant::Workgroup, false, LaneWork::Node),
        (MemoryVariant::Storage, false, LaneWork::Node),
        (MemoryVariant::Workgroup, true, LaneWork::Node),
        (MemoryVariant::Storage, true, LaneWork::Node),
        (MemoryVariant::Workgroup, true, LaneWork::Arc),
        (MemoryVariant::Storage, true, LaneWork::Arc),
    ];
    let mut check = |gpu: &mut GpuBackend,
                     what: &str,
                     pt: Point,
                     batch: Option<u32>,
                     want: &EnsembleResult,
                     tc: f64,
                     run: &mut dyn FnMut(&mut GpuBackend) -> Result<EnsembleResult>|
     -> Result<()> {
        let label = format!(
            "{what} {} {} wg{} lanes-{}{}",
            memory_name(pt.memory),
            if pt.device_weights { "device" } else { "host" },
            pt.wg,
            lanes_name(pt.lanes),
            batch.map_or(String::from(" auto-batch"), |b| format!(" batch{b}")),
        );
        let t0 = Instant::now();
        // Under the watchdog as index 0: a hang exits 4 and the script
        // reruns without parity (which then counts as failed).
        *current.lock().expect("watchdog lock") = Some((0, format!("parity {label}"), t0));
        let got = gpu
            .reconfigure(&GpuOptions { batch, ..opts(pt) })
            .and_then(|()| run(gpu));
        let got = match got {
            Ok(g) => g,
            Err(e) if does_not_fit(&e) => {
                *current.lock().expect("watchdog lock") = None;
                emit(
                    json!({ "kind": "skip", "index": 0, "config": format!("parity {label}"), "reason": e.to_string() }),
                );
                return Ok(());
            }
            Err(e) => return Err(e),
        };
        let tg = t0.elapsed().as_secs_f64();
        *current.lock().expect("watchdog lock") = None;
        let mut got = got;
        if args.tamper {
            // Self-test of the check: one count off must be caught.
            if let Some(c) = got.right_counts.iter_mut().flatten().next() {
                *c += 1;
            }
        }
        let diff = same(want, &got);
        ok &= diff.is_none();
        let t = gpu.timings();
        emit(json!({
            "kind": "parity",
            "config": what,
            "mode": label,
            "memory": memory_name(pt.memory),
            "device_weights": pt.device_weights,
            "workgroup_size": pt.wg,
            "lanes": lanes_name(pt.lanes),
            "in_workgroup": gpu.plan().map(|p| p.in_workgroup),
            "batch": gpu.plan().map(|p| p.batch),
            "realizations": want.realizations + want.flagged.len() as u64,
            "max_chunk_graphs": t.max_chunk_graphs,
            "flagged": got.flagged.len(),
            "identical": diff.is_none(),
            "difference": diff,
            "cpu_s": tc,
            "gpu_s": tg,
        }));
        Ok(())
    };

    // One draw per call: lattice 0 of the paper-scale scenario.
    if let Some(c) = paper {
        let n = args.parity;
        let (want, tc) = solve(cpu, c, n)?;
        let mut pts: Vec<Point> = modes
            .iter()
            .map(|&(memory, device_weights, lanes)| Point {
                memory,
                device_weights,
                lanes,
                ..default
            })
            .collect();
        pts.push(Point {
            memory: MemoryVariant::Storage,
            device_weights: true,
            wg: 64,
            ..default
        });
        for pt in pts {
            check(gpu, &c.name, pt, args.batch, &want, tc, &mut |g| {
                solve(g, c, n).map(|r| r.0)
            })?;
        }
    }

    // Many draws per call: chunks that mix lattice draws and batches.
    let n = args.mixed;
    if n > 0 {
        let mut ov = args.mixed_overrides.clone();
        ov.extend([
            format!("ensemble.realizations={n}"),
            format!("ensemble.batches={}", 3.min(n)),
            format!("lattice.redraw_every={MIXED_REDRAW}"),
        ]);
        let sc = Scenario::preset("refraction", &ov)?;
        let grid = Grid::new(&sc);
        let medium = Medium::new(&sc);
        let draws = n.div_ceil(MIXED_REDRAW);
        let preps: Vec<shearzone::engine::draw::Prepared> = {
            use rayon::prelude::*;
            (0..draws)
                .into_par_iter()
                .map(|i| shearzone::engine::draw::prepare(&sc, &grid, i))
                .collect()
        };
        let work: Vec<Work<'_>> = preps
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let i = i as u64;
                Work {
                    job: Job {
                        lattice: &p.lattice,
                        crossings: &p.crossings,
                        medium: &medium,
                    },
                    range: i * MIXED_REDRAW..((i + 1) * MIXED_REDRAW).min(n),
                }
            })
            .collect();
        let run_many = |b: &mut dyn Backend| -> Result<EnsembleResult> {
            let acc = Accumulator::new(&sc, grid);
            b.run_many(&work, &acc, &|_| {})?;
            Ok(acc.finish())
        };
        let t0 = Instant::now();
        let want = run_many(cpu)?;
        let tc = t0.elapsed().as_secs_f64();
        let what = format!("mixed-{draws}-draws");
        // A chunk of `batch` realizations spans about batch / 7 draws and
        // ends inside a draw.
        let batch = args
            .mixed_batch
            .min(u32::try_from(n).unwrap_or(u32::MAX))
            .max(1);
        for &(memory, device_weights, lanes) in &modes {
            let pt = Point {
                memory,
                device_weights,
                lanes,
                ..default
            };
            check(gpu, &what, pt, Some(batch), &want, tc, &mut |g| run_many(g))?;
        }
        // The automatic chunk size (and the default memory variant).
        check(gpu, &what, default, None, &want, tc, &mut |g| run_many(g))?;
    }
    Ok(ok)
}

/// One configuration of the grid.
#[derive(Clone, Copy)]
struct Point {
    wg: u32,
    delta: f64,
    memory: MemoryVariant,
    device_weights: bool,
    lanes: LaneWork,
}

fn lanes_name(l: LaneWork) -> &'static str {
    match l {
        LaneWork::Node => "node",
        LaneWork::Arc => "arc",
    }
}

fn memory_name(m: MemoryVariant) -> &'static str {
    match m {
        MemoryVariant::Auto => "auto",
        MemoryVariant::Workgroup => "workgroup",
        MemoryVariant::Storage => "storage",
    }
}

/// The device model's estimate of `pt` on `c` (null without a model of the
/// adapter). Profiles are cached per (graph, workgroup size, Δ, lane work).
fn model_estimate(
    cache: &mut HashMap<(String, u32, u64, LaneWork), model::Profile>,
    spec: Option<&'static model::DeviceSpec>,
    c: &Config,
    pt: Point,
    in_workgroup: bool,
) -> Value {
    let Some(spec) = spec else {
        return Value::Null;
    };
    let key = (c.name.clone(), pt.wg, pt.delta.to_bits(), pt.lanes);
    let p = cache.entry(key).or_insert_with(|| {
        // A configuration times one fixed draw, so its estimate leaves the
        // lattice builds out (the `host` line reports their bound).
        let rate = model::HostRates {
            weights_per_s: model::host_weight_thread_rate(&c.lattice, &c.medium, 0, 0.1),
            lattice_builds_per_s: None,
        };
        model::profile(
            &c.sc,
            4,
            "kernel",
            |l| TwinOptions {
                workgroup_size: pt.wg,
                lanes: pt.lanes,
                ..TwinOptions::kernel(l, pt.delta)
            },
            rate,
        )
    });
    let e = model::estimate(p, spec, pt.device_weights, in_workgroup);
    json!({
        "device": e.device,
        "realizations_per_s": e.realizations_per_s,
        "us_per_realization": e.us_per_realization,
        "bound": e.bound,
        "resident_per_sm": e.resident_per_sm,
        "busiest_lane": p.mean(|c| c.busiest_lane),
        "rounds": p.mean(|c| c.rounds),
    })
}

/// The host-weights ceiling for `c` (`kind: host`): one thread as the model
/// measures it, then every core at once for about `seconds`, each thread
/// doing what the GPU backend's pool threads do (docs/gpu.md §6.1); the
/// all-core rate is the sum of the threads' concurrent rates.
fn host_rate(c: &Config, seconds: f64) -> Value {
    use rayon::prelude::*;
    let per_thread = model::host_weight_thread_rate(&c.lattice, &c.medium, 0, 0.2);
    let threads = rayon::current_num_threads();
    let all: f64 = (0..threads as u64)
        .into_par_iter()
        .map(|t| model::host_weight_thread_rate(&c.lattice, &c.medium, t << 32, seconds))
        .sum();
    // Lattice draws (isotropic lattices only): one thread, then all at once.
    let builds_thread = model::lattice_build_thread_rate(&c.sc, 1, 0.2);
    let builds_all: Option<f64> = builds_thread.map(|_| {
        (0..threads as u64)
            .into_par_iter()
            .map(|t| model::lattice_build_thread_rate(&c.sc, 1 + 1000 * t, seconds).unwrap_or(0.0))
            .sum()
    });
    let bonds = c.lattice.bonds.len();
    let redraw = c.sc.redraw_every();
    json!({
        "kind": "host",
        "config": c.name,
        "bonds": bonds,
        "threads": threads,
        "weights_per_s_thread": per_thread,
        "weights_per_s_all": all,
        "realizations_per_s_ceiling": all / bonds.max(1) as f64,
        "redraw_every": redraw,
        "lattice_builds_per_s_thread": builds_thread,
        "lattice_builds_per_s_all": builds_all,
        "realizations_per_s_build_ceiling": builds_all.map(|b| b * redraw as f64),
    })
}

/// Watchdog state: the configuration in progress and when it started.
type Current = Arc<Mutex<Option<(usize, String, Instant)>>>;

/// Exits the process (code 4) when a configuration runs past `limit`
/// seconds, after printing a `timeout` line naming it.
fn watchdog(current: Current, limit: f64) {
    std::thread::spawn(move || {
        loop {
            std::thread::sleep(std::time::Duration::from_millis(100));
            let cur = current.lock().expect("watchdog lock").clone();
            if let Some((index, label, t0)) = cur
                && t0.elapsed().as_secs_f64() > limit
            {
                emit(
                    json!({ "kind": "timeout", "index": index, "config": label, "limit_s": limit }),
                );
                std::process::exit(4);
            }
        }
    });
}

#[allow(
    clippy::too_many_arguments,
    reason = "one configuration of the grid, passed as the script names it"
)]
fn gpu_bench(
    gpu: &mut GpuBackend,
    c: &Config,
    args: &Args,
    index: usize,
    pt: Point,
    spec: Option<&'static model::DeviceSpec>,
    cache: &mut HashMap<(String, u32, u64, LaneWork), model::Profile>,
) -> Result<()> {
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
    let in_workgroup = plan.as_ref().is_some_and(|p| p.in_workgroup);
    emit(json!({
        "kind": "bench",
        "index": index,
        "config": c.name,
        "backend": "gpu",
        "adapter": gpu.adapter().name,
        "memory": memory_name(pt.memory),
        "workgroup_size": pt.wg,
        "delta_factor": pt.delta,
        "in_workgroup": in_workgroup,
        "device_weights": pt.device_weights,
        "lanes": lanes_name(pt.lanes),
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
        "model": model_estimate(cache, spec, c, pt, in_workgroup),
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

/// True when `e` says the configuration does not fit this adapter (a limit
/// or an option it cannot take), also when the run that planned it wraps
/// the cause ([`GpuError::Interrupted`]): a `skip`, not a failure.
fn does_not_fit(e: &Error) -> bool {
    matches!(
        e,
        Error::Gpu(g) if matches!(
            g.cause(),
            GpuError::TooLarge { .. } | GpuError::InvalidOption { .. } | GpuError::BatchTooLarge { .. }
        )
    )
}

/// The (device weights, lane work) pairs of the grid: every weight source
/// with lanes by node, and arcs over lanes with device weights (with host
/// weights too under `--arc-host`).
fn weight_lanes(args: &Args) -> Vec<(bool, LaneWork)> {
    let mut v = Vec::new();
    for &lanes in &args.lanes {
        for &w in &args.weights {
            if lanes == LaneWork::Node || w || args.arc_host {
                v.push((w, lanes));
            }
        }
    }
    v
}

fn run(args: &Args) -> Result<bool> {
    emit(json!({ "kind": "adapters", "adapters": list_adapters() }));
    let opts = |pt: Point| GpuOptions {
        adapter: args.adapter.clone(),
        memory: pt.memory,
        batch: args.batch,
        delta_factor: Some(pt.delta),
        device_weights: pt.device_weights,
        workgroup_size: Some(pt.wg),
        lanes: Some(pt.lanes),
        ..GpuOptions::default()
    };
    // The adapter's plan rule sets the defaults the grid varies around.
    let mut gpu = GpuBackend::new(&GpuOptions {
        adapter: args.adapter.clone(),
        ..GpuOptions::default()
    })?;
    let rule = gpu.rule();
    let default = Point {
        wg: rule.workgroup_size,
        delta: args.delta.unwrap_or(rule.delta_factor),
        memory: MemoryVariant::Auto,
        device_weights: false,
        lanes: rule.lanes,
    };
    gpu.reconfigure(&opts(default))?;
    let adapter = gpu.adapter();
    let spec = model::device_for_adapter(&adapter.name);
    emit(json!({
        "kind": "adapter",
        "adapter": adapter,
        "rule": rule,
        "model": spec.map(|s| s.name),
    }));
    let mut cpu = CpuBackend::new(0)?;

    let mut ok = true;
    let mut configs = Vec::new();
    if args.paper {
        configs.push(Config::new("paper-isotropic", &[])?);
    }
    for &l in &args.sizes {
        let mut ov = shearzone::scenario::regular::lattice_overrides(
            shearzone::scenario::LatticeKind::Square8,
            l,
            l,
            0.05,
        );
        // Small cells (the smoke grid's 16²) are shorter than the default
        // Snell fit margin; the benchmark never fits.
        ov.push("snell.margin_cm=0.0".into());
        configs.push(Config::new(&format!("square8-{l}x{l}"), &ov)?);
    }

    if args.from == 0
        && let Some(c) = configs.first()
    {
        emit(host_rate(c, 0.5));
    }

    let current: Current = Arc::new(Mutex::new(None));
    watchdog(current.clone(), args.config_timeout);
    if args.parity > 0 && args.from == 0 {
        let paper = args.paper.then(|| &configs[0]);
        ok &= parity(&mut gpu, &mut cpu, args, &opts, default, paper, &current)?;
    }
    let mut cache = HashMap::new();
    let mut index = 0usize;
    let skip = usize::from(args.paper && !args.paper_grid);
    for c in &configs[skip..] {
        for &wg in &args.wg {
            for &delta in &args.deltas {
                for &memory in &args.memories {
                    for (device_weights, lanes) in weight_lanes(args) {
                        let pt = Point {
                            wg,
                            delta,
                            memory,
                            device_weights,
                            lanes,
                        };
                        index += 1;
                        if index <= args.from {
                            continue;
                        }
                        let label = format!(
                            "{} wg{wg} delta{delta} {} {} lanes-{}",
                            c.name,
                            memory_name(memory),
                            if device_weights { "device" } else { "host" },
                            lanes_name(lanes)
                        );
                        *current.lock().expect("watchdog lock") =
                            Some((index, label.clone(), Instant::now()));
                        let res = gpu.reconfigure(&opts(pt)).and_then(|()| {
                            gpu_bench(&mut gpu, c, args, index, pt, spec, &mut cache)
                        });
                        match res {
                            Ok(()) => {}
                            Err(e) if does_not_fit(&e) => {
                                emit(
                                    json!({ "kind": "skip", "index": index, "config": label, "reason": e.to_string() }),
                                );
                            }
                            Err(e) => return Err(e),
                        }
                        *current.lock().expect("watchdog lock") = None;
                    }
                }
            }
        }
        if args.cpu && index > args.from {
            *current.lock().expect("watchdog lock") =
                Some((index, format!("{} cpu", c.name), Instant::now()));
            cpu_bench(&mut cpu, c, args)?;
            *current.lock().expect("watchdog lock") = None;
        }
    }
    Ok(ok)
}

/// `--report FILE`: a markdown table per graph of the `bench` lines, ranked
/// by measured throughput, the model's estimate beside each.
fn report(path: &str) -> std::result::Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let lines: Vec<Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .collect();
    let kind = |v: &Value, k: &str| v["kind"].as_str() == Some(k);
    if let Some(a) = lines.iter().find(|v| kind(v, "adapter")) {
        let r = &a["rule"];
        println!(
            "# Device check: {}\n\nmodel: {}\n\nplan rule: {} (workgroup size {}, Δ factor {}, \
             workgroup memory preferred: {}, min chunk {}); docs/gpu.md §11 turns the best \
             row below into this rule\n",
            a["adapter"]["name"].as_str().unwrap_or("?"),
            a["model"]
                .as_str()
                .unwrap_or("none (adapter not in the model's table)"),
            r["name"].as_str().unwrap_or("?"),
            r["workgroup_size"],
            r["delta_factor"],
            r["prefer_workgroup"],
            r["min_batch"],
        );
    }
    for h in lines.iter().filter(|v| kind(v, "host")) {
        let f = |k: &str| h[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "host weights on {} ({} bonds): {:.0} M/s per thread, {:.0} M/s on {} threads \
             = at most {:.0} realizations/s with host weights\n",
            h["config"].as_str().unwrap_or("?"),
            h["bonds"],
            f("weights_per_s_thread") / 1e6,
            f("weights_per_s_all") / 1e6,
            h["threads"],
            f("realizations_per_s_ceiling"),
        );
        if h["lattice_builds_per_s_all"].is_number() {
            println!(
                "lattice draws of {}: {:.1}/s per thread, {:.0}/s on {} threads = at most \
                 {:.0} realizations/s at redraw_every {} (either weights mode)\n",
                h["config"].as_str().unwrap_or("?"),
                f("lattice_builds_per_s_thread"),
                f("lattice_builds_per_s_all"),
                h["threads"],
                f("realizations_per_s_build_ceiling"),
                h["redraw_every"],
            );
        }
    }
    for p in lines.iter().filter(|v| kind(v, "parity")) {
        println!(
            "- parity {}: {}",
            p["mode"].as_str().unwrap_or("?"),
            if p["identical"].as_bool() == Some(true) {
                "identical"
            } else {
                "DIFFERENT"
            }
        );
    }
    for t in lines
        .iter()
        .filter(|v| kind(v, "timeout") || kind(v, "skip"))
    {
        println!(
            "- {} #{}: {} {}",
            t["kind"].as_str().unwrap_or("?"),
            t["index"],
            t["config"].as_str().unwrap_or("?"),
            t["reason"].as_str().unwrap_or("")
        );
    }
    let mut graphs: Vec<&str> = Vec::new();
    for v in lines.iter().filter(|v| kind(v, "bench")) {
        let g = v["config"].as_str().unwrap_or("?");
        if !graphs.contains(&g) {
            graphs.push(g);
        }
    }
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    for g in graphs {
        let mut rows: Vec<&Value> = lines
            .iter()
            .filter(|v| kind(v, "bench") && v["config"].as_str() == Some(g))
            .collect();
        rows.sort_by(|a, b| f(b, "realizations_per_s").total_cmp(&f(a, "realizations_per_s")));
        println!("\n## {g}\n");
        println!(
            "| rank | backend | wg | Δ factor | memory | weights | lanes | measured real./s | model real./s | model bound | measured / model |"
        );
        println!("|---:|---|---:|---:|---|---|---|---:|---:|---|---:|");
        for (i, v) in rows.iter().enumerate() {
            let gpu = v["backend"].as_str() == Some("gpu");
            let m = &v["model"];
            let est = m["realizations_per_s"].as_f64();
            println!(
                "| {} | {} | {} | {} | {} | {} | {} | {:.0} | {} | {} | {} |",
                i + 1,
                if gpu {
                    "gpu".to_string()
                } else {
                    format!("cpu ({} threads)", v["threads"])
                },
                if gpu {
                    v["workgroup_size"].to_string()
                } else {
                    String::new()
                },
                if gpu {
                    v["delta_factor"].to_string()
                } else {
                    String::new()
                },
                if gpu {
                    if v["in_workgroup"].as_bool() == Some(true) {
                        "workgroup"
                    } else {
                        "storage"
                    }
                } else {
                    ""
                },
                if gpu {
                    if v["device_weights"].as_bool() == Some(true) {
                        "device"
                    } else {
                        "host"
                    }
                } else {
                    ""
                },
                v["lanes"].as_str().unwrap_or(""),
                f(v, "realizations_per_s"),
                est.map_or(String::new(), |e| format!("{e:.0}")),
                m["bound"].as_str().unwrap_or(""),
                est.map_or(String::new(), |e| format!(
                    "{:.2}",
                    f(v, "realizations_per_s") / e
                )),
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("device_check: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(path) = &args.report {
        return match report(path) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("device_check: {e}");
                ExitCode::from(1)
            }
        };
    }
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
