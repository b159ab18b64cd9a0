//! Solver: distances from the split node in one realization of the medium.
//!
//! Distances are f32 bit patterns (`u32`); for non-negative floats the integer
//! order of the bits is the numeric order, which lets the GPU use `atomicMin`
//! and the CPU use a radix heap. Every path cost is a left fold of single f32
//! additions of stored weights, so any correct algorithm (Dijkstra, any
//! Bellman–Ford schedule) converges to the same bits for every node whose
//! distance does not exceed the exit's (docs/gpu.md §5.1 explains why).

pub mod bellman_ford;
pub mod dial;
pub mod dijkstra;

use crate::engine::lattice::Lattice;

pub use bellman_ford::BellmanFord;
pub use dial::Dial;
pub use dijkstra::Dijkstra;

/// Distance of a node no path has reached yet.
pub const UNREACHED: u32 = u32::MAX;

/// A single-realization shortest-path solver.
pub trait Solver: Send {
    /// Short name for reports.
    fn name(&self) -> &'static str;

    /// Solves one realization. The returned distances are exact for every node
    /// whose distance is at most the cheapest sink's; other entries may be
    /// larger (tentative) or [`UNREACHED`].
    fn solve(&mut self, lattice: &Lattice, weights: &[f32]) -> &[u32];
}
