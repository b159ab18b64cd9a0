//! Exact: the noise-free solutions the ensembles are measured against. The
//! minimal-dissipation path of a layered cell ([`continuum`], with unequal
//! densities in its `density` module), Fermat's refraction law on a
//! straight interface ([`fermat`]), the axisymmetric (Couette) cell
//! ([`axisym`]) and the lens of equal cost ([`lens`]). They read only the
//! scenario.

pub mod axisym;
pub mod continuum;
pub mod fermat;
pub mod lens;
