//! The rasterizer against brute-force ray casting: for traced paths on every
//! lattice, plain and mirrored, on a grid aligned with the lattice and on one
//! that is not, each cell's count equals the ray-casting answer "is the cell
//! centre inside the region bounded by the path and the right wall". Centres
//! lying exactly on the path (ties) are judged by the rasterizer's tie rule;
//! here they are skipped, and the mirror test covers them.

use shearzone::Scenario;
use shearzone::engine::lattice::Lattice;
use shearzone::engine::medium::Medium;
use shearzone::engine::path::{Path, trace};
use shearzone::engine::raster::{Crossings, Grid, prefix_rows};
use shearzone::engine::solver::{Dial, Solver};

/// Rasterizes `n` realizations of `preset` with `overrides` and compares
/// every cell with ray casting against the closed path. Returns the cells
/// checked, the ties skipped (centres on the path) and the realizations
/// whose path crosses itself (where the signed rule would differ).
fn check_preset(preset: &str, overrides: &[&str], n: u64) -> (usize, usize, usize) {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let sc = Scenario::preset(preset, &o).unwrap();
    let grid = Grid::new(&sc);
    let lat = Lattice::build(&sc, 0);
    let cr = Crossings::new(&lat, &grid);
    let m = Medium::new(&sc);
    let mut w = vec![0f32; lat.bonds.len()];
    let mut solver = Dial::new();
    let (mut checked, mut ties, mut crossing) = (0, 0, 0);
    let mut buf = Vec::new();
    for k in 0..n {
        m.fill_weights(k, &lat.base_cost, &mut w);
        let dist = solver.solve(&lat, &w).to_vec();
        let mut p = Path::default();
        trace(&lat, &w, &dist, &mut p).unwrap();
        let mut diff = vec![0i64; grid.cells()];
        cr.rasterize(&lat, &p.steps, p.exit, &mut buf, |c, s| {
            diff[c as usize] += i64::from(s)
        });
        let counts = prefix_rows(&diff, grid.ny);
        // The signed rule (upward +1, downward −1) agrees unless the path
        // crosses itself.
        let mut signed = vec![0i64; grid.cells()];
        for st in &p.steps {
            let b = st.bond as usize;
            for &c in &cr.cells[cr.offsets[b] as usize..cr.offsets[b + 1] as usize] {
                signed[c as usize] += if st.upward { 1 } else { -1 };
            }
        }
        let signed: Vec<i64> = signed
            .chunks(grid.ny)
            .flat_map(|row| {
                row.iter().scan(0i64, |acc, &d| {
                    *acc += d;
                    Some(*acc)
                })
            })
            .collect();
        if signed.iter().zip(&counts).any(|(&a, &b)| a != b as i64) {
            crossing += 1;
        }
        // Closed polygon: exit → … → source, then far right along the bottom
        // and back up beyond the right wall.
        let mut poly = vec![lat.pos[p.exit as usize]];
        let mut v = p.exit;
        for s in &p.steps {
            let [a, b] = lat.bonds[s.bond as usize];
            v = if a == v { b } else { a };
            poly.push(lat.pos[v as usize]);
        }
        let far = sc.cell.width_cm + 10.0;
        poly.push([far, 0.0]);
        poly.push([far, sc.cell.height_cm]);
        for j in 0..grid.nz {
            for c in 0..grid.ny {
                let (y, z) = (grid.y_center(c), grid.z_center(j));
                let (mut inside, mut tie) = (false, false);
                for i in 0..poly.len() {
                    let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                    if (a[1] > z) != (b[1] > z) {
                        let yc = a[0] + (z - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                        tie |= (yc - y).abs() < 1e-9;
                        if yc < y {
                            inside = !inside;
                        }
                    }
                }
                if tie {
                    ties += 1;
                    continue;
                }
                let n = counts[j * grid.ny + c];
                assert!(n <= 1, "{overrides:?}: count {n} > 1");
                assert_eq!(n == 1, inside, "{overrides:?}: k {k} row {j} col {c}");
                checked += 1;
            }
        }
    }
    (checked, ties, crossing)
}

fn check(overrides: &[&str]) -> (usize, usize) {
    let (checked, ties, _) = check_preset("refraction", overrides, 40);
    (checked, ties)
}

#[test]
fn rasterizer_matches_ray_casting_on_every_lattice() {
    for kind in ["isotropic", "triangular12", "square8", "square32"] {
        for mirror in ["false", "true"] {
            for cell in ["0.05", "0.037"] {
                let (checked, ties) = check(&[
                    &format!("lattice.kind={kind}"),
                    &format!("cell.mirror={mirror}"),
                    &format!("grid.cell_cm={cell}"),
                    "cell.height_cm=2.0",
                ]);
                assert!(checked > 40 * 1000, "{kind}: only {checked} cells checked");
                if kind == "isotropic" {
                    assert_eq!(ties, 0, "random points never sit on a centre");
                }
            }
        }
    }
}

/// Strong noise on a coarse isotropic lattice: some optimal paths cross
/// themselves (two of their bonds cross), which once gave counts of −1 and 2
/// (and a wrapped u64 batch count). The parity rule gives 0 or 1 everywhere,
/// as ray casting does.
#[test]
fn self_crossing_paths_rasterize_by_parity() {
    let (checked, ties, crossing) = check_preset(
        "homogeneous",
        &[
            "pressure.law=\"uniform\"",
            "cell.height_cm=2",
            "cell.width_cm=6",
            "lattice.spacing_cm=0.2",
            "lattice.redraw_every=10",
            "noise.delta=0.9",
        ],
        600,
    );
    assert!(checked > 600 * 1000, "only {checked} cells checked");
    assert_eq!(ties, 0);
    assert!(
        crossing > 0,
        "no self-crossing path among 600 realizations: the case is not exercised"
    );
}
