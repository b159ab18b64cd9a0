//! Adapter discovery: every adapter wgpu can see, as a serialisable report,
//! and the choice of one for the GPU backend.
//!
//! Input: the environment (installed drivers; `WGPU_BACKEND` and friends are
//! honoured) and an optional name filter. Output: [`AdapterReport`]s, or the
//! chosen `wgpu::Adapter`. Without a filter only hardware adapters qualify,
//! so `--backend auto` never lands on a software rasterizer by accident.

use serde::Serialize;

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

/// Preference among adapters: discrete first, software last; Vulkan before
/// other backends of the same device (wgpu exposes llvmpipe through both
/// Vulkan and GL, and the GL path is a different, less tested one).
fn rank(a: &wgpu::Adapter) -> (u8, u8) {
    let info = a.get_info();
    let t = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let b = u8::from(info.backend != wgpu::Backend::Vulkan);
    (t, b)
}

/// Chooses an adapter: the best one whose name contains `filter`
/// (case-insensitive), or without a filter the best hardware adapter.
pub(super) fn select(
    instance: &wgpu::Instance,
    filter: Option<&str>,
) -> Result<wgpu::Adapter, GpuError> {
    let all = enumerate(instance);
    let seen = || {
        if all.is_empty() {
            "wgpu found no adapter at all (is a Vulkan driver installed?)".to_string()
        } else {
            let names: Vec<String> = all.iter().map(|a| AdapterReport::of(a).short()).collect();
            format!("available: {}", names.join("; "))
        }
    };
    let mut candidates: Vec<&wgpu::Adapter> = match filter {
        Some(text) => {
            let needle = text.to_lowercase();
            let c: Vec<_> = all
                .iter()
                .filter(|a| a.get_info().name.to_lowercase().contains(&needle))
                .collect();
            if c.is_empty() {
                return Err(GpuError::NoAdapter {
                    reason: format!("no adapter name contains \"{text}\"; {}", seen()),
                });
            }
            c
        }
        None => {
            let c: Vec<_> = all
                .iter()
                .filter(|a| is_hardware(a.get_info().device_type))
                .collect();
            if c.is_empty() {
                return Err(GpuError::NoAdapter {
                    reason: format!(
                        "no hardware GPU adapter found; {} (a software adapter can be \
                         chosen by name, e.g. --adapter llvmpipe)",
                        seen()
                    ),
                });
            }
            c
        }
    };
    candidates.sort_by_key(|a| rank(a));
    Ok(candidates[0].clone())
}
