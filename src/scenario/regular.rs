//! Regular test cells: an `nx` × `ny` block of one lattice kind with
//! uniform pressure and one material, for the throughput benchmarks
//! (`shearzone bench`, the criterion benches) and the GPU twin's tests,
//! where a lattice of a known size matters more than the physics.

use crate::error::Result;
use crate::scenario::{LatticeKind, Scenario};

/// Overrides that turn a scenario's cell into `nx` × `ny` nodes of a regular
/// lattice `kind` with spacing `a` (cm) and uniform pressure; the split sits
/// on a node (half a spacing off centre when `nx` is even).
pub fn lattice_overrides(kind: LatticeKind, nx: usize, ny: usize, a: f64) -> Vec<String> {
    let w = (nx.max(2) - 1) as f64 * a;
    let h = (ny.max(2) - 1) as f64 * a;
    let split = if nx.is_multiple_of(2) { a / 2.0 } else { 0.0 };
    vec![
        format!("lattice.kind=\"{}\"", kind.name()),
        format!("cell.width_cm={w}"),
        format!("cell.height_cm={h}"),
        format!("cell.split_cm={split}"),
        format!("lattice.spacing_cm={a}"),
        format!("grid.cell_cm={a}"),
        "pressure.law=\"uniform\"".into(),
    ]
}

/// A scenario whose lattice is `nx` × `ny` nodes of `kind` (square or
/// triangular) with spacing 0.05 cm, one material, uniform pressure, Δ = 0.5:
/// the plain benchmark graph with per-bond uniform weights.
pub fn lattice_scenario(kind: LatticeKind, nx: usize, ny: usize) -> Result<Scenario> {
    let text = format!(
        "name = \"{name}-{nx}x{ny}\"\n\
         [cell]\nwidth_cm = 1.0\nheight_cm = 1.0\n\
         [materials.m]\nfriction = 1.0\n\
         [layout]\nbase = \"m\"\n\
         [noise]\ndelta = 0.5\n\
         [ensemble]\nrealizations = 1000\nbatches = 1\n",
        name = kind.name()
    );
    Scenario::from_toml(
        &text,
        Some("bench lattice"),
        &lattice_overrides(kind, nx, ny, 0.05),
    )
}
