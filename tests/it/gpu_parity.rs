//! GPU parity: the same lattice, medium and realization range on the GPU
//! and CPU backends give identical ensembles — crossing counts per batch,
//! exits bit for bit, flagged realizations — on every lattice family, both
//! pressure laws, both memory variants and chunk sizes that do not divide N.
//!
//! Needs an adapter (lavapipe is enough); see tests/it/common/gpu.rs for the
//! skip rule. Sizes are tiny: lavapipe is 100–300× slower than the CPU.

use std::ops::Range;

use crate::common;

use common::gpu::{Setup, backend, backend_with, options, square_overrides};
use shearzone::Error;
use shearzone::backend::gpu::{
    GpuBackend, GpuError, GpuOptions, LaneWork, MemoryVariant, adapter, hardware_adapter_available,
    list_adapters,
};
use shearzone::backend::{Backend, CpuBackend};
use shearzone::engine::ensemble::EnsembleResult;
use shearzone::engine::lattice::Lattice;
use shearzone::engine::solver::{Dial, Solver};

/// Small refraction cells (24 × 20 nodes at a = 0.05 cm), 24 realizations in 5 batches.
fn small(kind: &str, law: &str) -> Vec<String> {
    vec![
        format!("lattice.kind=\"{kind}\""),
        format!("pressure.law=\"{law}\""),
        "cell.width_cm=1.2".into(),
        "cell.height_cm=1.0".into(),
        "lattice.spacing_cm=0.05".into(),
        "ensemble.realizations=24".into(),
        "ensemble.batches=5".into(),
    ]
}

/// The scenario, lattice 0 and medium of [`small`].
fn small_setup(kind: &str, law: &str) -> Setup {
    Setup::new(
        &small(kind, law)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    )
}

fn cpu_result(s: &Setup, range: Range<u64>) -> EnsembleResult {
    let acc = s.accumulator();
    let mut cpu = CpuBackend::new(2).unwrap();
    cpu.run(s.job(), range, &acc, &|_| {}).unwrap();
    acc.finish()
}

fn gpu_result(gpu: &mut GpuBackend, s: &Setup, range: Range<u64>) -> EnsembleResult {
    gpu_runs(gpu, s, std::slice::from_ref(&range))
}

fn gpu_runs(gpu: &mut GpuBackend, s: &Setup, ranges: &[Range<u64>]) -> EnsembleResult {
    let acc = s.accumulator();
    let done = std::sync::atomic::AtomicU64::new(0);
    for r in ranges {
        gpu.run(s.job(), r.clone(), &acc, &|n| {
            done.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
        })
        .unwrap_or_else(|e| panic!("gpu run failed: {e}"));
    }
    let expected: u64 = ranges.iter().map(|r| r.end - r.start).sum();
    assert_eq!(
        done.into_inner(),
        expected,
        "progress reports every realization once"
    );
    acc.finish()
}

/// Field-by-field equality (exits compared as bits: flagged ones are NaN).
fn assert_same(cpu: &EnsembleResult, gpu: &EnsembleResult, what: &str) {
    assert_eq!(cpu.realizations, gpu.realizations, "{what}: realizations");
    assert_eq!(cpu.flagged, gpu.flagged, "{what}: flagged");
    assert_eq!(cpu.right_counts, gpu.right_counts, "{what}: counts");
    let bits = |r: &EnsembleResult| {
        r.exits
            .as_ref()
            .map(|e| e.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
    };
    assert_eq!(bits(cpu), bits(gpu), "{what}: exits");
    assert_eq!(
        cpu.exit_histogram, gpu.exit_histogram,
        "{what}: exit histogram"
    );
    // Bits, so that the NaN mean of an empty batch compares equal.
    let stats = |r: &EnsembleResult| {
        r.batch_exits
            .iter()
            .chain([&r.exit])
            .map(|b| (b.n, b.mean_cm.to_bits(), b.std_cm.to_bits()))
            .collect::<Vec<_>>()
    };
    assert_eq!(stats(cpu), stats(gpu), "{what}: exit statistics");
}

/// Guards against a vacuous comparison: the run must have produced paths
/// that cross the grid and exits that vary between realizations.
fn assert_nontrivial(r: &EnsembleResult, n: u64) {
    assert_eq!(r.realizations + r.flagged.len() as u64, n);
    assert!(r.realizations > 0);
    let total = r.total_right_counts();
    assert!(total.iter().any(|&c| c > 0) && total.iter().any(|&c| c < r.realizations));
    let exits = r.exits.as_ref().unwrap();
    assert!(
        exits.iter().any(|&y| y != exits[0]),
        "exits do not vary: {exits:?}"
    );
}

fn parity(kind: &str, law: &str, memory: MemoryVariant, batch: u32) {
    let Some(mut gpu) = backend(memory, Some(batch)) else {
        return;
    };
    let s = small_setup(kind, law);
    let n = s.sc.ensemble.realizations;
    let cpu = cpu_result(&s, 0..n);
    let got = gpu_result(&mut gpu, &s, 0..n);
    let what = format!("{kind}/{law}/{memory:?}/batch {batch}");
    assert_nontrivial(&cpu, n);
    assert_same(&cpu, &got, &what);
    let plan = gpu.plan().unwrap();
    assert_eq!(
        plan.in_workgroup,
        memory == MemoryVariant::Workgroup,
        "{what}"
    );
    assert_eq!(plan.batch, batch);
    let t = gpu.timings();
    assert_eq!(t.realizations, n);
    assert!(t.chunks >= n.div_ceil(u64::from(batch)), "{t:?}");
    assert!(t.rounds >= n, "every realization takes at least one round");
    assert!(gpu.memory_bytes() > 0);
}

#[test]
fn isotropic_hydrostatic_workgroup() {
    parity("isotropic", "hydrostatic", MemoryVariant::Workgroup, 7);
}

#[test]
fn isotropic_uniform_storage() {
    parity("isotropic", "uniform", MemoryVariant::Storage, 7);
}

#[test]
fn triangular_hydrostatic_storage() {
    parity("triangular12", "hydrostatic", MemoryVariant::Storage, 5);
}

#[test]
fn triangular_uniform_workgroup() {
    parity("triangular12", "uniform", MemoryVariant::Workgroup, 7);
}

#[test]
fn square_uniform_workgroup() {
    parity("square8", "uniform", MemoryVariant::Workgroup, 7);
}

#[test]
fn square_hydrostatic_storage() {
    parity("square8", "hydrostatic", MemoryVariant::Storage, 7);
}

fn noiseless(kind: &str) -> Vec<String> {
    let mut o = small(kind, "uniform");
    // ξ = 1 + δ·v rounds to exactly 1 in f32 for δ = 1e-8: all weights are c0.
    o.push("noise.delta=1e-8".into());
    o
}

#[test]
fn exact_ties_follow_the_same_rule() {
    // Without noise every realization is the same medium and equal-cost
    // paths abound (square and triangular stencils, uniform pressure): the
    // exit and predecessor tie rules decide the path, and must agree.
    let Some(mut gpu) = backend(MemoryVariant::Workgroup, Some(5)) else {
        return;
    };
    for kind in ["square8", "triangular12"] {
        let s = Setup::new(
            &noiseless(kind)
                .iter()
                .map(String::as_str)
                .collect::<Vec<_>>(),
        );
        let cpu = cpu_result(&s, 0..24);
        assert_eq!(cpu.realizations, 24, "{kind}");
        let got = gpu_result(&mut gpu, &s, 0..24);
        assert_same(&cpu, &got, &format!("{kind} without noise"));
    }
}

#[test]
fn automatic_choices_and_split_runs_match_the_cpu() {
    // Auto variant and chunk size; the range split over three runs, one of
    // them crossing batch boundaries, on one backend (lattice cached).
    let Some(mut gpu) = backend(MemoryVariant::Auto, None) else {
        return;
    };
    let s = small_setup("isotropic", "hydrostatic");
    let ranges = [0..3, 3..17, 17..24];
    let cpu = cpu_result(&s, 0..24);
    let got = gpu_runs(&mut gpu, &s, &ranges);
    assert_same(&cpu, &got, "auto, split runs");
    let plan = gpu.plan().unwrap();
    assert!(
        plan.in_workgroup,
        "a 480-node lattice fits workgroup memory"
    );
    assert!(
        plan.batch >= 24,
        "automatic chunks hold a small ensemble: {}",
        plan.batch
    );
    assert!(gpu.describe().contains(&gpu.adapter().name));
    assert_eq!(gpu.name(), "gpu");
}

#[test]
fn square_64_matches_the_cpu_in_both_variants() {
    // A 64² square8 lattice (4096 nodes, 16 KiB of distances) with 8
    // realizations, in both variants, on one lattice switched in between.
    let mut o = square_overrides(64, 0.05);
    o.push("ensemble.realizations=8".into());
    o.push("ensemble.batches=3".into());
    let s = Setup::new(&o.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(s.lattice.nodes(), 64 * 64);
    let cpu = cpu_result(&s, 0..8);
    assert_nontrivial(&cpu, 8);
    for memory in [MemoryVariant::Workgroup, MemoryVariant::Storage] {
        let Some(mut gpu) = backend(memory, Some(3)) else {
            return;
        };
        let got = gpu_result(&mut gpu, &s, 0..8);
        assert_same(&cpu, &got, &format!("square 64², {memory:?}"));
    }
}

#[test]
fn unreachable_sinks_are_flagged_like_the_cpu() {
    // Remove every bond that touches the top row: no realization has an
    // exit, both backends flag all of them and count nothing.
    let Some(mut gpu) = backend(MemoryVariant::Auto, Some(4)) else {
        return;
    };
    let base = small_setup("square8", "uniform");
    let l = &base.lattice;
    let keep: Vec<usize> = (0..l.bonds.len())
        .filter(|&b| {
            l.bonds[b]
                .iter()
                .all(|&v| l.sink_rank[v as usize] == shearzone::engine::lattice::NOT_SINK)
        })
        .collect();
    assert!(keep.len() < l.bonds.len());
    let cut = Lattice::from_graph(
        l.kind,
        l.spacing,
        l.pos.clone(),
        keep.iter().map(|&b| l.bonds[b]).collect(),
        keep.iter().map(|&b| l.base_cost[b]).collect(),
        l.source,
        l.sinks.clone(),
    );
    let s = Setup::with_lattice(base.sc.clone(), cut);
    let cpu = cpu_result(&s, 0..24);
    assert_eq!(cpu.flagged, (0..24).collect::<Vec<u64>>());
    let got = gpu_result(&mut gpu, &s, 0..24);
    assert_same(&cpu, &got, "no exit");
    assert!(got.total_right_counts().iter().all(|&c| c == 0));
}

#[test]
fn a_lattice_too_large_for_workgroup_memory_is_a_clear_error() {
    let Some(mut gpu) = backend(MemoryVariant::Workgroup, Some(2)) else {
        return;
    };
    let limit = gpu.adapter().limits.max_compute_workgroup_storage_size as usize;
    // A square lattice with more nodes than 4-byte words fit in the limit.
    let l = ((limit / 4) as f64).sqrt().ceil() as usize + 2;
    let mut o = square_overrides(l, 0.05);
    o.push("ensemble.realizations=4".into());
    o.push("ensemble.batches=1".into());
    let s = Setup::new(&o.iter().map(String::as_str).collect::<Vec<_>>());
    let acc = s.accumulator();
    match gpu.run(s.job(), 0..4, &acc, &|_| {}) {
        Err(Error::Gpu(e)) => {
            assert!(
                matches!(e.cause(), GpuError::TooLarge { limit: l, .. } if *l == limit as u64),
                "{e:?}"
            );
            assert!(
                matches!(
                    e,
                    GpuError::Interrupted {
                        merged: 0,
                        total: 4,
                        ..
                    }
                ),
                "{e:?}"
            );
            let msg = e.to_string();
            assert!(msg.contains("workgroup memory"), "{msg}");
            assert!(msg.contains(&limit.to_string()), "{msg}");
            assert!(msg.contains("0 of 4 realizations"), "{msg}");
        }
        other => panic!("expected Error::Gpu, got {other:?}"),
    }
    // Nothing was submitted, so the backend is still usable.
    let small = small_setup("square8", "uniform");
    let acc = small.accumulator();
    gpu.run(small.job(), 0..2, &acc, &|_| {})
        .expect("backend usable after a refused lattice");
}

#[test]
fn an_oversized_batch_is_refused() {
    let Some(mut gpu) = backend(MemoryVariant::Storage, Some(u32::MAX)) else {
        return;
    };
    let s = small_setup("square8", "uniform");
    let acc = s.accumulator();
    match gpu.run(s.job(), 0..24, &acc, &|_| {}) {
        Err(Error::Gpu(e)) => {
            assert!(
                matches!(
                    e.cause(),
                    GpuError::BatchTooLarge {
                        batch: u32::MAX,
                        ..
                    }
                ),
                "{e:?}"
            );
            let msg = e.to_string();
            assert!(msg.contains("too large"), "{msg}");
        }
        other => panic!("expected Error::Gpu, got {other:?}"),
    }
}

#[test]
fn an_unknown_adapter_name_is_no_adapter() {
    // Needs no driver: with none installed the message says so.
    let r = GpuBackend::new(&GpuOptions {
        adapter: Some("no-such-adapter-zq".into()),
        ..Default::default()
    });
    match r {
        Err(Error::Gpu(GpuError::NoAdapter { reason })) => assert!(
            reason.contains("no-such-adapter-zq") || reason.contains("no adapter"),
            "{reason}"
        ),
        Err(e) => panic!("expected NoAdapter, got {e}"),
        Ok(_) => panic!("an adapter matched a made-up name"),
    }
}

#[test]
fn adapter_reports_are_consistent() {
    let all = list_adapters();
    assert_eq!(hardware_adapter_available(), all.iter().any(|a| a.hardware));
    for a in &all {
        let json = serde_json::to_string(a).unwrap();
        assert!(
            json.contains("max_compute_workgroup_storage_size"),
            "{json}"
        );
        assert!(!a.name.is_empty());
    }
    // The backend opens the adapter the shared rule names.
    match adapter::preferred(&options(MemoryVariant::Auto, None)) {
        Ok(want) => {
            let Some(gpu) = backend(MemoryVariant::Auto, None) else {
                return;
            };
            let chosen = gpu.adapter();
            assert!(all.iter().any(|a| a.name == chosen.name));
            assert_eq!((&chosen.name, &chosen.backend), (&want.name, &want.backend));
            assert!(chosen.limits.max_compute_invocations_per_workgroup >= 256);
        }
        Err(e) => assert!(matches!(e, GpuError::NoAdapter { .. }), "{e:?}"),
    }
}

#[test]
fn device_generated_weights_match_the_cpu() {
    // The stretch mode: Philox runs in the kernel, nothing is uploaded per
    // chunk. Same ensembles as the CPU on every family, both variants.
    for (kind, law, memory) in [
        ("isotropic", "hydrostatic", MemoryVariant::Workgroup),
        ("isotropic", "uniform", MemoryVariant::Storage),
        ("triangular12", "hydrostatic", MemoryVariant::Workgroup),
        ("square8", "uniform", MemoryVariant::Storage),
    ] {
        let Some(mut gpu) = backend_with(&GpuOptions {
            device_weights: true,
            ..options(memory, Some(7))
        }) else {
            return;
        };
        let s = small_setup(kind, law);
        let cpu = cpu_result(&s, 0..24);
        assert_nontrivial(&cpu, 24);
        let got = gpu_result(&mut gpu, &s, 0..24);
        assert!(gpu.plan().unwrap().device_weights);
        assert_eq!(gpu.timings().generate_s, 0.0, "no host generation");
        assert_same(
            &cpu,
            &got,
            &format!("device weights, {kind}/{law}/{memory:?}"),
        );
    }
}

#[test]
fn a_fixed_exit_matches_the_cpu() {
    // One sink (cell.exit_cm): every realization must end there, on both
    // backends, with the same crossing counts.
    let Some(mut gpu) = backend(MemoryVariant::Workgroup, Some(7)) else {
        return;
    };
    let mut o = small("isotropic", "uniform");
    o.push("cell.exit_cm=0.3".into());
    let s = Setup::new(&o.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(s.lattice.sinks.len(), 1);
    let n = s.sc.ensemble.realizations;
    let cpu = cpu_result(&s, 0..n);
    let got = gpu_result(&mut gpu, &s, 0..n);
    assert_eq!(cpu.realizations, n);
    let exits = cpu.exits.as_ref().unwrap();
    assert!(
        exits.iter().all(|&y| (f64::from(y) - 0.3).abs() < 0.026),
        "{exits:?}"
    );
    assert_same(&cpu, &got, "fixed exit");
}

/// Isotropic draws redrawn every 7 realizations, N = 45 (not a multiple of
/// 7), 3 batches: many lattice draws and batches per chunk.
fn mixed() -> shearzone::Scenario {
    let mut o = small("isotropic", "hydrostatic");
    o.extend([
        "ensemble.realizations=45".into(),
        "ensemble.batches=3".into(),
        "lattice.redraw_every=7".into(),
    ]);
    shearzone::Scenario::preset("refraction", &o).unwrap()
}

/// The work list of realizations `range` of `sc`: one item per draw.
fn work_list<'a>(
    sc: &shearzone::Scenario,
    preps: &'a [shearzone::engine::draw::Prepared],
    medium: &'a shearzone::engine::medium::Medium,
    range: Range<u64>,
) -> Vec<shearzone::backend::Work<'a>> {
    let per = sc.redraw_every();
    preps
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let i = i as u64;
            let r = range.start.max(i * per)..range.end.min((i + 1) * per);
            (r.start < r.end).then_some(shearzone::backend::Work {
                job: shearzone::backend::Job {
                    lattice: &p.lattice,
                    crossings: &p.crossings,
                    medium,
                },
                range: r,
            })
        })
        .collect()
}

/// One GPU call with a work list of many draws: chunks mix lattices and
/// batches, in both memory variants, with host and device weights, and a
/// split of the range into two calls; every integer equals the CPU's.
#[test]
fn mixed_lattice_chunks_match_the_cpu() {
    let sc = mixed();
    let grid = shearzone::engine::raster::Grid::new(&sc);
    let medium = shearzone::engine::medium::Medium::new(&sc);
    let n = sc.ensemble.realizations;
    let preps: Vec<_> = (0..n.div_ceil(7))
        .map(|i| shearzone::engine::draw::prepare(&sc, &grid, i))
        .collect();
    assert_ne!(preps[0].lattice.pos, preps[1].lattice.pos);
    let cpu = {
        let acc = shearzone::engine::ensemble::Accumulator::new(&sc, grid);
        CpuBackend::new(2)
            .unwrap()
            .run_many(&work_list(&sc, &preps, &medium, 0..n), &acc, &|_| {})
            .unwrap();
        acc.finish()
    };
    assert_nontrivial(&cpu, n);
    use LaneWork::{Arc, Node};
    use MemoryVariant::{Storage, Workgroup};
    for (memory, device_weights, lanes) in [
        (Workgroup, false, Node),
        (Workgroup, true, Node),
        (Storage, false, Node),
        (Storage, true, Node),
        (Workgroup, true, Arc),
        (Storage, false, Arc),
    ] {
        // 16 per chunk: a chunk spans three or four draws.
        let Some(mut gpu) = backend_with(&GpuOptions {
            device_weights,
            lanes: Some(lanes),
            ..options(memory, Some(16))
        }) else {
            return;
        };
        let what = format!("mixed/{memory:?}/device weights {device_weights}/{lanes:?}");
        let whole = 0..n;
        let splits: [&[Range<u64>]; 2] = [std::slice::from_ref(&whole), &[0..20, 20..n]];
        for split in splits {
            let acc = shearzone::engine::ensemble::Accumulator::new(&sc, grid);
            let done = std::sync::atomic::AtomicU64::new(0);
            for r in split {
                gpu.run_many(&work_list(&sc, &preps, &medium, r.clone()), &acc, &|k| {
                    done.fetch_add(k, std::sync::atomic::Ordering::Relaxed);
                })
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            }
            assert_eq!(done.into_inner(), n, "{what}: progress");
            assert_same(&cpu, &acc.finish(), &format!("{what}/{split:?}"));
        }
        let t = gpu.timings();
        assert!(t.max_chunk_graphs >= 3, "{what}: {t:?}");
        assert_eq!(t.max_chunk_realizations, 16, "{what}: {t:?}");
        assert!(t.graphs_packed > t.chunks, "{what}: {t:?}");
    }
}

/// Two scenarios (the points of a sweep) in one work list: different Δ,
/// cell height (so different grids and lattices), batch counts and N. The
/// list interleaves their items, so chunks mix media, accumulators and
/// grids; every accumulator must hold, byte for byte, what a run of its own
/// scenario alone gives on the CPU — on the CPU's `run_for` too, in both
/// memory variants, with host and device weights.
#[test]
fn mixed_scenario_chunks_match_the_cpu() {
    use shearzone::backend::{Work, WorkFor};
    use shearzone::engine::ensemble::Accumulator;
    let a = mixed();
    let b = a
        .derive(|s| {
            s.noise.delta = 0.3;
            s.cell.height_cm = 1.4;
            s.ensemble.batches = 2;
            s.ensemble.realizations = 30;
        })
        .unwrap();
    let scs = [a, b];
    let grids = scs.each_ref().map(shearzone::engine::raster::Grid::new);
    assert_ne!(grids[0].cells(), grids[1].cells(), "two grids");
    let media = scs.each_ref().map(shearzone::engine::medium::Medium::new);
    assert_ne!(media[0].delta(), media[1].delta(), "two media");
    let preps: Vec<Vec<_>> = (0..2)
        .map(|p| {
            let n = scs[p].ensemble.realizations;
            (0..n.div_ceil(7))
                .map(|i| shearzone::engine::draw::prepare(&scs[p], &grids[p], i))
                .collect()
        })
        .collect();
    // Each scenario alone, on the CPU: the reference bytes.
    let alone: Vec<Vec<u8>> = (0..2)
        .map(|p| {
            let acc = Accumulator::new(&scs[p], grids[p]);
            let n = scs[p].ensemble.realizations;
            CpuBackend::new(2)
                .unwrap()
                .run_many(
                    &work_list(&scs[p], &preps[p], &media[p], 0..n),
                    &acc,
                    &|_| {},
                )
                .unwrap();
            let bytes = acc.to_bytes();
            assert_nontrivial(&acc.finish(), n);
            bytes
        })
        .collect();
    // Interleaved: A 0..20, B 0..15, A 20..45, B 15..30.
    let pieces = [(0, 0..20), (1, 0..15), (0, 20..45), (1, 15..30)];
    let list: Vec<WorkFor<'_>> = pieces
        .iter()
        .flat_map(|(p, r)| {
            work_list(&scs[*p], &preps[*p], &media[*p], r.clone())
                .into_iter()
                .map(move |w: Work<'_>| WorkFor { work: w, acc: *p })
        })
        .collect();
    let run = |backend: &mut dyn Backend, what: &str| {
        let accs = [0, 1].map(|p| Accumulator::new(&scs[p], grids[p]));
        let done = std::sync::atomic::AtomicU64::new(0);
        backend
            .run_for(&list, &[&accs[0], &accs[1]], &|k| {
                done.fetch_add(k, std::sync::atomic::Ordering::Relaxed);
            })
            .unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_eq!(done.into_inner(), 75, "{what}: progress");
        for p in 0..2 {
            assert!(
                accs[p].to_bytes() == alone[p],
                "{what}: scenario {p} differs from its run alone"
            );
        }
    };
    run(&mut CpuBackend::new(2).unwrap(), "cpu run_for");
    // A bad accumulator index is an error, not a panic.
    let bad = [WorkFor {
        work: list[0].work.clone(),
        acc: 2,
    }];
    let acc = Accumulator::new(&scs[0], grids[0]);
    let e = CpuBackend::new(1)
        .unwrap()
        .run_for(&bad, &[&acc], &|_| {})
        .unwrap_err();
    assert!(e.to_string().contains("accumulator 2 of only 1"), "{e}");
    for memory in [MemoryVariant::Workgroup, MemoryVariant::Storage] {
        for device_weights in [false, true] {
            // 16 per chunk: chunks straddle the changes of scenario.
            let Some(mut gpu) = backend_with(&GpuOptions {
                device_weights,
                ..options(memory, Some(16))
            }) else {
                return;
            };
            let what = format!("mixed scenarios/{memory:?}/device weights {device_weights}");
            run(&mut gpu, &what);
            let t = gpu.timings();
            assert_eq!(t.max_chunk_accumulators, 2, "{what}: {t:?}");
            assert!(t.accumulators_packed > t.chunks, "{what}: {t:?}");
            assert_eq!(t.realizations, 75, "{what}: {t:?}");
        }
    }
}

/// Through the run driver: pieces span draws built ahead, the GPU packs
/// them, and the whole ensemble equals the CPU's.
#[cfg(feature = "study")]
#[test]
fn a_run_of_many_draws_matches_the_cpu() {
    let sc = mixed().derive(|s| s.ensemble.realizations = 61).unwrap();
    let Some(mut gpu) = backend(MemoryVariant::Auto, None) else {
        return;
    };
    let obs = shearzone::observer::Silent;
    let (g, gs) = shearzone::study::run_ensemble(&sc, &mut gpu, &obs).unwrap();
    let mut cpu = CpuBackend::new(2).unwrap();
    let (c, cs) = shearzone::study::run_ensemble(&sc, &mut cpu, &obs).unwrap();
    assert_same(&c, &g, "run_ensemble");
    assert_eq!((gs.lattices_drawn, cs.lattices_drawn), (9, 9));
    let t = gpu.timings();
    assert_eq!(t.realizations, 61);
    assert!(t.max_chunk_graphs >= 2, "pieces span draws: {t:?}");
}

/// The workgroup size (a tuning knob of the device check) changes only how
/// the work is spread over invocations, never the integers.
#[test]
fn workgroup_sizes_do_not_change_results() {
    let s = small_setup("isotropic", "hydrostatic");
    let cpu = cpu_result(&s, 0..24);
    assert_nontrivial(&cpu, 24);
    for (wg, memory) in [
        (32, MemoryVariant::Workgroup),
        (64, MemoryVariant::Storage),
        (128, MemoryVariant::Workgroup),
    ] {
        let Some(mut gpu) = backend_with(&GpuOptions {
            workgroup_size: Some(wg),
            ..options(memory, Some(9))
        }) else {
            return;
        };
        let got = gpu_result(&mut gpu, &s, 0..24);
        assert_eq!(gpu.plan().unwrap().workgroup_size, wg);
        assert_same(&cpu, &got, &format!("workgroup size {wg}, {memory:?}"));
    }
}

/// Lane work `Arc` (a round's near nodes queued in workgroup memory, their
/// arcs dealt over all lanes) changes only who relaxes which arc: every
/// family, both memory variants, host and device weights, and queues so
/// small (1 and 4 entries) that most near nodes overflow them and are
/// relaxed by the lane that found them, give the CPU's integers.
#[test]
fn arc_lanes_match_the_cpu() {
    use MemoryVariant::{Storage, Workgroup};
    use shearzone::backend::twin::{self, TwinOptions};
    for (kind, law, memory, device_weights, queue) in [
        ("isotropic", "hydrostatic", Workgroup, false, None),
        ("isotropic", "uniform", Storage, true, None),
        ("triangular12", "hydrostatic", Storage, false, Some(4)),
        ("square8", "uniform", Workgroup, true, Some(1)),
        ("isotropic", "hydrostatic", Storage, true, Some(4)),
    ] {
        let what = format!("arc lanes, {kind}/{law}/{memory:?}/device {device_weights}/{queue:?}");
        let Some(mut gpu) = backend_with(&GpuOptions {
            device_weights,
            lanes: Some(LaneWork::Arc),
            arc_queue: queue,
            ..options(memory, Some(7))
        }) else {
            return;
        };
        let s = small_setup(kind, law);
        let cpu = cpu_result(&s, 0..24);
        assert_nontrivial(&cpu, 24);
        let got = gpu_result(&mut gpu, &s, 0..24);
        let plan = gpu.plan().unwrap();
        assert_eq!(plan.lanes, LaneWork::Arc, "{what}");
        assert_eq!(
            plan.queue_cap,
            queue.unwrap_or(twin::ARC_QUEUE_CAP),
            "{what}"
        );
        assert_same(&cpu, &got, &what);
        if let Some(cap) = queue {
            // The small queue really overflows: the twin (same rounds) finds
            // rounds with more near nodes than it holds.
            let opts = TwinOptions {
                lanes: LaneWork::Arc,
                queue_cap: cap,
                ..TwinOptions::kernel(&s.lattice, shearzone::backend::gpu::DEFAULT_DELTA_FACTOR)
            };
            let mut w = vec![0f32; s.lattice.bonds.len()];
            s.medium.fill_weights(0, &s.lattice.base_cost, &mut w);
            let c = twin::solve(&s.lattice, &w, &opts).counters;
            assert!(
                c.nodes_relaxed > u64::from(cap) * c.rounds,
                "{what}: {} near nodes in {} rounds",
                c.nodes_relaxed,
                c.rounds
            );
        }
    }
}

/// The CPU twin mirrors the kernel's round structure, not only its result:
/// its mean rounds per realization (one legal interleaving of the atomics)
/// agree with the rounds the device reports (another interleaving) to
/// within a few percent, for both workgroup sizes and both lattice kinds.
#[test]
fn the_twin_counts_the_kernels_rounds() {
    use shearzone::backend::twin::{self, TwinOptions};
    for (kind, wg) in [("isotropic", 256), ("square8", 64)] {
        let s = small_setup(kind, "hydrostatic");
        let Some(mut gpu) = backend_with(&GpuOptions {
            workgroup_size: Some(wg),
            ..options(MemoryVariant::Auto, Some(8))
        }) else {
            return;
        };
        gpu.reset_timings();
        let _ = gpu_result(&mut gpu, &s, 0..24);
        let t = gpu.timings();
        let device = t.rounds as f64 / t.realizations as f64;
        let opts = TwinOptions {
            workgroup_size: wg,
            ..TwinOptions::kernel(&s.lattice, shearzone::backend::gpu::DEFAULT_DELTA_FACTOR)
        };
        assert_eq!(opts.delta, gpu.plan().unwrap().delta, "same Δ as the plan");
        let mut w = vec![0f32; s.lattice.bonds.len()];
        let mut rounds = 0;
        for k in 0..24 {
            s.medium.fill_weights(k, &s.lattice.base_cost, &mut w);
            rounds += twin::solve(&s.lattice, &w, &opts).counters.rounds;
        }
        let cpu = rounds as f64 / 24.0;
        eprintln!("{kind} wg {wg}: device {device:.2} rounds, twin {cpu:.2}");
        assert!(
            (cpu - device).abs() <= 0.1 * device + 1.0,
            "{kind} wg {wg}: twin {cpu:.2} rounds per realization, device {device:.2}"
        );
    }
}

/// The validation hook really sees the layer: under `WGPU_VALIDATION=1`
/// (CI's validation pass) a deliberately invalid raw Vulkan call — a buffer
/// of size 0, VUID-VkBufferCreateInfo-size-00912 — must be reported as an
/// error. Without the layer requested there is nothing to prove: skipped.
#[test]
// The one unsafe block of the project: an invalid raw Vulkan call is the
// only way past wgpu's own validation to the layer's.
#[allow(
    unsafe_code,
    reason = "an invalid raw Vulkan call, to prove the layer is heard"
)]
fn validation_errors_are_caught() {
    use common::gpu::validation;
    if !validation::requested() {
        eprintln!("skipping: WGPU_VALIDATION not set");
        return;
    }
    validation::install();
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        force_fallback_adapter: false,
        ..Default::default()
    }))
    .expect("an adapter (lavapipe in CI)");
    let (device, _queue) =
        pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default()))
            .expect("a device");
    let errors = validation::expecting_errors(|| {
        // SAFETY: a raw Vulkan call on the live device; the buffer (if the
        // driver creates one despite the invalid size) is destroyed at once.
        unsafe {
            let hal = device
                .as_hal::<wgpu::hal::api::Vulkan>()
                .expect("the Vulkan backend");
            let raw = hal.raw_device();
            let info = ash::vk::BufferCreateInfo::default()
                .size(0)
                .usage(ash::vk::BufferUsageFlags::STORAGE_BUFFER);
            if let Ok(b) = raw.create_buffer(&info, None) {
                raw.destroy_buffer(b, None);
            }
        }
    });
    assert!(
        errors >= 1,
        "the validation layer reported no error for a zero-sized buffer: \
         is it installed (vulkan-validationlayers) and loaded?"
    );
}

/// True when two bonds of the path cross each other (not at a shared node).
fn crosses_itself(lat: &Lattice, path: &shearzone::engine::path::Path) -> bool {
    let seg = |s: &shearzone::engine::path::Step| {
        let [a, b] = lat.bonds[s.bond as usize];
        (a, b, lat.pos[a as usize], lat.pos[b as usize])
    };
    let orient = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        ((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])).signum()
    };
    let steps = &path.steps;
    for i in 0..steps.len() {
        let (a1, b1, p1, q1) = seg(&steps[i]);
        for s in &steps[i + 1..] {
            let (a2, b2, p2, q2) = seg(s);
            if [a2, b2].contains(&a1) || [a2, b2].contains(&b1) {
                continue;
            }
            if orient(p1, q1, p2) * orient(p1, q1, q2) < 0.0
                && orient(p2, q2, p1) * orient(p2, q2, q1) < 0.0
            {
                return true;
            }
        }
    }
    false
}

/// Strong noise on a coarse isotropic lattice, where some optimal paths
/// cross themselves: the kernel's parity rasterizer (cell marks, rows
/// emitted from the left) gives the CPU's counts bit for bit, in both
/// memory variants.
#[test]
fn self_crossing_paths_match_the_cpu() {
    let o: Vec<String> = [
        "lattice.kind=\"isotropic\"",
        "pressure.law=\"uniform\"",
        "cell.height_cm=2",
        "cell.width_cm=6",
        "lattice.spacing_cm=0.2",
        "noise.delta=0.9",
        "ensemble.realizations=300",
        "ensemble.batches=7",
    ]
    .map(String::from)
    .into();
    let sc = shearzone::Scenario::preset("homogeneous", &o).unwrap();
    let lattice = Lattice::build(&sc, 0);
    let s = Setup::with_lattice(sc, lattice);
    let n = s.sc.ensemble.realizations;
    // The range holds self-crossing paths (else the test proves nothing).
    let (mut w, mut dial, mut path) = (
        vec![0f32; s.lattice.bonds.len()],
        Dial::new(),
        shearzone::engine::path::Path::default(),
    );
    let crossing = (0..n)
        .filter(|&k| {
            s.medium.fill_weights(k, &s.lattice.base_cost, &mut w);
            let d = dial.solve(&s.lattice, &w).to_vec();
            shearzone::engine::path::trace(&s.lattice, &w, &d, &mut path).is_ok()
                && crosses_itself(&s.lattice, &path)
        })
        .count();
    assert!(crossing > 0, "no self-crossing path in 0..{n}");
    let cpu = cpu_result(&s, 0..n);
    assert_nontrivial(&cpu, n);
    for (memory, batch) in [(MemoryVariant::Workgroup, 64), (MemoryVariant::Storage, 37)] {
        let Some(mut gpu) = backend(memory, Some(batch)) else {
            return;
        };
        let got = gpu_result(&mut gpu, &s, 0..n);
        assert_same(&cpu, &got, &format!("self-crossing/{memory:?}"));
    }
}
