//! The chunk life cycle: cut a work list into chunks → upload → submit →
//! complete (wait, read back, validate) → merge into the [`Accumulator`].
//!
//! Input: a planned backend (its [`super::GpuPlan`], pipeline and [`SLOTS`]
//! chunk slots) and a work list (several lattices, each with a realization
//! range). Output: the list's crossing differences, exits and flagged
//! realizations in the accumulator, the same integers the CPU backend adds.
//!
//! A chunk is one dispatch. It may mix lattice draws, batches, media and
//! accumulators (the points of a sweep, each with its own grid): [`cut`]
//! fills it, in the order of the work list, with up to `plan.batch`
//! realizations whose packed lattices fit `plan.graph_words` and whose
//! accumulator regions — one per (accumulator, batch), as many words as that
//! accumulator's grid has cells — fit the slot's `diff` buffer
//! (`plan.acc_slots` regions of the largest grid).
//! The host packs the chunk's lattices behind a header table into the slot's
//! `graph` buffer (skipped when the slot holds the same lattices), writes
//! the job table (per workgroup: realization, lattice, region offset,
//! weights offset, medium key and Δ) and, with host weights, generates the
//! bond weights on the host pool's threads (the counter-based medium, so
//! they equal the CPU path's) and hands them
//! to the driver a piece at a time. The device writes per realization an
//! exit and a flag and adds the path's crossing differences into its
//! region of the slot's u32 buffer with integer atomics; each region is
//! merged into its batch of its accumulator. With two slots the host prepares chunk i+1 while
//! the device solves chunk i. A chunk is merged whole or not at all, and
//! chunks are merged in order, so a failure leaves the accumulator with a
//! prefix of the work list.

use std::collections::VecDeque;
use std::ops::Range;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;

use super::error::GpuError;
use super::layout::{
    FLAG_NO_EXIT, FLAG_NO_PREDECESSOR, FLAG_OK, FLAG_STEP_CAP, GraphImage, Params,
    RealizationResult, WorkItem, header_table, image_words, pack_words,
};
use super::plan::{GpuPlan, Sizes};
use super::slot::SLOTS;
use super::{GpuBackend, Prepared};
use crate::backend::WorkFor;
use crate::backend::kernel::mean_cost;
use crate::engine::ensemble::{Accumulator, Tally};
use crate::engine::lattice::{Lattice, NOT_SINK};
use crate::threads::Pool;

/// Most host bytes of weights one pool thread generates before it hands
/// them to the driver (one `write_buffer`, one staging allocation; a
/// single larger realization is a piece of its own): bounds the host
/// memory per thread independently of the chunk size.
pub(crate) const HOST_PIECE_BYTES: u64 = 8 << 20;

/// Pieces are not cut smaller than this to spread a small chunk over the
/// threads: each costs a staging allocation.
const MIN_PIECE_BYTES: u64 = 64 << 10;

/// Cuts realizations of `words[i]` weights each, in order, into pieces of
/// whole realizations of at most `cap` words (a larger realization is a
/// piece of its own): per piece, its first word's offset and its
/// realizations. The offsets are the running sum of the words, so each
/// realization lands where the job table's `wbase` says.
pub(crate) fn cut_pieces(words: &[usize], cap: u64) -> Vec<(u64, Range<usize>)> {
    let mut pieces = Vec::new();
    let (mut at, mut offset) = (0usize, 0u64);
    while at < words.len() {
        let (mut end, mut sum) = (at, 0u64);
        while end < words.len() {
            let w = words[end] as u64;
            if end > at && sum + w > cap {
                break;
            }
            sum += w;
            end += 1;
        }
        pieces.push((offset, at..end));
        offset += sum;
        at = end;
    }
    pieces
}

type MapResult = std::result::Result<(), wgpu::BufferAsyncError>;

/// Realizations of one work item inside a chunk.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Seg {
    /// Index into the work list.
    pub work: usize,
    /// Realizations (one block, so one batch).
    pub range: Range<u64>,
    /// Local index of its lattice in the chunk's pack.
    pub graph: u32,
    /// Local accumulator region (index into [`Chunk::regions`]).
    pub region: u32,
}

/// One dispatch: which realizations, lattices and batches it holds.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(crate) struct Chunk {
    /// In work-list order.
    pub segs: Vec<Seg>,
    /// Lattice identities in pack order (see [`lattice_id`]).
    pub graphs: Vec<usize>,
    /// A work item of each packed lattice.
    pub graph_work: Vec<usize>,
    /// (accumulator, batch) of each accumulator region.
    pub regions: Vec<(usize, u32)>,
    /// Word offset of each region in `diff`.
    pub region_at: Vec<u32>,
    /// Words of `diff` the regions take.
    pub region_words: u64,
    /// Realizations.
    pub count: u32,
    /// Packed words (headers included).
    pub words: u64,
}

/// Identity of a lattice within one call: its address (the work list
/// borrows every lattice for the whole call).
pub(crate) fn lattice_id(l: &Lattice) -> usize {
    std::ptr::from_ref(l) as usize
}

/// Cuts a work list into chunks of `plan` (pure; `words[i]` = packed words
/// of item i's lattice, `cells[a]` = grid cells of accumulator a, `room` =
/// words of the slot's `diff` buffer). Chunks follow the list's order; a
/// new chunk starts when the current one is full, or when its pack or its
/// regions would overflow. Media and accumulators may mix: the job table
/// carries both per workgroup.
pub(crate) fn cut(
    work: &[WorkFor<'_>],
    words: &[u64],
    accs: &[&Accumulator],
    cells: &[u32],
    room: u64,
    plan: &GpuPlan,
) -> Vec<Chunk> {
    let mut out = Vec::new();
    let mut cur = Chunk::default();
    let cap = plan.batch.max(1);
    for (wi, w) in work.iter().enumerate() {
        let id = lattice_id(w.work.job.lattice);
        let acc = accs[w.acc];
        let region_cells = u64::from(cells[w.acc]);
        for block in acc.chunks(w.work.range.clone(), u64::MAX) {
            let b = acc.batch_of(block.start);
            let mut k = block.start;
            while k < block.end {
                let graph = cur.graphs.iter().position(|&g| g == id);
                let region = cur.regions.iter().position(|&x| x == (w.acc, b));
                let grow = if graph.is_none() {
                    pack_words([words[wi]])
                } else {
                    0
                };
                let fits = cur.count < cap
                    && cur.words + grow <= plan.graph_words
                    && (region.is_some() || cur.region_words + region_cells <= room);
                if !fits {
                    debug_assert!(cur.count > 0, "an empty chunk takes any realization");
                    out.push(std::mem::take(&mut cur));
                    continue;
                }
                let graph = graph.unwrap_or_else(|| {
                    cur.graphs.push(id);
                    cur.graph_work.push(wi);
                    cur.words += grow;
                    cur.graphs.len() - 1
                }) as u32;
                let region = region.unwrap_or_else(|| {
                    cur.regions.push((w.acc, b));
                    cur.region_at.push(cur.region_words as u32);
                    cur.region_words += region_cells;
                    cur.regions.len() - 1
                }) as u32;
                let take = (block.end - k).min(u64::from(cap - cur.count));
                cur.segs.push(Seg {
                    work: wi,
                    range: k..k + take,
                    graph,
                    region,
                });
                cur.count += take as u32;
                k += take;
            }
        }
    }
    if cur.count > 0 {
        out.push(cur);
    }
    out
}

/// A submitted chunk whose results have not been merged yet.
pub(crate) struct InFlight {
    slot: usize,
    chunk: Chunk,
    submission: wgpu::SubmissionIndex,
    mapped: Arc<Mutex<Option<MapResult>>>,
    submitted: Instant,
}

fn no_lattice() -> GpuError {
    GpuError::other("internal", "no lattice prepared")
}

/// The tallies of one chunk's results, one per accumulator region, and the
/// relaxation rounds they took. Errors on a result the kernel cannot have
/// written: an exit that is not a sink, or no flag at all.
fn tally(
    results: &[RealizationResult],
    chunk: &Chunk,
    work: &[WorkFor<'_>],
) -> Result<(Vec<Tally>, u64), GpuError> {
    let mut tallies: Vec<Tally> = chunk
        .regions
        .iter()
        .map(|&(_, b)| {
            let mut t = Tally::default();
            t.reset(b);
            t
        })
        .collect();
    let mut rounds = 0u64;
    let mut j = 0usize;
    for seg in &chunk.segs {
        let lat = work[seg.work].work.job.lattice;
        let tally = &mut tallies[seg.region as usize];
        for k in seg.range.clone() {
            let r = results[j];
            j += 1;
            rounds += u64::from(r.rounds);
            match r.flag {
                FLAG_OK => {
                    let exit = r.exit as usize;
                    if exit >= lat.nodes() || lat.sink_rank[exit] == NOT_SINK {
                        return Err(GpuError::other(
                            format!("realization {k}"),
                            format!(
                                "the device reported exit node {} which is not a sink",
                                r.exit
                            ),
                        ));
                    }
                    tally.exits.push((k, lat.pos[exit][0] as f32));
                    tally.n += 1;
                }
                FLAG_NO_EXIT | FLAG_NO_PREDECESSOR | FLAG_STEP_CAP => tally.flagged.push(k),
                other => {
                    return Err(GpuError::other(
                        format!("realization {k}"),
                        format!(
                            "the device wrote no result (flag {other}); the solve pass did not run"
                        ),
                    ));
                }
            }
        }
    }
    Ok((tallies, rounds))
}

impl GpuBackend {
    fn prepared(&self) -> Result<&Prepared, GpuError> {
        self.prepared.as_ref().ok_or_else(no_lattice)
    }

    /// Writes the chunk's params, job table and (unless the slot holds them
    /// already) packed lattices into `slot`, and with host weights generates
    /// the weights on the pool's threads, each handing its own pieces to
    /// the driver. Safe while the slot's previous chunk still runs: queue
    /// writes take effect at the next submission, after the work submitted
    /// before it.
    fn upload(&mut self, slot: usize, work: &[WorkFor<'_>], chunk: &Chunk) -> Result<(), GpuError> {
        let t0 = Instant::now();
        let prep = self.prepared.as_mut().ok_or_else(no_lattice)?;
        let params = Params {
            count: chunk.count,
            stride: prep.plan.stride,
            graphs: chunk.graphs.len() as u32,
            zero: 0,
            marks: prep.plan.mark_words,
            ..Params::default()
        };
        let s = &mut prep.slots[slot];
        self.queue
            .write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
        // The job table, and where each realization's weights go.
        let mut jobs = Vec::with_capacity(chunk.count as usize);
        let mut wbase = 0u64;
        for seg in &chunk.segs {
            let job = &work[seg.work].work.job;
            let bonds = job.lattice.bonds.len() as u64;
            let [key0, key1] = job.medium.key();
            let delta_bits = job.medium.delta().to_bits();
            for k in seg.range.clone() {
                jobs.push(WorkItem {
                    k_lo: k as u32,
                    k_hi: (k >> 32) as u32,
                    graph: seg.graph,
                    region: chunk.region_at[seg.region as usize],
                    wbase: wbase as u32,
                    key0,
                    key1,
                    delta_bits,
                });
                wbase += bonds;
            }
        }
        debug_assert!(wbase <= u64::from(chunk.count) * u64::from(prep.plan.bonds_cap));
        self.queue
            .write_buffer(&s.jobs, 0, bytemuck::cast_slice(&jobs));
        let key = (self.epoch, chunk.graphs.clone());
        if s.packed.as_ref() != Some(&key) {
            // Each lattice packed and handed to the driver by a pool
            // thread (a paper draw: ~3 ms to pack, 2 MB to copy), the
            // header table by this one.
            let (queue, graph, pool) = (&self.queue, &s.graph, &self.pool);
            let images = pool.install(|| {
                chunk
                    .graph_work
                    .par_iter()
                    .map(|&wi| {
                        let job = &work[wi].work.job;
                        GraphImage::new(job.lattice, job.crossings)
                    })
                    .collect::<Result<Vec<_>, _>>()
            })?;
            let (table, starts) = header_table(&images)?;
            queue.write_buffer(graph, 0, bytemuck::cast_slice(&table));
            pool.install(|| {
                images.par_iter().zip(&starts).for_each(|(img, &at)| {
                    queue.write_buffer(graph, 4 * at, bytemuck::cast_slice(&img.words));
                })
            });
            s.packed = Some(key);
        }
        self.timings.upload_s += t0.elapsed().as_secs_f64();
        if prep.plan.device_weights {
            return Ok(());
        }
        // Host weights: pieces of whole realizations, each generated by one
        // pool thread into its own scratch and handed to the driver by that
        // thread (`write_buffer` copies into staging memory outside the
        // queue's locks), so generation and copy both run on every pool
        // thread.
        let reals: Vec<(u64, usize)> = chunk
            .segs
            .iter()
            .flat_map(|seg| seg.range.clone().map(move |k| (k, seg.work)))
            .collect();
        let bonds = |wi: usize| work[wi].work.job.lattice.bonds.len();
        let words: Vec<usize> = reals.iter().map(|&(_, wi)| bonds(wi)).collect();
        // At least two pieces per thread while a piece stays within
        // piece_bytes, and none below MIN_PIECE_BYTES (a staging allocation each).
        let threads = self.pool.threads().max(1) as u64;
        let total: u64 = words.iter().map(|&w| w as u64).sum();
        let cap = (total / (2 * threads))
            .max(MIN_PIECE_BYTES / 4)
            .min(self.piece_bytes / 4)
            .max(1);
        let pieces: Vec<(u64, &[(u64, usize)])> = cut_pieces(&words, cap)
            .into_iter()
            .map(|(offset, r)| (offset, &reals[r]))
            .collect();
        let t0 = Instant::now();
        let (queue, weights) = (&self.queue, &s.weights);
        let (generate, copy) = self.pool.install(|| {
            pieces
                .into_par_iter()
                .map_init(Vec::new, |scratch: &mut Vec<f32>, (offset, reals)| {
                    let t0 = Instant::now();
                    let words = reals.iter().map(|&(_, wi)| bonds(wi)).sum();
                    scratch.resize(words, 0.0);
                    let mut rest = &mut scratch[..];
                    for &(k, wi) in reals {
                        let job = &work[wi].work.job;
                        let (w, tail) = rest.split_at_mut(bonds(wi));
                        job.medium.fill_weights(k, &job.lattice.base_cost, w);
                        rest = tail;
                    }
                    let t1 = Instant::now();
                    queue.write_buffer(weights, 4 * offset, bytemuck::cast_slice(scratch));
                    ((t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64())
                })
                .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
        });
        // Wall time, split between the two by their share of thread time.
        let wall = t0.elapsed().as_secs_f64();
        let share = if generate + copy > 0.0 {
            generate / (generate + copy)
        } else {
            1.0
        };
        self.timings.generate_s += wall * share;
        self.timings.upload_s += wall * (1.0 - share);
        Ok(())
    }

    /// Encodes and submits the chunk uploaded into `slot`.
    fn submit(&mut self, slot: usize, chunk: Chunk) -> Result<InFlight, GpuError> {
        let t0 = Instant::now();
        let prep = self.prepared()?;
        let s = &prep.slots[slot];
        let count = chunk.count;
        let diff_bytes = 4 * chunk.region_words;
        let pipeline = self
            .pipelines
            .get(&prep.key)
            .ok_or_else(|| GpuError::other("internal", "pipeline missing"))?;
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("shearzone chunk"),
            });
        let results_bytes = u64::from(count) * size_of::<RealizationResult>() as u64;
        // Fresh differences per chunk; results cleared so that a workgroup
        // that never ran shows up as flag 0 instead of stale data.
        enc.clear_buffer(&s.diff, 0, Some(diff_bytes));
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
            let dim = self
                .report
                .limits
                .max_compute_workgroups_per_dimension
                .max(1);
            let gx = count.min(dim);
            let gy = count.div_ceil(gx);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        if let (Some(qs), Some(resolve)) = (&self.query_set, &s.resolve) {
            enc.resolve_query_set(qs, 2 * slot as u32..2 * slot as u32 + 2, resolve, 0);
            enc.copy_buffer_to_buffer(resolve, 0, &s.readback, s.stamps_at, 16);
        }
        enc.copy_buffer_to_buffer(&s.results, 0, &s.readback, 0, results_bytes);
        enc.copy_buffer_to_buffer(&s.diff, 0, &s.readback, s.diff_at, diff_bytes);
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
            chunk,
            submission,
            mapped,
            submitted: Instant::now(),
        })
    }

    /// Waits for a chunk, validates its results and merges them. Returns
    /// the realizations merged. Nothing of a chunk is merged unless all of
    /// it is valid. The calling thread only waits (for the device, then for
    /// the pool, which reads back and merges).
    fn complete(
        &mut self,
        pool: &Pool,
        f: InFlight,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
    ) -> Result<u64, GpuError> {
        let t0 = Instant::now();
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(f.submission.clone()),
                timeout: None,
            })
            .map_err(|e| GpuError::other("waiting for the device", e))?;
        let t1 = Instant::now();
        self.timings.wait_s += (t1 - t0).as_secs_f64();
        pool.install(|| self.read_back(f, t1, work, accs))
    }

    /// Validates a finished chunk's results and merges them (see
    /// [`GpuBackend::complete`]); `t1` is when the wait for it ended.
    fn read_back(
        &mut self,
        f: InFlight,
        t1: Instant,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
    ) -> Result<u64, GpuError> {
        self.check_device()?;
        if self
            .fail_after_chunks
            .is_some_and(|n| self.timings.chunks >= n)
        {
            return Err(GpuError::other("fault injection", "injected failure"));
        }
        match f.mapped.lock().map(|mut g| g.take()) {
            Ok(Some(Ok(()))) => {}
            Ok(Some(Err(e))) => return Err(GpuError::other("reading results back", e)),
            _ => {
                return Err(GpuError::other(
                    "reading results back",
                    "the results were not mapped after the chunk finished",
                ));
            }
        }
        let prep = self.prepared()?;
        let s = &prep.slots[f.slot];
        let count = f.chunk.count as usize;
        let diff_words = f.chunk.region_words as usize;
        let (results, diff, stamps) = {
            let view = s
                .readback
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuError::other("mapping results", e))?;
            let res_bytes = count * size_of::<RealizationResult>();
            let results: Vec<RealizationResult> = bytemuck::pod_collect_to_vec(&view[..res_bytes]);
            let diff: Vec<u32> = bytemuck::pod_collect_to_vec(
                &view[s.diff_at as usize..s.diff_at as usize + 4 * diff_words],
            );
            let stamps: Vec<u64> = bytemuck::pod_collect_to_vec(
                &view[s.stamps_at as usize..s.stamps_at as usize + 16],
            );
            (results, diff, stamps)
        };
        s.readback.unmap();

        let (tallies, rounds) = tally(&results, &f.chunk, work)?;
        for ((t, &(a, _)), &at) in tallies.iter().zip(&f.chunk.regions).zip(&f.chunk.region_at) {
            let acc = accs[a];
            let at = at as usize;
            acc.merge(t);
            acc.merge_dense_wrapping(t.batch, &diff[at..at + acc.grid().cells()]);
        }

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
        t.graphs_packed += f.chunk.graphs.len() as u64;
        let mut targets: Vec<usize> = f.chunk.regions.iter().map(|r| r.0).collect();
        targets.dedup();
        t.accumulators_packed += targets.len() as u64;
        t.max_chunk_accumulators = t.max_chunk_accumulators.max(targets.len() as u64);
        t.max_chunk_realizations = t.max_chunk_realizations.max(count as u64);
        t.max_chunk_graphs = t.max_chunk_graphs.max(f.chunk.graphs.len() as u64);
        Ok(count as u64)
    }

    /// Plans for the work list's lattices and grids (the largest of them),
    /// cuts the list into chunks and runs them through the slots in order.
    /// `merged` counts the realizations merged so far; `submitted` turns
    /// true once work reached the device. Everything that computes runs on
    /// the backend's pool (planning, uploads, submissions, read-back): the
    /// calling thread only waits, for the pool or the device, and reports
    /// progress.
    pub(super) fn run_chunks(
        &mut self,
        work: &[WorkFor<'_>],
        accs: &[&Accumulator],
        progress: &(dyn Fn(u64) + Sync),
        merged: &mut u64,
        submitted: &mut bool,
    ) -> Result<(), GpuError> {
        let pool = self.pool.clone();
        let (work, chunks) = pool.install(|| self.plan_chunks(work, accs))?;
        let mut inflight: VecDeque<InFlight> = VecDeque::with_capacity(SLOTS);
        for (i, ch) in chunks.into_iter().enumerate() {
            // Generate and upload while the device works on the chunks in flight.
            pool.install(|| self.upload(i % SLOTS, &work, &ch))?;
            if inflight.len() == SLOTS
                && let Some(f) = inflight.pop_front()
            {
                let n = self.complete(&pool, f, &work, accs)?;
                *merged += n;
                progress(n);
            }
            *submitted = true;
            let f = pool.install(|| self.submit(i % SLOTS, ch))?;
            inflight.push_back(f);
        }
        while let Some(f) = inflight.pop_front() {
            let n = self.complete(&pool, f, &work, accs)?;
            *merged += n;
            progress(n);
        }
        Ok(())
    }

    /// The non-empty items of the work list and their chunks, with the
    /// backend prepared (planned, compiled, allocated) for them.
    fn plan_chunks<'a>(
        &mut self,
        work: &[WorkFor<'a>],
        accs: &[&Accumulator],
    ) -> Result<(Vec<WorkFor<'a>>, Vec<Chunk>), GpuError> {
        let work: Vec<WorkFor<'a>> = work
            .iter()
            .filter(|w| w.work.range.start < w.work.range.end)
            .cloned()
            .collect();
        if work.is_empty() {
            return Ok((work, Vec::new()));
        }
        let cells: Vec<u32> = accs
            .iter()
            .map(|a| {
                u32::try_from(a.grid().cells()).map_err(|_| GpuError::TooLarge {
                    what: "grid cells in the kernel's u32 indices".into(),
                    bytes: 4 * a.grid().cells() as u64,
                    limit: 4 * u64::from(u32::MAX),
                })
            })
            .collect::<Result<_, _>>()?;
        // The kernel marks and emits on the crossing table's grid, into a
        // region and marks sized by the accumulator's: they must agree.
        for w in &work {
            let c = w.work.job.crossings;
            if u64::from(c.ny) * u64::from(c.nz) != u64::from(cells[w.acc]) {
                return Err(GpuError::other(
                    "work list",
                    format!(
                        "a crossing table for a {} x {} grid feeds an accumulator of {} cells",
                        c.ny, c.nz, cells[w.acc]
                    ),
                ));
            }
        }
        // The accumulators the list targets, in order of first use: their
        // batches are the regions a chunk may want.
        let mut targets: Vec<usize> = Vec::new();
        for w in &work {
            if !targets.contains(&w.acc) {
                targets.push(w.acc);
            }
        }
        let max_cells = targets.iter().map(|&a| cells[a]).max().unwrap_or(1);
        let regions: u32 = targets
            .iter()
            .map(|&a| accs[a].batches())
            .fold(0u32, u32::saturating_add);
        let words: Vec<u64> = work
            .iter()
            .map(|w| image_words(w.work.job.lattice, w.work.job.crossings))
            .collect();
        let sizes = work
            .iter()
            .zip(&words)
            .map(|(w, &graph_words)| Sizes {
                nodes: w.work.job.lattice.nodes().min(u32::MAX as usize) as u32,
                bonds: w.work.job.lattice.bonds.len().min(u32::MAX as usize) as u32,
                cells: max_cells,
                graph_words,
                acc_slots: regions,
                mean_bond_cost: 0.0,
            })
            .reduce(|a, b| a.max(&b))
            .expect("work is not empty");
        let sizes = Sizes {
            mean_bond_cost: mean_cost(&work[0].work.job.lattice.base_cost),
            ..sizes
        };
        self.prepare(&sizes, max_cells)?;
        self.epoch += 1;
        let prep = self.prepared()?;
        let room = u64::from(prep.plan.acc_slots) * u64::from(prep.cells);
        let chunks = cut(&work, &words, accs, &cells, room, &prep.plan);
        Ok((work, chunks))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::backend::{Job, Work};
    use crate::engine::medium::Medium;
    use crate::engine::raster::Grid;

    /// Pieces tile the realizations in order, start at the running sum of
    /// the words, stay within the cap unless one realization exceeds it,
    /// and take as many realizations as fit.
    #[test]
    fn weight_pieces_tile_the_chunk_at_the_job_tables_offsets() {
        let words = [5usize, 3, 9, 2, 2, 7, 1];
        for cap in [1u64, 4, 7, 9, 10, 100] {
            let pieces = cut_pieces(&words, cap);
            let mut next = 0usize;
            for (offset, r) in &pieces {
                assert_eq!(r.start, next, "cap {cap}: in order, no gaps");
                assert!(!r.is_empty());
                let before: usize = words[..r.start].iter().sum();
                assert_eq!(*offset, before as u64, "cap {cap}: offset = wbase");
                let sum: usize = words[r.clone()].iter().sum();
                assert!(sum as u64 <= cap || r.len() == 1, "cap {cap}: {r:?}");
                if r.end < words.len() {
                    assert!((sum + words[r.end]) as u64 > cap, "cap {cap}: greedy");
                }
                next = r.end;
            }
            assert_eq!(next, words.len());
        }
        assert_eq!(cut_pieces(&words, 100), vec![(0, 0..7)]);
        assert_eq!(cut_pieces(&words, 9).len(), 4, "5+3 | 9 | 2+2 | 7+1");
        assert!(cut_pieces(&[], 10).is_empty());
    }

    fn plan(batch: u32, graph_words: u64, acc_slots: u32) -> GpuPlan {
        GpuPlan {
            in_workgroup: true,
            batch,
            delta: 0.5,
            device_weights: false,
            nodes: 100,
            bonds: 300,
            graph_words,
            acc_slots,
            bonds_cap: 1024,
            stride: 0,
            acc_slots_wanted: acc_slots,
            workgroup_size: 256,
            lanes: crate::backend::twin::LaneWork::Node,
            queue_cap: 0,
            nodes_cap: 256,
            act_cap: 16,
            workgroup_bytes: 0,
            weights_bytes: 4096,
            scratch_bytes: 0,
            mark_words: 1,
        }
    }

    /// Chunks tile the work list in order, mix lattices and batches up to
    /// the plan's capacities, and address each realization's lattice and
    /// batch correctly.
    #[test]
    fn chunks_mix_lattices_and_batches_within_the_plan() {
        let sc = Scenario::preset(
            "refraction",
            &[
                "cell.width_cm=1.2".into(),
                "cell.height_cm=1.0".into(),
                "lattice.redraw_every=7".into(),
                "ensemble.batches=3".into(),
                "ensemble.realizations=60".into(),
            ],
        )
        .unwrap();
        let grid = Grid::new(&sc);
        let acc = Accumulator::new(&sc, grid);
        let medium = Medium::new(&sc);
        let preps: Vec<_> = (0..9)
            .map(|i| crate::engine::draw::prepare(&sc, &grid, i))
            .collect();
        let work: Vec<WorkFor<'_>> = preps
            .iter()
            .enumerate()
            .map(|(i, p)| WorkFor {
                work: Work {
                    job: Job {
                        lattice: &p.lattice,
                        crossings: &p.crossings,
                        medium: &medium,
                    },
                    range: (i as u64 * 7).max(3)..((i as u64 + 1) * 7).min(60),
                },
                acc: 0,
            })
            .collect();
        let words: Vec<u64> = work
            .iter()
            .map(|w| image_words(w.work.job.lattice, w.work.job.crossings))
            .collect();
        let big = *words.iter().max().unwrap();
        let cells = [grid.cells() as u32];
        // Room for 4 lattices, 2 regions, 16 realizations per chunk.
        let p = plan(16, pack_words([big]) * 4, 2);
        let room = 2 * u64::from(cells[0]);
        let chunks = cut(&work, &words, &[&acc], &cells, room, &p);
        let mut next = 3u64;
        for c in &chunks {
            assert!(c.count <= 16 && c.count > 0);
            assert!(c.graphs.len() <= 4 && c.regions.len() <= 2);
            assert!(c.words <= p.graph_words && c.region_words <= room);
            assert_eq!(
                c.count as u64,
                c.segs
                    .iter()
                    .map(|s| s.range.end - s.range.start)
                    .sum::<u64>()
            );
            for s in &c.segs {
                assert_eq!(s.range.start, next, "in order, no gaps");
                next = s.range.end;
                let k = s.range.start;
                assert_eq!(s.work as u64, k / 7, "realization k is on lattice k / 7");
                assert_eq!(
                    c.graphs[s.graph as usize],
                    lattice_id(work[s.work].work.job.lattice)
                );
                assert_eq!(c.regions[s.region as usize], (0, acc.batch_of(k)));
                assert_eq!(acc.batch_of(s.range.end - 1), acc.batch_of(k));
            }
        }
        assert_eq!(next, 60);
        assert!(chunks.iter().any(|c| c.graphs.len() > 1), "lattices mixed");
    }

    /// Items of two accumulators on different grids and media share
    /// chunks: each (accumulator, batch) gets its own region, sized for its
    /// own grid, at its own offset, and the regions never overlap or exceed
    /// the room.
    #[test]
    fn chunks_mix_accumulators_with_regions_sized_per_grid() {
        let a = Scenario::preset(
            "refraction",
            &[
                "lattice.kind=\"square8\"".into(),
                "lattice.redraw_every=4".into(),
                "cell.width_cm=1.2".into(),
                "cell.height_cm=1.0".into(),
                "ensemble.batches=2".into(),
                "ensemble.realizations=10".into(),
            ],
        )
        .unwrap();
        let b = a
            .derive(|s| {
                s.cell.height_cm = 1.4;
                s.noise.delta = 0.3;
                s.ensemble.batches = 3;
                s.ensemble.realizations = 12;
            })
            .unwrap();
        let (ga, gb) = (Grid::new(&a), Grid::new(&b));
        assert_ne!(ga.cells(), gb.cells(), "two grids");
        let (acc_a, acc_b) = (Accumulator::new(&a, ga), Accumulator::new(&b, gb));
        let (ma, mb) = (Medium::new(&a), Medium::new(&b));
        let (pa, pb) = (
            crate::engine::draw::prepare(&a, &ga, 0),
            crate::engine::draw::prepare(&b, &gb, 0),
        );
        fn item<'a>(
            p: &'a crate::engine::draw::Prepared,
            medium: &'a Medium,
            range: Range<u64>,
            acc: usize,
        ) -> WorkFor<'a> {
            WorkFor {
                work: Work {
                    job: Job {
                        lattice: &p.lattice,
                        crossings: &p.crossings,
                        medium,
                    },
                    range,
                },
                acc,
            }
        }
        let work = vec![item(&pa, &ma, 0..10, 0), item(&pb, &mb, 0..12, 1)];
        let words: Vec<u64> = work
            .iter()
            .map(|w| image_words(w.work.job.lattice, w.work.job.crossings))
            .collect();
        let cells = [ga.cells() as u32, gb.cells() as u32];
        let accs = [&acc_a, &acc_b];
        let room = 5 * u64::from(cells[0].max(cells[1]));
        let p = plan(64, pack_words(words.iter().copied()), 5);
        let chunks = cut(&work, &words, &accs, &cells, room, &p);
        assert_eq!(chunks.len(), 1, "{chunks:?}");
        let c = &chunks[0];
        assert_eq!(c.count, 22);
        assert_eq!(c.graphs.len(), 2);
        assert_eq!(c.regions, vec![(0, 0), (0, 1), (1, 0), (1, 1), (1, 2)]);
        let mut at = 0u64;
        for (r, &(acc, _)) in c.regions.iter().enumerate() {
            assert_eq!(u64::from(c.region_at[r]), at, "regions back to back");
            at += u64::from(cells[acc]);
        }
        assert_eq!(c.region_words, at);
        assert!(at <= room);
        for s in &c.segs {
            let (acc, batch) = c.regions[s.region as usize];
            assert_eq!(acc, work[s.work].acc);
            assert_eq!(batch, accs[acc].batch_of(s.range.start));
        }
        // Room for only the first accumulator's regions and one more of the
        // larger grid: the chunk is cut where the regions run out.
        let tight = 2 * u64::from(cells[0]) + u64::from(cells[1]);
        let chunks = cut(&work, &words, &accs, &cells, tight, &p);
        assert!(chunks.len() >= 2);
        for c in &chunks {
            assert!(c.region_words <= tight);
        }
        let n: u32 = chunks.iter().map(|c| c.count).sum();
        assert_eq!(n, 22);
    }
}
