//! Path: the slip line of one realization, recovered from the final distances
//! by a rule that depends on nothing else, so that every correct solver (CPU
//! Dijkstra, GPU Bellman–Ford) returns the same path.
//!
//! - Exit: the sink with the smallest distance; ties go to the lowest sink rank.
//! - Predecessor of v: the first CSR neighbour u with `d[u] < d[v]` and
//!   `fl(d[u] + w) == d[v]` bit for bit (same stored weight, same single add).
//!   The strict `<` makes the chain acyclic.
//! - Backtrack from the exit to the source, at most `nodes` steps.

use crate::engine::lattice::Lattice;
use crate::engine::solver::UNREACHED;

/// Why a realization has no trustworthy path (should never happen with
/// positive weights; counted and reported, never silently used).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PathFlag {
    /// No sink was reached.
    NoExit,
    /// A node on the way back has no strict predecessor (f32 absorption).
    NoPredecessor,
    /// The backtrack exceeded the node count.
    StepCap,
}

/// One step of the path, in the direction source → exit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Step {
    /// Bond traversed.
    pub bond: u32,
    /// True when the bond is traversed from its lower to its upper endpoint.
    pub upward: bool,
}

/// The traced path of one realization.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Path {
    /// Exit node (a sink).
    pub exit: u32,
    /// Cost of the path (f32 bits).
    pub cost: u32,
    /// Steps from the exit back to the source (reverse order).
    pub steps: Vec<Step>,
}

/// The exit node: smallest distance, lowest sink rank on ties.
pub fn exit_node(lattice: &Lattice, dist: &[u32]) -> Option<u32> {
    let mut best: Option<(u32, u32)> = None;
    for &s in &lattice.sinks {
        let d = dist[s as usize];
        if d != UNREACHED && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, s));
        }
    }
    best.map(|b| b.1)
}

/// The predecessor of `v` under the fixed rule.
#[inline]
pub fn predecessor(lattice: &Lattice, weights: &[f32], dist: &[u32], v: u32) -> Option<(u32, u32)> {
    let dv = dist[v as usize];
    lattice.neighbours(v).iter().find_map(|a| {
        let du = dist[a.node as usize];
        (du < dv && (f32::from_bits(du) + weights[a.bond as usize]).to_bits() == dv)
            .then_some((a.node, a.bond))
    })
}

/// Traces the path into `path` (reusing its allocation).
pub fn trace(
    lattice: &Lattice,
    weights: &[f32],
    dist: &[u32],
    path: &mut Path,
) -> Result<(), PathFlag> {
    path.steps.clear();
    let exit = exit_node(lattice, dist).ok_or(PathFlag::NoExit)?;
    path.exit = exit;
    path.cost = dist[exit as usize];
    let mut v = exit;
    while v != lattice.source {
        if path.steps.len() >= lattice.nodes() {
            return Err(PathFlag::StepCap);
        }
        let (u, bond) = predecessor(lattice, weights, dist, v).ok_or(PathFlag::NoPredecessor)?;
        path.steps.push(Step {
            bond,
            upward: lattice.bonds[bond as usize][0] == u,
        });
        v = u;
    }
    Ok(())
}
