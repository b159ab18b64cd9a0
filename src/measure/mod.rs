//! Measure: from the ensemble's integers to the numbers a paper quotes. The
//! displacement, strain, centre line and width ([`analysis`]), the angles
//! of the zone at an interface and their Snell ratio ([`snell`]), and the
//! comparison of both with the noise-free solution ([`refraction`]).

pub mod analysis;
pub mod refraction;
pub mod snell;
