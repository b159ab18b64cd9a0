//! shearzone: ensembles of optimal slip lines in layered granular media.
//!
//! The fluctuating narrow band model: a shear zone in a split-bottom cell is
//! the path from the split to the free surface that minimises ∫ μ p dl over a
//! lattice whose bond strengths fluctuate; the ensemble average of many such
//! paths gives the displacement field and the shear strain.
//!
//! Data flows one way; each stage hands a plain value to the next:
//!
//! ```text
//! scenario → lattice → medium → solver → path → raster → ensemble → analysis → output
//!                                   (backend: cpu | gpu, drives solver..raster)
//! ```
//!
//! Only [`app`] wires the stages together.
//!
//! A whole ensemble in a few lines (what `shearzone run` does, minus files):
//!
//! ```
//! use shearzone::{Scenario, app::measure_run, backend::CpuBackend, observer::Silent};
//!
//! let sc = Scenario::preset("refraction", &[])?.derive(|s| s.ensemble.realizations = 200)?;
//! let mut cpu = CpuBackend::new(0)?;
//! let m = measure_run(&sc, &mut cpu, &Silent)?;
//! // The zone refracts toward the glass side, near the noise-free exit.
//! let noise_free = m.prediction.as_ref().map(|p| p.top_cm).unwrap();
//! assert!((noise_free - 0.863).abs() < 1e-3);
//! assert!((m.analysis.top_center_cm - noise_free).abs() < 0.15);
//! # Ok::<(), shearzone::Error>(())
//! ```

pub mod analysis;
pub mod app;
pub mod axisym;
pub mod backend;
pub mod bench;
pub mod budget;
pub mod checkpoint;
pub mod continuum;
pub mod ensemble;
pub mod error;
pub mod fermat;
pub mod figure;
pub mod lattice;
pub mod lens;
pub mod medium;
pub mod observer;
pub mod output;
pub mod path;
pub mod philox;
pub mod polygon;
pub mod raster;
pub mod refraction;
pub mod scenario;
pub mod snell;
pub mod solver;
pub mod threads;
pub mod twin;

pub use error::{Error, Result};

/// The git commit this library was built from (`git rev-parse --short=12
/// HEAD`), or `unknown` when it was built
/// outside a git checkout. Set by `build.rs`.
pub const GIT_COMMIT: &str = env!("SHEARZONE_GIT_COMMIT");
pub use scenario::Scenario;
