//! Figures as files: the physical size and equal aspect measured on a
//! rendered PNG, SVG and PDF that parse, text sizes in the SVG, and a run
//! that writes its maps as PDF.

use ndarray::Array2;
use shearzone::engine::raster::Grid;
use shearzone::figure::layout::{PX_PER_CM, PX_PER_PT};
use shearzone::figure::{FigureFormat, MapSpec, MaterialLabel, Overlay, draw_map, format};

/// A 3 cm × 2 cm cell with a tilted interface, two materials and a dashed
/// path: everything a map can show.
fn draw(path: &std::path::Path, fmt: FigureFormat) {
    let g = Grid {
        ny: 60,
        nz: 40,
        dy: 0.05,
        dz: 0.05,
        y0: -1.5,
    };
    let field = Array2::from_shape_fn((40, 60), |(j, c)| {
        (-((c as f64 - 30.0 - 0.3 * j as f64) / 4.0).powi(2)).exp()
    });
    let mask = Array2::from_shape_fn((40, 60), |(j, c)| c as f64 > 20.0 + 0.5 * j as f64);
    let materials = [
        MaterialLabel {
            name: "glass".into(),
            mask: mask.mapv(|b| !b),
        },
        MaterialLabel {
            name: "corundum".into(),
            mask,
        },
    ];
    let overlays = [Overlay {
        points: vec![(0.0, 0.0), (0.3, 1.0), (0.5, 2.0)],
        dashed: true,
        label: "noise-free path".into(),
    }];
    draw_map(
        path,
        fmt,
        &MapSpec {
            title: "test (N = 1)",
            colorbar: &["γ = ½|∇D| (1/cm),", "clipped at the 99th percentile"],
            field: &field,
            grid: &g,
            height_cm: 2.0,
            interfaces: &[[(-0.5, 2.0), (0.5, 0.0)]],
            overlays: &overlays,
            materials: &materials,
            clip_quantile: 0.99,
        },
    )
    .unwrap();
}

fn decode(path: &std::path::Path) -> (u32, u32, Vec<u8>, png::PixelDimensions) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut r = dec.read_info().unwrap();
    let dims = r.info().pixel_dims.expect("pHYs chunk");
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    (info.width, info.height, buf, dims)
}

#[test]
fn the_png_is_one_column_wide_at_300_dpi_with_equal_aspect() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("map.png");
    draw(&p, FigureFormat::Png);
    let (w, h, px, dims) = decode(&p);
    assert_eq!((dims.xppu, dims.yppu), (11811, 11811));
    assert_eq!(dims.unit, png::Unit::Meter);
    assert!((f64::from(w) / PX_PER_CM - 8.5).abs() < 0.02, "{w} px");
    let black = |x: u32, y: u32| {
        let i = ((y * w + x) * 3) as usize;
        px[i] < 40 && px[i + 1] < 40 && px[i + 2] < 40
    };
    // The frame's longest horizontal edge (a tick may prolong it).
    let (mut best, mut x0, mut x1) = (0, 0, 0);
    for y in 0..h {
        let mut run = 0;
        for x in 0..w {
            run = if black(x, y) { run + 1 } else { 0 };
            if run > best {
                (best, x0, x1) = (run, x + 1 - run, x);
            }
        }
    }
    // The vertical edges: the longest black run down a column near each
    // end (the leftmost column of each edge line).
    let edge = |cols: std::ops::Range<u32>| {
        let (mut len, mut at, mut from) = (0, 0, 0);
        for col in cols {
            let mut run = 0;
            for y in 0..h {
                run = if black(col, y) { run + 1 } else { 0 };
                if run > len {
                    (len, at, from) = (run, col, y + 1 - run);
                }
            }
        }
        (len, at, from)
    };
    let (len_l, xl, top) = edge(x0..x0 + 40);
    let (len_r, xr, _) = edge(x1 - 40..x1 + 1);
    assert_eq!(len_l, len_r);
    // The line width, across the left edge half way down.
    let mid = top + len_l / 2;
    let thick = (xl..xl + 20).take_while(|&x| black(x, mid)).count() as u32;
    // The horizontal edges: the black rows just inside the left edge (the
    // x ticks prolong the vertical edges downward, so their runs are not
    // the frame's height).
    let col = xl + thick + 2;
    let rows: Vec<u32> = (0..h).filter(|&y| black(col, y)).collect();
    let (y_top, y_bottom) = (rows[0], *rows.iter().find(|&&y| y > rows[0] + 50).unwrap());
    let (fw, fh) = (f64::from(xr - xl), f64::from(y_bottom - y_top));
    assert!(fw > 500.0 && fh > 300.0, "frame {fw} × {fh} px");
    // 3 cm across, 2 cm up: the same pixels per cm to within a pixel over
    // the frame (the frame line's own width is inside both spans).
    let (sy, sz) = (fw / 3.0, fh / 2.0);
    assert!(
        (sy - sz).abs() * 3.0 <= 1.5,
        "{sy:.2} px/cm across vs {sz:.2} up"
    );
}

#[test]
fn svg_and_pdf_parse_have_the_physical_size_and_8_pt_text() {
    let tmp = tempfile::tempdir().unwrap();
    let svg_path = tmp.path().join("map.svg");
    draw(&svg_path, FigureFormat::Svg);
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    let tree = format::parse_svg(&svg).unwrap();
    // usvg sizes in CSS px (96 per inch).
    let width_cm = f64::from(tree.size().width()) / 96.0 * 2.54;
    assert!((width_cm - 8.5).abs() < 0.02, "{width_cm} cm");
    fn texts(g: &usvg::Group) -> usize {
        g.children()
            .iter()
            .map(|n| match n {
                usvg::Node::Text(_) => 1,
                usvg::Node::Group(g) => texts(g),
                _ => 0,
            })
            .sum()
    }
    assert!(
        texts(tree.root()) > 10,
        "text resolved with the compiled-in font"
    );
    // The map is one embedded image, not a rectangle per cell.
    assert_eq!(svg.matches("<image").count(), 2);
    assert!(svg.matches("<rect").count() < 40);
    // Every text is at least 8 pt at the printed width.
    let sizes: Vec<f64> = svg
        .split("font-size=\"")
        .skip(1)
        .map(|s| s.split('"').next().unwrap().parse().unwrap())
        .collect();
    assert!(sizes.len() > 10);
    for s in sizes {
        assert!(s / PX_PER_PT >= 8.0 - 1e-9, "{} pt", s / PX_PER_PT);
    }
    for needle in [
        "interface",
        "noise-free path",
        "glass",
        "corundum",
        "99th percentile",
    ] {
        assert!(svg.contains(needle), "no {needle:?}");
    }

    let pdf_path = tmp.path().join("map.pdf");
    draw(&pdf_path, FigureFormat::Pdf);
    let pdf = std::fs::read(&pdf_path).unwrap();
    assert!(pdf.starts_with(b"%PDF-"));
    assert!(pdf.trim_ascii_end().ends_with(b"%%EOF"));
    let text = String::from_utf8_lossy(&pdf);
    assert!(text.contains("/FontFile2"), "font embedded");
    let mb = text.split("/MediaBox [").nth(1).unwrap();
    let nums: Vec<f64> = mb
        .split(']')
        .next()
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!((nums[2] / 72.0 * 2.54 - 8.5).abs() < 0.02, "{nums:?}");
}

#[test]
fn a_run_writes_its_maps_in_the_format_asked_for() {
    use shearzone::study::{BackendChoice, EngineSpec, RunOptions, run};
    let sc = shearzone::Scenario::preset("deflection", &[])
        .unwrap()
        .derive(|s| s.ensemble.realizations = 40)
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let opts = RunOptions {
        engine: EngineSpec {
            choice: BackendChoice::Cpu,
            threads: 1,
            ..EngineSpec::default()
        },
        figure_format: FigureFormat::Pdf,
        ..RunOptions::default()
    };
    run(&sc, &out, &opts, &shearzone::observer::Silent).unwrap();
    for f in ["strain.pdf", "displacement.pdf"] {
        let b = std::fs::read(out.join(f)).unwrap();
        assert!(b.starts_with(b"%PDF-"), "{f}");
    }
    assert!(!out.join("strain.png").exists());
}

#[test]
fn a_merge_draws_in_the_format_of_its_parts() {
    use shearzone::study::{BackendChoice, EngineSpec, RunOptions, run};
    let sc = shearzone::Scenario::preset("deflection", &["lattice.redraw_every=20".into()])
        .unwrap()
        .derive(|s| s.ensemble.realizations = 40)
        .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let mut dirs = Vec::new();
    for (i, part) in [0..20, 20..40].into_iter().enumerate() {
        let out = tmp.path().join(format!("p{i}"));
        let opts = RunOptions {
            engine: EngineSpec {
                choice: BackendChoice::Cpu,
                threads: 1,
                ..EngineSpec::default()
            },
            figure_format: FigureFormat::Svg,
            part: Some(part),
            ..RunOptions::default()
        };
        run(&sc, &out, &opts, &shearzone::observer::Silent).unwrap();
        dirs.push(out);
    }
    let merged = tmp.path().join("all");
    shearzone::study::merge::merge(&dirs, &merged, false, &shearzone::observer::Silent).unwrap();
    assert!(merged.join("strain.svg").is_file());
    assert!(!merged.join("strain.png").exists());
}
