//! Brute-force Bellman–Ford (synchronous Jacobi rounds over every node until
//! nothing changes). It is slow and deliberately simple: the independent
//! check of Dijkstra in the property tests, and the CPU picture of what the
//! GPU kernel computes.

use super::{Solver, UNREACHED};
use crate::engine::lattice::Lattice;

/// Jacobi Bellman–Ford over all nodes, to full convergence.
#[derive(Debug, Default)]
pub struct BellmanFord {
    dist: Vec<u32>,
    next: Vec<u32>,
    /// Rounds the last solve needed.
    pub rounds: usize,
}

impl Solver for BellmanFord {
    fn name(&self) -> &'static str {
        "bellman-ford"
    }

    fn solve(&mut self, lattice: &Lattice, weights: &[f32]) -> &[u32] {
        let n = lattice.nodes();
        self.dist.clear();
        self.dist.resize(n, UNREACHED);
        self.dist[lattice.source as usize] = 0;
        self.rounds = 0;
        loop {
            self.next.clone_from(&self.dist);
            let mut changed = false;
            for v in 0..n as u32 {
                for a in lattice.neighbours(v) {
                    let du = self.dist[a.node as usize];
                    if du == UNREACHED {
                        continue;
                    }
                    let nd = (f32::from_bits(du) + weights[a.bond as usize]).to_bits();
                    if nd < self.next[v as usize] {
                        self.next[v as usize] = nd;
                        changed = true;
                    }
                }
            }
            std::mem::swap(&mut self.dist, &mut self.next);
            self.rounds += 1;
            if !changed || self.rounds > n + 1 {
                break;
            }
        }
        &self.dist
    }
}
