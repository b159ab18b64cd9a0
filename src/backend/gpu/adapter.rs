//! Adapter discovery: every adapter wgpu can see, as a serialisable report,
//! and the choice of one for the GPU backend.
//!
//! Input: the environment (installed drivers; `WGPU_BACKEND` and friends are
//! honoured), an optional filter (a name substring, `#N` for the N-th adapter
//! in discovery order, or `pci:BUSID` for the device at one PCI bus address)
//! and whether a software adapter may stand in
//! for a missing GPU. Output: [`AdapterReport`]s, or the chosen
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
    /// PCI bus address `domain:bus:device.function`, e.g. `0000:3b:00.0`
    /// (Vulkan only; empty when the driver does not report it). The filter
    /// `pci:BUSID` selects an adapter by it.
    pub pci_bus_id: String,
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
            pci_bus_id: info.device_pci_bus_id.clone(),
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

/// The prefix of an adapter filter that names a PCI bus address instead of
/// a name substring: `pci:0000:3b:00.0`, or nvidia-smi's `pci:00000000:3B:00.0`.
pub const PCI_FILTER_PREFIX: &str = "pci:";

/// A PCI bus address `domain:bus:device.function` as numbers, so that
/// nvidia-smi's `00000000:3B:00.0` (8-digit domain, upper case) equals
/// wgpu's `0000:3b:00.0`. A missing domain (`3b:00.0`) is domain 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PciAddress {
    domain: u32,
    bus: u8,
    device: u8,
    function: u8,
}

impl PciAddress {
    /// Parses `[domain:]bus:device.function` (hexadecimal fields, any case,
    /// surrounding white space ignored); `None` for anything else.
    fn parse(text: &str) -> Option<Self> {
        let text = text.trim();
        let (rest, function) = text.rsplit_once('.')?;
        let fields: Vec<&str> = rest.split(':').collect();
        let (domain, bus, device) = match fields.as_slice() {
            [d, b, v] => (*d, *b, *v),
            [b, v] => ("0", *b, *v),
            _ => return None,
        };
        let hex = |s: &str, max_len: usize| {
            (!s.is_empty() && s.len() <= max_len && s.chars().all(|c| c.is_ascii_hexdigit()))
                .then(|| u32::from_str_radix(s, 16).ok())
                .flatten()
        };
        let device = hex(device, 2)?;
        let function = hex(function, 1)?;
        if device > 0x1f || function > 7 {
            return None;
        }
        Some(PciAddress {
            domain: hex(domain, 8)?,
            bus: u8::try_from(hex(bus, 2)?).ok()?,
            device: device as u8,
            function: function as u8,
        })
    }
}

/// What an adapter filter asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Filter {
    /// The name contains this (lower-cased) text.
    Name(String),
    /// The adapter sits at this PCI bus address.
    Pci(PciAddress),
}

impl Filter {
    /// `pci:BUSID` (the prefix in any case) or a name substring.
    fn parse(text: &str) -> Result<Self, GpuError> {
        let is_pci = text
            .get(..PCI_FILTER_PREFIX.len())
            .is_some_and(|p| p.eq_ignore_ascii_case(PCI_FILTER_PREFIX));
        if !is_pci {
            return Ok(Filter::Name(text.to_lowercase()));
        }
        let id = &text[PCI_FILTER_PREFIX.len()..];
        PciAddress::parse(id)
            .map(Filter::Pci)
            .ok_or_else(|| GpuError::InvalidOption {
                option: "adapter",
                value: text.to_string(),
                allowed: "a name substring, or pci:BUSID with a PCI bus address \
                      [domain:]bus:device.function such as pci:0000:3b:00.0 \
                      (nvidia-smi --query-gpu=pci.bus_id prints one)"
                    .into(),
            })
    }

    fn matches(&self, c: &Candidate) -> bool {
        match self {
            Filter::Name(needle) => c.name.to_lowercase().contains(needle),
            Filter::Pci(want) => PciAddress::parse(&c.pci_bus_id) == Some(*want),
        }
    }
}

/// Checks an adapter filter without looking at any adapter: a name
/// substring is always fine, `pci:BUSID` needs a PCI bus address.
pub fn check_filter(text: &str) -> Result<(), GpuError> {
    Filter::parse(text).map(|_| ())
}

/// What the choice looks at in an adapter.
#[derive(Clone, Debug)]
struct Candidate {
    name: String,
    device_type: wgpu::DeviceType,
    backend: wgpu::Backend,
    pci_bus_id: String,
}

impl Candidate {
    fn of(info: &wgpu::AdapterInfo) -> Self {
        Candidate {
            name: info.name.clone(),
            device_type: info.device_type,
            backend: info.backend,
            pci_bus_id: info.device_pci_bus_id.clone(),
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

/// The selection rule, over what wgpu reported: adapter N for `#N`, else the
/// index of the best adapter that `filter` matches — its name contains the
/// filter (case-insensitive), or, for `pci:BUSID`, its PCI bus address is
/// BUSID (compared as numbers, so a domain written with 4 or 8 digits, or
/// left out, and either case all match); without a filter the best hardware
/// adapter, or with `software_fallback` the best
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
            let filter = Filter::parse(text)?;
            let c: Vec<usize> = (0..all.len())
                .filter(|&i| filter.matches(&all[i]))
                .collect();
            if c.is_empty() {
                let what = match filter {
                    Filter::Name(_) => format!("no adapter name contains \"{text}\""),
                    Filter::Pci(_) => format!(
                        "no adapter is at PCI bus address \"{}\" (wgpu reports bus \
                         addresses for Vulkan adapters only)",
                        &text[PCI_FILTER_PREFIX.len()..]
                    ),
                };
                return Err(GpuError::NoAdapter {
                    reason: format!("{what}; {}", seen()),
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
        let names: Vec<String> = all
            .iter()
            .map(|a| {
                let r = AdapterReport::of(a);
                match r.pci_bus_id.as_str() {
                    "" => r.short(),
                    id => format!("{} at pci:{id}", r.short()),
                }
            })
            .collect();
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
            pci_bus_id: String::new(),
        }
    }

    fn at(name: &str, bus_id: &str) -> Candidate {
        Candidate {
            pci_bus_id: bus_id.into(),
            ..c(name, T::DiscreteGpu, B::Vulkan)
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

    #[test]
    fn pci_addresses_compare_as_numbers() {
        let wgpu_form = PciAddress::parse("0000:3b:00.0").unwrap();
        for same in [
            "00000000:3B:00.0", // nvidia-smi --query-gpu=pci.bus_id
            "0000:3B:00.0",
            "3b:00.0",
            " 00000000:3b:00.0\n",
        ] {
            assert_eq!(PciAddress::parse(same), Some(wgpu_form), "{same}");
        }
        for other in [
            "0000:3b:00.1",
            "0001:3b:00.0",
            "0000:3c:00.0",
            "0000:3b:01.0",
        ] {
            assert_ne!(PciAddress::parse(other), Some(wgpu_form), "{other}");
        }
        for bad in [
            "",
            "3b",
            "3b:00",
            "0000:3b:00",
            "0000:3b:00.8",
            "0000:3b:20.0",
            "0000:13b:00.0",
            "000000000:3b:00.0",
            "0:0:3b:00.0",
            "0000:3g:00.0",
            "0000::00.0",
            "NVIDIA",
        ] {
            assert_eq!(PciAddress::parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn a_pci_filter_picks_the_adapter_at_that_bus_address() {
        let all = [
            at("NVIDIA H100 80GB HBM3", "0000:19:00.0"),
            at("NVIDIA H100 80GB HBM3", "0000:3b:00.0"),
            c("NVIDIA H100 80GB HBM3", T::DiscreteGpu, B::Gl),
            at("llvmpipe (LLVM 15)", ""),
        ];
        assert_eq!(pick(&all, Some("pci:00000000:3B:00.0"), false).unwrap(), 1);
        assert_eq!(pick(&all, Some("PCI:0000:19:00.0"), false).unwrap(), 0);
        assert_eq!(pick(&all, Some("pci:19:00.0"), false).unwrap(), 0);
        // A name filter still matches names only; "pci" is in no name here.
        let e = pick(&all, Some("pci"), false).unwrap_err();
        assert!(e.to_string().contains("no adapter name contains"), "{e}");
        // No adapter at that address: say so, and list what was seen.
        let e = pick(&all, Some("pci:0000:5e:00.0"), false).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, GpuError::NoAdapter { .. }), "{msg}");
        assert!(
            msg.contains("no adapter is at PCI bus address \"0000:5e:00.0\"")
                && msg.contains("test adapters"),
            "{msg}"
        );
        // Something that is no bus address is an invalid option, not "none found".
        let e = pick(&all, Some("pci:GPU-1234"), false).unwrap_err();
        assert!(
            matches!(
                e,
                GpuError::InvalidOption {
                    option: "adapter",
                    ..
                }
            ),
            "{e}"
        );
        // An adapter without a reported bus address never matches one.
        let e = pick(&[at("llvmpipe", "")], Some("pci:0000:00:00.0"), true).unwrap_err();
        assert!(matches!(e, GpuError::NoAdapter { .. }), "{e}");
    }
}
