//! Commands: one function per subcommand. Each turns its flags into library
//! calls and prints the result; input checks that clap cannot express live
//! here too.

use std::path::PathBuf;

use shearzone::app::slurm::SlurmOptions;
use shearzone::app::sweep::{SweepRow, SweepSpec, parse_values};
use shearzone::app::{self, BackendChoice, RunOptions};
use shearzone::backend::Backend;
use shearzone::bench::lattice_scenario;
use shearzone::output::Summary;
use shearzone::scenario::{LatticeKind, PRESETS, preset_text};
use shearzone::{Error, Result, Scenario};

use crate::cli::{
    AnalyseArgs, BenchArgs, BenchBackend, CalibrateArgs, ContinuumArgs, DevicesArgs, EngineArgs,
    FigureArgs, FigureName, MergeArgs, PresetAction, PresetsArgs, ResumeArgs, RunArgs,
    ScenarioArgs, SlurmArgs, SweepArgs,
};
use crate::terminal::Terminal;

/// `println!` that treats a closed stdout (`shearzone … | head`) as the end
/// of the output instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout().lock(), $($t)*) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                return Ok(());
            }
            return Err(Error::io("<stdout>", e));
        }
    }};
}

/// The scenario the flags select, with `extra` overrides after `--set`'s.
fn load(args: &ScenarioArgs, extra: &[String]) -> Result<Scenario> {
    let mut overrides = args.set.clone();
    overrides.extend_from_slice(extra);
    match (&args.scenario, &args.preset) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path).map_err(|e| Error::Parse {
                origin: Some(path.display().to_string()),
                message: e.to_string(),
            })?;
            Scenario::from_toml(&text, Some(&path.display().to_string()), &overrides)
        }
        (None, Some(name)) => Scenario::preset(name, &overrides),
        (None, None) => Scenario::preset("refraction", &overrides),
    }
}

/// `--realizations N` applied to a loaded scenario.
fn with_realizations(sc: Scenario, n: Option<u64>) -> Result<Scenario> {
    match n {
        Some(n) => sc.derive(|s| s.ensemble.realizations = n),
        None => Ok(sc),
    }
}

fn json<T: serde::Serialize>(value: &T) -> Result<String> {
    serde_json::to_string_pretty(value).map_err(|e| Error::Runtime(e.to_string()))
}

fn open(engine: &EngineArgs, term: &Terminal) -> Result<Box<dyn Backend>> {
    app::open_backend(&engine.spec()?, term)
}

/// The scenario of `run` and `slurm`: the selection, then `--realizations`
/// and `--seed`.
fn run_scenario(
    args: &ScenarioArgs,
    realizations: Option<u64>,
    seed: Option<u64>,
) -> Result<Scenario> {
    let sc = with_realizations(load(args, &[])?, realizations)?;
    match seed {
        Some(s) if s > i64::MAX as u64 => Err(Error::scenario(
            "--seed",
            s,
            "a seed <= 9223372036854775807",
        )),
        Some(s) => sc.derive(|spec| spec.ensemble.seed = s),
        None => Ok(sc),
    }
}

/// `shearzone run`.
pub fn run(a: RunArgs) -> Result<()> {
    let term = Terminal::new(a.engine.quiet);
    let sc = run_scenario(&a.scenario, a.realizations, a.seed)?;
    if a.scenario.scenario.is_none() && a.scenario.preset.is_none() && !a.engine.quiet {
        eprintln!("no scenario given: running the `refraction` preset");
    }
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from("results").join(&sc.name));
    let part = match (&a.shard, &a.range) {
        (Some(s), _) => {
            let (i, k) = parse_pair(s, '/', "--shard", "I/K with 0 <= I < K, e.g. 3/8")?;
            Some(app::run::shard_range(&sc, i, k)?)
        }
        (None, Some(r)) => {
            let (x, y) = parse_pair(r, ':', "--range", "A:B with A < B, e.g. 10000:20000")?;
            Some(x..y)
        }
        (None, None) => None,
    };
    let opts = RunOptions {
        engine: a.engine.spec()?,
        force: a.force,
        checkpoint_every: every(a.checkpoint.checkpoint_every)?,
        part,
    };
    let (_, s) = app::run(&sc, &out, &opts, &term)?;
    report_run(&sc, &s, &out)
}

/// `shearzone slurm`: writes the study folder and says how to submit it.
pub fn slurm(a: SlurmArgs) -> Result<()> {
    let term = Terminal::new(false);
    let sc = run_scenario(&a.scenario, a.realizations, a.seed)?;
    if a.scenario.scenario.is_none() && a.scenario.preset.is_none() {
        eprintln!("no scenario given: the study runs the `refraction` preset");
    }
    let binary = std::env::current_exe().map_err(|e| Error::io("<current executable>", e))?;
    let opts = SlurmOptions {
        shards: a.shards,
        partition: a.partition,
        time: a.time,
        cpus_per_task: a.cpus_per_task,
        gpus_per_task: a.gpus_per_task,
        backend: a.backend.into(),
        adapter: a.adapter,
        device_weights: a.device_weights,
        checkpoint_every: a.checkpoint_every,
        binary,
    };
    let study = app::slurm::write_study(&sc, &a.out, &opts, a.force, &term)?;
    say!(
        "{}: {} realizations in {} Slurm array tasks -> {}",
        sc.name,
        sc.ensemble.realizations,
        opts.shards,
        study.display()
    );
    say!(
        "submit: {}",
        app::slurm::sh_quote(&study.join("submit.sh").display().to_string())
    );
    say!(
        "result: {} (after every task and the merge have run)",
        study.join("result").display()
    );
    Ok(())
}

/// `X<sep>Y` of two integers, for `--shard` and `--range`.
fn parse_pair(s: &str, sep: char, flag: &str, allowed: &str) -> Result<(u64, u64)> {
    let bad = || Error::scenario(flag, s, allowed);
    let (x, y) = s.split_once(sep).ok_or_else(bad)?;
    Ok((
        x.trim().parse().map_err(|_| bad())?,
        y.trim().parse().map_err(|_| bad())?,
    ))
}

/// `shearzone merge`: runs, or sweeps (when the first folder is a sweep).
pub fn merge(a: MergeArgs) -> Result<()> {
    let term = Terminal::new(a.quiet);
    if a.dirs
        .first()
        .is_some_and(|d| d.join("sweep_part.json").is_file())
    {
        let (spec, rows, out) = app::sweep::merge_sweeps(&a.dirs, &a.out, a.force, &term)?;
        return report_sweep(&spec, &rows, &out);
    }
    let (sc, _, s) = app::merge::merge(&a.dirs, &a.out, a.force, &term)?;
    report_run(&sc, &s, &a.out)
}

/// `shearzone analyse`: the analysis of a result folder, recomputed.
pub fn analyse(a: AnalyseArgs) -> Result<()> {
    let term = Terminal::new(a.quiet);
    let (sc, _, s, out) = app::analyse::analyse(&a.dir, &a.set, a.out.as_deref(), a.force, &term)?;
    if a.json {
        let json = serde_json::to_string_pretty(&s).map_err(|e| Error::Runtime(e.to_string()))?;
        say!("{json}");
        return Ok(());
    }
    report_run(&sc, &s, &out)
}

/// `--checkpoint-every SECONDS`; 0 saves only when interrupted.
fn every(seconds: f64) -> Result<Option<std::time::Duration>> {
    if !(seconds.is_finite() && (0.0..=1e7).contains(&seconds)) {
        return Err(Error::scenario(
            "--checkpoint-every",
            seconds,
            "seconds between checkpoints, 0 (only when interrupted) to 1e7",
        ));
    }
    Ok((seconds > 0.0).then(|| std::time::Duration::from_secs_f64(seconds)))
}

/// `shearzone resume`: a run or a sweep, whichever left the checkpoint.
pub fn resume(a: ResumeArgs) -> Result<()> {
    let term = Terminal::new(a.engine.quiet);
    if app::sweep::has_checkpoint(&a.out) {
        let mut backend = open(&a.engine, &term)?;
        let (spec, rows, out) = app::sweep::resume_sweep(&a.out, backend.as_mut(), &term)?;
        return report_sweep(&spec, &rows, &out);
    }
    let opts = RunOptions {
        engine: a.engine.spec()?,
        force: true,
        checkpoint_every: every(a.checkpoint.checkpoint_every)?,
        part: None,
    };
    let (sc, _, s) = app::resume(&a.out, &opts, &term)?;
    report_run(&sc, &s, &a.out)
}

/// The one-line report of a finished run.
fn report_run(sc: &Scenario, s: &Summary, out: &std::path::Path) -> Result<()> {
    say!(
        "{}: {} realizations on {} in {:.2} s ({:.0}/s); top centre {:.4} ± {:.4} cm, top width {:.4} cm -> {}",
        sc.name,
        s.realizations,
        s.backend_detail,
        s.elapsed_s,
        s.realizations_per_s,
        s.top_center_cm,
        s.top_center_stderr_cm,
        s.top_width_cm,
        out.display()
    );
    Ok(())
}

/// `shearzone continuum`.
pub fn continuum(a: ContinuumArgs) -> Result<()> {
    let sc = load(&a.scenario, &[])?;
    let sol = shearzone::refraction::prediction(&sc).ok_or_else(|| {
        Error::Usage(format!(
            "scenario `{}` has no noise-free solution: it needs a base material and at \
             most one half-plane region, and a path inside the cell",
            sc.name
        ))
    })?;
    let th = shearzone::refraction::thresholds(&sc);
    if a.json {
        let mut v = serde_json::to_value(&sol).map_err(|e| Error::Runtime(e.to_string()))?;
        if let (Some(obj), Some(t)) = (v.as_object_mut(), &th) {
            obj.insert("critical_angle_deg".into(), t.critical_angle_deg.into());
            obj.insert(
                "deflection_threshold_deg".into(),
                serde_json::json!(t.deflection_threshold_deg),
            );
        }
        say!("{}", json(&v)?);
        return Ok(());
    }
    let deg = |v: Option<f64>| v.map(|x| format!("{x:.3}°")).unwrap_or("-".into());
    say!("scenario   {}", sc.name);
    say!("crossing   {:?}", sol.crossing);
    say!("top        {:.4} cm", sol.top_cm);
    say!("alpha      {}", deg(sol.alpha_deg));
    say!("beta       {}", deg(sol.beta_deg));
    if let Some([y, z]) = sol.crossing_cm {
        say!("crosses at y = {y:.4} cm, z = {z:.4} cm");
    }
    say!("cost       {:.6}", sol.cost);
    if let Some(t) = &th {
        let deg = |v: Option<f64>| v.map(|x| format!("{x:.3}°")).unwrap_or("none".into());
        say!(
            "critical angle arcsin(mu_low/mu_high)  {}",
            deg(t.critical_angle_deg)
        );
        say!(
            "deflection threshold (this geometry)  gravity {}, no gravity {}",
            deg(t.deflection_threshold_deg.gravity),
            deg(t.deflection_threshold_deg.no_gravity)
        );
    }
    Ok(())
}

/// `shearzone sweep`.
pub fn sweep(a: SweepArgs) -> Result<()> {
    let term = Terminal::new(a.engine.quiet);
    let sc = with_realizations(load(&a.scenario, &[])?, a.realizations)?;
    let spec = SweepSpec {
        param: a.param,
        values: parse_values(&a.values)?,
        gravity: a.gravity.into(),
        auto_geometry: !a.fixed_geometry,
    };
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from("results").join(format!("sweep-{}", sc.name)));
    let mut backend = open(&a.engine, &term)?;
    let part = match &a.shard {
        Some(s) => {
            let (i, k) = parse_pair(s, '/', "--shard", "I/K with 0 <= I < K, e.g. 1/4")?;
            Some(app::sweep::shard_points(spec.points(), i, k)?)
        }
        None => None,
    };
    let (rows, out) = app::sweep::sweep(&sc, &spec, part, &out, a.force, backend.as_mut(), &term)?;
    report_sweep(&spec, &rows, &out)
}

/// The table of a finished sweep.
fn report_sweep(spec: &SweepSpec, rows: &[SweepRow], out: &std::path::Path) -> Result<()> {
    for r in rows {
        say!(
            "{} = {:>8.3}  gravity {:<3}  ratio {}  top {:.4} cm  {}",
            spec.param,
            r.value,
            if r.gravity { "on" } else { "off" },
            match (r.ratio, r.ratio_stderr) {
                (Some(x), Some(e)) => format!("{x:.4} ± {e:.4}"),
                (Some(x), None) => format!("{x:.4} (one batch: no error bar)"),
                (None, _) => "-".into(),
            },
            r.top_center_cm,
            r.crossing.map(|c| format!("{c:?}")).unwrap_or_default()
        );
    }
    say!("-> {}", out.display());
    Ok(())
}

/// `shearzone calibrate`.
pub fn calibrate(a: CalibrateArgs) -> Result<()> {
    let term = Terminal::new(a.engine.quiet);
    let sc = with_realizations(load(&a.scenario, &[])?, a.realizations)?;
    let mut backend = open(&a.engine, &term)?;
    let cal = app::calibrate::calibrate(
        &sc,
        a.target_top_width,
        a.iterations,
        backend.as_mut(),
        &term,
    )?;
    say!("{}", json(&cal)?);
    Ok(())
}

/// `shearzone figure`.
pub fn figure(a: FigureArgs) -> Result<()> {
    let term = Terminal::new(a.engine.quiet);
    let FigureName::Fig5 = a.name;
    let out = a.out.unwrap_or_else(|| PathBuf::from("results/fig5"));
    let mut backend = open(&a.engine, &term)?;
    let panels = app::fig5::fig5(&out, a.force, a.realizations, backend.as_mut(), &term)?;
    for p in &panels {
        say!(
            "{:<11} top centre {:.4} ± {:.4} cm (noise-free {}, paper: simulated {:.2}, measured {:.2}), top width {:.4} cm",
            p.preset,
            p.top_center_cm,
            p.top_center_stderr_cm,
            p.continuum_top_cm
                .map(|v| format!("{v:.4}"))
                .unwrap_or("-".into()),
            p.paper_simulation_cm,
            p.paper_experiment_cm,
            p.top_width_cm
        );
    }
    say!("-> {}", out.display());
    Ok(())
}

/// `shearzone devices`.
#[cfg(not(feature = "gpu"))]
pub fn devices(_: DevicesArgs) -> Result<()> {
    Err(Error::Usage(
        "this build of shearzone has no GPU backend (rebuild with the `gpu` feature)".into(),
    ))
}

/// `shearzone devices`.
#[cfg(feature = "gpu")]
pub fn devices(a: DevicesArgs) -> Result<()> {
    let list = shearzone::backend::gpu::list_adapters();
    if a.json {
        say!("{}", json(&list)?);
    } else if list.is_empty() {
        say!("no GPU adapters found (is a Vulkan driver installed?)");
    } else {
        for (i, a) in list.iter().enumerate() {
            let l = &a.limits;
            match a.pci_bus_id.as_str() {
                "" => say!("#{i} {}", a.short()),
                id => say!("#{i} {}  pci:{id}", a.short()),
            }
            say!(
                "    workgroup storage {} B, storage binding {} MiB, max buffer {} MiB, \
                 {} invocations/workgroup, {} workgroups/dim, timestamps {}",
                l.max_compute_workgroup_storage_size,
                l.max_storage_buffer_binding_size >> 20,
                l.max_buffer_size >> 20,
                l.max_compute_invocations_per_workgroup,
                l.max_compute_workgroups_per_dimension,
                a.timestamp_query
            );
        }
    }
    Ok(())
}

/// `shearzone presets`.
pub fn presets(a: PresetsArgs) -> Result<()> {
    match a.action {
        None => {
            for (name, about, _) in PRESETS {
                say!("{name:<12} {about}");
            }
        }
        Some(PresetAction::Show { name }) => {
            let text = preset_text(&name).ok_or_else(|| {
                Error::scenario(
                    "preset",
                    &name,
                    format!(
                        "one of {}",
                        PRESETS.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
                    ),
                )
            })?;
            print!("{text}");
        }
    }
    Ok(())
}

/// The configurations `bench` measures: a plain lattice, a scenario, or by
/// default square8 128² and the refraction preset.
fn bench_configs(a: &BenchArgs) -> Result<Vec<(String, Scenario)>> {
    if let (Some(kind), Some(size)) = (&a.lattice, &a.size) {
        let k = LatticeKind::from_name(kind).ok_or_else(|| {
            Error::scenario(
                "--lattice",
                kind,
                "one of isotropic, triangular12, square8, square16, square32",
            )
        })?;
        let (nx, ny) = parse_size(size)?;
        return Ok(vec![(
            format!("{kind} {nx}x{ny}"),
            lattice_scenario(k, nx, ny)?,
        )]);
    }
    if a.scenario.scenario.is_some() || a.scenario.preset.is_some() {
        let sc = load(&a.scenario, &[])?;
        return Ok(vec![(sc.name.clone(), sc)]);
    }
    Ok(vec![
        (
            "square8 128x128".into(),
            lattice_scenario(LatticeKind::Square8, 128, 128)?,
        ),
        ("refraction".into(), Scenario::preset("refraction", &[])?),
    ])
}

/// `shearzone bench`.
pub fn bench(a: BenchArgs) -> Result<()> {
    let configs = bench_configs(&a)?;
    let backends: &[BackendChoice] = match a.backend {
        BenchBackend::Cpu => &[BackendChoice::Cpu],
        BenchBackend::Gpu => &[BackendChoice::Gpu],
        BenchBackend::All => &[BackendChoice::Cpu, BackendChoice::Gpu],
    };
    if !a.json {
        say!(
            "{:<22} {:<34} {:>8} {:>8} {:>7} {:>10} {:>12}",
            "config",
            "backend",
            "nodes",
            "bonds",
            "threads",
            "real./s",
            "us/real."
        );
    }
    let quiet = Terminal::new(true);
    for (label, sc) in &configs {
        for &b in backends {
            for &t in &a.threads {
                let spec = app::EngineSpec {
                    choice: b,
                    threads: t,
                    adapter: a.adapter.clone(),
                    device_weights: a.device_weights,
                    devices: None,
                };
                let mut be = app::open_backend(&spec, &quiet)?;
                let r = shearzone::bench::bench(label, sc, be.as_mut(), a.realizations)?;
                if a.json {
                    say!(
                        "{}",
                        serde_json::to_string(&r).map_err(|e| Error::Runtime(e.to_string()))?
                    );
                } else {
                    say!(
                        "{:<22} {:<34} {:>8} {:>8} {:>7} {:>10.0} {:>12.1}",
                        r.config,
                        r.backend_detail,
                        r.nodes,
                        r.bonds,
                        r.threads,
                        r.realizations_per_s,
                        r.us_per_realization
                    );
                }
            }
        }
    }
    Ok(())
}

/// `--size WxH` in nodes.
fn parse_size(s: &str) -> Result<(usize, usize)> {
    let bad = || {
        Error::scenario(
            "--size",
            s,
            "WxH in nodes, each between 3 and 4096, e.g. 128x128",
        )
    };
    let (a, b) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (a, b): (usize, usize) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
    if !(3..=4096).contains(&a) || !(3..=4096).contains(&b) {
        return Err(bad());
    }
    Ok((a, b))
}
