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
//! scenario → engine (lattice → medium → solver → path → raster → ensemble)
//!          → measure (analysis, Snell ratio, against exact) → output
//!            (backend: cpu | gpu | several devices, drives the engine)
//! ```
//!
//! Only [`study`] wires the stages together.
//!
//! A whole ensemble in a few lines (what `shearzone run` does, minus files;
//! the `study` feature, on by default):
//!
//! ```
//! # #[cfg(feature = "study")]
//! # fn main() -> Result<(), shearzone::Error> {
//! use shearzone::{Scenario, study::measure_run, backend::CpuBackend, observer::Silent};
//!
//! let sc = Scenario::preset("refraction", &[])?.derive(|s| s.ensemble.realizations = 200)?;
//! let mut cpu = CpuBackend::new(0)?;
//! let m = measure_run(&sc, &mut cpu, &Silent)?;
//! // The zone refracts toward the glass side, near the noise-free exit.
//! let noise_free = m.prediction.solution.as_ref().map(|p| p.top_cm).unwrap();
//! assert!((noise_free - 0.863).abs() < 1e-3);
//! assert!((m.analysis.top_center_cm - noise_free).abs() < 0.15);
//! # Ok(())
//! # }
//! # #[cfg(not(feature = "study"))]
//! # fn main() {}
//! ```

// The layers, from the user's input up (docs/ARCHITECTURE.md; a module
// imports only from its own layer or the ones below, which
// tests/it/conventions.rs checks): the foundation (error, observer, threads),
// scenario, exact, engine, measure, backend, figure, output, study, and
// the program on top.
pub mod error;
pub mod observer;
pub mod threads;

pub mod scenario;

pub mod exact;

pub mod engine;

pub mod measure;

pub mod backend;

#[cfg(feature = "study")]
pub mod figure;

#[cfg(feature = "study")]
pub mod output;

#[cfg(feature = "study")]
pub mod study;

#[cfg(feature = "cli")]
pub mod program;

pub use error::{Error, Result};

/// The git commit this library was built from (`git rev-parse --short=12
/// HEAD`), or `unknown` when it was built
/// outside a git checkout. Set by `build.rs`.
pub const GIT_COMMIT: &str = env!("SHEARZONE_GIT_COMMIT");
pub use scenario::Scenario;
