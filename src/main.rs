//! The `shearzone` binary: parses the command line, calls the library, prints
//! results and errors. Exit codes: 0 success, 2 bad scenario or usage, 1
//! runtime failure.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use shearzone::app::sweep::{SweepSpec, parse_values, run_sweep, write_sweep};
use shearzone::app::{self, BackendChoice, RunOptions};
use shearzone::bench::{bench, lattice_scenario};
use shearzone::cli::{
    BenchBackend, Cli, Command, EngineArgs, FigureName, PresetAction, ScenarioArgs,
};
use shearzone::scenario::{LatticeKind, PRESETS, preset_text};
use shearzone::{Error, Result, Scenario};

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

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            if e.is_input_error() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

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

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            scenario,
            realizations,
            seed,
            out,
            force,
            engine,
        } => {
            let quiet = engine.quiet;
            let mut extra = Vec::new();
            if let Some(n) = realizations {
                extra.push(format!("ensemble.realizations={n}"));
            }
            if let Some(s) = seed {
                if s > i64::MAX as u64 {
                    return Err(Error::scenario(
                        "--seed",
                        s,
                        "a seed <= 9223372036854775807",
                    ));
                }
                extra.push(format!("ensemble.seed={s}"));
            }
            let sc = load(&scenario, &extra)?;
            if scenario.scenario.is_none() && scenario.preset.is_none() && !quiet {
                eprintln!("no scenario given: running the `refraction` preset");
            }
            let out = out.unwrap_or_else(|| PathBuf::from("results").join(&sc.name));
            let opts = RunOptions {
                engine: engine.spec(),
                force,
            };
            let (_, s) = app::run(&sc, &out, &opts)?;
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
        Command::Continuum { scenario, json } => {
            let sc = load(&scenario, &[])?;
            let sol = shearzone::refraction::prediction(&sc).ok_or_else(|| {
                Error::Usage(format!(
                    "scenario `{}` has no noise-free solution: it needs a base material and at \
                     most one half-plane region, and a path inside the cell",
                    sc.name
                ))
            })?;
            if json {
                say!(
                    "{}",
                    serde_json::to_string_pretty(&sol)
                        .map_err(|e| Error::Runtime(e.to_string()))?
                );
            } else {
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
            }
            Ok(())
        }
        Command::Sweep {
            scenario,
            param,
            values,
            gravity,
            fixed_geometry,
            realizations,
            out,
            force,
            engine,
        } => {
            let sc = load(&scenario, &realizations_override(realizations))?;
            let spec = SweepSpec {
                param,
                values: parse_values(&values)?,
                gravity,
                auto_geometry: !fixed_geometry,
            };
            let out =
                out.unwrap_or_else(|| PathBuf::from("results").join(format!("sweep-{}", sc.name)));
            shearzone::output::check_target(&out, force)?;
            let mut backend = open(&engine)?;
            let rows = run_sweep(&sc, &spec, backend.as_mut(), engine.quiet)?;
            let ratio = shearzone::refraction::friction_ratio(&sc);
            write_sweep(&out, force, &spec, ratio, &rows)?;
            for r in &rows {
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
        Command::Calibrate {
            scenario,
            target_top_width,
            iterations,
            realizations,
            engine,
        } => {
            let sc = load(&scenario, &realizations_override(realizations))?;
            let mut backend = open(&engine)?;
            let cal = shearzone::app::calibrate::calibrate(
                &sc,
                target_top_width,
                iterations,
                backend.as_mut(),
                engine.quiet,
            )?;
            say!(
                "{}",
                serde_json::to_string_pretty(&cal).map_err(|e| Error::Runtime(e.to_string()))?
            );
            Ok(())
        }
        Command::Figure {
            name,
            out,
            realizations,
            force,
            engine,
        } => {
            let FigureName::Fig5 = name;
            let out = out.unwrap_or_else(|| PathBuf::from("results/fig5"));
            let mut backend = open(&engine)?;
            let panels = shearzone::app::fig5::fig5(
                &out,
                force,
                realizations,
                backend.as_mut(),
                engine.quiet,
            )?;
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
        Command::Devices { json } => {
            let list = shearzone::backend::gpu::list_adapters();
            if json {
                say!(
                    "{}",
                    serde_json::to_string_pretty(&list)
                        .map_err(|e| Error::Runtime(e.to_string()))?
                );
            } else if list.is_empty() {
                say!("no GPU adapters found (is a Vulkan driver installed?)");
            } else {
                for a in &list {
                    let l = &a.limits;
                    say!("{}", a.short());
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
        Command::Presets { action } => {
            match action {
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
        Command::Bench {
            scenario,
            lattice,
            size,
            backend,
            adapter,
            threads,
            device_weights,
            realizations,
            json,
        } => {
            let mut configs = Vec::new();
            if let (Some(kind), Some(size)) = (lattice, size) {
                let k = LatticeKind::from_name(&kind).ok_or_else(|| {
                    Error::scenario(
                        "--lattice",
                        &kind,
                        "one of isotropic, triangular12, square8, square16, square32",
                    )
                })?;
                let (nx, ny) = parse_size(&size)?;
                configs.push((format!("{kind} {nx}x{ny}"), lattice_scenario(k, nx, ny)?));
            } else if scenario.scenario.is_some() || scenario.preset.is_some() {
                let sc = load(&scenario, &[])?;
                configs.push((sc.name.clone(), sc));
            } else {
                configs.push((
                    "square8 128x128".into(),
                    lattice_scenario(LatticeKind::Square8, 128, 128)?,
                ));
                configs.push(("refraction".into(), Scenario::preset("refraction", &[])?));
            }
            let backends: &[BackendChoice] = match backend {
                BenchBackend::Cpu => &[BackendChoice::Cpu],
                BenchBackend::Gpu => &[BackendChoice::Gpu],
                BenchBackend::All => &[BackendChoice::Cpu, BackendChoice::Gpu],
            };
            if !json {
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
            for (label, sc) in &configs {
                for &b in backends {
                    for &t in &threads {
                        let mut be = app::open_backend(&app::EngineSpec {
                            choice: b,
                            threads: t,
                            adapter: adapter.clone(),
                            device_weights,
                            quiet: true,
                        })?;
                        let r = bench(label, sc, be.as_mut(), realizations)?;
                        if json {
                            say!(
                                "{}",
                                serde_json::to_string(&r)
                                    .map_err(|e| Error::Runtime(e.to_string()))?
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
    }
}

/// `--realizations N` as a scenario override.
fn realizations_override(n: Option<u64>) -> Vec<String> {
    n.map(|n| vec![format!("ensemble.realizations={n}")])
        .unwrap_or_default()
}

fn open(engine: &EngineArgs) -> Result<Box<dyn shearzone::backend::Backend>> {
    app::open_backend(&engine.spec())
}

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
