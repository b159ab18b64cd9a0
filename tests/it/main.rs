//! The integration tests, as one test binary: one link instead of one per
//! file, and one process in which the tests of every module share the
//! machine. Each module is one subject; a module that needs the GPU backend,
//! the studies or the program is compiled only with that feature (`gpu`,
//! `study`, `cli`; `cli` implies `study`), so `cargo test
//! --no-default-features` still builds and runs the engine's tests.
//!
//! A module filter picks one subject: `cargo test --release --test it
//! gpu_parity::` is what CI runs under the Vulkan validation layer. The
//! kill-and-resume tests, whose stop-time bounds must not measure another
//! test's load, are the separate binary `tests/survive.rs`.

mod common;

#[cfg(feature = "gpu")]
mod axisym;
#[cfg(all(feature = "cli", feature = "gpu"))]
mod cli;
#[cfg(all(feature = "cli", feature = "gpu"))]
mod conventions;
mod density;
#[cfg(feature = "study")]
mod determinism;
#[cfg(feature = "study")]
mod figures;
#[cfg(feature = "gpu")]
mod gpu_parity;
#[cfg(feature = "study")]
mod lens;
#[cfg(feature = "cli")]
mod netcdf;
#[cfg(all(feature = "gpu", feature = "study"))]
mod packed;
#[cfg(feature = "study")]
mod partial;
#[cfg(feature = "study")]
mod physics;
mod raster;
mod reference;
#[cfg(feature = "study")]
mod science;
#[cfg(feature = "gpu")]
mod shaders;
#[cfg(feature = "study")]
mod shards;
#[cfg(feature = "cli")]
mod slurm;
