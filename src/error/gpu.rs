//! GPU failures as values: what went wrong on the device, typed so that a
//! calling program can tell a missing adapter from a lost device, an
//! allocation that failed or a lattice that exceeds a limit.
//!
//! The type lives with the crate's error (it is carried by
//! [`crate::Error::Gpu`]); the GPU backend makes these values from wgpu's
//! errors and its own checks (`src/backend/gpu/error.rs`). Each message
//! names what the backend was doing and the numbers involved, so that the
//! binary can print it verbatim.

use std::fmt;

/// Everything that can go wrong with the GPU backend.
///
/// Displayed as `no GPU adapter: …` for [`GpuError::NoAdapter`] and
/// `GPU failure: …` for the rest. A failed run wraps its cause in
/// [`GpuError::Interrupted`]; [`GpuError::cause`] looks through it.
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum GpuError {
    /// No adapter qualifies (none installed, none matches the name filter,
    /// or only software adapters where a hardware one is required).
    NoAdapter {
        /// Why, with the adapters that were seen.
        reason: String,
    },
    /// The device was lost (driver reset, timeout, unplugged).
    DeviceLost {
        /// The driver's reason and message.
        detail: String,
    },
    /// The device ran out of memory.
    OutOfMemory {
        /// What the backend was doing, e.g. `allocating GPU buffers`.
        what: String,
        /// Device bytes that step asked for, when known.
        bytes: Option<u64>,
    },
    /// The lattice needs more than a device or kernel limit allows.
    TooLarge {
        /// What does not fit, e.g. `one realization's bond weights`.
        what: String,
        /// Bytes it needs.
        bytes: u64,
        /// Bytes the limit allows.
        limit: u64,
    },
    /// The requested realizations per chunk exceed what this lattice allows
    /// on this device (binding sizes, dispatch size, i32 differences).
    BatchTooLarge {
        /// The batch asked for.
        batch: u32,
        /// The largest batch that fits.
        max: u64,
    },
    /// A [`GpuOptions`](crate::backend::gpu::GpuOptions) field has a value the backend cannot use.
    InvalidOption {
        /// The field, e.g. `batch`.
        option: &'static str,
        /// The value given.
        value: String,
        /// What would have been accepted.
        allowed: String,
    },
    /// wgpu rejected a call (a bug in the backend or the driver).
    Validation {
        /// What the backend was doing.
        what: String,
        /// wgpu's message.
        detail: String,
    },
    /// A run failed part way; `merged` realizations were added to the
    /// accumulator before `cause` stopped it.
    Interrupted {
        /// Realizations of this run merged before the failure.
        merged: u64,
        /// Realizations the run was asked for.
        total: u64,
        /// The failure itself.
        cause: Box<GpuError>,
    },
    /// An earlier run failed after submitting work, so the device state is
    /// unknown and the backend refuses further runs.
    Unusable {
        /// That earlier failure.
        earlier: Box<GpuError>,
    },
    /// Anything else (a failed wait or readback, an implausible result).
    Other {
        /// What the backend was doing.
        what: String,
        /// What happened.
        detail: String,
    },
}

impl GpuError {
    /// The failure without the run context: the cause of an
    /// [`GpuError::Interrupted`], else `self`.
    pub fn cause(&self) -> &GpuError {
        match self {
            GpuError::Interrupted { cause, .. } => cause.cause(),
            other => other,
        }
    }

    /// Shorthand for an [`GpuError::Other`].
    pub(crate) fn other(what: impl Into<String>, detail: impl fmt::Display) -> Self {
        GpuError::Other {
            what: what.into(),
            detail: detail.to_string(),
        }
    }

    /// The message without the `GPU failure:` / `no GPU adapter:` prefix.
    fn detail(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GpuError::NoAdapter { reason } => f.write_str(reason),
            GpuError::DeviceLost { detail } => write!(f, "device lost ({detail})"),
            GpuError::OutOfMemory { what, bytes } => {
                write!(f, "out of device memory while {what}")?;
                match bytes {
                    Some(b) => write!(f, " ({b} bytes requested)"),
                    None => Ok(()),
                }
            }
            GpuError::TooLarge { what, bytes, limit } => write!(
                f,
                "too large for the device: {what}: {bytes} bytes, the limit is {limit} bytes"
            ),
            GpuError::BatchTooLarge { batch, max } => write!(
                f,
                "GPU batch {batch} is too large for this lattice on this device (at most {max})"
            ),
            GpuError::InvalidOption {
                option,
                value,
                allowed,
            } => write!(f, "GPU option `{option}` = {value}: {allowed}"),
            GpuError::Validation { what, detail } => write!(f, "{what}: {detail}"),
            GpuError::Interrupted {
                merged,
                total,
                cause,
            } => {
                cause.detail(f)?;
                write!(
                    f,
                    " ({merged} of {total} realizations of this run completed and were \
                     merged before the failure)"
                )
            }
            GpuError::Unusable { earlier } => {
                f.write_str("the GPU backend failed earlier and is unusable: ")?;
                earlier.detail(f)
            }
            GpuError::Other { what, detail } => write!(f, "{what}: {detail}"),
        }
    }
}

impl fmt::Display for GpuError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self.cause() {
            GpuError::NoAdapter { .. } => "no GPU adapter: ",
            _ => "GPU failure: ",
        })?;
        self.detail(f)
    }
}

impl std::error::Error for GpuError {}
