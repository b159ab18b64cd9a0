//! Engine: one realization from lattice to counts. A lattice draw
//! ([`lattice`], its crossing table from [`raster`], both together a
//! [`draw::Prepared`]), the random bond weights of a realization
//! ([`medium`], keyed by [`philox`]), the distances ([`solver`]), the exit
//! and the path ([`path`]), and the integer accumulators every realization
//! adds to ([`ensemble`]). Everything here is a pure function of the
//! scenario, the seed and the indices; the backends run it many times.

pub mod draw;
pub mod ensemble;
pub mod lattice;
pub mod medium;
pub mod path;
pub mod philox;
pub mod raster;
pub mod solver;
