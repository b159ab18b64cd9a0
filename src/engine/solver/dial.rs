//! Dial's algorithm: Dijkstra with a bucket queue. Bucket i holds the nodes
//! with tentative distance in [i·δ, (i+1)·δ), δ = the smallest weight of the
//! realization; a bucket's nodes cannot improve each other (every bond costs at
//! least δ), so each bucket is settled in one pass and a push or pop is O(1).
//! Buckets form a ring just longer than the largest weight.
//!
//! Bucket indices are computed in f64 and only steer the order of work: if
//! rounding puts an improved node back into the current bucket, the bucket is
//! simply drained again, so the final distances are exactly those of any other
//! correct solver (docs/gpu.md §5.1).

use super::{Solver, UNREACHED};
use crate::engine::lattice::{Lattice, NOT_SINK};

/// Longest bucket ring; beyond it the bucket width grows (fewer, fuller
/// buckets, drained repeatedly, still exact).
const MAX_RING: usize = 1 << 16;

/// Dijkstra with a ring of buckets, stopping after the bucket of the first
/// settled sink.
#[derive(Debug, Default)]
pub struct Dial {
    dist: Vec<u32>,
    ring: Vec<Vec<u32>>,
    work: Vec<u32>,
}

impl Dial {
    /// A solver with empty scratch.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Solver for Dial {
    fn name(&self) -> &'static str {
        "dial"
    }

    fn solve(&mut self, lattice: &Lattice, weights: &[f32]) -> &[u32] {
        let n = lattice.nodes();
        self.dist.clear();
        self.dist.resize(n, UNREACHED);
        // Positive f32 order like their bits, and integer min/max vectorises.
        let (lo, hi) = weights.iter().fold((u32::MAX, 0u32), |(a, b), &w| {
            (a.min(w.to_bits()), b.max(w.to_bits()))
        });
        let (wmin, wmax) = (f32::from_bits(lo), f32::from_bits(hi));
        if weights.is_empty() || !(wmin > 0.0 && wmax.is_finite()) {
            // Degenerate (no bonds): only the source is reached.
            if n > 0 {
                self.dist[lattice.source as usize] = 0;
            }
            return &self.dist;
        }
        let mut delta = wmin;
        // A power of two, so that the ring index is a mask, not a division.
        let mut ring_len = ((wmax / delta).ceil() as usize + 2).next_power_of_two();
        if ring_len > MAX_RING {
            delta = wmax / (MAX_RING - 2) as f32;
            ring_len = MAX_RING;
        }
        let mask = ring_len as u64 - 1;
        // Bucket indices in f64: exact enough at any ring size, and an index
        // only steers the order of work, never the distances.
        let inv = 1.0 / f64::from(delta);
        if self.ring.len() < ring_len {
            self.ring.resize_with(ring_len, Vec::new);
        }
        for b in &mut self.ring[..ring_len] {
            b.clear();
        }
        let bucket = |d: u32| (f64::from(f32::from_bits(d)) * inv) as u64;
        let dist = &mut self.dist[..];
        let (offsets, adj, sink_rank) = (
            &lattice.offsets[..],
            &lattice.adj[..],
            &lattice.sink_rank[..],
        );
        dist[lattice.source as usize] = 0;
        self.ring[0].push(lattice.source);
        let mut pending = 1usize; // entries in the ring
        let mut cur = 0u64;
        let mut found = false;
        while pending > 0 {
            let slot = (cur & mask) as usize;
            if self.ring[slot].is_empty() {
                if found {
                    break;
                }
                cur += 1;
                continue;
            }
            std::mem::swap(&mut self.work, &mut self.ring[slot]);
            pending -= self.work.len();
            let mut settled_any = false;
            for i in 0..self.work.len() {
                let v = self.work[i];
                let dv_bits = dist[v as usize];
                let b = bucket(dv_bits);
                if b < cur {
                    continue; // stale: the node was improved and settled earlier
                }
                if b > cur {
                    // A full ring early (the ring's margin prevents it, but
                    // never drop a node): back into its own slot.
                    self.ring[(b & mask) as usize].push(v);
                    pending += 1;
                    continue;
                }
                settled_any = true;
                if sink_rank[v as usize] != NOT_SINK {
                    found = true;
                }
                let dv = f32::from_bits(dv_bits);
                let (s, e) = (
                    offsets[v as usize] as usize,
                    offsets[v as usize + 1] as usize,
                );
                for a in &adj[s..e] {
                    let nd = (dv + weights[a.bond as usize]).to_bits();
                    let slot_d = &mut dist[a.node as usize];
                    if nd < *slot_d {
                        *slot_d = nd;
                        self.ring[(bucket(nd) & mask) as usize].push(a.node);
                        pending += 1;
                    }
                }
            }
            self.work.clear();
            if !settled_any {
                // Only entries of later buckets were here: move on.
                if found {
                    break;
                }
                cur += 1;
            }
        }
        &self.dist
    }
}
