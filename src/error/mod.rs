//! The library's error type: every failure a user can cause or meet, as a value.
//!
//! Scenario errors name the field, the offending value and what is allowed, so
//! the binary can print them verbatim and exit with code 2. Runtime failures
//! (I/O, GPU) map to exit code 1; GPU failures are typed ([`GpuError`]) so
//! that a calling program can react to each kind.

use std::path::PathBuf;

#[cfg(feature = "gpu")]
mod gpu;
#[cfg(feature = "gpu")]
pub use gpu::GpuError;

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in shearzone.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A scenario field has an invalid value.
    #[error("invalid scenario: `{field}` = {value}: {allowed}")]
    Scenario {
        /// Dotted path of the field, e.g. `noise.delta`.
        field: String,
        /// The value as the user wrote it (or as it was computed from the input).
        value: String,
        /// What would have been accepted.
        allowed: String,
    },
    /// The scenario file could not be parsed (syntax, unknown key, wrong type).
    #[error("invalid scenario{}: {message}", origin.as_ref().map(|o| format!(" in {o}")).unwrap_or_default())]
    Parse {
        /// File name or `preset NAME`, when known.
        origin: Option<String>,
        /// The parser's message (it names the key and the line).
        message: String,
    },
    /// A command-line option has an invalid value.
    #[error("invalid option: `{flag}` = {value}: {allowed}")]
    Option {
        /// The option, e.g. `--threads`.
        flag: String,
        /// The value given.
        value: String,
        /// What would have been accepted.
        allowed: String,
    },
    /// Bad command-line usage that clap cannot catch on its own.
    #[error("{0}")]
    Usage(String),
    /// A file or directory could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The output directory exists and is not empty.
    #[error("output directory {} exists and is not empty (use --force to replace it)", .0.display())]
    OutputExists(PathBuf),
    /// The GPU backend failed: no adapter, device lost, out of memory, a
    /// lattice too large for the device, … (match on the [`GpuError`]).
    #[cfg(feature = "gpu")]
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The caller cancelled the computation (through its observer).
    #[error("cancelled")]
    Cancelled,
    /// A run stopped part way (a backend failure or a cancellation); the
    /// realizations finished before were written to `out`.
    #[error(
        "{source}; the {realizations} realizations finished before were written to {} \
         (summary.json: \"complete\": false)",
        out.display()
    )]
    Partial {
        /// Realizations written.
        realizations: u64,
        /// The result directory written.
        out: PathBuf,
        /// Why the run stopped.
        source: Box<Error>,
    },
    /// A run stopped (a failure, or a cancellation, also one heard during
    /// its final write) and left `out` as it was — absent, or an earlier
    /// complete result that only a complete one replaces: the realizations
    /// finished are kept in the checkpoint beside it, for `resume`.
    #[error(
        "{source}; {} was left as it was; the {realizations} realizations finished are kept \
         in the checkpoint {}",
        out.display(),
        checkpoint.display()
    )]
    Kept {
        /// Realizations in the checkpoint.
        realizations: u64,
        /// The output folder, unchanged.
        out: PathBuf,
        /// The checkpoint folder.
        checkpoint: PathBuf,
        /// Why the run stopped.
        source: Box<Error>,
    },
    /// A sweep stopped part way (cancelled or failed); the points finished
    /// before are kept in its checkpoint beside `out`.
    #[error(
        "{source}; {points_done} of {points} sweep points are done and kept in the checkpoint \
         of {}",
        out.display()
    )]
    SweepPartial {
        /// Points finished and saved.
        points_done: usize,
        /// Points of the sweep.
        points: usize,
        /// The sweep's output folder.
        out: PathBuf,
        /// Why it stopped.
        source: Box<Error>,
    },
    /// One of a run's big buffers (accumulators, stored exits, its state,
    /// the NetCDF image) could not be reserved: the memory is exhausted
    /// below the pre-flight's estimate (a limit it did not see, or other
    /// processes took it). The run ends like on any runtime failure (exit
    /// 1): what it finished is kept (partial result, checkpoint).
    #[error(
        "cannot reserve {:.1} MiB for {what}: out of memory (a limit the pre-flight did not \
         see, or memory other processes took); free memory, or use fewer batches or a \
         coarser grid",
        *bytes as f64 / 1048576.0
    )]
    OutOfMemory {
        /// The buffer.
        what: String,
        /// Its size in bytes.
        bytes: u64,
    },
    /// Any other runtime failure (figure rendering, serialisation).
    #[error("{0}")]
    Runtime(String),
}

/// Environment variable for tests: every fallible reservation
/// ([`Error::try_reserve`]) whose buffer name contains its text is refused
/// as out of memory, e.g. `SHEARZONE_REFUSE_RESERVE="the ensemble's counts"`.
pub const REFUSE_RESERVE_ENV: &str = "SHEARZONE_REFUSE_RESERVE";

/// Whether [`REFUSE_RESERVE_ENV`] refuses the buffer `what` (read once).
fn refused_for_test(what: &str) -> bool {
    static TEXT: std::sync::OnceLock<Option<String>> = std::sync::OnceLock::new();
    TEXT.get_or_init(|| {
        std::env::var(REFUSE_RESERVE_ENV)
            .ok()
            .filter(|t| !t.is_empty())
    })
    .as_deref()
    .is_some_and(|t| what.contains(t))
}

impl Error {
    /// Shorthand for a [`Error::Scenario`], or an [`Error::Option`] when the
    /// field is a command-line flag (`--threads`).
    pub fn scenario(
        field: impl Into<String>,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        // f64 Display never uses an exponent: 1e-300 would print 300 digits.
        let value = value.to_string();
        let value = match value.parse::<f64>() {
            Ok(x) if value.len() > 16 => format!("{x:e}"),
            _ => value,
        };
        let field = field.into();
        if field.starts_with("--") {
            return Error::Option {
                flag: field,
                value,
                allowed: allowed.into(),
            };
        }
        Error::Scenario {
            field,
            value,
            allowed: allowed.into(),
        }
    }

    /// `len` copies of `value` in memory reserved fallibly, for a run's big
    /// buffers: [`Error::OutOfMemory`] naming `what` where the allocator
    /// refuses, instead of an abort.
    pub fn try_filled<T: Clone>(len: usize, value: T, what: &str) -> Result<Vec<T>> {
        let mut v = Vec::new();
        Self::try_reserve(&mut v, len, what)?;
        v.resize(len, value);
        Ok(v)
    }

    /// Reserves room for `additional` more elements in `v` fallibly
    /// ([`Error::OutOfMemory`] naming `what`). A reservation whose `what`
    /// contains the text of [`REFUSE_RESERVE_ENV`] is refused as if the
    /// allocator had no memory left (for the tests of what a run does
    /// then, which the pre-flight makes hard to reach for real).
    pub fn try_reserve<T>(v: &mut Vec<T>, additional: usize, what: &str) -> Result<()> {
        let refused = refused_for_test(what) || v.try_reserve_exact(additional).is_err();
        if refused {
            Err(Error::OutOfMemory {
                what: what.to_string(),
                bytes: (additional as u64).saturating_mul(std::mem::size_of::<T>() as u64),
            })
        } else {
            Ok(())
        }
    }

    /// The value of a reservation made fallibly, for a caller that cannot
    /// fail: out of memory aborts the process, as an infallible `Vec`
    /// allocation does (the one implementation serves both kinds of
    /// caller).
    pub fn or_abort<T>(r: Result<T>) -> T {
        match r {
            Ok(v) => v,
            Err(Error::OutOfMemory { bytes, .. }) => std::alloc::handle_alloc_error(
                std::alloc::Layout::from_size_align(usize::try_from(bytes).unwrap_or(0), 1)
                    .unwrap_or(std::alloc::Layout::new::<u8>()),
            ),
            Err(_) => std::process::abort(),
        }
    }

    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// True for errors caused by the user's input (exit code 2), false for
    /// runtime failures (exit code 1).
    pub fn is_input_error(&self) -> bool {
        matches!(
            self,
            Error::Scenario { .. }
                | Error::Option { .. }
                | Error::Parse { .. }
                | Error::Usage(_)
                | Error::OutputExists(_)
        )
    }
}
