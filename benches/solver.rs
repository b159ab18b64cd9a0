//! Criterion benches of one realization's stages on the two reference graphs:
//! square8 128×128 (the scipy comparison graph) and the paper-scale isotropic
//! lattice (refraction preset, ~7.6 k nodes). `shearzone bench` measures whole
//! ensembles; these separate weight generation, the solve and path tracing.
//! When a GPU adapter exists (`SHEARZONE_ADAPTER` filters by name), the GPU
//! backend is timed on chunks of realizations of the same graphs.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use shearzone::engine::lattice::Lattice;
use shearzone::engine::medium::Medium;
use shearzone::engine::path::{Path, trace};
use shearzone::engine::solver::{Dial, Dijkstra, Solver};
use shearzone::scenario::regular::lattice_scenario;
use shearzone::scenario::{LatticeKind, Scenario};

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

/// One lattice draw of each kind on the refraction cell (paper spacing
/// a = 0.05 cm): the graph with its noise-free costs and its crossing table,
/// what a builder thread makes per draw. The isotropic draw changes with
/// the index (points, Delaunay, second neighbours); the regular lattices are
/// the same for every index, and are built anew only once per run.
///
/// With the program's allocator settings (`program::tune_allocator`), as a
/// builder thread of `shearzone` runs.
fn lattice_build(c: &mut Criterion) {
    use shearzone::engine::raster::{Crossings, Grid};
    #[cfg(feature = "cli")]
    shearzone::program::tune_allocator();
    let mut g = c.benchmark_group("lattice/build");
    if std::env::var_os("CI").is_some() {
        g.sample_size(10);
    }
    for kind in LatticeKind::ALL {
        let sc = Scenario::preset("refraction", &[format!("lattice.kind=\"{}\"", kind.name())])
            .expect("valid preset");
        let grid = Grid::new(&sc);
        let mut index = 0u64;
        g.bench_function(kind.name(), |b| {
            b.iter(|| {
                index += 1;
                let l = Lattice::build(&sc, index);
                Crossings::new(&l, &grid).cells.len()
            })
        });
    }
    g.finish();
}

/// The floor under an isotropic draw: the triangulation of a paper draw's
/// points (refraction, 7 560 points) by the two Delaunay crates the builder
/// uses — delaunator (its fast path, before the exactness certificate) and
/// spade (the fallback, exact) — alone. A draw cannot cost less than the
/// faster of them while the triangulation comes from a crate
/// (docs/gpu.md §10.3).
fn triangulation(c: &mut Criterion) {
    use spade::{DelaunayTriangulation, Point2, Triangulation};
    let sc = Scenario::preset("refraction", &[]).expect("valid preset");
    let draws: Vec<Vec<[f64; 2]>> = (0..16).map(|i| Lattice::build(&sc, i).pos).collect();
    let mut g = c.benchmark_group("lattice/triangulation");
    if std::env::var_os("CI").is_some() {
        g.sample_size(10);
    }
    let mut i = 0;
    g.bench_function("delaunator", |b| {
        b.iter(|| {
            i += 1;
            let points: Vec<delaunator::Point> = (draws[i % draws.len()].iter())
                .map(|p| delaunator::Point { x: p[0], y: p[1] })
                .collect();
            delaunator::triangulate(&points).triangles.len()
        })
    });
    g.bench_function("spade", |b| {
        b.iter(|| {
            i += 1;
            let points: Vec<Point2<f64>> = (draws[i % draws.len()].iter())
                .map(|p| Point2::new(p[0], p[1]))
                .collect();
            let t =
                DelaunayTriangulation::<Point2<f64>>::bulk_load(points).expect("distinct points");
            t.num_undirected_edges()
        })
    });
    g.finish();
}

/// The cost of one checkpoint (accumulator to bytes, CRC-32, fsync of the
/// state and the manifest) for the refraction preset at N = 10 000 and at
/// N = 10⁶ (the largest N whose exits are stored): divide by the checkpoint
/// interval for the fraction of a run's time it costs.
fn checkpoint(c: &mut Criterion) {
    use shearzone::engine::ensemble::Accumulator;
    use shearzone::engine::raster::Grid;
    use shearzone::study::checkpoint::Checkpoint;
    let mut g = c.benchmark_group("checkpoint");
    g.sample_size(10);
    let dir = std::env::temp_dir().join(format!("shearzone-bench-{}", std::process::id()));
    for n in [10_000u64, 1_000_000] {
        let sc = Scenario::preset("refraction", &[])
            .expect("valid preset")
            .derive(|s| s.ensemble.realizations = n)
            .expect("valid N");
        let acc = Accumulator::new(&sc, Grid::new(&sc));
        let ck = Checkpoint::at(dir.join(format!("n{n}")));
        let mut done = 0;
        g.bench_function(BenchmarkId::new("save", format!("refraction-N{n}")), |b| {
            b.iter(|| {
                done += 1;
                ck.save(&sc, &acc, &(0..n), done).expect("checkpoint saved");
            })
        });
    }
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The GPU backend on chunks of realizations (needs the `gpu` feature).
#[cfg(feature = "gpu")]
mod gpu_chunks {
    use super::*;
    use shearzone::backend::gpu::adapter;
    use shearzone::backend::{Backend, GpuBackend, GpuOptions, Job};
    use shearzone::engine::draw::prepare;
    use shearzone::engine::ensemble::Accumulator;
    use shearzone::engine::raster::Grid;

    /// Realizations per GPU iteration: enough to fill a chunk on a real GPU,
    /// few enough for a software adapter.
    fn gpu_chunk() -> u64 {
        if std::env::var_os("CI").is_some() {
            8
        } else {
            256
        }
    }

    pub fn gpu(c: &mut Criterion) {
        // The tests' adapter rule: SHEARZONE_ADAPTER, else hardware, else software.
        let opts = GpuOptions {
            adapter: adapter::env_filter(),
            software_fallback: true,
            ..GpuOptions::default()
        };
        let mut gpu = match GpuBackend::new(&opts) {
            Ok(g) => g,
            Err(e) => {
                eprintln!("skipping GPU benches: {e}");
                return;
            }
        };
        let mut g = c.benchmark_group("gpu-chunk");
        g.sample_size(10);
        let n = gpu_chunk();
        g.throughput(criterion::Throughput::Elements(n));
        for (name, sc) in graphs() {
            let sc = sc
                .derive(|s| {
                    s.ensemble.realizations = n;
                    s.ensemble.batches = 1;
                })
                .expect("valid bench scenario");
            let grid = Grid::new(&sc);
            let p = prepare(&sc, &grid, 0);
            let medium = Medium::new(&sc);
            let job = Job {
                lattice: &p.lattice,
                crossings: &p.crossings,
                medium: &medium,
            };
            g.bench_function(BenchmarkId::new("host-weights", name), |b| {
                b.iter(|| {
                    let acc = Accumulator::new(&sc, grid);
                    gpu.run(job, 0..n, &acc, &|_| {}).expect("GPU run");
                    acc.finish().realizations
                })
            });
        }
        g.finish();
    }
}

#[cfg(feature = "gpu")]
criterion_group!(
    benches,
    stages,
    lattice_build,
    triangulation,
    checkpoint,
    gpu_chunks::gpu
);
#[cfg(not(feature = "gpu"))]
criterion_group!(benches, stages, lattice_build, triangulation, checkpoint);
criterion_main!(benches);
