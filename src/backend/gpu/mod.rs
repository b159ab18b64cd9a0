//! GPU backend: near–far Bellman–Ford, one workgroup per realization, the
//! path traced and rasterized on the device (wgpu 30, WGSL).
//!
//! Input: a work list ([`Work`]: lattices, their crossing tables and
//! media, each with a realization range) and [`GpuOptions`]. Output: the
//! same integers in the [`Accumulator`] as the CPU backend adds — crossing
//! differences per batch, exits and flagged realizations — bit for bit, or
//! a typed [`GpuError`]. Why the two backends agree exactly is argued in
//! docs/gpu.md, next to the near–far kernel and the memory variants.
//!
//! This module is the façade: [`GpuBackend`] opens the device, lets the
//! plan size the lattices of a work list (a [`GpuPlan`]: memory variant, Δ,
//! chunk size, room for packed lattices and accumulator regions; one plan
//! serves many random draws) and allocates what the plan says; `chunk` then
//! packs several lattices per dispatch behind a job table ([`layout`]).
//! The rooms behind it:
//! - `adapter`: which adapter to open ([`adapter::preferred`]);
//! - `options`: every knob, in [`GpuOptions`];
//! - `plan`: the sizing rules, pure functions of limits, sizes and options;
//! - `shader`: WGSL sources, bind group layouts, the pipeline cache;
//! - `slot`: the device buffers of one chunk;
//! - `chunk`: cut the work list → upload → submit → read back → merge, two
//!   chunks in flight;
//! - `error`: wgpu's failures as [`GpuError`] values;
//! - [`layout`]: the Rust mirrors of the WGSL structs.
//!
//! With [`GpuOptions::device_weights`] the kernel runs the same Philox
//! generator itself (`shaders/weights_device.wgsl`), so nothing is uploaded
//! per chunk; a test checks the weights bit for bit.

pub mod adapter;
mod chunk;
mod error;
pub mod layout;
mod options;
mod plan;
pub mod rules;
mod shader;
mod slot;

use std::ops::Range;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::Serialize;

use super::{Backend, Job, Work, WorkFor, check_targets};
use crate::engine::ensemble::Accumulator;
use crate::error::{Error, Result};
use crate::threads::Pool;
use shader::{PipelineKey, Pipelines};
use slot::{SLOTS, Slot, SlotSizes};

pub use adapter::{AdapterLimits, AdapterReport, hardware_adapter_available, list_adapters};
pub use error::GpuError;
pub use options::{GpuOptions, LaneWork, MemoryVariant};
pub use plan::GpuPlan;
pub use rules::DEFAULT_DELTA_FACTOR;
pub use rules::{AdapterClass, PlanRule};
pub use shader::{
    LANES_ARC_WGSL, LANES_NODE_WGSL, MEMORY_STORAGE_WGSL, MEMORY_WORKGROUP_WGSL, SOLVE_WGSL,
    WEIGHTS_DEVICE_WGSL, WEIGHTS_HOST_WGSL, WORKGROUP_SIZE, shader_source,
};

/// Where the time of the GPU backend went, summed over all runs.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct GpuTimings {
    /// Host: generating bond weights (on the pool's threads; wall time of the
    /// weights section, in the share of its thread time spent generating).
    pub generate_s: f64,
    /// Host: handing params, job tables, lattices and weights to the driver
    /// (`write_buffer`: a copy into staging memory, for weights on the
    /// pool's threads and counted as the rest of the weights section's wall
    /// time; the DMA itself runs on the device queue).
    pub upload_s: f64,
    /// Host: encoding and submitting chunks.
    pub submit_s: f64,
    /// Device: solve passes, from timestamp queries if `solve_timestamps`,
    /// else host wall time from submission to completion (overlaps the others).
    pub solve_s: f64,
    /// True when `solve_s` comes from GPU timestamps.
    pub solve_timestamps: bool,
    /// Host: blocked waiting for the device to finish a chunk.
    pub wait_s: f64,
    /// Host: mapping, copying and merging results.
    pub readback_s: f64,
    /// Host: one-time setup per lattice (packing, pipelines, buffers).
    pub setup_s: f64,
    /// Wall time of all `run` calls.
    pub total_s: f64,
    /// Realizations solved and merged.
    pub realizations: u64,
    /// Chunks submitted and merged.
    pub chunks: u64,
    /// Relaxation rounds summed over realizations (the kernel's barrier steps).
    pub rounds: u64,
    /// Lattices packed, summed over chunks (÷ `chunks`: draws per dispatch).
    pub graphs_packed: u64,
    /// Realizations of the largest dispatch.
    pub max_chunk_realizations: u64,
    /// Lattices of the dispatch that packed the most.
    pub max_chunk_graphs: u64,
    /// Accumulators (sweep points, figure panels) fed, summed over chunks
    /// (÷ `chunks`: points per dispatch).
    pub accumulators_packed: u64,
    /// Accumulators of the dispatch that fed the most.
    pub max_chunk_accumulators: u64,
}

/// State built once per plan (shared by every lattice it covers).
struct Prepared {
    plan: GpuPlan,
    key: PipelineKey,
    slots: Vec<Slot>,
    cells: u32,
}

/// The GPU ensemble solver.
pub struct GpuBackend {
    _instance: wgpu::Instance,
    device: wgpu::Device,
    queue: wgpu::Queue,
    report: AdapterReport,
    opts: GpuOptions,
    /// First asynchronous device error (validation, out of memory, loss).
    error: Arc<Mutex<Option<GpuError>>>,
    /// Set once a run failed after submitting work: the device state is unknown.
    poisoned: Option<GpuError>,
    query_set: Option<wgpu::QuerySet>,
    timestamp_period_ns: f64,
    pipelines: Pipelines,
    prepared: Option<Prepared>,
    /// Counts `run_many` calls: a slot's packed lattices are named by
    /// (call, lattice addresses), which are stable within one call only.
    epoch: u64,
    timings: GpuTimings,
    /// Most host bytes per weights `write_buffer` (HOST_PIECE_BYTES; smaller in tests).
    piece_bytes: u64,
    /// Fault injection for tests: fail once this many chunks were merged.
    fail_after_chunks: Option<u64>,
    /// The host's computing threads (weights, packing, uploads, planning,
    /// read-back and merging): the run's shared pool, or one of its own.
    /// The thread that calls `run_for` only waits, for the pool or for the
    /// device (`poll`).
    pool: Pool,
}

impl GpuBackend {
    /// Opens the adapter chosen by `opts` and creates a device with the
    /// adapter's own limits, with a pool of `opts.threads` host threads of
    /// its own ([`Pool::with_threads`]). Errors: [`GpuError::InvalidOption`]
    /// for a bad option, [`GpuError::NoAdapter`] when no adapter qualifies
    /// (also one with fewer storage buffers per shader stage than the kernel
    /// binds), [`GpuError::Other`] when the device cannot be created (all as
    /// [`Error::Gpu`]); [`Error::Runtime`] when the host threads cannot
    /// start, [`Error::Option`] for a malformed `SLURM_CPUS_PER_TASK`.
    pub fn new(opts: &GpuOptions) -> Result<Self> {
        opts.validate()?;
        let pool = Pool::with_threads(opts.threads)?;
        GpuBackend::with_pool(opts, pool)
    }

    /// [`GpuBackend::new`] on `pool`, the run's shared pool (`opts.threads`
    /// is kept in the options but sizes nothing: the pool is `pool`).
    pub fn with_pool(opts: &GpuOptions, pool: Pool) -> Result<Self> {
        opts.validate()?;
        let instance = adapter::instance();
        let adapter = adapter::select(&instance, opts)?;
        let report = AdapterReport::of(&adapter);
        let wanted = wgpu::Features::TIMESTAMP_QUERY;
        let features = adapter.features() & wanted;
        let limits = adapter.limits();
        // An adapter that cannot bind even the workgroup variant's storage
        // buffers could open but never run (so `auto` takes the CPU).
        let needed = plan::storage_buffers(true);
        if limits.max_storage_buffers_per_shader_stage < needed {
            return Err(GpuError::NoAdapter {
                reason: format!(
                    "{} allows {} storage buffers per shader stage \
                     (max_storage_buffers_per_shader_stage); the kernel binds at least {needed}",
                    report.short(),
                    limits.max_storage_buffers_per_shader_stage
                ),
            }
            .into());
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("shearzone"),
            required_features: features,
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| GpuError::other(format!("cannot open {}", report.short()), e))?;
        let error: Arc<Mutex<Option<GpuError>>> = Arc::new(Mutex::new(None));
        {
            let slot = error.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut g) = slot.lock() {
                    g.get_or_insert_with(|| {
                        GpuError::from_wgpu("device error outside an error scope", &e, None)
                    });
                }
            }));
            let slot = error.clone();
            device.set_device_lost_callback(move |reason, msg| {
                // `Destroyed` is our own drop; only report real losses.
                if reason != wgpu::DeviceLostReason::Destroyed
                    && let Ok(mut g) = slot.lock()
                {
                    g.get_or_insert_with(|| GpuError::DeviceLost {
                        detail: format!("{reason:?}: {msg}"),
                    });
                }
            });
        }
        let timestamps = device.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let query_set = timestamps.then(|| {
            device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("shearzone solve timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: 2 * SLOTS as u32,
            })
        });
        let pipelines = Pipelines::new(&device);
        let timestamp_period_ns = f64::from(queue.get_timestamp_period());
        Ok(GpuBackend {
            _instance: instance,
            device,
            queue,
            report,
            opts: opts.clone(),
            error,
            poisoned: None,
            query_set,
            timestamp_period_ns,
            pipelines,
            prepared: None,
            epoch: 0,
            timings: GpuTimings {
                solve_timestamps: timestamps,
                ..Default::default()
            },
            piece_bytes: chunk::HOST_PIECE_BYTES,
            fail_after_chunks: None,
            pool,
        })
    }

    /// Re-tunes an open backend (a benchmark trying several Δ, the memory
    /// variants or device weights on one device) without reopening it.
    /// `opts` is validated first; `opts.adapter` and
    /// `opts.software_fallback` must equal the ones the backend was opened
    /// with (open a new backend for another adapter). The next run plans its
    /// lattice afresh; compiled pipelines are kept. Errors as
    /// [`GpuOptions::validate`], [`GpuError::InvalidOption`] for another
    /// adapter, [`Error::Runtime`] when new host threads cannot start; on
    /// error the backend keeps its old options. Another `opts.threads`
    /// gives the backend a pool of its own of that many threads.
    pub fn reconfigure(&mut self, opts: &GpuOptions) -> Result<()> {
        opts.validate()?;
        if (&opts.adapter, opts.software_fallback)
            != (&self.opts.adapter, self.opts.software_fallback)
        {
            return Err(GpuError::InvalidOption {
                option: "adapter",
                value: format!("{:?}", opts.adapter),
                allowed: format!(
                    "the adapter of an open backend is fixed ({}); open a new backend",
                    self.report.short()
                ),
            }
            .into());
        }
        if opts.threads != self.opts.threads {
            self.pool = Pool::with_threads(opts.threads)?;
        }
        if *opts != self.opts {
            self.prepared = None;
        }
        self.opts = opts.clone();
        Ok(())
    }

    /// The options in effect.
    pub fn options(&self) -> &GpuOptions {
        &self.opts
    }

    /// The adapter in use.
    pub fn adapter(&self) -> AdapterReport {
        self.report.clone()
    }

    /// Time split summed over all runs so far.
    pub fn timings(&self) -> GpuTimings {
        self.timings.clone()
    }

    /// Clears the time split (e.g. after a warm-up run).
    pub fn reset_timings(&mut self) {
        self.timings = GpuTimings {
            solve_timestamps: self.timings.solve_timestamps,
            ..Default::default()
        };
    }

    /// The plan rule of the adapter in use ([`rules`]): the defaults the
    /// plan takes where the options leave a choice open.
    pub fn rule(&self) -> &'static PlanRule {
        rules::rule_for(&self.report)
    }

    /// The plan in use (after the first `run`).
    pub fn plan(&self) -> Option<GpuPlan> {
        self.prepared.as_ref().map(|p| p.plan.clone())
    }

    /// Device memory held in buffers (bytes), for the benchmark report.
    pub fn memory_bytes(&self) -> u64 {
        let Some(p) = &self.prepared else { return 0 };
        p.slots.iter().map(Slot::bytes).sum::<u64>()
    }

    fn take_error(&self) -> Option<GpuError> {
        self.error.lock().ok().and_then(|mut g| g.take())
    }

    /// Refuses work after an earlier failure, and reports the first
    /// asynchronous device error since the last check.
    fn check_device(&self) -> Result<(), GpuError> {
        if let Some(p) = &self.poisoned {
            return Err(GpuError::Unusable {
                earlier: Box::new(p.clone()),
            });
        }
        match self.take_error() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Plans for lattices of `sizes` on grids of at most `cells` cells
    /// ([`plan`](GpuPlan)), builds the pipeline and allocates (or reuses)
    /// the chunk slots the plan asks for. A no-op when the current plan
    /// covers the sizes ([`GpuPlan::covers`]): random draws of a scenario,
    /// and the points of a sweep on grids no larger, share one plan,
    /// pipeline and set of buffers.
    fn prepare(&mut self, sizes: &plan::Sizes, cells: u32) -> Result<(), GpuError> {
        if self
            .prepared
            .as_ref()
            .is_some_and(|p| p.plan.covers(sizes, p.cells))
        {
            return Ok(());
        }
        let t0 = Instant::now();
        let plan = plan::plan(&self.report.limits, self.rule(), sizes, &self.opts)?;
        let key = PipelineKey::of(&plan);
        self.pipelines.compile(&self.device, key)?;
        // Slots are reused when they have the sizes the new plan needs;
        // otherwise the old ones are dropped before the new ones are allocated.
        let reuse = self
            .prepared
            .take()
            .filter(|old| old.slots.iter().all(|s| s.serves(&plan, cells)));
        let slot_bytes = SlotSizes::of(&plan, cells).total();
        let bytes = if reuse.is_some() {
            0
        } else {
            SLOTS as u64 * slot_bytes
        };
        let (device, layout) = (&self.device, self.pipelines.layout(&plan)?);
        let timestamps = self.query_set.is_some();
        let slots = error::scoped(
            device,
            "allocating GPU buffers",
            Some(bytes),
            || match reuse {
                Some(old) => old.slots,
                None => (0..SLOTS)
                    .map(|_| Slot::new(device, layout, &plan, cells, timestamps))
                    .collect(),
            },
        )?;
        self.timings.setup_s += t0.elapsed().as_secs_f64();
        self.prepared = Some(Prepared {
            plan,
            key,
            slots,
            cells,
        });
        Ok(())
    }
}

impl Backend for GpuBackend {
    fn describe(&self) -> String {
        let mut s = format!("gpu ({})", self.report.short());
        if let Some(p) = self.plan() {
            s = format!(
                "gpu ({}; distances in {} memory, {} realizations per chunk)",
                self.report.short(),
                if p.in_workgroup {
                    "workgroup"
                } else {
                    "storage"
                },
                p.batch
            );
        }
        s
    }

    fn name(&self) -> &'static str {
        "gpu"
    }

    fn details(&self) -> serde_json::Value {
        serde_json::json!({
            "adapter": self.report,
            "rule": self.rule(),
            "plan": self.plan(),
            "timings": self.timings,
            "gpu_memory_bytes": self.memory_bytes(),
        })
    }

    fn reset_timings(&mut self) {
        GpuBackend::reset_timings(self);
    }

    fn threads(&self) -> usize {
        self.pool.threads()
    }

    fn pool(&self) -> Option<&Pool> {
        Some(&self.pool)
    }

    fn preferred_work(&self) -> u64 {
        self.plan().map_or(1, |p| u64::from(p.batch))
    }

    fn run(
        &mut self,
        job: Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.run_many(&[Work { job, range }], acc, progress)
    }

    /// Packs the list's lattices into shared dispatches (docs/gpu.md §7).
    fn run_many(
        &mut self,
        work: &[Work<'_>],
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        self.run_for(&WorkFor::all_to_first(work), &[acc], progress)
    }

    /// Packs the list's lattices, media and accumulators into shared
    /// dispatches (docs/gpu.md §7.3).
    fn run_for(
        &mut self,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        let t0 = Instant::now();
        check_targets(work, accs.len())?;
        self.check_device()?;
        let total = work
            .iter()
            .map(|w| w.work.range.end.saturating_sub(w.work.range.start))
            .sum();
        let mut merged = 0u64;
        let mut submitted = false;
        let out = self.run_chunks(work, accs, progress, &mut merged, &mut submitted);
        self.timings.total_s += t0.elapsed().as_secs_f64();
        out.map_err(|cause| {
            if submitted {
                // Work was submitted: buffers may still be mapped or in use,
                // and the device state is unknown. Refuse further runs.
                self.poisoned = Some(cause.clone());
            }
            Error::Gpu(GpuError::Interrupted {
                merged,
                total,
                cause: Box::new(cause),
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::backend::CpuBackend;
    use crate::engine::lattice::Lattice;
    use crate::engine::medium::Medium;
    use crate::engine::raster::{Crossings, Grid};

    /// A GPU backend on the test adapter (the rule of tests/it/common/gpu.rs:
    /// `SHEARZONE_ADAPTER`, else hardware, else software), or None.
    fn test_backend(batch: u32) -> Option<GpuBackend> {
        let require = std::env::var("SHEARZONE_REQUIRE_GPU").is_ok_and(|v| v == "1");
        let opts = GpuOptions {
            adapter: adapter::env_filter(),
            software_fallback: true,
            batch: Some(batch),
            ..GpuOptions::default()
        };
        match GpuBackend::new(&opts) {
            Ok(g) => Some(g),
            Err(e) if !require => {
                use std::io::Write;
                let _ = writeln!(std::io::stderr(), "skipping: no GPU adapter ({e})");
                None
            }
            Err(e) => panic!("SHEARZONE_REQUIRE_GPU=1 but: {e}"),
        }
    }

    struct Small {
        sc: Scenario,
        lattice: Lattice,
        grid: Grid,
        crossings: Crossings,
        medium: Medium,
    }

    fn small(n: u64) -> Small {
        let o: Vec<String> = [
            "lattice.kind=\"square8\"",
            "cell.width_cm=1.2",
            "cell.height_cm=1.0",
            "ensemble.batches=2",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("ensemble.realizations={n}")])
        .collect();
        let sc = Scenario::preset("refraction", &o).unwrap();
        let lattice = Lattice::build(&sc, 0);
        let grid = Grid::new(&sc);
        let crossings = Crossings::new(&lattice, &grid);
        let medium = Medium::new(&sc);
        Small {
            sc,
            lattice,
            grid,
            crossings,
            medium,
        }
    }

    impl Small {
        fn job(&self) -> Job<'_> {
            Job {
                lattice: &self.lattice,
                crossings: &self.crossings,
                medium: &self.medium,
            }
        }
    }

    /// Weights uploaded in pieces smaller than a chunk land at the right
    /// offsets: GPU equals CPU with pieces of 3, 3 and 1 realizations in
    /// 7-realization chunks (one host thread, so the pieces are cut by
    /// `piece_bytes` and not spread over threads).
    #[test]
    fn weights_uploaded_in_pieces_match_the_cpu() {
        let Some(mut gpu) = test_backend(7) else {
            return;
        };
        let one_thread = GpuOptions {
            threads: 1,
            ..gpu.options().clone()
        };
        gpu.reconfigure(&one_thread).unwrap();
        let t = small(16);
        let job = t.job();
        gpu.piece_bytes = 3 * 4 * t.lattice.bonds.len() as u64;
        let (sc, grid) = (&t.sc, t.grid);
        let (a, b) = (Accumulator::new(sc, grid), Accumulator::new(sc, grid));
        CpuBackend::new(1)
            .unwrap()
            .run(job, 0..16, &a, &|_| {})
            .unwrap();
        gpu.run(job, 0..16, &b, &|_| {}).unwrap();
        let (a, b) = (a.finish(), b.finish());
        assert_eq!(a.realizations, 16);
        assert_eq!(a.right_counts, b.right_counts);
        assert_eq!(a.exits, b.exits);
    }

    /// The kernel's Philox weights equal `Medium::fill_weights` bit for bit
    /// (realizations 2^32 - 3 .. 2^32 + 2: the 64-bit counter carry too).
    #[test]
    fn device_weights_equal_the_host_generator() {
        let Some(mut gpu) = test_backend(5) else {
            return;
        };
        let opts = GpuOptions {
            device_weights: true,
            ..gpu.options().clone()
        };
        gpu.reconfigure(&opts).unwrap();
        let t = small(16);
        let n_bonds = t.lattice.bonds.len();
        let first = (1u64 << 32) - 3;
        let sc =
            t.sc.derive(|s| s.ensemble.realizations = first + 5)
                .unwrap();
        let acc = Accumulator::new(&sc, t.grid);
        gpu.run(t.job(), first..first + 5, &acc, &|_| {}).unwrap();
        assert!(gpu.plan().unwrap().device_weights);
        // The last chunk ran in slot 0: read its weights back.
        let prep = gpu.prepared.as_ref().unwrap();
        let bytes = (5 * 4 * n_bonds) as u64;
        let rb = slot::buffer(
            &gpu.device,
            "test readback",
            bytes,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        let mut enc = gpu.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(&prep.slots[0].weights, 0, &rb, 0, bytes);
        gpu.queue.submit([enc.finish()]);
        rb.slice(..).map_async(wgpu::MapMode::Read, |r| r.unwrap());
        gpu.device
            .poll(wgpu::PollType::wait_indefinitely())
            .unwrap();
        let got: Vec<u32> =
            bytemuck::pod_collect_to_vec(&rb.slice(..bytes).get_mapped_range().unwrap());
        let mut want = vec![0f32; n_bonds];
        for j in 0..5 {
            t.medium
                .fill_weights(first + j as u64, &t.lattice.base_cost, &mut want);
            let want: Vec<u32> = want.iter().map(|w| w.to_bits()).collect();
            let row = &got[j * n_bonds..(j + 1) * n_bonds];
            let bad = row.iter().zip(&want).filter(|(a, b)| a != b).count();
            assert_eq!(
                bad,
                0,
                "realization {}: {bad} of {n_bonds} weights differ",
                first + j as u64
            );
        }
    }

    /// Lattices of similar size reuse the chunk buffers (only the graph and
    /// bind groups change) and still match the CPU.
    #[test]
    fn similar_lattices_reuse_chunk_buffers_and_match_the_cpu() {
        let Some(mut gpu) = test_backend(7) else {
            return;
        };
        let o: Vec<String> = [
            "cell.width_cm=1.2",
            "cell.height_cm=1.0",
            "ensemble.realizations=14",
            "ensemble.batches=2",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let sc = Scenario::preset("refraction", &o).unwrap();
        let grid = Grid::new(&sc);
        let medium = Medium::new(&sc);
        let draws = [1, 0, 1, 0].map(|i| Lattice::build(&sc, i));
        assert_ne!(draws[0].pos, draws[1].pos);
        let mut reused = 0;
        let mut last: Option<wgpu::Buffer> = None;
        for lattice in &draws {
            let crossings = Crossings::new(lattice, &grid);
            let job = Job {
                lattice,
                crossings: &crossings,
                medium: &medium,
            };
            let (a, b) = (Accumulator::new(&sc, grid), Accumulator::new(&sc, grid));
            CpuBackend::new(1)
                .unwrap()
                .run(job, 0..14, &a, &|_| {})
                .unwrap();
            gpu.run(job, 0..14, &b, &|_| {}).unwrap();
            let (a, b) = (a.finish(), b.finish());
            assert_eq!(a.right_counts, b.right_counts);
            assert_eq!(a.exits, b.exits);
            let w = gpu.prepared.as_ref().unwrap().slots[0].weights.clone();
            reused += usize::from(last.as_ref() == Some(&w));
            last = Some(w);
        }
        assert!(
            reused >= 1,
            "the larger draw's buffers serve the smaller one"
        );
    }

    /// A failure mid-run keeps what was merged, says how much, and leaves
    /// the backend refusing further work instead of reusing unknown state.
    #[test]
    fn a_failure_keeps_the_merged_chunks_and_reports_them() {
        let Some(mut gpu) = test_backend(5) else {
            return;
        };
        let t = small(24);
        gpu.fail_after_chunks = Some(2);
        let acc = Accumulator::new(&t.sc, t.grid);
        let done = std::sync::atomic::AtomicU64::new(0);
        let err = gpu
            .run(t.job(), 0..24, &acc, &|n| {
                done.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
            })
            .unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(
                &err,
                Error::Gpu(GpuError::Interrupted {
                    merged: 10,
                    total: 24,
                    ..
                })
            ),
            "{msg}"
        );
        assert!(msg.contains("injected failure"), "{msg}");
        assert!(msg.contains("10 of 24 realizations"), "{msg}");
        assert_eq!(done.into_inner(), 10);
        // The two merged chunks are realizations 0..10, exactly as on the CPU.
        let cpu = Accumulator::new(&t.sc, t.grid);
        CpuBackend::new(1)
            .unwrap()
            .run(t.job(), 0..10, &cpu, &|_| {})
            .unwrap();
        let (cpu, got) = (cpu.finish(), acc.finish());
        assert_eq!(got.realizations + got.flagged.len() as u64, 10);
        assert_eq!(cpu.right_counts, got.right_counts);
        gpu.fail_after_chunks = None;
        let again = gpu.run(t.job(), 0..24, &Accumulator::new(&t.sc, t.grid), &|_| {});
        assert!(
            matches!(&again, Err(Error::Gpu(GpuError::Unusable { .. }))),
            "{again:?}"
        );
        assert!(again.is_err_and(|e| e.to_string().contains("unusable")));
    }

    /// A failure in a work list of many draws keeps a prefix: the merged
    /// chunks are realizations 0..10 of the list (two chunks of 5 spanning
    /// draws of 3), exactly the CPU's integers for them.
    #[test]
    fn a_failure_in_a_mixed_work_list_keeps_a_prefix() {
        let Some(mut gpu) = test_backend(5) else {
            return;
        };
        let o: Vec<String> = [
            "cell.width_cm=1.2",
            "cell.height_cm=1.0",
            "ensemble.realizations=20",
            "ensemble.batches=2",
            "lattice.redraw_every=3",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let sc = Scenario::preset("refraction", &o).unwrap();
        let grid = Grid::new(&sc);
        let medium = Medium::new(&sc);
        let preps: Vec<_> = (0..7)
            .map(|i| crate::engine::draw::prepare(&sc, &grid, i))
            .collect();
        let work = |end: u64| -> Vec<Work<'_>> {
            preps
                .iter()
                .enumerate()
                .map(|(i, p)| Work {
                    job: Job {
                        lattice: &p.lattice,
                        crossings: &p.crossings,
                        medium: &medium,
                    },
                    range: (3 * i as u64).min(end)..(3 * i as u64 + 3).min(end),
                })
                .collect()
        };
        gpu.fail_after_chunks = Some(2);
        let acc = Accumulator::new(&sc, grid);
        let err = gpu.run_many(&work(20), &acc, &|_| {}).unwrap_err();
        assert!(
            matches!(
                &err,
                Error::Gpu(GpuError::Interrupted {
                    merged: 10,
                    total: 20,
                    ..
                })
            ),
            "{err}"
        );
        assert_eq!(acc.solved(), 10);
        let cpu = Accumulator::new(&sc, grid);
        CpuBackend::new(1)
            .unwrap()
            .run_many(&work(10), &cpu, &|_| {})
            .unwrap();
        assert_eq!(
            cpu.to_bytes(),
            acc.to_bytes(),
            "the same integers, byte for byte"
        );
        assert!(gpu.timings().max_chunk_graphs >= 2);
    }

    /// Re-tuning keeps the device, refuses another adapter or a bad Δ
    /// (keeping the old options), and the next run follows the new options.
    #[test]
    fn reconfigure_validates_and_replans() {
        let Some(mut gpu) = test_backend(4) else {
            return;
        };
        let t = small(8);
        let acc = Accumulator::new(&t.sc, t.grid);
        gpu.run(t.job(), 0..8, &acc, &|_| {}).unwrap();
        let before = gpu.options().clone();
        let delta = gpu.plan().unwrap().delta;
        let bad = GpuOptions {
            delta_factor: Some(0.0),
            ..before.clone()
        };
        assert!(matches!(
            gpu.reconfigure(&bad),
            Err(Error::Gpu(GpuError::InvalidOption {
                option: "delta_factor",
                ..
            }))
        ));
        let other = GpuOptions {
            adapter: Some("no-such-adapter-zq".into()),
            ..before.clone()
        };
        assert!(matches!(
            gpu.reconfigure(&other),
            Err(Error::Gpu(GpuError::InvalidOption {
                option: "adapter",
                ..
            }))
        ));
        assert_eq!(gpu.options(), &before);
        let quarter = GpuOptions {
            delta_factor: Some(before.delta_factor.unwrap_or(gpu.rule().delta_factor) / 4.0),
            batch: Some(3),
            ..before.clone()
        };
        gpu.reconfigure(&quarter).unwrap();
        assert!(gpu.plan().is_none(), "the old plan is dropped");
        let b = Accumulator::new(&t.sc, t.grid);
        gpu.run(t.job(), 0..8, &b, &|_| {}).unwrap();
        let plan = gpu.plan().unwrap();
        assert_eq!(plan.delta, delta / 4.0);
        assert_eq!(plan.batch, 3);
        let (a, b) = (acc.finish(), b.finish());
        assert_eq!(a.right_counts, b.right_counts, "Δ never changes results");
        assert_eq!(a.exits, b.exits);
    }
}
