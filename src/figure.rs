//! Figures: colour maps of a field over the cell's cross-section, with a colour
//! bar, axes in cm, the material interfaces and optional overlaid paths, as
//! PNG. The font (DejaVu Sans, see `assets/`) is compiled in, so figures look
//! the same on every machine and need no system fonts.

use std::path::Path;
use std::sync::Once;

use ndarray::Array2;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;

use crate::error::{Error, Result};
use crate::raster::Grid;

const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse; a failure here would only
        // lose text, and the call below reports it as an error when drawing.
        let _ = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        );
    });
}

/// A polyline to draw over a map.
#[derive(Clone, Debug)]
pub struct Overlay {
    /// Points (y, z) in cm.
    pub points: Vec<(f64, f64)>,
    /// Dashed (true) or solid.
    pub dashed: bool,
    /// Legend text.
    pub label: String,
}

/// What to draw on one map.
#[derive(Clone, Debug)]
pub struct MapSpec<'a> {
    /// Title above the map.
    pub title: &'a str,
    /// Label of the colour bar.
    pub colorbar: &'a str,
    /// Field values, shape [nz, ny], row 0 at the bottom.
    pub field: &'a Array2<f64>,
    /// The evaluation grid the field lives on.
    pub grid: &'a Grid,
    /// Cell height H (cm).
    pub height_cm: f64,
    /// Material interfaces as segments.
    pub interfaces: &'a [[(f64, f64); 2]],
    /// Extra polylines (e.g. the noise-free path).
    pub overlays: &'a [Overlay],
    /// Clip the colour scale at this quantile of the values (1.0 = maximum),
    /// so that the strain singularity at the split does not hide the zone.
    pub clip_quantile: f64,
}

/// Colour-scale limits: the minimum and the given quantile of the values.
fn color_range(field: &Array2<f64>, quantile: f64) -> (f64, f64) {
    let mut v: Vec<f64> = field.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_by(f64::total_cmp);
    let lo = v[0];
    let idx = ((v.len() - 1) as f64 * quantile.clamp(0.0, 1.0)).round() as usize;
    let hi = v[idx];
    if hi > lo { (lo, hi) } else { (lo, lo + 1.0) }
}

fn draw_err(e: impl std::fmt::Display) -> Error {
    Error::Runtime(format!("drawing figure: {e}"))
}

/// Size (px) of one map with its colour bar.
pub fn map_size(spec: &MapSpec<'_>) -> (u32, u32) {
    let g = spec.grid;
    let plot_w = 600u32;
    let plot_h = ((f64::from(plot_w) * spec.height_cm / (g.ny as f64 * g.dy)).round() as u32)
        .clamp(150, 1500);
    (plot_w + 100 + 150, plot_h + 60 + 70)
}

/// Renders a colour map to `path` (PNG).
pub fn draw_map(path: &Path, spec: &MapSpec<'_>) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, map_size(spec)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    draw_map_on(&root, spec)?;
    root.present().map_err(draw_err)
}

/// Draws a colour map with its colour bar into `root`, which should have
/// the size [`map_size`] gives.
pub fn draw_map_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    spec: &MapSpec<'_>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    register_font();
    let g = spec.grid;
    let (y0, y1) = (g.y0, g.y0 + g.ny as f64 * g.dy);
    let h = spec.height_cm;
    let (vmin, vmax) = color_range(spec.field, spec.clip_quantile);
    let plot_w = 600u32;
    let (main, bar) = root.split_horizontally(plot_w + 100 + 20);
    let mut chart = ChartBuilder::on(&main)
        .caption(spec.title, (FONT, 22))
        .margin_top(10)
        .margin_left(15)
        .margin_right(20)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(y0..y1, 0.0..h)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("y (cm)")
        .y_desc("z (cm)")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .draw()
        .map_err(draw_err)?;
    let field = spec.field;
    chart
        .draw_series((0..g.nz).flat_map(|j| {
            (0..g.ny).map(move |c| {
                let (ya, za) = (g.y0 + c as f64 * g.dy, j as f64 * g.dz);
                let color =
                    ViridisRGB::get_color_normalized(field[[j, c]].clamp(vmin, vmax), vmin, vmax);
                Rectangle::new([(ya, za), (ya + g.dy, za + g.dz)], color.filled())
            })
        }))
        .map_err(draw_err)?;
    for seg in spec.interfaces {
        chart
            .draw_series(LineSeries::new(seg.to_vec(), WHITE.stroke_width(2)))
            .map_err(draw_err)?;
    }
    let mut labelled = false;
    for o in spec.overlays {
        let style = RGBColor(255, 80, 80).stroke_width(2);
        let series = if o.dashed {
            chart.draw_series(DashedLineSeries::new(o.points.clone(), 8, 6, style))
        } else {
            chart.draw_series(LineSeries::new(o.points.clone(), style))
        }
        .map_err(draw_err)?;
        if !o.label.is_empty() {
            series
                .label(o.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            labelled = true;
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(draw_err)?;
    }
    // Colour bar.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(42)
        .margin_bottom(50)
        .margin_left(0)
        .margin_right(25)
        .y_label_area_size(85)
        .build_cartesian_2d(0.0..1.0, vmin..vmax)
        .map_err(draw_err)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(spec.colorbar)
        .y_labels(8)
        // The trailing spaces keep the last digit clear of the bar.
        .y_label_formatter(&|v| format!("{v:.2}  "))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    let steps = 200;
    cb.draw_series((0..steps).map(|i| {
        let a = vmin + (vmax - vmin) * i as f64 / steps as f64;
        let b = vmin + (vmax - vmin) * (i + 1) as f64 / steps as f64;
        let color = ViridisRGB::get_color_normalized(0.5 * (a + b), vmin, vmax);
        Rectangle::new([(0.0, a), (1.0, b)], color.filled())
    }))
    .map_err(draw_err)?;
    Ok(())
}

/// One measured Snell ratio for [`draw_snell`].
#[derive(Clone, Copy, Debug)]
pub struct SnellPoint {
    /// Parameter value (e.g. φ in degrees).
    pub x: f64,
    /// sin α / sin β.
    pub ratio: f64,
    /// Its standard error.
    pub stderr: f64,
    /// With gravity (filled) or without (open).
    pub gravity: bool,
}

/// sin α / sin β against the swept parameter, with error bars, both
/// pressure laws, and the friction ratio of each point, `reference` as
/// (x, μ ratio), dashed (Fig. 4(b)): one horizontal line when every point
/// has the same ratio, else a line through the points' own ratios.
pub fn draw_snell(
    path: &Path,
    param: &str,
    pts: &[SnellPoint],
    reference: &[(f64, f64)],
) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (760, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let xs = pts.iter().map(|p| p.x);
    let (mut x0, mut x1) = xs
        .clone()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !x0.is_finite() {
        (x0, x1) = (0.0, 90.0);
    }
    // At least 2° around an inclination; relative to the values otherwise
    // (a friction sweep spans tenths).
    let floor = if param.ends_with("phi_deg") {
        2.0
    } else {
        (0.05 * x0.abs().max(x1.abs())).max(1e-3)
    };
    let pad = ((x1 - x0) * 0.08).max(floor);
    let mut ys: Vec<f64> = pts
        .iter()
        .flat_map(|p| [p.ratio - p.stderr, p.ratio + p.stderr])
        .collect();
    ys.extend(reference.iter().map(|r| r.1));
    let (mut y0, mut y1) = ys
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
            (a.min(y), b.max(y))
        });
    if !y0.is_finite() {
        (y0, y1) = (0.5, 2.5);
    }
    let ypad = ((y1 - y0) * 0.15).max(0.05);
    let label = if param.ends_with("phi_deg") {
        "interface inclination φ (deg)".to_string()
    } else {
        param.to_string()
    };
    let mut chart = ChartBuilder::on(&root)
        .caption("Snell ratio sin α / sin β", (FONT, 22))
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(x0 - pad..x1 + pad, y0 - ypad..y1 + ypad)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(label)
        .y_desc("sin α / sin β")
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 17))
        .draw()
        .map_err(draw_err)?;
    let mut line: Vec<(f64, f64)> = reference.to_vec();
    line.sort_by(|a, b| a.0.total_cmp(&b.0));
    line.dedup_by(|a, b| a.0 == b.0);
    let constant = line.windows(2).all(|w| w[0].1 == w[1].1);
    let (line, label) = match (line.first(), constant) {
        (None, _) => (Vec::new(), String::new()),
        (Some(&(_, r)), true) => (
            vec![(x0 - pad, r), (x1 + pad, r)],
            format!("μ ratio {r:.3}"),
        ),
        (Some(_), false) => (line, "μ ratio of each point".to_string()),
    };
    if !line.is_empty() {
        chart
            .draw_series(DashedLineSeries::new(line, 10, 6, BLACK.stroke_width(1)))
            .map_err(draw_err)?
            .label(label)
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    }
    for (gravity, color, name) in [
        (true, RGBColor(200, 40, 40), "with gravity"),
        (false, RGBColor(30, 80, 200), "without gravity"),
    ] {
        let sel: Vec<&SnellPoint> = pts.iter().filter(|p| p.gravity == gravity).collect();
        if sel.is_empty() {
            continue;
        }
        chart
            .draw_series(sel.iter().map(|p| {
                ErrorBar::new_vertical(
                    p.x,
                    p.ratio - p.stderr,
                    p.ratio,
                    p.ratio + p.stderr,
                    color.stroke_width(2),
                    8,
                )
            }))
            .map_err(draw_err)?;
        let filled = gravity;
        chart
            .draw_series(sel.iter().map(|p| {
                let style = if filled {
                    color.filled()
                } else {
                    color.stroke_width(2)
                };
                Circle::new((p.x, p.ratio), 5, style)
            }))
            .map_err(draw_err)?
            .label(name)
            .legend(move |(x, y)| {
                Circle::new(
                    (x + 10, y),
                    5,
                    if filled {
                        color.filled()
                    } else {
                        color.stroke_width(2)
                    },
                )
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)?;
    root.present().map_err(draw_err)?;
    Ok(())
}

/// One curve of [`draw_profiles`].
#[derive(Clone, Debug)]
pub struct Profile {
    /// Legend text.
    pub label: String,
    /// (y, displacement) points.
    pub displacement: Vec<(f64, f64)>,
    /// (y, strain) points.
    pub strain: Vec<(f64, f64)>,
    /// A vertical marker (e.g. the measured centre), cm.
    pub marker_cm: Option<f64>,
}

/// Top-surface displacement and strain profiles, two panels.
pub fn draw_profiles(path: &Path, title: &str, profiles: &[Profile]) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root.titled(title, (FONT, 22)).map_err(draw_err)?;
    let (top, bottom) = root.split_vertically(330);
    let colors = [
        RGBColor(200, 40, 40),
        RGBColor(30, 80, 200),
        RGBColor(20, 150, 60),
    ];
    let (mut ylo, mut yhi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut smax = 0f64;
    for p in profiles {
        for &(y, s) in &p.strain {
            ylo = ylo.min(y);
            yhi = yhi.max(y);
            smax = smax.max(s);
        }
    }
    if !ylo.is_finite() {
        (ylo, yhi) = (-1.0, 1.0);
    }
    let smax = if smax > 0.0 { smax * 1.1 } else { 1.0 };
    for (area, which, ymax, desc) in [
        (&top, 0, 1.05, "D at the top"),
        (&bottom, 1, smax, "strain at the top (1/cm)"),
    ] {
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(ylo..yhi, 0.0..ymax)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("y (cm)")
            .y_desc(desc)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()
            .map_err(draw_err)?;
        for (i, p) in profiles.iter().enumerate() {
            let color = colors[i % colors.len()];
            let data = if which == 0 {
                &p.displacement
            } else {
                &p.strain
            };
            chart
                .draw_series(LineSeries::new(data.clone(), color.stroke_width(2)))
                .map_err(draw_err)?
                .label(p.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            if let Some(m) = p.marker_cm {
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(m, 0.0), (m, ymax)],
                        6,
                        4,
                        color.stroke_width(1),
                    ))
                    .map_err(draw_err)?;
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 14))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}
