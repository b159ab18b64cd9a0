//! The chunk life cycle: cut a work list into chunks → upload → submit →
//! complete (wait, read back, validate) → merge into the [`Accumulator`].
//!
//! Input: a planned backend (its [`super::GpuPlan`], pipeline and [`SLOTS`]
//! chunk slots) and a work list (several lattices, each with a realization
//! range). Output: the list's crossing differences, exits and flagged
//! realizations in the accumulator, the same integers the CPU backend adds.
//!
//! A chunk is one dispatch. It may mix lattice draws and batches: [`cut`]
//! fills it, in the order of the work list, with up to `plan.batch`
//! realizations whose packed lattices fit `plan.graph_words` and whose
//! batches fit `plan.acc_slots` accumulator regions (one medium per chunk).
//! The host packs the chunk's lattices behind a header table into the slot's
//! `graph` buffer (skipped when the slot holds the same lattices), writes
//! the job table (per workgroup: realization, lattice, region, weights
//! offset) and, with host weights, generates the bond weights on all cores
//! (the counter-based medium, so they equal the CPU path's) and hands them
//! to the driver a piece at a time. The device writes per realization an
//! exit and a flag and adds the path's crossing differences into its
//! region of the slot's u32 buffer with integer atomics; each region is
//! merged into its batch. With two slots the host prepares chunk i+1 while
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
    RealizationResult, WorkItem, image_words, pack, pack_words,
};
use super::plan::{GpuPlan, Sizes, mean_cost};
use super::slot::SLOTS;
use super::{GpuBackend, Prepared};
use crate::backend::Work;
use crate::ensemble::{Accumulator, Tally};
use crate::lattice::{Lattice, NOT_SINK};

/// Host bytes of weights generated before they are handed to the driver:
/// bounds the host buffer independently of the chunk size.
pub(crate) const HOST_PIECE_BYTES: u64 = 64 << 20;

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
    /// Local accumulator region.
    pub acc: u32,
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
    /// Batch of each accumulator region.
    pub batches: Vec<u32>,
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
/// of item i's lattice, `medium[i]` = its medium's (key, Δ bits)). Chunks
/// follow the list's order; a new chunk starts when the current one is
/// full, when its pack or its regions would overflow, or when the medium
/// changes.
pub(crate) fn cut(
    work: &[Work<'_>],
    words: &[u64],
    medium: &[[u32; 3]],
    acc: &Accumulator,
    plan: &GpuPlan,
) -> Vec<Chunk> {
    let mut out = Vec::new();
    let mut cur = Chunk::default();
    let mut cur_medium: Option<[u32; 3]> = None;
    let cap = plan.batch.max(1);
    for (wi, w) in work.iter().enumerate() {
        let id = lattice_id(w.job.lattice);
        for block in acc.chunks(w.range.clone(), u64::MAX) {
            let b = acc.batch_of(block.start);
            let mut k = block.start;
            while k < block.end {
                let graph = cur.graphs.iter().position(|&g| g == id);
                let region = cur.batches.iter().position(|&x| x == b);
                let grow = if graph.is_none() {
                    pack_words([words[wi]])
                } else {
                    0
                };
                let fits = cur.count < cap
                    && cur.words + grow <= plan.graph_words
                    && (region.is_some() || cur.batches.len() < plan.acc_slots as usize)
                    && cur_medium.is_none_or(|m| m == medium[wi]);
                if !fits {
                    debug_assert!(cur.count > 0, "an empty chunk takes any realization");
                    out.push(std::mem::take(&mut cur));
                    cur_medium = None;
                    continue;
                }
                cur_medium = Some(medium[wi]);
                let graph = graph.unwrap_or_else(|| {
                    cur.graphs.push(id);
                    cur.graph_work.push(wi);
                    cur.words += grow;
                    cur.graphs.len() - 1
                }) as u32;
                let region = region.unwrap_or_else(|| {
                    cur.batches.push(b);
                    cur.batches.len() - 1
                }) as u32;
                let take = (block.end - k).min(u64::from(cap - cur.count));
                cur.segs.push(Seg {
                    work: wi,
                    range: k..k + take,
                    graph,
                    acc: region,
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
    work: &[Work<'_>],
) -> Result<(Vec<Tally>, u64), GpuError> {
    let mut tallies: Vec<Tally> = chunk
        .batches
        .iter()
        .map(|&b| {
            let mut t = Tally::default();
            t.reset(b);
            t
        })
        .collect();
    let mut rounds = 0u64;
    let mut j = 0usize;
    for seg in &chunk.segs {
        let (lat, crossings) = (work[seg.work].job.lattice, work[seg.work].job.crossings);
        let tally = &mut tallies[seg.acc as usize];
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
                    // The device added the path's own crossings; the
                    // closure along the left wall (axis exits) is the
                    // host's, as on the CPU path.
                    crossings.close(lat, r.exit, |c, s| tally.diff.push((c, s)));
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
    /// the weights on all cores and hands them to the driver, a host piece
    /// at a time. Safe while the slot's previous chunk still runs: queue
    /// writes take effect at the next submission, after the work submitted
    /// before it.
    fn upload(&mut self, slot: usize, work: &[Work<'_>], chunk: &Chunk) -> Result<(), GpuError> {
        let t0 = Instant::now();
        let prep = self.prepared.as_mut().ok_or_else(no_lattice)?;
        let medium = work[chunk.segs[0].work].job.medium;
        let [key0, key1] = medium.key();
        let params = Params {
            count: chunk.count,
            cells: prep.cells,
            stride: prep.plan.stride,
            graphs: chunk.graphs.len() as u32,
            key0,
            key1,
            delta_bits: medium.delta().to_bits(),
            zero: 0,
        };
        let s = &mut prep.slots[slot];
        self.queue
            .write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
        // The job table, and where each realization's weights go.
        let mut jobs = Vec::with_capacity(chunk.count as usize);
        let mut wbase = 0u64;
        for seg in &chunk.segs {
            let bonds = work[seg.work].job.lattice.bonds.len() as u64;
            for k in seg.range.clone() {
                jobs.push(WorkItem {
                    k_lo: k as u32,
                    k_hi: (k >> 32) as u32,
                    graph: seg.graph,
                    acc: seg.acc,
                    wbase: wbase as u32,
                    _pad: 0,
                });
                wbase += bonds;
            }
        }
        debug_assert!(wbase <= u64::from(chunk.count) * u64::from(prep.plan.bonds_cap));
        self.queue
            .write_buffer(&s.jobs, 0, bytemuck::cast_slice(&jobs));
        let key = (self.epoch, chunk.graphs.clone());
        if s.packed.as_ref() != Some(&key) {
            let images = chunk
                .graph_work
                .iter()
                .map(|&wi| GraphImage::new(work[wi].job.lattice, work[wi].job.crossings))
                .collect::<Result<Vec<_>, _>>()?;
            pack(&images, &mut self.packed)?;
            self.queue
                .write_buffer(&s.graph, 0, bytemuck::cast_slice(&self.packed));
            s.packed = Some(key);
        }
        self.timings.upload_s += t0.elapsed().as_secs_f64();
        if prep.plan.device_weights {
            return Ok(());
        }
        // Host weights, in pieces of about piece_bytes.
        let reals: Vec<(u64, usize)> = chunk
            .segs
            .iter()
            .flat_map(|seg| seg.range.clone().map(move |k| (k, seg.work)))
            .collect();
        let mut at = 0usize;
        let mut offset = 0u64;
        while at < reals.len() {
            let mut end = at;
            let mut words = 0usize;
            while end < reals.len() {
                let b = work[reals[end].1].job.lattice.bonds.len();
                if end > at && 4 * (words + b) as u64 > self.piece_bytes {
                    break;
                }
                words += b;
                end += 1;
            }
            let t0 = Instant::now();
            self.host.resize(words, 0.0);
            let mut rest: &mut [f32] = &mut self.host;
            let mut slices = Vec::with_capacity(end - at);
            for &(k, wi) in &reals[at..end] {
                let (head, tail) = rest.split_at_mut(work[wi].job.lattice.bonds.len());
                slices.push((k, wi, head));
                rest = tail;
            }
            self.pool.install(|| {
                slices.into_par_iter().for_each(|(k, wi, w)| {
                    let job = &work[wi].job;
                    job.medium.fill_weights(k, &job.lattice.base_cost, w);
                });
            });
            let t1 = Instant::now();
            self.queue
                .write_buffer(&s.weights, 4 * offset, bytemuck::cast_slice(&self.host));
            self.timings.generate_s += (t1 - t0).as_secs_f64();
            self.timings.upload_s += t1.elapsed().as_secs_f64();
            offset += words as u64;
            at = end;
        }
        Ok(())
    }

    /// Encodes and submits the chunk uploaded into `slot`.
    fn submit(&mut self, slot: usize, chunk: Chunk) -> Result<InFlight, GpuError> {
        let t0 = Instant::now();
        let prep = self.prepared()?;
        let s = &prep.slots[slot];
        let count = chunk.count;
        let diff_bytes = 4 * u64::from(prep.cells) * chunk.batches.len() as u64;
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
    /// it is valid.
    fn complete(
        &mut self,
        f: InFlight,
        work: &[Work<'_>],
        acc: &Accumulator,
    ) -> Result<u64, GpuError> {
        let t0 = Instant::now();
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(f.submission),
                timeout: None,
            })
            .map_err(|e| GpuError::other("waiting for the device", e))?;
        let t1 = Instant::now();
        self.timings.wait_s += (t1 - t0).as_secs_f64();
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
        let cells = prep.cells as usize;
        let regions = f.chunk.batches.len();
        let (results, diff, stamps) = {
            let view = s
                .readback
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuError::other("mapping results", e))?;
            let res_bytes = count * size_of::<RealizationResult>();
            let results: Vec<RealizationResult> = bytemuck::pod_collect_to_vec(&view[..res_bytes]);
            let diff: Vec<u32> = bytemuck::pod_collect_to_vec(
                &view[s.diff_at as usize..s.diff_at as usize + 4 * cells * regions],
            );
            let stamps: Vec<u64> = bytemuck::pod_collect_to_vec(
                &view[s.stamps_at as usize..s.stamps_at as usize + 16],
            );
            (results, diff, stamps)
        };
        s.readback.unmap();

        let (tallies, rounds) = tally(&results, &f.chunk, work)?;
        for (t, region) in tallies.iter().zip(diff.chunks(cells.max(1))) {
            acc.merge(t);
            acc.merge_dense_wrapping(t.batch, region);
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
        t.max_chunk_realizations = t.max_chunk_realizations.max(count as u64);
        t.max_chunk_graphs = t.max_chunk_graphs.max(f.chunk.graphs.len() as u64);
        Ok(count as u64)
    }

    /// Plans for the work list's lattices (the largest of them), cuts the
    /// list into chunks and runs them through the slots in order. `merged`
    /// counts the realizations merged so far; `submitted` turns true once
    /// work reached the device.
    pub(super) fn run_chunks(
        &mut self,
        work: &[Work<'_>],
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
        merged: &mut u64,
        submitted: &mut bool,
    ) -> Result<(), GpuError> {
        let work: Vec<Work<'_>> = work
            .iter()
            .filter(|w| w.range.start < w.range.end)
            .cloned()
            .collect();
        if work.is_empty() {
            return Ok(());
        }
        let cells = u32::try_from(acc.grid().cells()).map_err(|_| GpuError::TooLarge {
            what: "grid cells in the kernel's u32 indices".into(),
            bytes: 4 * acc.grid().cells() as u64,
            limit: 4 * u64::from(u32::MAX),
        })?;
        let words: Vec<u64> = work
            .iter()
            .map(|w| image_words(w.job.lattice, w.job.crossings))
            .collect();
        let sizes = work
            .iter()
            .zip(&words)
            .map(|(w, &graph_words)| Sizes {
                nodes: w.job.lattice.nodes().min(u32::MAX as usize) as u32,
                bonds: w.job.lattice.bonds.len().min(u32::MAX as usize) as u32,
                cells,
                graph_words,
                acc_slots: acc.batches(),
                mean_bond_cost: 0.0,
            })
            .reduce(|a, b| a.max(&b))
            .expect("work is not empty");
        let sizes = Sizes {
            mean_bond_cost: mean_cost(&work[0].job.lattice.base_cost),
            ..sizes
        };
        self.prepare(&sizes, cells)?;
        self.epoch += 1;
        let media: Vec<[u32; 3]> = work
            .iter()
            .map(|w| {
                let [a, b] = w.job.medium.key();
                [a, b, w.job.medium.delta().to_bits()]
            })
            .collect();
        let chunks = cut(&work, &words, &media, acc, &self.prepared()?.plan);
        let mut inflight: VecDeque<InFlight> = VecDeque::with_capacity(SLOTS);
        for (i, ch) in chunks.into_iter().enumerate() {
            // Generate and upload while the device works on the chunks in flight.
            self.upload(i % SLOTS, &work, &ch)?;
            if inflight.len() == SLOTS
                && let Some(f) = inflight.pop_front()
            {
                let n = self.complete(f, &work, acc)?;
                *merged += n;
                progress(n);
            }
            *submitted = true;
            let f = self.submit(i % SLOTS, ch)?;
            inflight.push_back(f);
        }
        while let Some(f) = inflight.pop_front() {
            let n = self.complete(f, &work, acc)?;
            *merged += n;
            progress(n);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::backend::Job;
    use crate::medium::Medium;
    use crate::raster::Grid;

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
            nodes_cap: 256,
            act_cap: 16,
            workgroup_bytes: 0,
            weights_bytes: 4096,
            scratch_bytes: 0,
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
        let preps: Vec<_> = (0..9).map(|i| crate::app::prepare(&sc, &grid, i)).collect();
        let work: Vec<Work<'_>> = preps
            .iter()
            .enumerate()
            .map(|(i, p)| Work {
                job: Job {
                    lattice: &p.lattice,
                    crossings: &p.crossings,
                    medium: &medium,
                },
                range: (i as u64 * 7).max(3)..((i as u64 + 1) * 7).min(60),
            })
            .collect();
        let words: Vec<u64> = work
            .iter()
            .map(|w| image_words(w.job.lattice, w.job.crossings))
            .collect();
        let media = vec![[0, 0, 0]; work.len()];
        let big = *words.iter().max().unwrap();
        // Room for 4 lattices, 2 regions, 16 realizations per chunk.
        let p = plan(16, pack_words([big]) * 4, 2);
        let chunks = cut(&work, &words, &media, &acc, &p);
        let mut next = 3u64;
        for c in &chunks {
            assert!(c.count <= 16 && c.count > 0);
            assert!(c.graphs.len() <= 4 && c.batches.len() <= 2);
            assert!(c.words <= p.graph_words);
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
                    lattice_id(work[s.work].job.lattice)
                );
                assert_eq!(c.batches[s.acc as usize], acc.batch_of(k));
                assert_eq!(acc.batch_of(s.range.end - 1), acc.batch_of(k));
            }
        }
        assert_eq!(next, 60);
        assert!(chunks.iter().any(|c| c.graphs.len() > 1), "lattices mixed");
        // A medium change always starts a new chunk.
        let mut media2 = media.clone();
        media2[4] = [1, 0, 0];
        let c2 = cut(&work, &words, &media2, &acc, &p);
        for c in &c2 {
            let m: Vec<_> = c.segs.iter().map(|s| media2[s.work]).collect();
            assert!(m.windows(2).all(|w| w[0] == w[1]));
        }
    }
}
