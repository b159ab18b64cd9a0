//! The chunk life cycle: upload → submit → complete (wait, read back,
//! validate) → merge into the [`Accumulator`].
//!
//! Input: a prepared lattice (its plan, pipeline and [`SLOTS`] chunk
//! slots) and a realization range. Output: the range's crossing
//! differences, exits and flagged realizations in the accumulator, the same
//! integers the CPU backend adds. Per chunk the host generates the bond
//! weights on all cores (the counter-based medium, so they equal the CPU
//! path's) and hands them to the driver a piece at a time; the device writes
//! per realization an exit and a flag and adds the path's crossing
//! differences into the slot's u32 buffer with integer atomics. With two
//! slots the host generates and uploads chunk i+1 while the device solves
//! chunk i. A chunk is merged whole or not at all, so a failure leaves the
//! accumulator with complete chunks only.

use std::collections::VecDeque;
use std::ops::Range;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;

use super::error::GpuError;
use super::layout::{FLAG_NO_EXIT, FLAG_NO_PREDECESSOR, FLAG_OK, FLAG_STEP_CAP, RealizationResult};
use super::slot::SLOTS;
use super::{GpuBackend, Prepared};
use crate::backend::Job;
use crate::ensemble::{Accumulator, Tally};
use crate::lattice::{Lattice, NOT_SINK};

/// Host bytes of weights generated before they are handed to the driver:
/// bounds the host buffer independently of the chunk size.
pub(crate) const HOST_PIECE_BYTES: u64 = 64 << 20;

type MapResult = std::result::Result<(), wgpu::BufferAsyncError>;

/// A submitted chunk whose results have not been merged yet.
pub(crate) struct InFlight {
    slot: usize,
    range: Range<u64>,
    batch: u32,
    submission: wgpu::SubmissionIndex,
    mapped: Arc<Mutex<Option<MapResult>>>,
    submitted: Instant,
}

fn no_lattice() -> GpuError {
    GpuError::other("internal", "no lattice prepared")
}

/// The tally of one chunk's results (realizations `first..`), and the
/// relaxation rounds they took. Errors on a result the kernel cannot have
/// written: an exit that is not a sink, or no flag at all.
fn tally(
    results: &[RealizationResult],
    first: u64,
    batch: u32,
    lat: &Lattice,
) -> Result<(Tally, u64), GpuError> {
    let mut tally = Tally::default();
    tally.reset(batch);
    let mut rounds = 0u64;
    for (j, r) in results.iter().enumerate() {
        let k = first + j as u64;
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
    Ok((tally, rounds))
}

impl GpuBackend {
    fn prepared(&self) -> Result<&Prepared, GpuError> {
        self.prepared.as_ref().ok_or_else(no_lattice)
    }

    /// Generates the weights of `range` on all cores and hands them to the
    /// driver for `slot`, a host piece at a time. Safe while the slot's
    /// previous chunk still runs: queue writes take effect at the next
    /// submission, after the work submitted before it.
    fn upload(&mut self, slot: usize, job: &Job<'_>, range: Range<u64>) -> Result<(), GpuError> {
        let prep = self.prepared.as_ref().ok_or_else(no_lattice)?;
        let s = &prep.slots[slot];
        let mut params = prep.image.params;
        params.count = (range.end - range.start) as u32;
        let [key0, key1] = job.medium.key();
        params.key0 = key0;
        params.key1 = key1;
        params.first_lo = range.start as u32;
        params.first_hi = (range.start >> 32) as u32;
        params.delta_bits = job.medium.delta().to_bits();
        params.zero = 0;
        self.queue
            .write_buffer(&s.params, 0, bytemuck::bytes_of(&params));
        let bonds = job.lattice.bonds.len();
        if bonds == 0 || prep.plan.device_weights {
            return Ok(());
        }
        let per = (self.piece_bytes / (4 * bonds as u64)).max(1);
        let base = &job.lattice.base_cost;
        let mut k = range.start;
        while k < range.end {
            let e = (k + per).min(range.end);
            let t0 = Instant::now();
            self.host.resize((e - k) as usize * bonds, 0.0);
            let host = &mut self.host;
            self.pool.install(|| {
                host.par_chunks_mut(bonds)
                    .enumerate()
                    .for_each(|(j, w)| job.medium.fill_weights(k + j as u64, base, w));
            });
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
    fn submit(&mut self, slot: usize, range: Range<u64>, batch: u32) -> Result<InFlight, GpuError> {
        let t0 = Instant::now();
        let prep = self.prepared()?;
        let s = &prep.slots[slot];
        let count = (range.end - range.start) as u32;
        let cells = prep.image.params.cells;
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
    fn complete(&mut self, f: InFlight, job: &Job<'_>, acc: &Accumulator) -> Result<u64, GpuError> {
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
        let count = (f.range.end - f.range.start) as usize;
        let cells = prep.image.params.cells as usize;
        let (results, diff, stamps) = {
            let view = s
                .readback
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuError::other("mapping results", e))?;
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

        let (tally, rounds) = tally(&results, f.range.start, f.batch, job.lattice)?;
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

    /// Prepares `job`'s lattice and runs `range` through the slots in
    /// chunks that never straddle a batch. `merged` counts the realizations
    /// merged so far; `submitted` turns true once work reached the device.
    pub(super) fn run_chunks(
        &mut self,
        job: &Job<'_>,
        range: Range<u64>,
        acc: &Accumulator,
        progress: &(dyn Fn(u64) + Sync),
        merged: &mut u64,
        submitted: &mut bool,
    ) -> Result<(), GpuError> {
        self.prepare(job, acc.grid().cells())?;
        let batch = self.prepared.as_ref().map_or(1, |p| p.plan.batch);
        let chunks = acc.chunks(range, u64::from(batch));
        let mut inflight: VecDeque<InFlight> = VecDeque::with_capacity(SLOTS);
        for (i, ch) in chunks.enumerate() {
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
