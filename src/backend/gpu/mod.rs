//! GPU backend: near–far Bellman–Ford, one workgroup per realization, the
//! path traced and rasterized on the device (wgpu 30, WGSL).
//!
//! Input: a [`Job`] (lattice, crossing table, medium) and a realization
//! range. Output: the same integers in the [`Accumulator`] as the CPU
//! backend adds — crossing differences per batch, exits and flagged
//! realizations — bit for bit (docs/gpu.md §5 explains why that holds).
//!
//! Per lattice the host packs the graph and crossing table into one
//! read-only buffer (uploaded once), picks the memory variant (distances in
//! workgroup memory when they fit, else in a storage slice per workgroup),
//! the near bucket width Δ and the chunk size. Per chunk it generates the
//! bond weights on all cores (the counter-based medium, so they equal the
//! CPU path's), uploads them and dispatches one workgroup per realization;
//! the device writes per realization an exit and a flag, and adds the
//! path's crossing differences into a per-chunk u32 buffer with integer
//! atomics. Two chunk slots are in flight: the host generates and uploads
//! chunk i+1 while the device solves chunk i, and reads back only the small
//! results and the differences of finished chunks.

pub mod adapter;
pub mod layout;

use std::collections::{HashMap, VecDeque};
use std::ops::Range;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::{Backend, Job};
use crate::ensemble::{Accumulator, Tally};
use crate::error::{Error, Result};
use crate::lattice::NOT_SINK;
use layout::{
    FLAG_NO_EXIT, FLAG_NO_PREDECESSOR, FLAG_OK, FLAG_STEP_CAP, GraphImage, Params,
    RealizationResult, bitmap_words, scratch_words,
};

pub use adapter::{AdapterLimits, AdapterReport, hardware_adapter_available, list_adapters};

/// WGSL sources, embedded at build time.
pub const SOLVE_WGSL: &str = include_str!("../../../shaders/solve.wgsl");
/// Workgroup-memory variant of the distance and bitmap accessors.
pub const MEMORY_WORKGROUP_WGSL: &str = include_str!("../../../shaders/memory_workgroup.wgsl");
/// Storage-slice variant of the distance and bitmap accessors.
pub const MEMORY_STORAGE_WGSL: &str = include_str!("../../../shaders/memory_storage.wgsl");

/// The complete solve shader of one memory variant: the variant's accessors
/// followed by the kernel (WGSL declarations are order-independent).
pub fn shader_source(in_workgroup: bool) -> String {
    let memory = if in_workgroup {
        MEMORY_WORKGROUP_WGSL
    } else {
        MEMORY_STORAGE_WGSL
    };
    format!("{memory}\n{SOLVE_WGSL}")
}

/// Invocations per workgroup (the kernel's `WG_SIZE` override).
pub const WORKGROUP_SIZE: u32 = 256;
/// Chunks in flight: one being solved while the next is generated.
const SLOTS: usize = 2;
/// Automatic chunk size: about this many device bytes of weights and scratch
/// per slot (~900 realizations of the paper-scale lattice) ...
const SLOT_BUDGET_BYTES: u64 = 256 << 20;
/// ... but at least this many realizations, so that a chunk fills a large GPU
/// (an H100 holds ~1000 resident 256-invocation workgroups) ...
const MIN_AUTO_BATCH: u64 = 2048;
/// ... as long as a slot stays under this many bytes.
const SLOT_MAX_BYTES: u64 = 2 << 30;
/// Upper bound of the automatic chunk size.
const MAX_AUTO_BATCH: u64 = 1 << 16;
/// Host bytes of weights generated before they are handed to the driver:
/// bounds the host buffer independently of the chunk size.
const HOST_PIECE_BYTES: u64 = 64 << 20;
/// Δ ≈ this many mean bond costs (docs/gpu.md §1.1: 1–2 w̄ is the sweet spot).
pub const DEFAULT_DELTA_FACTOR: f64 = 2.0;
/// Workgroup arrays are sized in steps of this many nodes, so that random
/// lattices of similar size share one compiled pipeline.
const NODE_BUCKET: u32 = 256;
/// Workgroup bytes of the kernel besides the distances and bitmaps
/// (five atomic counters and a vec4), rounded up.
const WG_FIXED_BYTES: u64 = 64;

/// Where a realization's distances and active bitmaps live on the device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum MemoryVariant {
    /// Workgroup memory when the lattice fits the adapter's limit, else storage.
    #[default]
    Auto,
    /// Workgroup memory (an error if the lattice does not fit).
    Workgroup,
    /// A per-workgroup slice of a storage buffer.
    Storage,
}

/// How to set up the GPU backend.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct GpuOptions {
    /// Substring of the adapter name (case-insensitive), e.g. `llvmpipe`;
    /// `None` picks the best hardware adapter.
    pub adapter: Option<String>,
    /// Memory variant of the solve kernel.
    pub memory: MemoryVariant,
    /// Realizations per GPU chunk; `None` sizes chunks from the device limits.
    pub batch: Option<u32>,
}

/// Where the time of the GPU backend went, summed over all runs.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct GpuTimings {
    /// Host: generating bond weights (all cores).
    pub generate_s: f64,
    /// Host: handing weights to the driver (`write_buffer`: a copy into
    /// staging memory; the DMA itself runs on the device queue).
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
}

/// What the backend chose for the current lattice.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GpuPlan {
    /// True when distances live in workgroup memory.
    pub in_workgroup: bool,
    /// Realizations per chunk.
    pub batch: u32,
    /// Width of the near bucket.
    pub delta: f32,
    /// Nodes of the lattice.
    pub nodes: u32,
    /// Bonds of the lattice.
    pub bonds: u32,
}

/// Key of a compiled pipeline: everything that enters as an override.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct PipelineKey {
    in_workgroup: bool,
    nodes_cap: u32,
    act_cap: u32,
    delta_bits: u32,
}

/// Device buffers of one chunk slot.
struct Slot {
    params: wgpu::Buffer,
    weights: wgpu::Buffer,
    results: wgpu::Buffer,
    diff: wgpu::Buffer,
    scratch: Option<wgpu::Buffer>,
    resolve: Option<wgpu::Buffer>,
    readback: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    /// Byte offsets of the differences and timestamps in `readback`.
    diff_at: u64,
    stamps_at: u64,
}

/// State built once per lattice.
struct Prepared {
    image: GraphImage,
    graph: wgpu::Buffer,
    plan: GpuPlan,
    key: PipelineKey,
    slots: Vec<Slot>,
}

/// A submitted chunk whose results have not been merged yet.
struct InFlight {
    slot: usize,
    range: Range<u64>,
    batch: u32,
    submission: wgpu::SubmissionIndex,
    mapped: Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>>,
    submitted: Instant,
}

/// The GPU ensemble solver.
pub struct GpuBackend {
    _instance: wgpu::Instance,
    device: wgpu::Device,
    queue: wgpu::Queue,
    report: AdapterReport,
    opts: GpuOptions,
    limits: wgpu::Limits,
    /// First asynchronous device error (validation, out of memory, loss).
    error: Arc<Mutex<Option<String>>>,
    /// Set once a run failed after submitting work: the device state is unknown.
    poisoned: Option<String>,
    query_set: Option<wgpu::QuerySet>,
    timestamp_period_ns: f64,
    layouts: [wgpu::BindGroupLayout; 2],
    pipeline_layouts: [wgpu::PipelineLayout; 2],
    pipelines: HashMap<PipelineKey, wgpu::ComputePipeline>,
    prepared: Option<Prepared>,
    host: Vec<f32>,
    timings: GpuTimings,
    delta_factor: f64,
    /// Host bytes generated per `write_buffer` (HOST_PIECE_BYTES; smaller in tests).
    piece_bytes: u64,
    /// Fault injection for tests: fail once this many chunks were merged.
    fail_after_chunks: Option<u64>,
}

fn gpu_err(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Gpu(format!("{what}: {e}"))
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn bind_group_layout(device: &wgpu::Device, with_scratch: bool) -> wgpu::BindGroupLayout {
    let mut entries = vec![
        wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: wgpu::BufferSize::new(size_of::<Params>() as u64),
            },
            count: None,
        },
        storage_entry(1, true),
        storage_entry(2, true),
        storage_entry(3, false),
        storage_entry(4, false),
    ];
    if with_scratch {
        entries.push(storage_entry(5, false));
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(if with_scratch {
            "shearzone solve (storage)"
        } else {
            "shearzone solve (workgroup)"
        }),
        entries: &entries,
    })
}

/// Δ: a power of two near DELTA_FACTOR mean bond costs. Rounding keeps the
/// number of distinct pipelines small across random lattices; Δ changes
/// only the order of relaxations, never the converged distances.
fn near_width(base_cost: &[f32], factor: f64) -> f32 {
    let mean = base_cost.iter().map(|&c| f64::from(c)).sum::<f64>() / base_cost.len().max(1) as f64;
    let target = (factor * mean).max(f64::from(f32::MIN_POSITIVE));
    2f64.powi(target.log2().round() as i32) as f32
}

impl GpuBackend {
    /// Opens the adapter chosen by `opts` and creates a device with the
    /// adapter's own limits. Errors: [`Error::NoAdapter`] when no adapter
    /// qualifies, [`Error::Gpu`] when the device cannot be created.
    pub fn new(opts: &GpuOptions) -> Result<Self> {
        let instance = adapter::instance();
        let adapter = adapter::select(&instance, opts.adapter.as_deref())?;
        let report = AdapterReport::of(&adapter);
        let wanted = wgpu::Features::TIMESTAMP_QUERY;
        let features = adapter.features() & wanted;
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("shearzone"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| gpu_err(&format!("cannot open {}", report.short()), e))?;
        let error: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        {
            let slot = error.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                if let Ok(mut g) = slot.lock() {
                    g.get_or_insert_with(|| e.to_string());
                }
            }));
            let slot = error.clone();
            device.set_device_lost_callback(move |reason, msg| {
                // `Destroyed` is our own drop; only report real losses.
                if reason != wgpu::DeviceLostReason::Destroyed
                    && let Ok(mut g) = slot.lock()
                {
                    g.get_or_insert_with(|| format!("device lost ({reason:?}): {msg}"));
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
        let layouts = [
            bind_group_layout(&device, false),
            bind_group_layout(&device, true),
        ];
        let pipeline_layouts = [0, 1].map(|i| {
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("shearzone solve"),
                bind_group_layouts: &[Some(&layouts[i])],
                immediate_size: 0,
            })
        });
        let timestamp_period_ns = f64::from(queue.get_timestamp_period());
        Ok(GpuBackend {
            _instance: instance,
            device,
            queue,
            report,
            opts: opts.clone(),
            limits,
            error,
            poisoned: None,
            query_set,
            timestamp_period_ns,
            layouts,
            pipeline_layouts,
            pipelines: HashMap::new(),
            prepared: None,
            host: Vec::new(),
            timings: GpuTimings {
                solve_timestamps: timestamps,
                ..Default::default()
            },
            delta_factor: DEFAULT_DELTA_FACTOR,
            piece_bytes: HOST_PIECE_BYTES,
            fail_after_chunks: None,
        })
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

    /// Sets Δ to about `factor` mean bond costs (rounded to a power of two)
    /// for the next lattice prepared; a tuning knob for benchmarks. Δ only
    /// changes the order of relaxations, never the results.
    pub fn set_delta_factor(&mut self, factor: f64) {
        if factor.is_finite() && factor > 0.0 && factor != self.delta_factor {
            self.delta_factor = factor;
            self.prepared = None;
        }
    }

    /// The plan for the current lattice (after the first `run`).
    pub fn plan(&self) -> Option<GpuPlan> {
        self.prepared.as_ref().map(|p| p.plan.clone())
    }

    /// Device memory held in buffers (bytes), for the benchmark report.
    pub fn memory_bytes(&self) -> u64 {
        let Some(p) = &self.prepared else { return 0 };
        let mut total = p.graph.size();
        for s in &p.slots {
            total += s.params.size() + s.weights.size() + s.results.size() + s.diff.size();
            total += s.readback.size();
            total += s.scratch.as_ref().map_or(0, |b| b.size());
            total += s.resolve.as_ref().map_or(0, |b| b.size());
        }
        total
    }

    fn take_error(&self) -> Option<String> {
        self.error.lock().ok().and_then(|mut g| g.take())
    }

    fn check_device(&self) -> Result<()> {
        if let Some(p) = &self.poisoned {
            return Err(Error::Gpu(format!(
                "the GPU backend failed earlier and is unusable: {p}"
            )));
        }
        match self.take_error() {
            Some(e) => Err(Error::Gpu(e)),
            None => Ok(()),
        }
    }

    /// Runs `f` inside a validation and an out-of-memory error scope.
    fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        match v.or(o) {
            Some(e) => Err(gpu_err(what, e)),
            None => Ok(out),
        }
    }

    fn buffer(&self, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            // Zero-sized bindings are invalid; a word of padding costs nothing.
            size: size.max(16).next_multiple_of(16),
            usage,
            mapped_at_creation: false,
        })
    }

    /// Packs the lattice, chooses variant, Δ and batch, builds the pipeline
    /// and buffers. A no-op when the lattice is the one prepared last.
    fn prepare(&mut self, job: &Job<'_>, cells: usize) -> Result<()> {
        let t0 = Instant::now();
        let image = GraphImage::new(job.lattice, job.crossings, cells)?;
        if self.prepared.as_ref().is_some_and(|p| p.image == image) {
            return Ok(());
        }
        let lim = &self.limits;
        let p = image.params;
        let wg_limit = u64::from(lim.max_compute_workgroup_storage_size);
        let wg_bytes = |nodes: u32| {
            4 * (u64::from(nodes) + 2 * u64::from(bitmap_words(nodes))) + WG_FIXED_BYTES
        };
        let bucketed = p.nodes.next_multiple_of(NODE_BUCKET);
        let nodes_cap = if wg_bytes(bucketed) <= wg_limit {
            bucketed
        } else {
            p.nodes
        };
        let fits = wg_bytes(nodes_cap) <= wg_limit;
        let in_workgroup = match self.opts.memory {
            MemoryVariant::Auto => fits,
            MemoryVariant::Storage => false,
            MemoryVariant::Workgroup if fits => true,
            MemoryVariant::Workgroup => {
                return Err(Error::Gpu(format!(
                    "lattice too large for workgroup memory: {} nodes need {} bytes, \
                     the adapter allows {wg_limit} (use the storage variant)",
                    p.nodes,
                    wg_bytes(p.nodes)
                )));
            }
        };
        let delta = near_width(&job.lattice.base_cost, self.delta_factor);

        // Chunk size from the device limits.
        let binding = lim.max_storage_buffer_binding_size.min(lim.max_buffer_size);
        let per_weights = 4 * u64::from(p.bonds);
        let per_scratch = if in_workgroup {
            0
        } else {
            4 * scratch_words(p.nodes)
        };
        for (what, bytes) in [
            ("bond weights", per_weights),
            ("distance scratch", per_scratch),
            ("graph", 4 * image.words.len() as u64),
            ("grid differences", 4 * u64::from(p.cells)),
        ] {
            if bytes > binding {
                return Err(Error::Gpu(format!(
                    "lattice too large for this device: one realization's {what} need \
                     {bytes} bytes, the largest storage binding is {binding} bytes"
                )));
            }
        }
        let dim = u64::from(lim.max_compute_workgroups_per_dimension.max(1));
        let mut cap = (binding / per_weights.max(1)).min(dim * dim);
        if let Some(c) = binding.checked_div(per_scratch) {
            cap = cap.min(c);
        }
        // Each path step adds ±1 to a cell at most once, so a chunk's
        // per-cell sum stays within i32 if batch · nodes does.
        cap = cap.min(i32::MAX as u64 / u64::from(p.nodes.max(1)));
        cap = cap.min(u64::from(u32::MAX));
        let batch = match self.opts.batch {
            Some(0) => return Err(Error::Gpu("GPU batch size must be at least 1".into())),
            Some(b) if u64::from(b) > cap => {
                return Err(Error::Gpu(format!(
                    "GPU batch {b} is too large for this lattice on this device (at most {cap})"
                )));
            }
            Some(b) => b,
            None => {
                let per = per_weights + per_scratch + 16;
                (SLOT_BUDGET_BYTES / per)
                    .max(MIN_AUTO_BATCH.min(SLOT_MAX_BYTES / per))
                    .min(MAX_AUTO_BATCH)
                    .min(cap)
                    .max(1) as u32
            }
        };

        let key = PipelineKey {
            in_workgroup,
            nodes_cap,
            act_cap: 2 * bitmap_words(nodes_cap),
            delta_bits: delta.to_bits(),
        };
        self.pipeline(key)?;

        // Drop the old lattice's buffers before allocating the new ones.
        self.prepared = None;
        let graph_words = &image.words;
        let (graph, slots) = self.scoped("allocating GPU buffers", || {
            use wgpu::util::DeviceExt;
            let graph = self
                .device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("shearzone graph"),
                    contents: bytemuck::cast_slice(if graph_words.is_empty() {
                        &[0u32; 4][..]
                    } else {
                        graph_words
                    }),
                    usage: wgpu::BufferUsages::STORAGE,
                });
            let slots: Vec<Slot> = (0..SLOTS)
                .map(|_| self.slot(&graph, p, batch, in_workgroup))
                .collect();
            (graph, slots)
        })?;
        self.timings.setup_s += t0.elapsed().as_secs_f64();
        self.prepared = Some(Prepared {
            image,
            graph,
            plan: GpuPlan {
                in_workgroup,
                batch,
                delta,
                nodes: p.nodes,
                bonds: p.bonds,
            },
            key,
            slots,
        });
        Ok(())
    }

    fn slot(&self, graph: &wgpu::Buffer, p: Params, batch: u32, in_workgroup: bool) -> Slot {
        use wgpu::BufferUsages as U;
        let n = u64::from(batch);
        let results_bytes = n * size_of::<RealizationResult>() as u64;
        let diff_bytes = 4 * u64::from(p.cells);
        let params = self.buffer(
            "shearzone params",
            size_of::<Params>() as u64,
            U::UNIFORM | U::COPY_DST,
        );
        let weights = self.buffer(
            "shearzone weights",
            n * 4 * u64::from(p.bonds),
            U::STORAGE | U::COPY_DST,
        );
        let results = self.buffer(
            "shearzone results",
            results_bytes,
            U::STORAGE | U::COPY_SRC | U::COPY_DST,
        );
        let diff = self.buffer(
            "shearzone diff",
            diff_bytes,
            U::STORAGE | U::COPY_SRC | U::COPY_DST,
        );
        let scratch = (!in_workgroup).then(|| {
            self.buffer(
                "shearzone scratch",
                n * 4 * scratch_words(p.nodes),
                U::STORAGE,
            )
        });
        let resolve = self
            .query_set
            .as_ref()
            .map(|_| self.buffer("shearzone timestamps", 16, U::QUERY_RESOLVE | U::COPY_SRC));
        let diff_at = results_bytes.next_multiple_of(16);
        let stamps_at = diff_at + diff_bytes.next_multiple_of(16);
        let readback = self.buffer(
            "shearzone readback",
            stamps_at + 16,
            U::MAP_READ | U::COPY_DST,
        );
        fn whole(b: &wgpu::Buffer) -> wgpu::BindingResource<'_> {
            b.as_entire_binding()
        }
        let mut entries = vec![
            wgpu::BindGroupEntry {
                binding: 0,
                resource: whole(&params),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: whole(graph),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: whole(&weights),
            },
            wgpu::BindGroupEntry {
                binding: 3,
                resource: whole(&results),
            },
            wgpu::BindGroupEntry {
                binding: 4,
                resource: whole(&diff),
            },
        ];
        if let Some(s) = &scratch {
            entries.push(wgpu::BindGroupEntry {
                binding: 5,
                resource: whole(s),
            });
        }
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("shearzone solve"),
            layout: &self.layouts[usize::from(!in_workgroup)],
            entries: &entries,
        });
        Slot {
            params,
            weights,
            results,
            diff,
            scratch,
            resolve,
            readback,
            bind_group,
            diff_at,
            stamps_at,
        }
    }

    /// Compiles (or finds) the pipeline for `key`.
    fn pipeline(&mut self, key: PipelineKey) -> Result<()> {
        if self.pipelines.contains_key(&key) {
            return Ok(());
        }
        let source = shader_source(key.in_workgroup);
        let mut constants: Vec<(&str, f64)> = vec![
            ("WG_SIZE", f64::from(WORKGROUP_SIZE)),
            ("DELTA", f64::from(f32::from_bits(key.delta_bits))),
        ];
        if key.in_workgroup {
            constants.push(("NODES_CAP", f64::from(key.nodes_cap)));
            constants.push(("ACT_CAP", f64::from(key.act_cap)));
        }
        let layout = &self.pipeline_layouts[usize::from(!key.in_workgroup)];
        let pipeline = self.scoped("compiling the solve shader", || {
            let module = self
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some("shearzone solve"),
                    source: wgpu::ShaderSource::Wgsl(source.into()),
                });
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some("shearzone solve"),
                    layout: Some(layout),
                    module: &module,
                    entry_point: Some("main"),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &constants,
                        // The kernel initialises everything it reads; zero-filling
                        // tens of KiB per workgroup would cost a pass.
                        zero_initialize_workgroup_memory: false,
                    },
                    cache: None,
                })
        })?;
        self.pipelines.insert(key, pipeline);
        Ok(())
    }

    /// Generates the weights of `range` on all cores and hands them to the
    /// driver for `slot`, a host piece at a time. Safe while the slot's
    /// previous chunk still runs: queue writes take effect at the next
    /// submission, after the work submitted before it.
    fn upload(&mut self, slot: usize, job: &Job<'_>, range: Range<u64>) -> Result<()> {
        let prep = self
            .prepared
            .as_ref()
            .ok_or_else(|| Error::Gpu("internal: no lattice prepared".into()))?;
        let s = &prep.slots[slot];
        let mut params = prep.image.params;
        params.count = (range.end - range.start) as u32;
        self.queue
            .write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
        let bonds = job.lattice.bonds.len();
        if bonds == 0 {
            return Ok(());
        }
        let per = (self.piece_bytes / (4 * bonds as u64)).max(1);
        let base = &job.lattice.base_cost;
        let mut k = range.start;
        while k < range.end {
            let e = (k + per).min(range.end);
            let t0 = Instant::now();
            self.host.resize((e - k) as usize * bonds, 0.0);
            self.host
                .par_chunks_mut(bonds)
                .enumerate()
                .for_each(|(j, w)| job.medium.fill_weights(k + j as u64, base, w));
            let t1 = Instant::now();
            let offset = (k - range.start) * 4 * bonds as u64;
            self.queue
                .write_buffer(&s.weights, offset, bytemuck::cast_slice(&self.host));
            self.timings.generate_s += (t1 - t0).as_secs_f64();
            self.timings.upload_s += t1.elapsed().as_secs_f64();
            k = e;
        }
        Ok(())
    }

    /// Encodes and submits the chunk uploaded into `slot`.
    fn submit(&mut self, slot: usize, range: Range<u64>, batch: u32) -> Result<InFlight> {
        let t0 = Instant::now();
        let prep = self
            .prepared
            .as_ref()
            .ok_or_else(|| Error::Gpu("internal: no lattice prepared".into()))?;
        let s = &prep.slots[slot];
        let count = (range.end - range.start) as u32;
        let cells = prep.image.params.cells;
        let pipeline = self
            .pipelines
            .get(&prep.key)
            .ok_or_else(|| Error::Gpu("internal: pipeline missing".into()))?;
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("shearzone chunk"),
            });
        let results_bytes = u64::from(count) * size_of::<RealizationResult>() as u64;
        // Fresh differences per chunk; results cleared so that a workgroup
        // that never ran shows up as flag 0 instead of stale data.
        enc.clear_buffer(&s.diff, 0, None);
        enc.clear_buffer(&s.results, 0, Some(results_bytes.next_multiple_of(4)));
        {
            let timestamp_writes =
                self.query_set
                    .as_ref()
                    .map(|qs| wgpu::ComputePassTimestampWrites {
                        query_set: qs,
                        beginning_of_pass_write_index: Some(2 * slot as u32),
                        end_of_pass_write_index: Some(2 * slot as u32 + 1),
                    });
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("shearzone solve"),
                timestamp_writes,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &s.bind_group, &[]);
            let dim = self.limits.max_compute_workgroups_per_dimension.max(1);
            let gx = count.min(dim);
            let gy = count.div_ceil(gx);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        if let (Some(qs), Some(resolve)) = (&self.query_set, &s.resolve) {
            enc.resolve_query_set(qs, 2 * slot as u32..2 * slot as u32 + 2, resolve, 0);
            enc.copy_buffer_to_buffer(resolve, 0, &s.readback, s.stamps_at, 16);
        }
        enc.copy_buffer_to_buffer(&s.results, 0, &s.readback, 0, results_bytes);
        enc.copy_buffer_to_buffer(&s.diff, 0, &s.readback, s.diff_at, 4 * u64::from(cells));
        let submission = self.queue.submit([enc.finish()]);
        let mapped = Arc::new(Mutex::new(None));
        {
            let m = mapped.clone();
            s.readback
                .slice(..)
                .map_async(wgpu::MapMode::Read, move |r| {
                    if let Ok(mut g) = m.lock() {
                        *g = Some(r);
                    }
                });
        }
        self.timings.submit_s += t0.elapsed().as_secs_f64();
        Ok(InFlight {
            slot,
            range,
            batch,
            submission,
            mapped,
            submitted: Instant::now(),
        })
    }

    /// Waits for a chunk, validates its results and merges them. Returns
    /// the realizations merged. Nothing of a chunk is merged unless all of
    /// it is valid.
    fn complete(&mut self, f: InFlight, job: &Job<'_>, acc: &Accumulator) -> Result<u64> {
        let t0 = Instant::now();
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(f.submission),
                timeout: None,
            })
            .map_err(|e| gpu_err("waiting for the device", e))?;
        let t1 = Instant::now();
        self.timings.wait_s += (t1 - t0).as_secs_f64();
        self.check_device()?;
        if self
            .fail_after_chunks
            .is_some_and(|n| self.timings.chunks >= n)
        {
            return Err(Error::Gpu("injected failure".into()));
        }
        match f.mapped.lock().map(|mut g| g.take()) {
            Ok(Some(Ok(()))) => {}
            Ok(Some(Err(e))) => return Err(gpu_err("reading results back", e)),
            _ => {
                return Err(Error::Gpu(
                    "results were not mapped after the chunk finished".into(),
                ));
            }
        }
        let prep = self
            .prepared
            .as_ref()
            .ok_or_else(|| Error::Gpu("internal: no lattice prepared".into()))?;
        let s = &prep.slots[f.slot];
        let count = (f.range.end - f.range.start) as usize;
        let cells = prep.image.params.cells as usize;
        let (results, diff, stamps) = {
            let view = s
                .readback
                .slice(..)
                .get_mapped_range()
                .map_err(|e| gpu_err("mapping results", e))?;
            let res_bytes = count * size_of::<RealizationResult>();
            let results: Vec<RealizationResult> = bytemuck::pod_collect_to_vec(&view[..res_bytes]);
            let diff: Vec<u32> = bytemuck::pod_collect_to_vec(
                &view[s.diff_at as usize..s.diff_at as usize + 4 * cells],
            );
            let stamps: Vec<u64> = bytemuck::pod_collect_to_vec(
                &view[s.stamps_at as usize..s.stamps_at as usize + 16],
            );
            (results, diff, stamps)
        };
        s.readback.unmap();

        let lat = job.lattice;
        let mut tally = Tally::default();
        tally.reset(f.batch);
        let mut rounds = 0u64;
        for (j, r) in results.iter().enumerate() {
            let k = f.range.start + j as u64;
            rounds += u64::from(r.rounds);
            match r.flag {
                FLAG_OK => {
                    let exit = r.exit as usize;
                    if exit >= lat.nodes() || lat.sink_rank[exit] == NOT_SINK {
                        return Err(Error::Gpu(format!(
                            "realization {k}: the device reported exit node {} which is not a sink",
                            r.exit
                        )));
                    }
                    tally.exits.push((k, lat.pos[exit][0] as f32));
                    tally.n += 1;
                }
                FLAG_NO_EXIT | FLAG_NO_PREDECESSOR | FLAG_STEP_CAP => tally.flagged.push(k),
                other => {
                    return Err(Error::Gpu(format!(
                        "realization {k}: the device wrote no result (flag {other}); \
                         the solve pass did not run"
                    )));
                }
            }
        }
        acc.merge(&tally);
        acc.merge_dense_wrapping(f.batch, &diff);

        let t = &mut self.timings;
        if self.query_set.is_some() && stamps[1] >= stamps[0] {
            t.solve_s += (stamps[1] - stamps[0]) as f64 * self.timestamp_period_ns * 1e-9;
        } else {
            t.solve_s += (t1 - f.submitted).as_secs_f64();
        }
        t.readback_s += t1.elapsed().as_secs_f64();
        t.realizations += count as u64;
        t.chunks += 1;
        t.rounds += rounds;
        Ok(count as u64)
    }

    fn run_chunks(
        &mut self,
        job: &Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
        merged: &mut u64,
        submitted: &mut bool,
    ) -> Result<()> {
        self.prepare(job, acc.grid().cells())?;
        let batch = self.prepared.as_ref().map_or(1, |p| p.plan.batch);
        let chunks = acc.chunks(range, u64::from(batch));
        let mut inflight: VecDeque<InFlight> = VecDeque::with_capacity(SLOTS);
        for (i, ch) in chunks.iter().enumerate() {
            // Generate and upload while the device works on the chunks in flight.
            self.upload(i % SLOTS, job, ch.clone())?;
            if inflight.len() == SLOTS
                && let Some(f) = inflight.pop_front()
            {
                let n = self.complete(f, job, acc)?;
                *merged += n;
                progress(n);
            }
            *submitted = true;
            let f = self.submit(i % SLOTS, ch.clone(), acc.batch_of(ch.start))?;
            inflight.push_back(f);
        }
        while let Some(f) = inflight.pop_front() {
            let n = self.complete(f, job, acc)?;
            *merged += n;
            progress(n);
        }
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

    fn threads(&self) -> usize {
        rayon::current_num_threads()
    }

    fn run(
        &mut self,
        job: Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
    ) -> Result<()> {
        let t0 = Instant::now();
        self.check_device()?;
        let total = range.end.saturating_sub(range.start);
        let mut merged = 0u64;
        let mut submitted = false;
        let out = self.run_chunks(&job, range, acc, progress, &mut merged, &mut submitted);
        self.timings.total_s += t0.elapsed().as_secs_f64();
        out.map_err(|e| {
            let msg = match e {
                Error::Gpu(m) => m,
                other => return other,
            };
            if submitted {
                // Work was submitted: buffers may still be mapped or in use,
                // and the device state is unknown. Refuse further runs.
                self.poisoned = Some(msg.clone());
            }
            Error::Gpu(format!(
                "{msg} ({merged} of {total} realizations of this run completed and were \
                 merged before the failure)"
            ))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::backend::CpuBackend;
    use crate::lattice::Lattice;
    use crate::medium::Medium;
    use crate::raster::{Crossings, Grid};

    #[test]
    fn near_width_is_a_power_of_two_near_the_target() {
        let d = near_width(&[0.1, 0.3], 2.0);
        assert_eq!(d, 0.5);
        let d = near_width(&[0.02; 5], 1.0);
        assert_eq!(d, 1.0 / 64.0);
        assert!(near_width(&[], 2.0) > 0.0);
    }

    /// A GPU backend on the test adapter (see tests/common/gpu.rs), or None.
    fn test_backend(batch: u32) -> Option<GpuBackend> {
        let require = std::env::var("SHEARZONE_REQUIRE_GPU").is_ok_and(|v| v == "1");
        let adapter = std::env::var("SHEARZONE_ADAPTER").ok().or_else(|| {
            let all = list_adapters();
            (!all.iter().any(|a| a.hardware)).then(|| all.first().map(|a| a.name.clone()))?
        });
        let opts = GpuOptions {
            adapter,
            memory: MemoryVariant::Auto,
            batch: Some(batch),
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
    /// offsets: GPU equals CPU with 3-realization pieces in 7-realization chunks.
    #[test]
    fn weights_uploaded_in_pieces_match_the_cpu() {
        let Some(mut gpu) = test_backend(7) else {
            return;
        };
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
        assert!(matches!(err, Error::Gpu(_)), "{msg}");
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
        assert!(again.is_err_and(|e| e.to_string().contains("unusable")));
    }
}
