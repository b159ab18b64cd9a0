//! CPU Dijkstra with a radix heap, stopping once the cheapest sink is settled.
//!
//! Dijkstra pops keys in non-decreasing order, so a monotone radix heap on the
//! u32 bits of the f32 distances applies: pushes are O(1) and each entry is
//! moved between buckets at most 32 times. This is the reference solver and
//! the CPU backend's workhorse.

use super::{Solver, UNREACHED};
use crate::engine::lattice::{Lattice, NOT_SINK};

/// Monotone radix heap over u32 keys.
#[derive(Debug)]
struct RadixHeap {
    last: u32,
    buckets: [Vec<(u32, u32)>; 33],
}

#[inline(always)]
fn bucket_of(x: u32) -> usize {
    (32 - x.leading_zeros()) as usize
}

impl RadixHeap {
    fn new() -> Self {
        RadixHeap {
            last: 0,
            buckets: std::array::from_fn(|_| Vec::new()),
        }
    }

    fn clear(&mut self) {
        self.last = 0;
        for b in &mut self.buckets {
            b.clear();
        }
    }

    #[inline(always)]
    fn push(&mut self, key: u32, node: u32) {
        debug_assert!(key >= self.last);
        self.buckets[bucket_of(key ^ self.last)].push((key, node));
    }

    /// Pops an entry with the smallest key.
    #[inline]
    fn pop(&mut self) -> Option<(u32, u32)> {
        if self.buckets[0].is_empty() {
            let i = (1..33).find(|&i| !self.buckets[i].is_empty())?;
            let mut moved = std::mem::take(&mut self.buckets[i]);
            self.last = moved.iter().map(|e| e.0).min().expect("non-empty bucket");
            for &e in &moved {
                // All entries land in buckets below i (they share the bits above i).
                self.buckets[bucket_of(e.0 ^ self.last)].push(e);
            }
            moved.clear();
            self.buckets[i] = moved;
        }
        self.buckets[0].pop()
    }
}

/// Dijkstra's algorithm with reusable scratch space.
#[derive(Debug)]
pub struct Dijkstra {
    dist: Vec<u32>,
    heap: RadixHeap,
}

impl Default for Dijkstra {
    fn default() -> Self {
        Self::new()
    }
}

impl Dijkstra {
    /// A solver with empty scratch; buffers grow on first use.
    pub fn new() -> Self {
        Dijkstra {
            dist: Vec::new(),
            heap: RadixHeap::new(),
        }
    }
}

impl Solver for Dijkstra {
    fn name(&self) -> &'static str {
        "dijkstra"
    }

    fn solve(&mut self, lattice: &Lattice, weights: &[f32]) -> &[u32] {
        let n = lattice.nodes();
        self.dist.clear();
        self.dist.resize(n, UNREACHED);
        self.heap.clear();
        let dist = &mut self.dist[..];
        let sink_rank = &lattice.sink_rank[..];
        let offsets = &lattice.offsets[..];
        let adj = &lattice.adj[..];
        dist[lattice.source as usize] = 0;
        self.heap.push(0, lattice.source);
        while let Some((key, v)) = self.heap.pop() {
            if key != dist[v as usize] {
                continue; // stale entry
            }
            if sink_rank[v as usize] != NOT_SINK {
                // Every entry left in bucket 0 has the same key; ties among
                // sinks are resolved later from the distances alone.
                break;
            }
            let dv = f32::from_bits(key);
            let (s, e) = (
                offsets[v as usize] as usize,
                offsets[v as usize + 1] as usize,
            );
            for a in &adj[s..e] {
                let nd = (dv + weights[a.bond as usize]).to_bits();
                let slot = &mut dist[a.node as usize];
                if nd < *slot {
                    *slot = nd;
                    self.heap.push(nd, a.node);
                }
            }
        }
        &self.dist
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radix_heap_pops_in_order() {
        let mut h = RadixHeap::new();
        let mut keys: Vec<u32> = (0..500u32)
            .map(|i| i.wrapping_mul(2_654_435_761) >> 7)
            .collect();
        for &k in &keys {
            h.push(k, k);
        }
        keys.sort_unstable();
        let mut out = Vec::new();
        while let Some((k, _)) = h.pop() {
            out.push(k);
        }
        assert_eq!(out, keys);
    }
}
