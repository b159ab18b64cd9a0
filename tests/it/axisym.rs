//! The axisymmetric split-bottom (Couette) cell: validation of its keys, the
//! r² weight law and the axis sinks on small lattices, the dome and its
//! raster closure, CPU solvers and the GPU bit for bit, and the noise-free
//! solver against a fine noise-free lattice.

use crate::common;

use common::gpu::{Setup, backend};
use shearzone::Scenario;
use shearzone::backend::gpu::MemoryVariant;
use shearzone::backend::{Backend, CpuBackend};
use shearzone::engine::lattice::{Lattice, NOT_SINK};
use shearzone::engine::medium::Medium;
use shearzone::engine::path::{Path, trace};
use shearzone::engine::raster::{Crossings, Grid, prefix_rows};
use shearzone::engine::solver::{BellmanFord, Dial, Dijkstra, Solver};
use shearzone::exact::axisym::{self, AxisymCell};

fn couette(overrides: &[&str]) -> shearzone::Result<Scenario> {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scenario::preset("couette", &o)
}

/// A small Couette cell: R_out = 3, R_s = 1.5 cm, a = 0.1 cm (H >= 0.4 cm).
fn small(h: f64, kind: &str) -> Vec<String> {
    vec![
        "cell.outer_radius_cm=3.0".into(),
        "cell.split_radius_cm=1.5".into(),
        format!("cell.height_cm={h}"),
        format!("lattice.kind=\"{kind}\""),
        "lattice.spacing_cm=0.1".into(),
        "grid.cell_cm=0.1".into(),
        "ensemble.realizations=40".into(),
        "ensemble.batches=4".into(),
    ]
}

fn setup(o: &[String]) -> Setup {
    let sc = Scenario::preset("couette", o).expect("valid small couette");
    let lattice = Lattice::build(&sc, 0);
    Setup::with_lattice(sc, lattice)
}

fn err(overrides: &[&str]) -> String {
    couette(overrides).unwrap_err().to_string()
}

#[test]
fn bad_axisymmetric_cells_are_refused_with_their_field() {
    for (o, field) in [
        (vec!["cell.split_radius_cm=14.0"], "cell.split_radius_cm"),
        (vec!["cell.split_radius_cm=-1.0"], "cell.split_radius_cm"),
        (vec!["cell.split_radius_cm=0.05"], "cell.split_radius_cm"),
        (vec!["cell.outer_radius_cm=0.0"], "cell.outer_radius_cm"),
        (vec!["cell.width_cm=14.0"], "cell.width_cm"),
        (vec!["cell.split_cm=1.0"], "cell.split_cm"),
        (vec!["cell.mirror=true"], "cell.mirror"),
        (vec!["cell.exit_cm=3.0"], "cell.exit_cm"),
        (vec!["lattice.spacing_cm=0.3"], "lattice.spacing_cm"),
    ] {
        let e = err(&o);
        assert!(e.contains(field), "{o:?}: {e}");
    }
    // R_s outside (0, R_out) names the allowed range.
    assert!(err(&["cell.split_radius_cm=20.0"]).contains("(0, 14)"));
    // Half planes are not supported in the (r, z) plane.
    let hp =
        "layout.regions=[{kind=\"half_plane\",material=\"glass\",phi_deg=60.0,surface_y_cm=5.0}]";
    assert!(err(&[hp]).contains("layout.regions[0].kind"));
    // A missing radius.
    let text = Scenario::preset("couette", &[])
        .unwrap()
        .to_toml()
        .replace("split_radius_cm = 8.5\n", "");
    let e = Scenario::from_toml(&text, None, &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cell.split_radius_cm") && e.contains("missing"),
        "{e}"
    );
    // Radii on a planar cell.
    let e = Scenario::preset("homogeneous", &["cell.outer_radius_cm=3.0".into()])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cell.outer_radius_cm") && e.contains("planar"),
        "{e}"
    );
}

#[test]
fn the_derived_keys_are_not_written_and_the_scenario_round_trips() {
    let sc = couette(&[]).unwrap();
    assert_eq!(sc.cell.width_cm, 14.0);
    assert_eq!(sc.cell.split_cm, 8.5);
    assert_eq!(sc.cell.y_range(), (0.0, 14.0));
    let text = sc.to_toml();
    assert!(
        !text.contains("width_cm") && !text.contains("split_cm ="),
        "{text}"
    );
    let again = Scenario::from_toml(&text, None, &[]).unwrap();
    assert_eq!(again, sc);
    let deeper = sc.with_overrides(&["cell.height_cm=5.0".into()]).unwrap();
    assert_eq!(deeper.cell.height_cm, 5.0);
    let derived = sc.derive(|s| s.cell.height_cm = 2.0).unwrap();
    assert_eq!(derived.cell.split_cm, 8.5);
}

#[test]
fn bond_costs_follow_the_r_squared_law_and_the_axis_nodes_are_sinks() {
    for kind in ["square8", "square16", "triangular12", "isotropic"] {
        for law in ["hydrostatic", "uniform"] {
            let mut o = small(1.2, kind);
            o.push(format!("pressure.law=\"{law}\""));
            let sc = Scenario::preset("couette", &o).unwrap();
            let l = Lattice::build(&sc, 0);
            let (h, rs) = (sc.cell.height_cm, sc.cell.split_cm);
            assert_eq!(l.pos[l.source as usize], [1.5, 0.0], "{kind}");
            for (b, &[u, v]) in l.bonds.iter().enumerate() {
                let (p, q) = (l.pos[u as usize], l.pos[v as usize]);
                assert!(!(p[0] == 0.0 && q[0] == 0.0), "{kind}: axis-axis bond");
                let (rm, zm) = (0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]));
                let len = (q[0] - p[0]).hypot(q[1] - p[1]);
                let pr = if law == "uniform" { 1.0 } else { h - zm };
                let want = (sc.friction_at(rm, zm) * pr * len * (rm / rs).powi(2)) as f32;
                assert_eq!(l.base_cost[b], want, "{kind}/{law} bond {b}");
                assert!(l.base_cost[b] > 0.0);
            }
            // Sinks: the axis nodes above the bottom in increasing z, then the
            // top row in increasing r (the corner (0, H) once, at the seam).
            let axis: Vec<u32> = l
                .sinks
                .iter()
                .copied()
                .filter(|&s| l.pos[s as usize][1] < h)
                .collect();
            assert!(!axis.is_empty(), "{kind}: no axis sinks");
            assert_eq!(
                &l.sinks[..axis.len()],
                &axis[..],
                "{kind}: axis sinks first"
            );
            assert!(
                axis.iter()
                    .all(|&s| l.pos[s as usize][0] == 0.0 && l.pos[s as usize][1] > 0.0)
            );
            assert!(
                l.sinks.windows(2).all(|w| {
                    let (a, b) = (l.pos[w[0] as usize], l.pos[w[1] as usize]);
                    (a[0] == 0.0 && b[0] == 0.0 && a[1] < b[1])
                        || (b[1] == h && (a[1] < h || a[0] < b[0]))
                }),
                "{kind}: sink order"
            );
            let axis_nodes = l.pos.iter().filter(|p| p[0] == 0.0 && p[1] > 0.0).count();
            assert_eq!(
                l.sinks
                    .iter()
                    .filter(|&&s| l.pos[s as usize][0] == 0.0)
                    .count(),
                axis_nodes,
                "{kind}: every axis node above the bottom is a sink"
            );
            assert!(
                (0..l.nodes())
                    .all(|v| (l.sink_rank[v] != NOT_SINK) == l.sinks.contains(&(v as u32)))
            );
        }
    }
}

/// Noise-free path of one lattice: exit, its r and z.
fn noise_free_exit(sc: &Scenario) -> (Lattice, Path) {
    let l = Lattice::build(sc, 0);
    let mut d = Dial::new();
    let dist = d.solve(&l, &l.base_cost).to_vec();
    let mut p = Path::default();
    trace(&l, &l.base_cost, &dist, &mut p).expect("noise-free path traces");
    (l, p)
}

#[test]
fn deep_cells_give_domes_and_shallow_ones_do_not() {
    let mut n_dome = [0u64; 2];
    for (i, h) in [0.4, 3.0].into_iter().enumerate() {
        let s = setup(&small(h, "square16"));
        let acc = s.accumulator();
        let mut cpu = CpuBackend::new(2).unwrap();
        cpu.run(s.job(), 0..40, &acc, &|_| {}).unwrap();
        let r = acc.finish();
        assert!(r.flagged.is_empty(), "H = {h}: flagged {:?}", r.flagged);
        n_dome[i] = r.exits.unwrap().iter().filter(|&&x| x == 0.0).count() as u64;
    }
    assert_eq!(n_dome[0], 0, "H/R_s = 0.27 gave domes");
    assert_eq!(n_dome[1], 40, "H/R_s = 2 gave surface exits");
    // The noise-free lattice path agrees: a dome at H/R_s = 2.
    let deep = Scenario::preset("couette", &small(3.0, "square16")).unwrap();
    let (l, p) = noise_free_exit(&deep);
    let e = l.pos[p.exit as usize];
    assert!(e[0] == 0.0 && e[1] < 3.0, "{e:?}");
}

#[test]
fn under_a_dome_rests_and_above_it_moves() {
    // One noise-free dome, rasterized with its closure along the axis.
    let sc = Scenario::preset("couette", &small(3.0, "square16")).unwrap();
    let (l, p) = noise_free_exit(&sc);
    let grid = Grid::new(&sc);
    let cr = Crossings::new(&l, &grid);
    let mut diff = vec![0i64; grid.cells()];
    cr.rasterize(&l, &p.steps, p.exit, &mut Vec::new(), |c, s| {
        diff[c as usize] += i64::from(s)
    });
    let d = prefix_rows(&diff, grid.ny);
    assert!(d.iter().all(|&x| x <= 1));
    let zd = l.pos[p.exit as usize][1];
    let at = |r: f64, z: f64| {
        let (c, j) = ((r / grid.dy) as usize, (z / grid.dz) as usize);
        d[j * grid.ny + c]
    };
    assert_eq!(at(0.05, 0.05), 0, "bottom of the inner disk rests");
    assert_eq!(at(0.05, 0.5 * zd), 0, "under the dome rests (z_d = {zd})");
    assert_eq!(at(0.05, 2.95), 1, "above the dome moves");
    assert_eq!(at(2.95, 0.05), 1, "the outer ring moves");
    // Every row above the dome's highest point moves as a whole.
    let top_path = p
        .steps
        .iter()
        .map(|s| l.pos[l.bonds[s.bond as usize][1] as usize][1])
        .fold(zd, f64::max);
    for j in 0..grid.nz {
        if grid.z_center(j) > top_path {
            assert!((0..grid.ny).all(|c| d[j * grid.ny + c] == 1), "row {j}");
        }
    }
}

#[test]
fn cpu_solvers_agree_bit_for_bit_on_the_couette_cell() {
    for h in [0.6, 1.5, 3.0] {
        let sc = Scenario::preset("couette", &small(h, "square16")).unwrap();
        let l = Lattice::build(&sc, 0);
        let m = Medium::new(&sc);
        let mut w = vec![0f32; l.bonds.len()];
        let (mut a, mut b, mut c) = (Dijkstra::new(), Dial::new(), BellmanFord::default());
        for k in 0..12 {
            m.fill_weights(k, &l.base_cost, &mut w);
            let da = a.solve(&l, &w).to_vec();
            let db = b.solve(&l, &w).to_vec();
            let dc = c.solve(&l, &w).to_vec();
            let (mut pa, mut pb, mut pc) = (Path::default(), Path::default(), Path::default());
            trace(&l, &w, &da, &mut pa).unwrap();
            trace(&l, &w, &db, &mut pb).unwrap();
            trace(&l, &w, &dc, &mut pc).unwrap();
            assert_eq!(pa, pb, "H = {h}, k = {k}: dijkstra vs dial");
            assert_eq!(pa, pc, "H = {h}, k = {k}: dijkstra vs bellman-ford");
            for &s in &l.sinks {
                let s = s as usize;
                if da[s] <= da[pa.exit as usize] {
                    assert_eq!(da[s], dc[s]);
                }
            }
        }
    }
}

#[test]
fn gpu_matches_the_cpu_on_the_couette_cell() {
    // Surface exits and domes in one ensemble (H/R_s = 0.8 and 2 on the
    // small cell); the kernel closes the domes along the axis itself
    // (Crossings::closure_start), as the CPU rasterizer does.
    for (kind, memory, h) in [
        ("square16", MemoryVariant::Workgroup, 1.2),
        ("square16", MemoryVariant::Workgroup, 3.0),
        ("isotropic", MemoryVariant::Storage, 1.2),
        ("isotropic", MemoryVariant::Storage, 3.0),
    ] {
        let Some(mut gpu) = backend(memory, Some(7)) else {
            return;
        };
        let s = setup(&small(h, kind));
        let n = s.sc.ensemble.realizations;
        let acc = s.accumulator();
        let mut cpu = CpuBackend::new(2).unwrap();
        cpu.run(s.job(), 0..n, &acc, &|_| {}).unwrap();
        let want = acc.finish();
        let acc = s.accumulator();
        gpu.run(s.job(), 0..n, &acc, &|_| {}).unwrap();
        let got = acc.finish();
        assert_eq!(want.flagged, got.flagged, "{kind} H = {h}");
        assert_eq!(
            want.right_counts, got.right_counts,
            "{kind} H = {h}: counts"
        );
        let bits = |r: &shearzone::engine::ensemble::EnsembleResult| {
            r.exits
                .as_ref()
                .unwrap()
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&want), bits(&got), "{kind} H = {h}: exits");
        let domes = want
            .exits
            .as_ref()
            .unwrap()
            .iter()
            .filter(|&&x| x == 0.0)
            .count();
        if h == 3.0 {
            assert!(domes > 0, "{kind}: no dome to compare");
        }
    }
}

#[test]
fn noise_free_solver_matches_a_fine_noise_free_lattice() {
    // square32 at a = 0.05 cm on the preset's cell: the lattice optimum
    // converges to the continuum one up to the stencil's direction bias
    // (≲ 0.3 % in cost for 32 neighbours) and a spacing in position.
    for hr in [0.3, 0.5] {
        let h = hr * 8.5;
        let sc = couette(&[
            &format!("cell.height_cm={h}"),
            "lattice.kind=\"square32\"",
            "lattice.spacing_cm=0.05",
        ])
        .unwrap();
        let (l, p) = noise_free_exit(&sc);
        let e = l.pos[p.exit as usize];
        let lattice_cost = f64::from(f32::from_bits(p.cost));
        let sol = axisym::prediction(&sc).unwrap();
        let cont = AxisymCell {
            outer_radius: 14.0,
            split_radius: 8.5,
            height: h,
            hydrostatic: true,
            friction: sc.resolved()[0].friction,
        };
        let direct = axisym::solve_with(&cont, 1600).unwrap();
        assert!(e[1] == h, "H/R_s = {hr}: lattice dome {e:?}");
        let rc = sol.top_cm;
        // Step refinement changes R_c by far less than the lattice spacing.
        assert!(
            (direct.surface_radius_cm.unwrap() - rc).abs() < 0.01,
            "{rc}"
        );
        assert!(
            (e[0] - rc).abs() < 0.15,
            "H/R_s = {hr}: lattice {} vs {rc}",
            e[0]
        );
        // The lattice cost is an upper bound up to the stencil bias.
        let rel = (lattice_cost - sol.cost) / sol.cost;
        assert!(
            rel > -1e-3 && rel < 5e-3,
            "H/R_s = {hr}: cost {lattice_cost} vs {}",
            sol.cost
        );
    }
}
