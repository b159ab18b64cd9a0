//! Polygon regions and the granular lens (docs/model.md §4.9): painting
//! through the scenario, refused polygons, the equal-cost property of the
//! `lens` preset, and the width of its zone against a homogeneous cell.

use crate::common;

use common::{run_cpu, scenario};
use shearzone::Scenario;
use shearzone::exact::lens::Lens;
use shearzone::measure::analysis::analyse;
use shearzone::measure::refraction::Prediction;
use shearzone::scenario::Region;

fn id(sc: &Scenario, name: &str) -> usize {
    sc.resolved().iter().position(|m| m.name == name).unwrap()
}

fn poly(material: &str, v: &[[f64; 2]]) -> String {
    let v: Vec<String> = v
        .iter()
        .map(|p| format!("[{:?}, {:?}]", p[0], p[1]))
        .collect();
    format!(
        "{{ kind = \"polygon\", material = \"{material}\", vertices_cm = [{}] }}",
        v.join(", ")
    )
}

/// The refraction preset's materials with the given regions (TOML array).
fn with_regions(regions: &str) -> shearzone::Result<Scenario> {
    Scenario::preset(
        "refraction",
        &[
            format!("layout.regions=[{regions}]"),
            "cell.mirror=false".into(),
        ],
    )
}

#[test]
fn a_polygon_paints_its_inside_with_the_half_open_edge_rule() {
    // A square [-1, 1] x [1, 3] of glass in corundum.
    let sq = poly("glass", &[[-1.0, 1.0], [1.0, 1.0], [1.0, 3.0], [-1.0, 3.0]]);
    let sc = with_regions(&sq).unwrap();
    let (g, c) = (id(&sc, "glass"), id(&sc, "corundum"));
    for (p, want) in [
        ((0.0, 2.0), g),
        ((0.0, 0.5), c),
        ((1.5, 2.0), c),
        ((-1.0, 2.0), g), // left edge: inside
        ((1.0, 2.0), c),  // right edge: outside
        ((0.0, 1.0), g),  // bottom edge: inside (as a layer's z_min)
        ((0.0, 3.0), c),  // top edge: outside (as a layer's z_max)
    ] {
        assert_eq!(sc.material_at(p.0, p.1), want, "{p:?}");
    }
    // Mirrored, the square's left edge (now at y = +1 after reflection) is
    // still its inside edge in the unmirrored frame: D mirrors exactly.
    let m = sc.derive(|s| s.cell.mirror = true).unwrap();
    for y in [-1.0, -0.5, 0.0, 0.999, 1.0, 1.5] {
        assert_eq!(m.material_at(-y, 2.0), sc.material_at(y, 2.0), "y = {y}");
    }
    // Its four edges are the interfaces, all inside the cell.
    assert_eq!(sc.interface_segments().len(), 4);
}

#[test]
fn regions_paint_in_order_polygons_included() {
    let sq = poly("glass", &[[-1.0, 1.0], [1.0, 1.0], [1.0, 3.0], [-1.0, 3.0]]);
    let layer = "{ kind = \"layer\", material = \"corundum\", z_min_cm = 2.0, z_max_cm = 2.5 }";
    let base = "{ kind = \"layer\", material = \"glass\", z_min_cm = 0.0, z_max_cm = 4.5 }";
    let inner = poly("corundum", &[[-0.5, 1.5], [0.5, 1.5], [0.0, 2.8]]);
    // Polygon, then a layer over it: the layer wins inside the square.
    let a = with_regions(&format!("{sq}, {layer}")).unwrap();
    // Layer, then the polygon over it: the polygon wins.
    let b = with_regions(&format!("{layer}, {sq}")).unwrap();
    // Glass everywhere, then a corundum triangle over it.
    let t = with_regions(&format!("{base}, {inner}")).unwrap();
    let (g, c) = (id(&a, "glass"), id(&a, "corundum"));
    assert_eq!(a.material_at(0.0, 2.2), c);
    assert_eq!(b.material_at(0.0, 2.2), g);
    assert_eq!(a.material_at(1.5, 2.2), c);
    assert_eq!(b.material_at(1.5, 2.2), c);
    assert_eq!(a.material_at(0.0, 1.2), g);
    assert_eq!(t.material_at(0.0, 2.0), c);
    assert_eq!(t.material_at(0.4, 2.6), g);
    assert_eq!(t.material_at(-2.0, 0.1), g);
}

#[test]
fn bad_polygons_are_refused_with_their_field() {
    let cases = [
        (
            poly("glass", &[[0.0, 1.0], [1.0, 1.0]]),
            "vertices_cm",
            "3 to 4096",
        ),
        (
            poly("glass", &[[0.0, 1.0], [1.0, 2.0], [1.0, 1.0], [0.0, 2.0]]),
            "vertices_cm",
            "touch or cross",
        ),
        (
            poly("glass", &[[0.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 1.0]]),
            "vertices_cm",
            "do not repeat the first vertex",
        ),
        (
            poly("glass", &[[9.0, 1.0], [10.0, 1.0], [10.0, 2.0]]),
            "vertices_cm",
            "overlaps the cell",
        ),
        (
            poly("glass", &[[-1.0, -2.0], [1.0, -2.0], [0.0, -0.5]]),
            "vertices_cm",
            "overlaps the cell",
        ),
        (
            poly("sand", &[[0.0, 1.0], [1.0, 1.0], [1.0, 2.0]]),
            "material",
            "a material defined under [materials]",
        ),
        (
            poly("glass", &[[0.0, 1.0], [1.0, f64::INFINITY], [1.0, 2.0]]),
            "vertices_cm[1][1]",
            "finite",
        ),
    ];
    for (region, field, allowed) in cases {
        let e = with_regions(&region).unwrap_err().to_string();
        assert!(
            e.contains(&format!("layout.regions[0].{field}")) && e.contains(allowed),
            "{region}: {e}"
        );
    }
    // Vertices outside the cell are clipped, not refused.
    let big = poly("glass", &[[-9.0, -9.0], [9.0, -9.0], [0.0, 2.0]]);
    let sc = with_regions(&big).unwrap();
    assert_eq!(sc.material_at(0.0, 1.0), id(&sc, "glass"));
    for [(y0, z0), (y1, z1)] in sc.interface_segments() {
        for (y, z) in [(y0, z0), (y1, z1)] {
            assert!(
                y.abs() <= 2.1 + 1e-12 && (0.0..=4.5).contains(&z),
                "({y}, {z})"
            );
        }
    }
}

/// The lens of the preset, rebuilt from its materials and geometry.
fn preset_lens(sc: &Scenario) -> Lens {
    let mu = |name: &str| sc.resolved()[id(sc, name)].friction;
    Lens::new(
        mu("corundum"),
        mu("glass"),
        sc.cell.height_cm,
        sc.cell.split_cm,
        2.0,
    )
    .unwrap()
}

/// ∫ μ dl along the straight segment p→q through the scenario's layout,
/// cut where it crosses a polygon edge, each piece costed with the
/// friction at its midpoint (the lattice's bond rule), per unit pressure.
fn segment_cost(sc: &Scenario, p: [f64; 2], q: [f64; 2]) -> f64 {
    let Region::Polygon { vertices_cm: v, .. } = &sc.layout.regions[0] else {
        unreachable!()
    };
    let d = [q[0] - p[0], q[1] - p[1]];
    let mut cuts = vec![0.0, 1.0];
    for i in 0..v.len() {
        let (a, b) = (v[i], v[(i + 1) % v.len()]);
        let e = [b[0] - a[0], b[1] - a[1]];
        let den = d[0] * e[1] - d[1] * e[0];
        if den == 0.0 {
            continue;
        }
        let w = [a[0] - p[0], a[1] - p[1]];
        let t = (w[0] * e[1] - w[1] * e[0]) / den;
        let s = (w[0] * d[1] - w[1] * d[0]) / den;
        if (0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&s) {
            cuts.push(t);
        }
    }
    cuts.sort_by(f64::total_cmp);
    let len = d[0].hypot(d[1]);
    cuts.windows(2)
        .map(|w| {
            let m = 0.5 * (w[0] + w[1]);
            sc.friction_at(p[0] + m * d[0], p[1] + m * d[1]) * (w[1] - w[0]) * len
        })
        .sum()
}

#[test]
fn every_lens_vertex_on_the_upper_arc_gives_the_same_path_cost() {
    let sc = scenario("lens", &[]);
    let lens = preset_lens(&sc);
    let Region::Polygon { vertices_cm: v, .. } = &sc.layout.regions[0] else {
        panic!("the lens preset is one polygon");
    };
    let (h, s) = (sc.cell.height_cm, [sc.cell.split_cm, 0.0]);
    let k = lens.cost();
    // The upper arc: above the ellipse's centre, where the vertical leg
    // leaves the lens. Both legs costed through the layout itself.
    let centre_z = lens.semi_latus_cm() * lens.eccentricity() / (1.0 - lens.eccentricity().powi(2));
    let mut checked = 0;
    let mut exits = Vec::new();
    for &x in v.iter().filter(|x| x[1] > centre_z) {
        let cost = segment_cost(&sc, s, x) + segment_cost(&sc, x, [x[0], h]);
        assert!((cost - k).abs() < 1e-9, "X = {x:?}: {cost} vs K = {k}");
        checked += 1;
        exits.push(x[0]);
    }
    assert!(checked >= 32, "{checked} vertices on the upper arc");
    // They reach the surface across the whole lens width 2b.
    let (lo, hi) = exits
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &y| (a.min(y), b.max(y)));
    assert!(lo < -1.99 && hi > 1.99, "exits span [{lo}, {hi}]");
    // Straight up is the family's member through the top vertex; straight
    // paths from the split to other surface points in the band cross the
    // ellipse obliquely and cost more (docs/model.md §4.9: nothing is cheaper
    // than K).
    let up = segment_cost(&sc, s, [0.0, h]);
    assert!((up - k).abs() < 1e-9, "straight up {up} vs K {k}");
    for yt in [-1.5, -1.0, 1.2, 1.8] {
        let c = segment_cost(&sc, s, [yt, h]);
        assert!(c > k, "straight to {yt}: {c} vs K {k}");
    }
}

#[test]
fn the_lens_interface_is_its_arc_inside_the_cell_and_the_solver_says_why_not() {
    let sc = scenario("lens", &[]);
    let lens = preset_lens(&sc);
    let segs = sc.interface_segments();
    // Every edge with some part above the bottom (vertex 32, at θ = 90°,
    // sits 1e-16 above it), and nothing below it.
    let Region::Polygon { vertices_cm: v, .. } = &sc.layout.regions[0] else {
        unreachable!()
    };
    let n = v.len();
    let above = (0..n)
        .filter(|&i| v[i][1].max(v[(i + 1) % n][1]) > 1e-12)
        .count();
    assert_eq!(segs.len(), above);
    let ell = lens.semi_latus_cm();
    let mut bottom = Vec::new();
    for [(y0, z0), (y1, z1)] in segs {
        for (y, z) in [(y0, z0), (y1, z1)] {
            assert!(z >= 0.0 && z <= lens.top_cm() + 1e-12 && y.abs() <= 2.0 + 1e-12);
            if z < 1e-12 {
                bottom.push(y);
            }
        }
    }
    // The arc is cut by the bottom near y = ±ℓ (within a chord's sagitta).
    bottom.sort_by(f64::total_cmp);
    assert_eq!(bottom.len(), 2, "{bottom:?}");
    assert!(
        (bottom[0] + ell).abs() < 0.01 && (bottom[1] - ell).abs() < 0.01,
        "{bottom:?}"
    );
    // No noise-free solution for a polygon, and the notice says why.
    assert!(Prediction::of(&sc).solution.is_none());
    let why = Prediction::of(&sc).unavailable.expect("a notice");
    assert!(
        why.contains("1 of them polygon(s)") && why.contains("straight"),
        "{why}"
    );
}

/// Lens against homogeneous at the same Δ, N, lattice and cell: the
/// lens's top width must exceed twice the homogeneous one by five combined
/// batch standard errors.
#[test]
fn the_lens_zone_is_much_wider_than_the_homogeneous_one() {
    let set = [
        "lattice.spacing_cm=0.1",
        "grid.cell_cm=0.1",
        "ensemble.realizations=800",
        "ensemble.batches=8",
        "lattice.redraw_every=100",
        "ensemble.seed=7",
    ];
    let lens = scenario("lens", &set);
    let homo = lens.derive(|s| s.layout.regions.clear()).unwrap();
    assert_eq!(homo.noise.delta, lens.noise.delta);
    let (rl, rh) = (run_cpu(&lens, 2), run_cpu(&homo, 2));
    let (al, ah) = (analyse(&lens, &rl), analyse(&homo, &rh));
    let ratio = al.top_width_cm / ah.top_width_cm;
    let rel = |w: f64, e: f64| e / w;
    let se = ratio
        * rel(al.top_width_cm, al.top_width_stderr_cm)
            .hypot(rel(ah.top_width_cm, ah.top_width_stderr_cm));
    eprintln!(
        "lens/homogeneous top width {ratio:.3} ± {se:.3}: lens {:.4} ± {:.4}, homogeneous {:.4} ± {:.4} cm",
        al.top_width_cm, al.top_width_stderr_cm, ah.top_width_cm, ah.top_width_stderr_cm
    );
    assert!(
        ratio - 5.0 * se > 2.0,
        "width ratio {ratio:.3} ± {se:.3} (lens {:.4} ± {:.4}, homogeneous {:.4} ± {:.4} cm)",
        al.top_width_cm,
        al.top_width_stderr_cm,
        ah.top_width_cm,
        ah.top_width_stderr_cm
    );
    // Both stay centred on the split (5 standard errors), and the lens's
    // exits fill its band: a width near that of a uniform spread over [−b, b]
    // (b/√3 = 1.155 cm), not beyond the cell's half-width / √3.
    for a in [&al, &ah] {
        assert!(a.top_center_cm.abs() < 5.0 * a.top_center_stderr_cm + 0.05);
    }
    assert!(
        al.top_width_cm > 0.8 && al.top_width_cm < 3.0 / 3f64.sqrt(),
        "{}",
        al.top_width_cm
    );
}
