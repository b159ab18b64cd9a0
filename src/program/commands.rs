//! Commands: one function per subcommand. Each turns its flags into library
//! calls and prints the result; input checks that clap cannot express live
//! here too.

use std::path::PathBuf;

use crate::backend::Backend;
use crate::output::Summary;
use crate::scenario::regular::lattice_scenario;
use crate::scenario::{LatticeKind, PRESETS, preset_text};
use crate::study::slurm::SlurmOptions;
use crate::study::sweep::{SweepRow, SweepSpec, parse_values};
use crate::study::{self, BackendChoice, RunOptions};
use crate::{Error, Result, Scenario};

use crate::program::cli::{
    AnalyseArgs, BenchArgs, BenchBackend, CalibrateArgs, CompletionsArgs, ContinuumArgs,
    DevicesArgs, EngineArgs, FigureArgs, FigureName, ManArgs, MergeArgs, PresetAction, PresetsArgs,
    ResumeArgs, RunArgs, ScenarioArgs, SlurmArgs, SweepArgs,
};
use crate::program::format::{count, grouped, name, rate};
use crate::program::terminal::Terminal;

/// `--verbose` (a global flag), set once by `main`.
static VERBOSE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Records `--verbose` for the text reports.
pub fn set_verbose(on: bool) {
    VERBOSE.store(on, std::sync::atomic::Ordering::Relaxed);
}

fn verbose() -> bool {
    VERBOSE.load(std::sync::atomic::Ordering::Relaxed)
}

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

/// `value` as a JSON object with `out` (the folder written) added.
fn with_out<T: serde::Serialize>(value: &T, out: &std::path::Path) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(value).map_err(|e| Error::Runtime(e.to_string()))?;
    if let Some(obj) = v.as_object_mut() {
        obj.insert("out".into(), out.display().to_string().into());
    }
    Ok(v)
}

fn open(engine: &EngineArgs, term: &Terminal) -> Result<Box<dyn Backend>> {
    study::open_backend(&engine.spec()?, term)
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
            Some(study::run::shard_range(&sc, i, k)?)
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
        checkpoint_every: crate::program::cli::every(a.checkpoint.checkpoint_every)?,
        part,
        figure_format: a.figure_format,
    };
    let (_, s) = study::run(&sc, &out, &opts, &term)?;
    report_run(&sc, &s, &out, a.json.json)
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
    let study = study::slurm::write_study(&sc, &a.out, &opts, a.force, &term)?;
    if a.json.json {
        let v = serde_json::json!({
            "scenario": sc.name,
            "realizations": sc.ensemble.realizations,
            "shards": opts.shards,
            "study": study.display().to_string(),
            "submit": study.join("submit.sh").display().to_string(),
            "result": study.join("result").display().to_string(),
        });
        say!("{}", json(&v)?);
        return Ok(());
    }
    say!(
        "{}: {} in {} Slurm array tasks -> {}",
        sc.name,
        count(sc.ensemble.realizations, "realization"),
        grouped(opts.shards),
        study.display()
    );
    say!(
        "submit: {}",
        study::slurm::sh_quote(&study.join("submit.sh").display().to_string())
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
        let (spec, rows, out) = study::sweep::merge_sweeps(&a.dirs, &a.out, a.force, &term)?;
        return report_sweep(&spec, &rows, &out, a.json.json);
    }
    let (sc, _, s) = study::merge::merge(&a.dirs, &a.out, a.force, &term)?;
    report_run(&sc, &s, &a.out, a.json.json)
}

/// `shearzone analyse`: the analysis of a result folder, recomputed.
pub fn analyse(a: AnalyseArgs) -> Result<()> {
    let term = Terminal::new(a.quiet);
    let (sc, _, s, out) =
        study::analyse::analyse(&a.dir, &a.set, a.out.as_deref(), a.force, &term)?;
    report_run(&sc, &s, &out, a.json.json)
}

/// `shearzone resume`: a run or a sweep, whichever left the checkpoint.
pub fn resume(a: ResumeArgs) -> Result<()> {
    let term = Terminal::new(a.quiet);
    let choices = a.choices()?;
    if study::sweep::has_checkpoint(&a.out) {
        let mut backend = open(&a.engine(), &term)?;
        let (spec, rows, out) =
            study::sweep::resume_sweep(&a.out, a.figure_format, backend.as_mut(), &term)?;
        return report_sweep(&spec, &rows, &out, a.json.json);
    }
    // The interrupted run's settings, unless given again.
    let opts = study::resume_options(&a.out, &choices, &term)?;
    let (sc, _, s) = study::resume(&a.out, &opts, &term)?;
    report_run(&sc, &s, &a.out, a.json.json)
}

/// The report of a finished run: one line (more with `--verbose`), or with
/// `--json` its summary.json with `out`.
fn report_run(sc: &Scenario, s: &Summary, out: &std::path::Path, as_json: bool) -> Result<()> {
    if as_json {
        say!("{}", json(&with_out(s, out)?)?);
        return Ok(());
    }
    say!(
        "{}: {} on {} in {:.2} s ({}); top centre {:.4} ± {:.4} cm, top width {:.4} cm -> {}",
        sc.name,
        count(s.realizations, "realization"),
        s.backend_detail,
        s.elapsed_s,
        rate(s.realizations_per_s),
        s.top_center_cm,
        s.top_center_stderr_cm,
        s.top_width_cm,
        out.display()
    );
    if verbose() {
        say!(
            "  seed {}, lattice {} ({} nodes, {} bonds, {} drawn)",
            s.seed,
            s.lattice.kind,
            grouped(s.lattice.nodes as u64),
            grouped(s.lattice.bonds as u64),
            count(s.lattice.lattices_drawn, "lattice")
        );
        match s.continuum_top_cm {
            Some(t) => say!("  noise-free exit {t:.4} cm"),
            None => say!("  noise-free exit: not available"),
        }
        if let Some(c) = &s.crossing {
            say!("  crossing {}", name(c));
        }
        let mu = crate::measure::refraction::Prediction::of(sc).friction_ratio;
        match (&s.snell, &s.snell_unavailable) {
            (Some(r), _) => say!(
                "  sin α / sin β {:.4}{} ({}), μ ratio {}",
                r.ratio,
                r.ratio_stderr
                    .map(|e| format!(" ± {e:.4}"))
                    .unwrap_or_default(),
                name(&r.method),
                mu.map(|m| format!("{m:.4}")).unwrap_or("-".into())
            ),
            (None, Some(why)) => say!("  Snell ratio: not measured ({why})"),
            (None, None) => {}
        }
        if !s.flagged_realizations.is_empty() {
            say!(
                "  {} left out (see summary.json)",
                count(s.flagged_realizations.len() as u64, "realization")
            );
        }
    }
    Ok(())
}

/// `shearzone continuum`.
pub fn continuum(a: ContinuumArgs) -> Result<()> {
    let sc = load(&a.scenario, &[])?;
    let term = Terminal::new(false);
    for w in crate::scenario::unit_warnings(&sc) {
        crate::observer::Observer::notice(&term, crate::observer::Notice::Warning(w));
    }
    let model = crate::measure::refraction::Prediction::of(&sc);
    let th = model.thresholds(&sc);
    let sol = model.solution.ok_or_else(|| {
        Error::Usage(
            model
                .unavailable
                .unwrap_or_else(|| format!("scenario `{}` has no noise-free solution", sc.name)),
        )
    })?;
    if a.json.json {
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
    say!("crossing   {}", name(&sol.crossing));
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
        figure_format: a.figure_format,
        keep_points: a.keep_points,
    };
    let out = a
        .out
        .unwrap_or_else(|| PathBuf::from("results").join(format!("sweep-{}", sc.name)));
    let mut backend = open(&a.engine, &term)?;
    let part = match &a.shard {
        Some(s) => {
            let (i, k) = parse_pair(s, '/', "--shard", "I/K with 0 <= I < K, e.g. 1/4")?;
            Some(study::sweep::shard_points(spec.points(), i, k)?)
        }
        None => None,
    };
    let (rows, out) =
        study::sweep::sweep(&sc, &spec, part, &out, a.force, backend.as_mut(), &term)?;
    report_sweep(&spec, &rows, &out, a.json.json)
}

/// The table of a finished sweep, or with `--json` its sweep.json with `out`.
fn report_sweep(
    spec: &SweepSpec,
    rows: &[SweepRow],
    out: &std::path::Path,
    as_json: bool,
) -> Result<()> {
    if as_json {
        let p = out.join("sweep.json");
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&p).map_err(|e| Error::io(&p, e))?)
                .map_err(|e| Error::Runtime(format!("{}: {e}", p.display())))?;
        say!("{}", json(&with_out(&v, out)?)?);
        return Ok(());
    }
    for r in rows {
        say!(
            "{} = {:>8.3}  gravity {:<3}  ratio {}  μ ratio {}  top {:.4} cm  {}",
            spec.param,
            r.value,
            if r.gravity { "on" } else { "off" },
            match (r.ratio, r.ratio_stderr) {
                (Some(x), Some(e)) => format!("{x:.4} ± {e:.4}"),
                (Some(x), None) => format!("{x:.4} (one batch: no error bar)"),
                (None, _) => "-".into(),
            },
            r.friction_ratio
                .map(|m| format!("{m:.4}"))
                .unwrap_or("-".into()),
            r.top_center_cm,
            r.crossing.map(|c| name(&c)).unwrap_or_default()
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
    let cal = study::calibrate::calibrate(
        &sc,
        a.target_top_width,
        a.iterations,
        a.per_step,
        backend.as_mut(),
        &term,
    )?;
    if a.json.json {
        say!("{}", json(&cal)?);
        return Ok(());
    }
    say!(
        "Δ = {:.4} ± {:.4} gives a top width of {} cm ({} per evaluation, {} per step)",
        cal.delta,
        cal.delta_uncertainty,
        cal.target_top_width_cm,
        count(cal.realizations, "realization"),
        cal.per_step
    );
    for e in &cal.evaluations {
        say!(
            "  Δ = {:.4}  top width {:.4} ± {:.4} cm",
            e.delta,
            e.top_width_cm,
            e.top_width_stderr_cm
        );
    }
    Ok(())
}

/// `shearzone figure`.
pub fn figure(a: FigureArgs) -> Result<()> {
    let term = Terminal::new(a.engine.quiet);
    let FigureName::Fig5 = a.name;
    let out = a.out.unwrap_or_else(|| PathBuf::from("results/fig5"));
    let mut backend = open(&a.engine, &term)?;
    let panels = study::fig5::fig5(
        &out,
        a.force,
        a.realizations,
        a.figure_format,
        backend.as_mut(),
        &term,
    )?;
    if a.json.json {
        let v = serde_json::json!({
            "figure": "fig5",
            "out": out.display().to_string(),
            "panels": panels,
        });
        say!("{}", json(&v)?);
        return Ok(());
    }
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
    let list = crate::backend::gpu::list_adapters();
    if a.json.json {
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
    let entry = |name: &str, about: &str| serde_json::json!({"name": name, "description": about});
    match a.action {
        None if a.json => {
            let list: Vec<_> = PRESETS.iter().map(|(n, d, _)| entry(n, d)).collect();
            say!("{}", serde_json::Value::Array(list));
        }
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
            if a.json {
                let about = PRESETS.iter().find(|p| p.0 == name).map_or("", |p| p.1);
                let mut v = entry(&name, about);
                v["toml"] = text.into();
                say!("{v}");
            } else {
                print!("{text}");
            }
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
    if a.model {
        return bench_model(&a, &configs);
    }
    let backends: &[BackendChoice] = match a.backend {
        BenchBackend::Cpu => &[BackendChoice::Cpu],
        BenchBackend::Gpu => &[BackendChoice::Gpu],
        BenchBackend::All => &[BackendChoice::Cpu, BackendChoice::Gpu],
    };
    if !a.json.json {
        say!(
            "{:<22} {:<34} {:>8} {:>8} {:>7} {:>10} {:>12}",
            "config",
            "backend",
            "nodes",
            "bonds",
            "threads",
            "rate",
            "us/real."
        );
    }
    let quiet = Terminal::new(true);
    for (label, sc) in &configs {
        for &b in backends {
            for &t in &a.threads {
                let spec = study::EngineSpec {
                    choice: b,
                    threads: t,
                    adapter: a.adapter.clone(),
                    device_weights: a.device_weights,
                    devices: None,
                };
                let mut be = study::open_backend(&spec, &quiet)?;
                let r = crate::study::bench::bench(label, sc, be.as_mut(), a.realizations)?;
                if a.json.json {
                    say!(
                        "{}",
                        serde_json::to_string(&r).map_err(|e| Error::Runtime(e.to_string()))?
                    );
                } else {
                    say!(
                        "{:<22} {:<34} {:>8} {:>8} {:>7} {:>10} {:>12.1}",
                        r.config,
                        r.backend_detail,
                        grouped(r.nodes as u64),
                        grouped(r.bonds as u64),
                        r.threads,
                        rate(r.realizations_per_s),
                        r.us_per_realization
                    );
                }
            }
        }
    }
    Ok(())
}

/// `shearzone bench --model`: the twin's counters and the device estimates.
fn bench_model(a: &BenchArgs, configs: &[(String, Scenario)]) -> Result<()> {
    use crate::backend::twin::model;
    let devices = a
        .devices
        .iter()
        .map(|d| {
            model::device(d).ok_or_else(|| {
                Error::scenario("--device", d, format!("one of {}", model::device_names()))
            })
        })
        .map(|d| {
            d.map(|d| model::DeviceSpec {
                host_threads: a.host_threads.unwrap_or(d.host_threads),
                ..*d
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let devices: Vec<&model::DeviceSpec> = devices.iter().collect();
    let n = a.realizations.min(8);
    for (label, sc) in configs {
        let r = model::model_report(label, sc, n, &devices, a.alternatives);
        if a.json.json {
            say!(
                "{}",
                serde_json::to_string(&r).map_err(|e| Error::Runtime(e.to_string()))?
            );
            continue;
        }
        let p0 = &r.variants[0].profile;
        say!(
            "{label}: {} nodes, {} bonds, twin of shaders/solve.wgsl, mean of {} realizations",
            p0.nodes,
            p0.bonds,
            p0.realizations
        );
        say!(
            "per realization; busiest = the busiest lane's relaxations summed over rounds, /round its mean per round; scatter/contig = weight reads"
        );
        say!(
            "{:<16} {:>6} {:>7} {:>9} {:>8} {:>8} {:>8} {:>7} {:>9} {:>8} {:>8} {:>9} {:>9}",
            "variant",
            "delta",
            "rounds",
            "relax",
            "won",
            "atomics",
            "busiest",
            "/round",
            "warp-slot",
            "scatter",
            "contig",
            "graph kB",
            "wt kB"
        );
        for v in &r.variants {
            let p = &v.profile;
            let m = |f: fn(&crate::backend::twin::Counters) -> u64| p.mean(f);
            say!(
                "{:<16} {:>6.4} {:>7.0} {:>9.0} {:>8.0} {:>8.0} {:>8.0} {:>7.1} {:>9.0} {:>8.0} {:>8.0} {:>9.1} {:>9.1}",
                p.label,
                p.options.delta,
                m(|c| c.rounds),
                m(|c| c.relaxations),
                m(|c| c.relaxations_won),
                m(|c| c.atomics()),
                m(|c| c.busiest_lane),
                m(|c| c.busiest_lane) / m(|c| c.rounds).max(1.0),
                m(|c| c.warp_relaxations),
                m(|c| c.weight_reads_scattered),
                m(|c| c.weight_reads_contiguous),
                m(|c| c.graph_bytes) / 1e3,
                m(|c| c.weight_bytes) / 1e3
            );
        }
        let builds = match p0.host.lattice_builds_per_s {
            Some(r) => format!(
                "lattice draws built at {r:.1}/s, one per {} realizations",
                p0.redraw_every
            ),
            None => "a fixed lattice, built once".to_owned(),
        };
        let threads: Vec<String> = devices
            .iter()
            .map(|d| match d.host_threads {
                0 => format!("{} this machine's cores", d.name),
                t => format!("{} {t}", d.name),
            })
            .collect();
        say!(
            "estimates (first order, docs/gpu.md §10; per host thread here: host weights generated and copied at {:.0} M/s, {builds}; host threads of the modelled machine: {}):",
            p0.host.weights_per_s / 1e6,
            threads.join(", ")
        );
        say!(
            "{:<16} {:<9} {:<8} {:<9} {:>4} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:<16}",
            "variant",
            "device",
            "weights",
            "memory",
            "wg/SM",
            "lat. us",
            "issue us",
            "dram us",
            "link us",
            "host us",
            "(builds)",
            "real./s",
            "bound"
        );
        for v in &r.variants {
            for e in &v.estimates {
                say!(
                    "{:<16} {:<9} {:<8} {:<9} {:>4} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.0} {:<16}",
                    v.profile.label,
                    e.device,
                    weights_label(e),
                    memory_label(e),
                    e.resident_per_sm,
                    e.latency_us,
                    e.issue_us,
                    e.dram_us,
                    e.link_us,
                    e.host_us,
                    e.build_us,
                    e.realizations_per_s,
                    e.bound
                );
            }
        }
        // What would let the device's bound bind, for the kernel as built.
        for e in &r.variants[0].estimates {
            if let Some(every) = e.redraw_every_to_unbind {
                let device_us = e.latency_us.max(e.issue_us).max(e.dram_us).max(e.link_us);
                say!(
                    "kernel on {} with {} weights ({} memory): the lattice draws bind; lattice.redraw_every >= {every} would let the device's bound ({:.0} real./s) bind, at the price of fewer independent lattices per realization (docs/studies.md, width scaling)",
                    e.device,
                    weights_label(e),
                    memory_label(e),
                    1e6 / device_us.max(1e-12)
                );
            }
        }
    }
    Ok(())
}

/// Where an estimate's weights come from, as the model table names it.
fn weights_label(e: &crate::backend::twin::model::Estimate) -> &'static str {
    if e.device_weights { "device" } else { "host" }
}

/// Where an estimate keeps the distances, as the model table names it.
fn memory_label(e: &crate::backend::twin::model::Estimate) -> &'static str {
    if e.in_workgroup {
        "workgroup"
    } else {
        "storage"
    }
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

/// `shearzone completions SHELL`: the completion script on stdout.
pub fn completions(a: CompletionsArgs) -> Result<()> {
    use clap::CommandFactory as _;
    let mut cmd = crate::program::cli::Cli::command();
    let mut buf = Vec::new();
    clap_complete::generate(a.shell, &mut cmd, "shearzone", &mut buf);
    write_stdout(&buf)
}

/// `shearzone man`: shearzone.1 on stdout, or one page per command in --out.
pub fn man(a: ManArgs) -> Result<()> {
    use clap::CommandFactory as _;
    let cmd = crate::program::cli::Cli::command();
    match a.out {
        Some(dir) => {
            std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
            clap_mangen::generate_to(cmd, &dir).map_err(|e| Error::io(&dir, e))?;
            say!("manual pages -> {}", dir.display());
            Ok(())
        }
        None => {
            let mut buf = Vec::new();
            clap_mangen::Man::new(cmd)
                .render(&mut buf)
                .map_err(|e| Error::io("<man page>", e))?;
            write_stdout(&buf)
        }
    }
}

/// Bytes on stdout; a closed pipe ends the output quietly.
fn write_stdout(bytes: &[u8]) -> Result<()> {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(bytes) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(Error::io("<stdout>", e)),
        _ => Ok(()),
    }
}
