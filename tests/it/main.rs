//! The integration tests, as one test binary: one link instead of one per
//! file, and one process in which the tests of every module share the
//! machine. Each module is one subject; a module that needs the GPU backend
//! or the program is compiled only with that feature (`gpu`, `cli`), so
//! `cargo test --no-default-features` still builds and runs the rest.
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
mod determinism;
mod figures;
#[cfg(feature = "gpu")]
mod gpu_parity;
mod lens;
#[cfg(feature = "cli")]
mod netcdf;
#[cfg(feature = "gpu")]
mod packed;
mod partial;
mod physics;
mod raster;
mod reference;
mod science;
#[cfg(feature = "gpu")]
mod shaders;
mod shards;
#[cfg(feature = "cli")]
mod slurm;
