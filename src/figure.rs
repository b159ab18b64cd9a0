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

/// Renders a colour map to `path` (PNG).
pub fn draw_map(path: &Path, spec: &MapSpec<'_>) -> Result<()> {
    register_font();
    let g = spec.grid;
    let (y0, y1) = (g.y0, g.y0 + g.ny as f64 * g.dy);
    let h = spec.height_cm;
    let (vmin, vmax) = color_range(spec.field, spec.clip_quantile);
    // Plot area with square cells: 600 px across the cell width.
    let plot_w = 600u32;
    let plot_h = ((f64::from(plot_w) * h / (y1 - y0)).round() as u32).clamp(150, 1500);
    let (width, height) = (plot_w + 100 + 150, plot_h + 60 + 70);
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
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
    root.present().map_err(draw_err)?;
    Ok(())
}
