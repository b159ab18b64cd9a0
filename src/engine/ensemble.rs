//! Ensemble: integer accumulators over realizations. Counts are kept as
//! per-row crossing differences per batch (i64), exit positions per
//! realization (while N <= 10⁶) and always as a histogram, plus exactly
//! summed exit moments. Every accumulator is an integer, so merging in any
//! order on any number of threads or devices gives identical results, and
//! memory does not grow with N beyond the per-realization exits.

use std::ops::Range;
use std::sync::Mutex;

use crate::engine::raster::{Grid, prefix_rows_into};
use crate::scenario::Scenario;

/// Keep per-realization exits up to this many realizations.
pub(crate) const MAX_STORED_EXITS: u64 = 1_000_000;

/// Exit positions are summed as round(y · 2²⁴) in i128: exact and order-free.
const EXIT_SCALE: f64 = 16_777_216.0;

/// First bytes of a serialized accumulator (format 1).
const STATE_MAGIC: &[u8; 8] = b"SZACC\x01\0\0";

fn put(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// Reads a serialized accumulator front to back.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or("truncated accumulator state")?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], String> {
        Ok(self.take(N)?.try_into().expect("length checked"))
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.array()?))
    }
}

/// Contributions of some realizations that all belong to one batch.
#[derive(Debug, Default)]
pub struct Tally {
    /// Batch index.
    pub batch: u32,
    /// Realizations tallied.
    pub n: u64,
    /// (flat cell index, ±1) crossing differences.
    pub diff: Vec<(u32, i32)>,
    /// (realization, exit y in cm).
    pub exits: Vec<(u64, f32)>,
    /// Realizations whose path could not be traced.
    pub flagged: Vec<u64>,
}

impl Tally {
    /// Empties the tally for reuse with another batch.
    pub fn reset(&mut self, batch: u32) {
        self.batch = batch;
        self.n = 0;
        self.diff.clear();
        self.exits.clear();
        self.flagged.clear();
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Moments {
    n: u64,
    sum: i128,
    sum_sq: i128,
}

#[derive(Debug)]
struct Inner {
    diff: Vec<i64>,
    moments: Vec<Moments>,
    exits: Option<Vec<f32>>,
    hist: Vec<u64>,
    flagged: Vec<u64>,
}

/// Thread-safe accumulator for a whole run.
#[derive(Debug)]
pub struct Accumulator {
    grid: Grid,
    realizations: u64,
    batches: u32,
    /// Realizations per block: batches are made of whole blocks.
    block: u64,
    inner: Mutex<Inner>,
}

/// Per-batch exit statistics.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct BatchExit {
    /// Realizations in the batch (flagged ones excluded).
    pub n: u64,
    /// Mean exit y (cm).
    pub mean_cm: f64,
    /// Standard deviation of the exit y (cm).
    pub std_cm: f64,
}

/// Bit-for-bit equality: a batch without realizations has a NaN mean, and
/// two such batches are the same result.
impl PartialEq for BatchExit {
    fn eq(&self, o: &Self) -> bool {
        self.n == o.n
            && self.mean_cm.to_bits() == o.mean_cm.to_bits()
            && self.std_cm.to_bits() == o.std_cm.to_bits()
    }
}

/// The finished ensemble.
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleResult {
    /// Evaluation grid.
    pub grid: Grid,
    /// Realizations that entered the counts.
    pub realizations: u64,
    /// Counts of realizations in which each cell lies right of the path, per
    /// batch, `[batch][row][col]` flattened.
    pub right_counts: Vec<Vec<u64>>,
    /// Exit y per realization (NaN for flagged ones), if N <= 10⁶.
    pub exits: Option<Vec<f32>>,
    /// Histogram of exit y: bin c is centred on the column boundary
    /// y = −W/2 + c·dy (c = 0..=ny), see [`Grid::exit_bin`].
    pub exit_histogram: Vec<u64>,
    /// Exit statistics per batch.
    pub batch_exits: Vec<BatchExit>,
    /// Exit statistics over all realizations.
    pub exit: BatchExit,
    /// Realizations whose path could not be traced (not in the counts).
    pub flagged: Vec<u64>,
}

impl Accumulator {
    /// [`Accumulator::new`] with its buffers (the per-batch counts, the
    /// stored exits) reserved fallibly: [`crate::Error::OutOfMemory`]
    /// instead of an abort, for a run's one big accumulator.
    pub fn try_new(sc: &Scenario, grid: Grid) -> crate::Result<Self> {
        let n = sc.ensemble.realizations;
        let b = sc.ensemble.batches;
        Ok(Accumulator {
            grid,
            realizations: n,
            batches: b,
            block: sc.redraw_every(),
            inner: Mutex::new(Inner {
                diff: crate::Error::try_filled(
                    b as usize * grid.cells(),
                    0,
                    "the per-batch accumulators",
                )?,
                moments: vec![Moments::default(); b as usize],
                exits: (n <= MAX_STORED_EXITS)
                    .then(|| crate::Error::try_filled(n as usize, f32::NAN, "the stored exits"))
                    .transpose()?,
                hist: vec![0; grid.ny + 1],
                flagged: Vec::new(),
            }),
        })
    }

    /// An empty accumulator for the scenario's ensemble on `grid`.
    pub fn new(sc: &Scenario, grid: Grid) -> Self {
        let n = sc.ensemble.realizations;
        let b = sc.ensemble.batches;
        Accumulator {
            grid,
            realizations: n,
            batches: b,
            block: sc.redraw_every(),
            inner: Mutex::new(Inner {
                diff: vec![0; b as usize * grid.cells()],
                moments: vec![Moments::default(); b as usize],
                exits: (n <= MAX_STORED_EXITS).then(|| vec![f32::NAN; n as usize]),
                hist: vec![0; grid.ny + 1],
                flagged: Vec::new(),
            }),
        }
    }

    /// The evaluation grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// Batches of the run (accumulator regions).
    pub fn batches(&self) -> u32 {
        self.batches
    }

    /// Batch of realization k: whole blocks of `lattice.redraw_every`
    /// realizations (one lattice draw each) dealt round-robin,
    /// batch(k) = ⌊k / L⌋ mod B. It does not depend on N, so a run of N is a
    /// prefix of a run of M > N in every output, and a batch holds whole
    /// lattice draws (its scatter includes the lattice's).
    pub fn batch_of(&self, k: u64) -> u32 {
        ((k / self.block) % u64::from(self.batches)) as u32
    }

    /// Splits `range` into pieces of at most `chunk` realizations that never
    /// straddle a block (so never a batch) boundary. Lazy: nothing is sized
    /// by the range.
    pub fn chunks(
        &self,
        range: Range<u64>,
        chunk: u64,
    ) -> impl Iterator<Item = Range<u64>> + use<> {
        let block = self.block;
        let chunk = chunk.max(1);
        let mut s = range.start;
        std::iter::from_fn(move || {
            (s < range.end).then(|| {
                let block_end = (s / block + 1).saturating_mul(block);
                let e = s.saturating_add(chunk).min(range.end).min(block_end);
                let r = s..e;
                s = e;
                r
            })
        })
    }

    /// The accumulator's whole state as bytes (little-endian integers), for
    /// a checkpoint: with [`Accumulator::restore`] a run continues exactly
    /// where it stopped.
    pub fn to_bytes(&self) -> Vec<u8> {
        let g = self.inner.lock().expect("accumulator lock");
        let mut out = Vec::with_capacity(64 + g.diff.len() * 8 + g.hist.len() * 8);
        Self::state_into(&g, self, &mut out);
        out
    }

    /// [`Accumulator::to_bytes`] into memory reserved fallibly
    /// ([`crate::Error::OutOfMemory`]): the state of a large run is as
    /// large as its accumulators.
    pub fn try_to_bytes(&self) -> crate::Result<Vec<u8>> {
        let g = self.inner.lock().expect("accumulator lock");
        let exits = g.exits.as_ref().map_or(0, Vec::len);
        let len = 96
            + g.diff.len() * 8
            + g.moments.len() * 40
            + exits * 4
            + g.hist.len() * 8
            + g.flagged.len() * 8;
        let mut out = Vec::new();
        crate::Error::try_reserve(&mut out, len, "the accumulator's state (ensemble.bin)")?;
        Self::state_into(&g, self, &mut out);
        Ok(out)
    }

    fn state_into(g: &Inner, this: &Accumulator, out: &mut Vec<u8>) {
        let out = &mut *out;
        out.extend_from_slice(STATE_MAGIC);
        put(out, this.realizations);
        put(out, u64::from(this.batches));
        put(out, this.grid.cells() as u64);
        put(out, this.grid.ny as u64);
        for &d in &g.diff {
            out.extend_from_slice(&d.to_le_bytes());
        }
        for m in &g.moments {
            put(out, m.n);
            out.extend_from_slice(&m.sum.to_le_bytes());
            out.extend_from_slice(&m.sum_sq.to_le_bytes());
        }
        let mut flagged = g.flagged.clone();
        flagged.sort_unstable();
        match &g.exits {
            Some(ex) => {
                put(out, 1);
                put(out, ex.len() as u64);
                for &y in ex {
                    out.extend_from_slice(&y.to_bits().to_le_bytes());
                }
            }
            None => put(out, 0),
        }
        put(out, g.hist.len() as u64);
        for &h in &g.hist {
            put(out, h);
        }
        // Sorted: the bytes must not depend on the order threads finished in.
        put(out, flagged.len() as u64);
        for &f in &flagged {
            put(out, f);
        }
    }

    /// An accumulator for the scenario's ensemble on `grid` holding the state
    /// that [`Accumulator::to_bytes`] wrote. Refuses bytes of another shape
    /// (another scenario or grid) or a truncated state.
    pub fn restore(sc: &Scenario, grid: Grid, bytes: &[u8]) -> Result<Self, String> {
        Self::restore_into(Accumulator::new(sc, grid), bytes)
    }

    /// [`Accumulator::restore`] into an accumulator reserved fallibly: the
    /// outer error is [`crate::Error::OutOfMemory`], the inner one says why
    /// the bytes do not fit.
    pub fn try_restore(
        sc: &Scenario,
        grid: Grid,
        bytes: &[u8],
    ) -> crate::Result<Result<Self, String>> {
        Ok(Self::restore_into(Accumulator::try_new(sc, grid)?, bytes))
    }

    fn restore_into(fresh: Accumulator, bytes: &[u8]) -> Result<Self, String> {
        let grid = fresh.grid;
        let mut r = Reader { bytes, at: 0 };
        if r.take(STATE_MAGIC.len())? != STATE_MAGIC {
            return Err("not an accumulator state".into());
        }
        let shape = [
            fresh.realizations,
            u64::from(fresh.batches),
            grid.cells() as u64,
            grid.ny as u64,
        ];
        let got = [r.u64()?, r.u64()?, r.u64()?, r.u64()?];
        if got != shape {
            return Err(format!(
                "state of another ensemble: (realizations, batches, cells, columns) = \
                 {got:?}, this scenario has {shape:?}"
            ));
        }
        {
            let mut g = fresh.inner.lock().expect("accumulator lock");
            for d in g.diff.iter_mut() {
                *d = i64::from_le_bytes(r.array()?);
            }
            for m in g.moments.iter_mut() {
                m.n = r.u64()?;
                m.sum = i128::from_le_bytes(r.array()?);
                m.sum_sq = i128::from_le_bytes(r.array()?);
            }
            match (r.u64()?, g.exits.as_mut()) {
                (0, None) => {}
                (1, Some(ex)) => {
                    if r.u64()? != ex.len() as u64 {
                        return Err("stored exits of another length".into());
                    }
                    for y in ex.iter_mut() {
                        *y = f32::from_bits(u32::from_le_bytes(r.array()?));
                    }
                }
                _ => return Err("stored exits do not match the ensemble size".into()),
            }
            if r.u64()? != g.hist.len() as u64 {
                return Err("exit histogram of another length".into());
            }
            for h in g.hist.iter_mut() {
                *h = r.u64()?;
            }
            let nf = r.u64()?;
            if nf > fresh.realizations {
                return Err("more flagged realizations than realizations".into());
            }
            g.flagged = (0..nf).map(|_| r.u64()).collect::<Result<_, _>>()?;
        }
        if r.at != bytes.len() {
            return Err(format!("{} trailing bytes", bytes.len() - r.at));
        }
        Ok(fresh)
    }

    /// Realizations merged so far (flagged ones included).
    pub fn solved(&self) -> u64 {
        let g = self.inner.lock().expect("accumulator lock");
        g.moments.iter().map(|m| m.n).sum::<u64>() + g.flagged.len() as u64
    }

    /// An empty accumulator of the same shape (a private one for a unit of
    /// work that must be added whole or not at all).
    pub fn empty_like(&self) -> Accumulator {
        self.shaped(
            |len, v: i64, _| Ok(vec![v; len]),
            |len, v: f32, _| Ok(vec![v; len]),
        )
        .expect("infallible allocation")
    }

    /// [`Accumulator::empty_like`] reserved fallibly
    /// ([`crate::Error::OutOfMemory`]): a unit of work of several devices
    /// holds one beside the run's.
    pub fn try_empty_like(&self) -> crate::Result<Accumulator> {
        self.shaped(crate::Error::try_filled, crate::Error::try_filled)
    }

    fn shaped(
        &self,
        counts: impl Fn(usize, i64, &str) -> crate::Result<Vec<i64>>,
        exits: impl Fn(usize, f32, &str) -> crate::Result<Vec<f32>>,
    ) -> crate::Result<Accumulator> {
        let g = self.inner.lock().expect("accumulator lock");
        Ok(Accumulator {
            grid: self.grid,
            realizations: self.realizations,
            batches: self.batches,
            block: self.block,
            inner: Mutex::new(Inner {
                diff: counts(g.diff.len(), 0, "a unit's accumulators")?,
                moments: vec![Moments::default(); g.moments.len()],
                exits: g
                    .exits
                    .as_ref()
                    .map(|e| exits(e.len(), f32::NAN, "a unit's stored exits"))
                    .transpose()?,
                hist: vec![0; g.hist.len()],
                flagged: Vec::new(),
            }),
        })
    }

    /// Adds everything `other` holds (another part of the same ensemble, of
    /// the same or a smaller N) to this accumulator: integer sums, so the
    /// order of absorbing never matters. Refuses another grid, batch count
    /// or block size.
    pub fn absorb(&self, other: &Accumulator) -> Result<(), String> {
        if other.grid.cells() != self.grid.cells()
            || other.grid.ny != self.grid.ny
            || other.batches != self.batches
            || other.block != self.block
            || other.realizations > self.realizations
        {
            return Err("a part of another ensemble (grid, batches, block or N differ)".into());
        }
        let o = other.inner.lock().expect("accumulator lock");
        let mut g = self.inner.lock().expect("accumulator lock");
        for (d, &x) in g.diff.iter_mut().zip(&o.diff) {
            *d += x;
        }
        for (m, x) in g.moments.iter_mut().zip(&o.moments) {
            m.n += x.n;
            m.sum += x.sum;
            m.sum_sq += x.sum_sq;
        }
        for (h, &x) in g.hist.iter_mut().zip(&o.hist) {
            *h += x;
        }
        g.flagged.extend_from_slice(&o.flagged);
        if let (Some(ex), Some(oe)) = (g.exits.as_mut(), o.exits.as_ref()) {
            for (e, &y) in ex.iter_mut().zip(oe) {
                if !y.is_nan() {
                    *e = y;
                }
            }
        }
        Ok(())
    }

    /// Adds a tally. Order of calls does not matter.
    pub fn merge(&self, t: &Tally) {
        let cells = self.grid.cells();
        let mut g = self.inner.lock().expect("accumulator lock");
        let base = t.batch as usize * cells;
        for &(c, s) in &t.diff {
            g.diff[base + c as usize] += i64::from(s);
        }
        let mut m = g.moments[t.batch as usize];
        for &(k, y) in &t.exits {
            let q = (f64::from(y) * EXIT_SCALE).round() as i128;
            m.n += 1;
            m.sum += q;
            m.sum_sq += q * q;
            if let Some(ex) = g.exits.as_mut() {
                ex[k as usize] = y;
            }
            g.hist[self.grid.exit_bin(f64::from(y))] += 1;
        }
        g.moments[t.batch as usize] = m;
        g.flagged.extend_from_slice(&t.flagged);
    }

    /// Adds a batch's dense differences (e.g. read back from a GPU), given as
    /// wrapping u32 two's-complement values.
    pub fn merge_dense_wrapping(&self, batch: u32, diff: &[u32]) {
        let cells = self.grid.cells();
        assert_eq!(diff.len(), cells);
        let mut g = self.inner.lock().expect("accumulator lock");
        let base = batch as usize * cells;
        for (acc, &d) in g.diff[base..base + cells].iter_mut().zip(diff) {
            *acc += i64::from(d as i32);
        }
    }

    /// Finishes the run.
    pub fn finish(self) -> EnsembleResult {
        crate::Error::or_abort(self.try_finish())
    }

    /// [`Accumulator::finish`] with the counts (as large as the per-batch
    /// accumulators, which they sit beside) reserved fallibly:
    /// [`crate::Error::OutOfMemory`] instead of an abort.
    pub fn try_finish(self) -> crate::Result<EnsembleResult> {
        let grid = self.grid;
        let mut g = self.inner.into_inner().expect("accumulator lock");
        g.flagged.sort_unstable();
        let mut right_counts: Vec<Vec<u64>> = Vec::new();
        crate::Error::try_reserve(
            &mut right_counts,
            self.batches as usize,
            "the ensemble's counts",
        )?;
        for d in g.diff.chunks(grid.cells()) {
            let mut counts = Vec::new();
            crate::Error::try_reserve(&mut counts, d.len(), "the ensemble's counts")?;
            prefix_rows_into(d, grid.ny, &mut counts);
            right_counts.push(counts);
        }
        let stats = |m: Moments| {
            let n = m.n as f64;
            let mean = m.sum as f64 / n / EXIT_SCALE;
            let var = (m.sum_sq as f64 / n - (m.sum as f64 / n).powi(2)).max(0.0)
                / (EXIT_SCALE * EXIT_SCALE);
            // Sample standard deviation (n − 1).
            let std = if m.n > 1 {
                (var * n / (n - 1.0)).sqrt()
            } else {
                0.0
            };
            BatchExit {
                n: m.n,
                mean_cm: if m.n > 0 { mean } else { f64::NAN },
                std_cm: std,
            }
        };
        let total = g.moments.iter().fold(Moments::default(), |a, m| Moments {
            n: a.n + m.n,
            sum: a.sum + m.sum,
            sum_sq: a.sum_sq + m.sum_sq,
        });
        Ok(EnsembleResult {
            grid,
            realizations: total.n,
            right_counts,
            exits: g.exits,
            exit_histogram: g.hist,
            batch_exits: g.moments.iter().map(|&m| stats(m)).collect(),
            exit: stats(total),
            flagged: g.flagged,
        })
    }
}

impl EnsembleResult {
    /// Counts summed over batches, `[row][col]` flattened.
    pub fn total_right_counts(&self) -> Vec<u64> {
        crate::Error::or_abort(self.try_total_right_counts())
    }

    /// [`EnsembleResult::total_right_counts`] reserved fallibly
    /// ([`crate::Error::OutOfMemory`]).
    pub fn try_total_right_counts(&self) -> crate::Result<Vec<u64>> {
        let mut tot = crate::Error::try_filled(self.grid.cells(), 0u64, "the summed counts")?;
        for b in &self.right_counts {
            for (t, &c) in tot.iter_mut().zip(b) {
                *t += c;
            }
        }
        Ok(tot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// An accumulator of `n` realizations in `b` batches on a coarse grid.
    fn acc(n: u64, b: u32) -> Accumulator {
        let sc = Scenario::preset("homogeneous", &[])
            .unwrap()
            .derive(|s| {
                s.ensemble.realizations = n;
                s.ensemble.batches = b;
                s.grid.cell_cm = 0.5;
            })
            .unwrap();
        Accumulator::new(&sc, Grid::new(&sc))
    }

    /// The fallible twins give the same bytes, and a buffer the allocator
    /// cannot give is an error naming it instead of an abort.
    #[test]
    fn big_buffers_are_reserved_fallibly() {
        let a = acc(50, 3);
        assert_eq!(a.try_to_bytes().unwrap(), a.to_bytes());
        assert_eq!(
            a.try_empty_like().unwrap().to_bytes(),
            a.empty_like().to_bytes()
        );
        let e = crate::Error::try_filled(usize::MAX / 16, 0u64, "the test's buffer").unwrap_err();
        assert!(matches!(e, crate::Error::OutOfMemory { .. }), "{e:?}");
        let msg = e.to_string();
        assert!(
            msg.contains("the test's buffer") && msg.contains("out of memory"),
            "{msg}"
        );
        assert!(!e.is_input_error(), "exit 1, a runtime failure");
    }

    #[test]
    fn a_restored_state_finishes_like_the_original() {
        let a = acc(50, 3);
        let mut t = Tally::default();
        t.reset(1);
        t.n = 2;
        t.diff = vec![(3, 1), (7, -1)];
        t.exits = vec![(20, 0.25), (21, -0.5)];
        t.flagged = vec![22];
        a.merge(&t);
        let bytes = a.to_bytes();
        let sc = Scenario::preset("homogeneous", &[])
            .unwrap()
            .derive(|s| {
                s.ensemble.realizations = 50;
                s.ensemble.batches = 3;
                s.grid.cell_cm = 0.5;
            })
            .unwrap();
        let b = Accumulator::restore(&sc, Grid::new(&sc), &bytes).unwrap();
        assert_eq!(b.to_bytes(), bytes);
        // NaN exits (unsolved realizations) make `==` false: compare the text.
        assert_eq!(format!("{:?}", a.finish()), format!("{:?}", b.finish()));
        // Another shape, a truncated or padded state: refused.
        let other = sc.derive(|s| s.ensemble.batches = 2).unwrap();
        assert!(Accumulator::restore(&other, Grid::new(&other), &bytes).is_err());
        assert!(Accumulator::restore(&sc, Grid::new(&sc), &bytes[..bytes.len() - 1]).is_err());
        let mut long = bytes.clone();
        long.push(0);
        assert!(Accumulator::restore(&sc, Grid::new(&sc), &long).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// A batch is a set of whole blocks dealt round-robin, and does not
        /// depend on N: a run of N is a prefix of a run of M > N.
        #[test]
        fn batches_are_whole_blocks_independent_of_n(n in 1u64..3000, m in 1u64..3000, b in 1u32..50) {
            let (x, y) = (acc(n, b), acc(m, b));
            let block = x.block;
            for k in 0..n.min(m) {
                prop_assert_eq!(x.batch_of(k), y.batch_of(k));
                // Within a block, one batch; the next block, the next batch.
                prop_assert_eq!(x.batch_of(k), x.batch_of(k / block * block));
                prop_assert_eq!(
                    x.batch_of(k + block),
                    (x.batch_of(k) + 1) % x.batches
                );
            }
        }

        /// Chunks tile the range in order, hold at most `chunk` realizations
        /// and never straddle a block boundary (so never a batch's).
        #[test]
        fn chunks_tile_the_range_within_batches(
            n in 1u64..3000,
            b in 1u32..100,
            chunk in 1u64..500,
            start_frac in 0.0f64..1.0,
        ) {
            let a = acc(n, b);
            let start = ((n as f64) * start_frac) as u64;
            let pieces: Vec<_> = a.chunks(start..n, chunk).collect();
            let mut at = start;
            for p in &pieces {
                prop_assert_eq!(p.start, at);
                prop_assert!(p.end > p.start && p.end - p.start <= chunk);
                prop_assert_eq!(p.start / a.block, (p.end - 1) / a.block);
                at = p.end;
            }
            prop_assert_eq!(at, n.max(start));
        }
    }
}
