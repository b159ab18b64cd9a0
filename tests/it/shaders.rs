//! Shader checks that need no adapter: every WGSL file under `shaders/` is
//! part of a solve-kernel variant, each variant parses and validates with
//! naga (before and after its overrides are applied), the host mirrors
//! of the WGSL structs have naga's layout, and the host's `FLAG_*` constants
//! have the kernel's values.

use std::mem::{offset_of, size_of};

use naga::back::PipelineConstants;
use naga::back::pipeline_constants::process_overrides;
use naga::valid::{Capabilities, ValidationFlags, Validator};
use shearzone::backend::gpu::layout::{
    FLAG_NO_EXIT, FLAG_NO_PREDECESSOR, FLAG_OK, FLAG_STEP_CAP, FLAG_UNSET, GraphHeader, Params,
    RealizationResult, WorkItem,
};
use shearzone::backend::gpu::{
    LANES_ARC_WGSL, LANES_NODE_WGSL, LaneWork, MEMORY_STORAGE_WGSL, MEMORY_WORKGROUP_WGSL,
    SOLVE_WGSL, WEIGHTS_DEVICE_WGSL, WEIGHTS_HOST_WGSL, WORKGROUP_SIZE, shader_source,
};
use shearzone::backend::twin::ARC_QUEUE_CAP;

/// Every (in_workgroup, device_weights, lanes) combination the host builds.
fn variants() -> Vec<(bool, bool, LaneWork)> {
    let mut v = Vec::new();
    for lanes in [LaneWork::Node, LaneWork::Arc] {
        for (in_workgroup, device_weights) in
            [(true, false), (false, false), (true, true), (false, true)]
        {
            v.push((in_workgroup, device_weights, lanes));
        }
    }
    v
}

fn validate(src: &str) -> (naga::Module, naga::valid::ModuleInfo) {
    let module =
        naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)));
    let info = Validator::new(ValidationFlags::all(), Capabilities::default())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)));
    (module, info)
}

#[test]
fn every_shader_file_belongs_to_a_variant() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let known = [
        SOLVE_WGSL,
        MEMORY_WORKGROUP_WGSL,
        MEMORY_STORAGE_WGSL,
        WEIGHTS_HOST_WGSL,
        WEIGHTS_DEVICE_WGSL,
        LANES_NODE_WGSL,
        LANES_ARC_WGSL,
    ];
    let mut seen = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let text = std::fs::read_to_string(&path).unwrap();
            assert!(
                known.contains(&text.as_str()),
                "{} is not used by any variant",
                path.display()
            );
            seen += 1;
        }
    }
    assert_eq!(seen, known.len());
}

#[test]
fn every_variant_validates_with_its_overrides() {
    for (in_workgroup, device_weights, lanes) in variants() {
        let src = shader_source(in_workgroup, device_weights, lanes);
        let (module, info) = validate(&src);
        let mut constants = PipelineConstants::default();
        constants.insert("WG_SIZE".into(), f64::from(WORKGROUP_SIZE));
        constants.insert("DELTA".into(), 0.125);
        if in_workgroup {
            constants.insert("NODES_CAP".into(), 7680.0);
            constants.insert("ACT_CAP".into(), 512.0);
        }
        if lanes == LaneWork::Arc {
            constants.insert("QUEUE_CAP".into(), f64::from(ARC_QUEUE_CAP));
        }
        let (m, _) = process_overrides(
            &module,
            &info,
            Some((naga::ShaderStage::Compute, "main")),
            &constants,
        )
        .unwrap_or_else(|e| panic!("variant in_workgroup={in_workgroup}: {e}"));
        // The override-sized workgroup arrays become fixed-size arrays.
        let mut wg_arrays: Vec<u32> = m
            .global_variables
            .iter()
            .filter(|(_, g)| g.space == naga::AddressSpace::WorkGroup)
            .filter_map(|(_, g)| match m.types[g.ty].inner {
                naga::TypeInner::Array { size, .. } => Some(size),
                _ => None,
            })
            .map(|size| match size {
                naga::ArraySize::Constant(n) => n.get(),
                // naga 30 keeps the override handle but evaluates its value.
                naga::ArraySize::Pending(h) => {
                    match m.overrides[h].init.map(|e| &m.global_expressions[e]) {
                        Some(naga::Expression::Literal(naga::Literal::U32(n))) => *n,
                        other => panic!(
                            "override {:?} not evaluated: {other:?}",
                            m.overrides[h].name
                        ),
                    }
                }
                other => panic!("workgroup array of size {other:?}"),
            })
            .collect();
        let mut want = Vec::new();
        if in_workgroup {
            want.extend([7680, 512]);
        }
        if lanes == LaneWork::Arc {
            // The queue's arc offsets, nodes and distances.
            want.extend([ARC_QUEUE_CAP; 3]);
        }
        // The storage variant keeps distances out of workgroup memory.
        wg_arrays.sort();
        want.sort();
        assert_eq!(wg_arrays, want, "{in_workgroup} {device_weights} {lanes:?}");
        let ep = &m.entry_points[0];
        assert_eq!(ep.name, "main");
        assert_eq!(ep.workgroup_size, [WORKGROUP_SIZE, 1, 1]);
    }
}

#[test]
fn an_unknown_override_is_rejected() {
    // Guards the test above: process_overrides really checks the names.
    let (module, info) = validate(&shader_source(false, true, LaneWork::Node));
    let mut constants = PipelineConstants::default();
    constants.insert("NODES_CAP".to_string(), 1.0);
    assert!(process_overrides(&module, &info, None, &constants).is_err());
}

/// (member name, offset) of struct `name` in the module, plus its span.
fn wgsl_layout(module: &naga::Module, name: &str) -> (Vec<(String, u32)>, u32) {
    for (_, ty) in module.types.iter() {
        if ty.name.as_deref() == Some(name)
            && let naga::TypeInner::Struct { members, span } = &ty.inner
        {
            return (
                members
                    .iter()
                    .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                    .collect(),
                *span,
            );
        }
    }
    panic!("struct {name} not found");
}

/// The Rust mirror's (member name, offset) list.
macro_rules! members {
    ($ty:ty: $($f:ident),* $(,)?) => {
        vec![$((stringify!($f).to_string(), offset_of!($ty, $f) as u32)),*]
    };
}

#[test]
fn params_mirror_has_the_wgsl_layout() {
    let (module, _) = validate(&shader_source(true, false, LaneWork::Node));
    let (members, span) = wgsl_layout(&module, "Params");
    assert_eq!(span as usize, size_of::<Params>());
    let rust = members!(Params: count, stride, graphs, zero, marks, _pad0, _pad1, _pad2);
    assert_eq!(members, rust);
}

/// The header table and the job table: what the host writes is what the
/// kernel reads, field by field.
#[test]
fn graph_header_and_work_item_mirrors_have_the_wgsl_layout() {
    let (module, _) = validate(&shader_source(false, true, LaneWork::Node));
    let (members, span) = wgsl_layout(&module, "GraphHeader");
    assert_eq!(span as usize, size_of::<GraphHeader>());
    let rust = members!(GraphHeader: nodes, bonds, sinks, source, words, word_shift,
        off_offsets, off_adj, off_sinks, off_sink_rank, off_cross_offsets,
        off_cross_cells, off_base_cost, off_closure, grid_ny, grid_nz, _pad0, _pad1, _pad2,
        _pad3);
    assert_eq!(members, rust);
    let (members, span) = wgsl_layout(&module, "WorkItem");
    assert_eq!(span as usize, size_of::<WorkItem>());
    assert_eq!(
        members,
        members!(WorkItem: k_lo, k_hi, graph, region, wbase, key0, key1, delta_bits)
    );
}

#[test]
fn realization_result_mirror_has_the_wgsl_layout() {
    let (module, _) = validate(&shader_source(false, true, LaneWork::Node));
    let (members, span) = wgsl_layout(&module, "RealizationResult");
    assert_eq!(span as usize, size_of::<RealizationResult>());
    let rust: Vec<(String, u32)> = [
        ("exit", offset_of!(RealizationResult, exit)),
        ("flag", offset_of!(RealizationResult, flag)),
        ("rounds", offset_of!(RealizationResult, rounds)),
        ("steps", offset_of!(RealizationResult, steps)),
    ]
    .iter()
    .map(|(n, o)| (n.to_string(), *o as u32))
    .collect();
    assert_eq!(members, rust);
}

/// Every `const FLAG_…` of the kernel with its value, as naga parsed it.
fn wgsl_flags(module: &naga::Module) -> Vec<(String, u32)> {
    let mut flags: Vec<(String, u32)> = module
        .constants
        .iter()
        .filter_map(|(_, c)| {
            let name = c.name.as_deref()?;
            name.starts_with("FLAG_").then_some((name, c.init))
        })
        .map(|(name, init)| match module.global_expressions[init] {
            naga::Expression::Literal(naga::Literal::U32(v)) => (name.to_string(), v),
            ref other => panic!("{name} is not a u32 literal: {other:?}"),
        })
        .collect();
    flags.sort();
    flags
}

#[test]
fn result_flags_have_the_kernel_values() {
    // The host decodes `RealizationResult::flag` with these constants; a
    // renumbered, added or removed flag in solve.wgsl must show up here.
    let mut rust = vec![
        ("FLAG_NO_EXIT".to_string(), FLAG_NO_EXIT),
        ("FLAG_NO_PREDECESSOR".to_string(), FLAG_NO_PREDECESSOR),
        ("FLAG_OK".to_string(), FLAG_OK),
        ("FLAG_STEP_CAP".to_string(), FLAG_STEP_CAP),
    ];
    rust.sort();
    for (in_workgroup, device_weights, lanes) in variants() {
        let (module, _) = validate(&shader_source(in_workgroup, device_weights, lanes));
        assert_eq!(
            wgsl_flags(&module),
            rust,
            "variant in_workgroup={in_workgroup} device_weights={device_weights} {lanes:?}"
        );
    }
    // 0 is the host's "never written" (results are cleared before each
    // chunk): no kernel flag may take it.
    assert_eq!(FLAG_UNSET, 0);
    assert!(rust.iter().all(|(_, v)| *v != FLAG_UNSET), "{rust:?}");
}
