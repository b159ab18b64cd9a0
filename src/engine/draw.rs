//! A prepared lattice draw: the graph of draw `index` with its crossing
//! table for the evaluation grid, the unit every backend solves
//! realizations on. Built by [`prepare`]; the study layer builds them
//! ahead of the backend and shares them between points of one geometry.

use crate::engine::lattice::Lattice;
use crate::engine::raster::{Crossings, Grid};
use crate::scenario::Scenario;

/// A lattice and its crossing table.
#[derive(Clone)]
pub struct Prepared {
    /// The graph.
    pub lattice: Lattice,
    /// Its crossings with the grid rows.
    pub crossings: Crossings,
}

impl Prepared {
    /// Heap bytes of the graph and its crossing table (for the memory bound
    /// of the lattices built ahead).
    pub fn heap_bytes(&self) -> u64 {
        let l = &self.lattice;
        let c = &self.crossings;
        (l.pos.len() * 16
            + l.bonds.len() * 8
            + l.base_cost.len() * 4
            + l.offsets.len() * 4
            + l.adj.len() * size_of::<crate::engine::lattice::Adj>()
            + l.sinks.len() * 4
            + l.sink_rank.len() * 4
            + c.offsets.len() * 4
            + c.cells.len() * 4) as u64
    }
}

/// Builds lattice number `index` with its crossing table.
pub fn prepare(sc: &Scenario, grid: &Grid, index: u64) -> Prepared {
    let lattice = Lattice::build(sc, index);
    let crossings = Crossings::new(&lattice, grid);
    Prepared { lattice, crossings }
}
