//! Adapter discovery: every adapter wgpu can see, as a serialisable report,
//! and the choice of one for the GPU backend.
//!
//! Input: the environment (installed drivers; `WGPU_BACKEND` and friends are
//! honoured), an optional name filter and whether a software adapter may
//! stand in for a missing GPU. Output: [`AdapterReport`]s, or the chosen
//! `wgpu::Adapter`. One rule (`choose`) decides for the backend, the tests,
//! the benches and the examples alike. Without a filter only hardware adapters
//! qualify unless the software fallback is asked for, so `--backend auto`
//! never lands on a software rasterizer by accident.

use serde::Serialize;

use super::GpuOptions;
use super::error::GpuError;

/// The limits of an adapter that decide how the backend sizes its work.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct AdapterLimits {
    /// Bytes of workgroup memory per workgroup (distances fit if 4·nodes + bitmaps do).
    pub max_compute_workgroup_storage_size: u32,
    /// Largest storage buffer binding in bytes (bounds the chunk's weights).
    pub max_storage_buffer_binding_size: u64,
    /// Largest buffer in bytes.
    pub max_buffer_size: u64,
    /// Invocations per workgroup.
    pub max_compute_invocations_per_workgroup: u32,
    /// Workgroups per dispatch dimension.
    pub max_compute_workgroups_per_dimension: u32,
    /// Storage buffers per shader stage.
    pub max_storage_buffers_per_shader_stage: u32,
}

/// One adapter as seen by wgpu.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct AdapterReport {
    /// Adapter name, e.g. `NVIDIA H100 80GB HBM3` or `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// Graphics API backend (`Vulkan`, `Gl`, `Metal`, `Dx12`).
    pub backend: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    /// Driver name.
    pub driver: String,
    /// Driver version details.
    pub driver_info: String,
    /// PCI vendor id.
    pub vendor: u32,
    /// PCI device id.
    pub device: u32,
    /// True for a hardware device (discrete, integrated or virtual GPU).
    pub hardware: bool,
    /// The limits that matter here.
    pub limits: AdapterLimits,
    /// GPU timestamps at pass boundaries.
    pub timestamp_query: bool,
    /// GPU timestamps inside passes.
    pub timestamp_query_inside_passes: bool,
    /// Subgroup operations.
    pub subgroup: bool,
    /// 64-bit integers in shaders.
    pub shader_int64: bool,
}

impl AdapterReport {
    /// Report of a wgpu adapter.
    pub fn of(adapter: &wgpu::Adapter) -> Self {
        let info = adapter.get_info();
        let l = adapter.limits();
        let f = adapter.features();
        AdapterReport {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            vendor: info.vendor,
            device: info.device,
            hardware: is_hardware(info.device_type),
            limits: AdapterLimits {
                max_compute_workgroup_storage_size: l.max_compute_workgroup_storage_size,
                max_storage_buffer_binding_size: l.max_storage_buffer_binding_size,
                max_buffer_size: l.max_buffer_size,
                max_compute_invocations_per_workgroup: l.max_compute_invocations_per_workgroup,
                max_compute_workgroups_per_dimension: l.max_compute_workgroups_per_dimension,
                max_storage_buffers_per_shader_stage: l.max_storage_buffers_per_shader_stage,
            },
            timestamp_query: f.contains(wgpu::Features::TIMESTAMP_QUERY),
            timestamp_query_inside_passes: f
                .contains(wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES),
            subgroup: f.contains(wgpu::Features::SUBGROUP),
            shader_int64: f.contains(wgpu::Features::SHADER_INT64),
        }
    }

    /// `name (device_type, backend)`, for messages.
    pub fn short(&self) -> String {
        format!("{} ({}, {})", self.name, self.device_type, self.backend)
    }
}

fn is_hardware(t: wgpu::DeviceType) -> bool {
    matches!(
        t,
        wgpu::DeviceType::DiscreteGpu
            | wgpu::DeviceType::IntegratedGpu
            | wgpu::DeviceType::VirtualGpu
    )
}

/// A wgpu instance honouring `WGPU_BACKEND`, `WGPU_VALIDATION` and the like.
pub(super) fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

fn enumerate(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
}

/// Every adapter wgpu can see (hardware and software), in discovery order.
pub fn list_adapters() -> Vec<AdapterReport> {
    enumerate(&instance())
        .iter()
        .map(AdapterReport::of)
        .collect()
}

/// True when a hardware GPU adapter (discrete, integrated or virtual) exists.
pub fn hardware_adapter_available() -> bool {
    enumerate(&instance())
        .iter()
        .any(|a| is_hardware(a.get_info().device_type))
}

/// Environment variable the tests, benches and examples read for the adapter
/// name filter (a substring, e.g. `llvmpipe`); the `shearzone` binary uses
/// `--adapter` instead.
pub const ADAPTER_ENV: &str = "SHEARZONE_ADAPTER";

/// The adapter filter named by [`ADAPTER_ENV`], if set and not empty.
pub fn env_filter() -> Option<String> {
    std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty())
}

/// What the choice looks at in an adapter.
#[derive(Clone, Debug)]
struct Candidate {
    name: String,
    device_type: wgpu::DeviceType,
    backend: wgpu::Backend,
}

impl Candidate {
    fn of(info: &wgpu::AdapterInfo) -> Self {
        Candidate {
            name: info.name.clone(),
            device_type: info.device_type,
            backend: info.backend,
        }
    }
}

/// Preference among adapters: discrete first, software last; Vulkan before
/// other backends of the same device (wgpu exposes llvmpipe through both
/// Vulkan and GL, and the GL path is a different, less tested one).
fn rank(c: &Candidate) -> (u8, u8) {
    let t = match c.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let b = u8::from(c.backend != wgpu::Backend::Vulkan);
    (t, b)
}

/// The selection rule, over what wgpu reported: the index of the best
/// adapter whose name contains `filter` (case-insensitive); without a
/// filter the best hardware adapter, or with `software_fallback` the best
/// adapter of any kind when there is no hardware one. `seen` describes
/// every adapter for the error message.
fn choose(
    all: &[Candidate],
    filter: Option<&str>,
    software_fallback: bool,
    seen: &dyn Fn() -> String,
) -> Result<usize, GpuError> {
    let seen = || {
        if all.is_empty() {
            "wgpu found no adapter at all (is a Vulkan driver installed? \
             mesa-vulkan-drivers provides lavapipe)"
                .to_string()
        } else {
            format!("available: {}", seen())
        }
    };
    // `#N`: the N-th adapter in discovery order, as `shearzone devices`
    // numbers them (two adapters may share a name: llvmpipe via Vulkan and GL).
    if let Some(n) = filter.and_then(|f| f.strip_prefix('#')) {
        return match n.parse::<usize>() {
            Ok(i) if i < all.len() => Ok(i),
            _ => Err(GpuError::NoAdapter {
                reason: format!("no adapter #{n}; {}", seen()),
            }),
        };
    }
    let candidates: Vec<usize> = match filter {
        Some(text) => {
            let needle = text.to_lowercase();
            let c: Vec<usize> = (0..all.len())
                .filter(|&i| all[i].name.to_lowercase().contains(&needle))
                .collect();
            if c.is_empty() {
                return Err(GpuError::NoAdapter {
                    reason: format!("no adapter name contains \"{text}\"; {}", seen()),
                });
            }
            c
        }
        None => {
            let hardware: Vec<usize> = (0..all.len())
                .filter(|&i| is_hardware(all[i].device_type))
                .collect();
            if all.is_empty() {
                return Err(GpuError::NoAdapter { reason: seen() });
            } else if hardware.is_empty() && software_fallback {
                (0..all.len()).collect()
            } else if hardware.is_empty() {
                return Err(GpuError::NoAdapter {
                    reason: format!(
                        "no hardware GPU adapter found; {} (a software adapter can be \
                         chosen by name, e.g. --adapter llvmpipe)",
                        seen()
                    ),
                });
            } else {
                hardware
            }
        }
    };
    // The first of the best rank: discovery order breaks ties.
    Ok(candidates
        .into_iter()
        .min_by_key(|&i| rank(&all[i]))
        .expect("candidates are not empty"))
}

/// Chooses the adapter for `opts` (its `adapter` filter and
/// `software_fallback`; see [`choose`]).
pub(super) fn select(
    instance: &wgpu::Instance,
    opts: &GpuOptions,
) -> Result<wgpu::Adapter, GpuError> {
    let all = enumerate(instance);
    let candidates: Vec<Candidate> = all.iter().map(|a| Candidate::of(&a.get_info())).collect();
    let seen = || {
        let names: Vec<String> = all.iter().map(|a| AdapterReport::of(a).short()).collect();
        names.join("; ")
    };
    let i = choose(
        &candidates,
        opts.adapter.as_deref(),
        opts.software_fallback,
        &seen,
    )?;
    Ok(all[i].clone())
}

/// The adapter [`GpuBackend::new`](super::GpuBackend::new) would open for
/// `opts`, without opening it (same rule, same errors).
pub fn preferred(opts: &GpuOptions) -> Result<AdapterReport, GpuError> {
    let instance = instance();
    select(&instance, opts).map(|a| AdapterReport::of(&a))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(name: &str, device_type: wgpu::DeviceType, backend: wgpu::Backend) -> Candidate {
        Candidate {
            name: name.into(),
            device_type,
            backend,
        }
    }

    fn pick(all: &[Candidate], filter: Option<&str>, fallback: bool) -> Result<usize, GpuError> {
        choose(all, filter, fallback, &|| "test adapters".into())
    }

    use wgpu::{Backend as B, DeviceType as T};

    #[test]
    fn hardware_first_then_vulkan() {
        let all = [
            c("llvmpipe (LLVM 15)", T::Cpu, B::Gl),
            c("llvmpipe (LLVM 15)", T::Cpu, B::Vulkan),
            c("Intel UHD", T::IntegratedGpu, B::Vulkan),
            c("NVIDIA H100", T::DiscreteGpu, B::Gl),
            c("NVIDIA H100", T::DiscreteGpu, B::Vulkan),
        ];
        assert_eq!(pick(&all, None, false).unwrap(), 4);
        assert_eq!(pick(&all, None, true).unwrap(), 4);
        assert_eq!(pick(&all, Some("intel"), false).unwrap(), 2);
        // A filter may name a software adapter; Vulkan beats GL.
        assert_eq!(pick(&all, Some("LLVMPIPE"), false).unwrap(), 1);
    }

    #[test]
    fn software_only_needs_a_filter_or_the_fallback() {
        let all = [
            c("llvmpipe", T::Cpu, B::Gl),
            c("llvmpipe", T::Cpu, B::Vulkan),
        ];
        let e = pick(&all, None, false).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, GpuError::NoAdapter { .. }), "{msg}");
        assert!(
            msg.contains("no hardware GPU adapter") && msg.contains("test adapters"),
            "{msg}"
        );
        assert_eq!(pick(&all, None, true).unwrap(), 1);
        let e = pick(&all, Some("zq"), true).unwrap_err();
        assert!(
            e.to_string().contains("no adapter name contains \"zq\""),
            "{e}"
        );
    }

    #[test]
    fn no_adapter_at_all_says_so() {
        for fallback in [false, true] {
            let e = pick(&[], None, fallback).unwrap_err();
            assert!(matches!(e, GpuError::NoAdapter { .. }));
            assert!(e.to_string().contains("no adapter at all"), "{e}");
        }
    }
}
