//! GPU failures as values: what went wrong on the device, typed so that a
//! calling program can tell a missing adapter from a lost device, an
//! allocation that failed or a lattice that exceeds a limit.
//!
//! Input: wgpu's errors (validation, out of memory, device loss) and the
//! backend's own checks. Output: a [`GpuError`] (the type is defined in
//! `src/error/gpu.rs`), carried by [`crate::Error::Gpu`]. Each message names what the backend was doing and
//! the numbers involved, so that the binary can print it verbatim.

pub use crate::error::GpuError;

impl GpuError {
    /// Classifies an error wgpu reported while the backend was doing `what`;
    /// `bytes` is the device memory that step asked for, when known.
    pub(crate) fn from_wgpu(what: &str, e: &wgpu::Error, bytes: Option<u64>) -> Self {
        match e {
            wgpu::Error::OutOfMemory { .. } => GpuError::OutOfMemory {
                what: what.into(),
                bytes,
            },
            wgpu::Error::Validation { .. } => GpuError::Validation {
                what: what.into(),
                detail: e.to_string(),
            },
            wgpu::Error::Internal { .. } => GpuError::other(what, e),
        }
    }
}

/// Runs `f` inside a validation and an out-of-memory error scope of
/// `device`: what wgpu reports there becomes a [`GpuError`] about `what`
/// (`bytes`: the device memory `f` asks for, when known).
pub(crate) fn scoped<T>(
    device: &wgpu::Device,
    what: &str,
    bytes: Option<u64>,
    f: impl FnOnce() -> T,
) -> Result<T, GpuError> {
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let out = f();
    let v = pollster::block_on(val.pop());
    let o = pollster::block_on(oom.pop());
    match v.or(o) {
        Some(e) => Err(GpuError::from_wgpu(what, &e, bytes)),
        None => Ok(out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_keep_their_prefix_and_numbers() {
        let e = GpuError::NoAdapter {
            reason: "no adapter name contains \"zq\"".into(),
        };
        assert_eq!(
            e.to_string(),
            "no GPU adapter: no adapter name contains \"zq\""
        );
        let e = GpuError::Interrupted {
            merged: 10,
            total: 24,
            cause: Box::new(GpuError::TooLarge {
                what: "one realization's bond weights (one storage binding)".into(),
                bytes: 4096,
                limit: 1024,
            }),
        };
        let msg = e.to_string();
        assert!(msg.starts_with("GPU failure: too large"), "{msg}");
        assert!(
            msg.contains("4096 bytes") && msg.contains("1024 bytes"),
            "{msg}"
        );
        assert!(msg.ends_with("merged before the failure)"), "{msg}");
        assert!(matches!(e.cause(), GpuError::TooLarge { bytes: 4096, .. }));
        let u = GpuError::Unusable {
            earlier: Box::new(GpuError::DeviceLost {
                detail: "injected".into(),
            }),
        };
        assert_eq!(
            u.to_string(),
            "GPU failure: the GPU backend failed earlier and is unusable: device lost (injected)"
        );
    }
}
