//! Criterion benches of one realization's stages on the two reference graphs:
//! square8 128×128 (the scipy comparison graph) and the paper-scale isotropic
//! lattice (refraction preset, ~7.6 k nodes). `shearzone bench` measures whole
//! ensembles; these separate weight generation, the solve and path tracing.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use shearzone::bench::lattice_scenario;
use shearzone::lattice::Lattice;
use shearzone::medium::Medium;
use shearzone::path::{Path, trace};
use shearzone::scenario::{LatticeKind, Scenario};
use shearzone::solver::{Dial, Dijkstra, Solver};

fn graphs() -> Vec<(&'static str, Scenario)> {
    vec![
        (
            "square8-128x128",
            lattice_scenario(LatticeKind::Square8, 128, 128).expect("valid bench lattice"),
        ),
        (
            "isotropic-paper",
            Scenario::preset("refraction", &[]).expect("valid preset"),
        ),
    ]
}

fn stages(c: &mut Criterion) {
    let mut g = c.benchmark_group("realization");
    if std::env::var_os("CI").is_some() {
        g.sample_size(10);
    }
    for (name, sc) in graphs() {
        let lat = Lattice::build(&sc, 0);
        let medium = Medium::new(&sc);
        let mut w = vec![0f32; lat.bonds.len()];
        let mut k = 0u64;
        g.bench_function(BenchmarkId::new("weights", name), |b| {
            b.iter(|| {
                k += 1;
                medium.fill_weights(k, &lat.base_cost, &mut w);
            })
        });
        medium.fill_weights(1, &lat.base_cost, &mut w);
        let mut dij = Dijkstra::new();
        g.bench_function(BenchmarkId::new("dijkstra", name), |b| {
            b.iter(|| dij.solve(&lat, &w).len())
        });
        let mut dial = Dial::new();
        g.bench_function(BenchmarkId::new("dial", name), |b| {
            b.iter(|| dial.solve(&lat, &w).len())
        });
        let mut path = Path::default();
        g.bench_function(BenchmarkId::new("solve+trace", name), |b| {
            b.iter(|| {
                let d = dij.solve(&lat, &w);
                trace(&lat, &w, d, &mut path).map(|()| path.exit)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
