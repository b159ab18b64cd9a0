//! Colour maps of a field over the cell's cross-section: one or more panels
//! in a row with equal aspect and one shared colour bar at the right (ticks
//! and labels outside), the interfaces (white with a dark edge) and overlays
//! such as the noise-free path (dashed) in a legend above the maps, and each
//! material's name inside its region where the field is weakest.

use std::path::Path;

use ndarray::Array2;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters::style::text_anchor::{HPos, VPos};

use super::layout::{self, MapLayout, MapLayoutSpec, Rect, pt};
use super::{
    Axes, Figure, FigureFormat, LegendEntry, Pen, Sample, Underlay, draw_err, draw_legend,
    draw_styled, legend_size, nice_ticks, tick_label,
};
use crate::engine::raster::Grid;
use crate::error::Result;

/// The colour of the noise-free path and other overlays.
const OVERLAY_COLOR: RGBColor = RGBColor(255, 70, 70);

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

/// A material's name and where it is, on the map's grid.
#[derive(Clone, Debug)]
pub struct MaterialLabel {
    /// The name to write.
    pub name: String,
    /// True on the grid cells of this material, shape [nz, ny], row 0 at the
    /// bottom.
    pub mask: Array2<bool>,
}

/// What to draw on one map (a run's `displacement` or `strain` figure).
#[derive(Clone, Debug)]
pub struct MapSpec<'a> {
    /// Title above the map.
    pub title: &'a str,
    /// Label of the colour bar, one entry per line.
    pub colorbar: &'a [&'a str],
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
    /// The materials, labelled inside their regions.
    pub materials: &'a [MaterialLabel],
    /// Clip the colour scale at this quantile of the values (1.0 = maximum),
    /// so that the strain singularity at the split does not hide the zone.
    pub clip_quantile: f64,
}

/// One panel of a [`MapFigure`].
#[derive(Clone, Debug)]
pub struct MapPanel<'a> {
    /// Title above the panel.
    pub title: String,
    /// Panel letter, e.g. "(a)".
    pub letter: Option<String>,
    /// Field values, shape [nz, ny], row 0 at the bottom.
    pub field: &'a Array2<f64>,
    /// The evaluation grid.
    pub grid: &'a Grid,
    /// Cell height H (cm).
    pub height_cm: f64,
    /// Material interfaces as segments.
    pub interfaces: &'a [[(f64, f64); 2]],
    /// Extra polylines.
    pub overlays: &'a [Overlay],
    /// The materials.
    pub materials: &'a [MaterialLabel],
}

impl MapPanel<'_> {
    fn y_range(&self) -> (f64, f64) {
        (
            self.grid.y0,
            self.grid.y0 + self.grid.ny as f64 * self.grid.dy,
        )
    }
}

/// A row of maps sharing one colour scale and one colour bar.
#[derive(Clone, Debug)]
pub struct MapFigure<'a> {
    /// The panels, left to right.
    pub panels: Vec<MapPanel<'a>>,
    /// The colour bar's label, one entry per line.
    pub colorbar: Vec<String>,
    /// The one colour scale of every panel: values at or beyond the ends get
    /// the end colours.
    pub range: (f64, f64),
    /// Where everything goes.
    pub layout: MapLayout,
    legend: Vec<LegendEntry>,
    /// The horizontal axis label: `y (cm)`, or `r (cm)` for an
    /// axisymmetric cell ([`MapFigure::with_x_label`]).
    x_label: String,
}

/// Colour-scale limits shared by `fields`: the minimum and the given
/// quantile of all their finite values together.
pub fn color_range(fields: &[&Array2<f64>], quantile: f64) -> (f64, f64) {
    let mut v: Vec<f64> = fields
        .iter()
        .flat_map(|f| f.iter().copied())
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        return (0.0, 1.0);
    }
    v.sort_by(f64::total_cmp);
    let lo = v[0];
    let idx = ((v.len() - 1) as f64 * quantile.clamp(0.0, 1.0)).round() as usize;
    let hi = v[idx];
    if hi > lo { (lo, hi) } else { (lo, lo + 1.0) }
}

/// The colour of `v` on the scale `range`.
pub fn color_of(v: f64, range: (f64, f64)) -> RGBColor {
    let v = if v.is_finite() { v } else { range.0 };
    ViridisRGB::get_color_normalized(v.clamp(range.0, range.1), range.0, range.1)
}

impl<'a> MapFigure<'a> {
    /// The same figure with another horizontal axis label.
    pub fn with_x_label(mut self, label: &str) -> Self {
        self.x_label = label.to_owned();
        self
    }

    /// Lays out `panels` on a figure `width_cm` wide with the colour scale
    /// `range`.
    pub fn new(
        panels: Vec<MapPanel<'a>>,
        colorbar: Vec<String>,
        range: (f64, f64),
        width_cm: f64,
    ) -> Self {
        let mut legend = Vec::new();
        if panels.iter().any(|p| !p.interfaces.is_empty()) {
            legend.push(LegendEntry {
                sample: Sample::Outlined,
                label: "interface".into(),
            });
        }
        for p in &panels {
            for o in p.overlays.iter().filter(|o| !o.label.is_empty()) {
                if !legend.iter().any(|e| e.label == o.label) {
                    legend.push(LegendEntry {
                        sample: if o.dashed {
                            Sample::Dashed(OVERLAY_COLOR, layout::DATA_LINE_PT)
                        } else {
                            Sample::Line(OVERLAY_COLOR, layout::DATA_LINE_PT)
                        },
                        label: o.label.clone(),
                    });
                }
            }
        }
        let layout = layout::map_layout(&MapLayoutSpec {
            width_cm,
            panels: panels
                .iter()
                .map(|p| (p.y_range(), (0.0, p.height_cm)))
                .collect(),
            titles: panels
                .iter()
                .any(|p| !p.title.is_empty() || p.letter.is_some()),
            legend: !legend.is_empty(),
            colorbar_range: range,
            colorbar_lines: colorbar.len(),
        });
        MapFigure {
            x_label: "y (cm)".into(),
            panels,
            colorbar,
            range,
            layout,
            legend,
        }
    }

    fn axes(&self, i: usize) -> Axes {
        let p = &self.panels[i];
        Axes {
            rect: self.layout.panels[i],
            x: p.y_range(),
            y: (0.0, p.height_cm),
        }
    }
}

impl Figure for MapFigure<'_> {
    fn size_px(&self) -> (u32, u32) {
        self.layout.size
    }

    fn underlays(&self) -> Vec<Underlay> {
        let mut out: Vec<Underlay> = self
            .panels
            .iter()
            .zip(&self.layout.panels)
            .map(|(p, &rect)| {
                let (ny, nz) = (p.grid.ny, p.grid.nz);
                let mut rgb = Vec::with_capacity(ny * nz * 3);
                for j in (0..nz).rev() {
                    for c in 0..ny {
                        let col = color_of(p.field[[j, c]], self.range);
                        rgb.extend([col.0, col.1, col.2]);
                    }
                }
                Underlay {
                    rect,
                    width: ny as u32,
                    height: nz as u32,
                    rgb,
                }
            })
            .collect();
        let steps = 256;
        let mut rgb = Vec::with_capacity(steps * 3);
        for i in (0..steps).rev() {
            let v = self.range.0 + (self.range.1 - self.range.0) * (i as f64 + 0.5) / steps as f64;
            let c = color_of(v, self.range);
            rgb.extend([c.0, c.1, c.2]);
        }
        out.push(Underlay {
            rect: self.layout.colorbar,
            width: 1,
            height: steps as u32,
            rgb,
        });
        out
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, pen: &Pen) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        for (i, p) in self.panels.iter().enumerate() {
            let ax = self.axes(i);
            let r = ax.rect;
            for seg in p.interfaces {
                let pts: Vec<(f64, f64)> = seg.iter().map(|&(y, z)| ax.map_f(y, z)).collect();
                draw_styled(root, pen, &pts, Sample::Outlined)?;
            }
            for o in p.overlays {
                let pts: Vec<(f64, f64)> = o.points.iter().map(|&(y, z)| ax.map_f(y, z)).collect();
                let s = if o.dashed {
                    Sample::Dashed(OVERLAY_COLOR, layout::DATA_LINE_PT)
                } else {
                    Sample::Line(OVERLAY_COLOR, layout::DATA_LINE_PT)
                };
                draw_styled(root, pen, &pts, s)?;
            }
            for (name, at, dark_bg) in place_materials(p, &ax, self.range) {
                let color = if dark_bg { WHITE } else { BLACK };
                root.draw(&Text::new(
                    name,
                    at,
                    pen.text(layout::MATERIAL_PT, color, HPos::Center, VPos::Center),
                ))
                .map_err(draw_err)?;
            }
            ax.draw_frame(root, pen, &self.x_label, "z (cm)")?;
            // The panel letter at the left end of the axis-label area, the
            // title after it.
            let ty = self.layout.title_y as i32;
            let mut left = r.x as i32 - pt(layout::left_area_pt(ax.y)) as i32 + pen.ipx(2.0) as i32;
            if let Some(letter) = &p.letter {
                let style = pen.text(layout::LETTER_PT, BLACK, HPos::Left, VPos::Bottom);
                let w = root.estimate_text_size(letter, &style).map_or(0, |d| d.0);
                root.draw(&Text::new(letter.clone(), (left, ty), style))
                    .map_err(draw_err)?;
                left += (w + pen.ipx(4.0)) as i32;
            }
            if !p.title.is_empty() {
                let style = pen.text(layout::TITLE_PT, BLACK, HPos::Center, VPos::Bottom);
                let w = root.estimate_text_size(&p.title, &style).map_or(0, |d| d.0) as i32;
                // Centred over the plot unless that would run into the letter.
                let x = ((r.x + r.w / 2) as i32).max(left + w / 2);
                root.draw(&Text::new(p.title.clone(), (x, ty), style))
                    .map_err(draw_err)?;
            }
        }
        if !self.legend.is_empty() {
            // One row above the maps, centred over them, no frame: it covers
            // nothing.
            let row: Vec<(u32, &LegendEntry)> = self
                .legend
                .iter()
                .map(|e| (legend_size(pen, std::slice::from_ref(e)).0, e))
                .collect();
            let total: u32 = row.iter().map(|r| r.0).sum();
            let first = self.layout.panels[0];
            let last = self.layout.panels[self.panels.len() - 1];
            let mid = (first.x + last.x + last.w) / 2;
            let mut x = mid.saturating_sub(total / 2) as i32;
            let (_, h) = legend_size(pen, &self.legend[..1]);
            let y = self.layout.legend_y as i32 - h as i32 / 2;
            for (w, e) in row {
                draw_legend(root, pen, (x, y), std::slice::from_ref(e), false)?;
                x += w as i32;
            }
        }
        draw_colorbar(root, pen, self.layout.colorbar, self.range, &self.colorbar)
    }
}

/// The colour bar's frame, ticks and labels outside on the right, and its
/// label (rotated, one line per entry) beyond them.
fn draw_colorbar<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    pen: &Pen,
    r: Rect,
    range: (f64, f64),
    label: &[String],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let line = pen.line(BLACK, layout::AXIS_LINE_PT);
    let (x0, y0, x1, y1) = (
        r.x as i32,
        r.y as i32,
        (r.x + r.w) as i32,
        (r.y + r.h) as i32,
    );
    root.draw(&Rectangle::new([(x0, y0), (x1, y1)], line))
        .map_err(draw_err)?;
    let ax = Axes {
        rect: r,
        x: (0.0, 1.0),
        y: range,
    };
    let tick = pen.px(layout::TICK_LEN_PT).round() as i32;
    let gap = pen.px(layout::LABEL_GAP_PT).round() as i32;
    let (ticks, step) = nice_ticks(range.0, range.1, layout::TARGET_TICKS);
    let style = pen.text(layout::TICK_PT, BLACK, HPos::Left, VPos::Center);
    let mut widest = 0;
    for v in ticks {
        let (_, y) = ax.map(0.0, v);
        root.draw(&PathElement::new(vec![(x1, y), (x1 + tick, y)], line))
            .map_err(draw_err)?;
        let s = tick_label(v, step);
        widest = widest.max(root.estimate_text_size(&s, &style).map_or(0, |d| d.0) as i32);
        root.draw(&Text::new(s, (x1 + tick + gap, y), style.clone()))
            .map_err(draw_err)?;
    }
    let row = pen.px(layout::LABEL_PT * 1.25).round() as i32;
    let style = pen
        .text(layout::LABEL_PT, BLACK, HPos::Center, VPos::Top)
        .transform(FontTransform::Rotate270);
    for (k, text) in label.iter().enumerate() {
        // Read bottom to top, a "top" anchor is the line's left-hand side:
        // lines stack outward from the tick labels.
        let x = x1 + tick + 3 * gap + widest + row * k as i32;
        root.draw(&Text::new(text.clone(), (x, (y0 + y1) / 2), style.clone()))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Where each material's name goes: the box of the text (with a margin of
/// one grid cell) that lies wholly inside the material and over the weakest
/// field, nearer the region's middle on ties. Returns (name, backend pixel
/// of the centre, whether the field beneath is dark).
fn place_materials(
    p: &MapPanel<'_>,
    ax: &Axes,
    range: (f64, f64),
) -> Vec<(String, (i32, i32), bool)> {
    let g = p.grid;
    let (ny, nz) = (g.ny, g.nz);
    let cell_px = (f64::from(ax.rect.w) / ny as f64).max(1e-9);
    // Cells the overlays pass through are not free.
    let mut blocked = Array2::<bool>::from_elem((nz, ny), false);
    for o in p.overlays {
        let pts: Vec<(f64, f64)> = o
            .points
            .iter()
            .map(|&(y, z)| ((y - g.y0) / g.dy, z / g.dz))
            .collect();
        for (c, j) in layout::densify(&pts, 0.5) {
            let (c, j) = (c.floor() as isize, j.floor() as isize);
            for dj in -1..=1 {
                for dc in -1..=1 {
                    let (cc, jj) = (c + dc, j + dj);
                    if (0..ny as isize).contains(&cc) && (0..nz as isize).contains(&jj) {
                        blocked[[jj as usize, cc as usize]] = true;
                    }
                }
            }
        }
    }
    let norm = |v: f64| {
        let v = if v.is_finite() { v } else { range.0 };
        ((v - range.0) / (range.1 - range.0)).clamp(0.0, 1.0)
    };
    let mut out = Vec::new();
    for m in p.materials {
        if m.mask.dim() != (nz, ny) {
            continue;
        }
        let tw = pt(layout::text_width_pt(&m.name, layout::MATERIAL_PT)) / cell_px;
        let th = pt(layout::MATERIAL_PT * 1.2) / cell_px;
        let (bw, bh) = (tw.ceil() as usize + 2, th.ceil() as usize + 2);
        if bw > ny || bh > nz {
            continue;
        }
        // Summed-area tables of "usable" cells and of the field.
        let mut ok = vec![0u32; (ny + 1) * (nz + 1)];
        let mut sum = vec![0f64; (ny + 1) * (nz + 1)];
        let (mut cy, mut cz, mut n) = (0.0, 0.0, 0.0);
        for j in 0..nz {
            for c in 0..ny {
                let usable = m.mask[[j, c]] && !blocked[[j, c]];
                if m.mask[[j, c]] {
                    cy += c as f64;
                    cz += j as f64;
                    n += 1.0;
                }
                let i = (j + 1) * (ny + 1) + c + 1;
                ok[i] = ok[i - 1] + ok[i - ny - 1] - ok[i - ny - 2] + u32::from(usable);
                sum[i] = sum[i - 1] + sum[i - ny - 1] - sum[i - ny - 2] + norm(p.field[[j, c]]);
            }
        }
        if n == 0.0 {
            continue;
        }
        let (cy, cz) = (cy / n, cz / n);
        let rect_sum = |t: &[f64], j0: usize, c0: usize| {
            let at = |j: usize, c: usize| t[j * (ny + 1) + c];
            at(j0 + bh, c0 + bw) - at(j0, c0 + bw) - at(j0 + bh, c0) + at(j0, c0)
        };
        let mut best: Option<(f64, usize, usize)> = None;
        for j0 in 0..=(nz - bh) {
            for c0 in 0..=(ny - bw) {
                let at = |j: usize, c: usize| ok[j * (ny + 1) + c];
                let good = at(j0 + bh, c0 + bw) + at(j0, c0) - at(j0, c0 + bw) - at(j0 + bh, c0);
                if good as usize != bw * bh {
                    continue;
                }
                let mean = rect_sum(&sum, j0, c0) / (bw * bh) as f64;
                let (my, mz) = (c0 as f64 + bw as f64 / 2.0, j0 as f64 + bh as f64 / 2.0);
                let dist = ((my - cy).powi(2) + (mz - cz).powi(2)).sqrt() / (ny.max(nz) as f64);
                let score = mean + 0.05 * dist;
                if best.is_none_or(|b| score < b.0) {
                    best = Some((score, j0, c0));
                }
            }
        }
        if let Some((_, j0, c0)) = best {
            let y = g.y0 + (c0 as f64 + bw as f64 / 2.0) * g.dy;
            let z = (j0 as f64 + bh as f64 / 2.0) * g.dz;
            let mean = rect_sum(&sum, j0, c0) / (bw * bh) as f64;
            let bg = color_of(range.0 + mean * (range.1 - range.0), range);
            let luma = 0.299 * f64::from(bg.0) + 0.587 * f64::from(bg.1) + 0.114 * f64::from(bg.2);
            out.push((m.name.clone(), ax.map(y, z), luma < 140.0));
        }
    }
    out
}

/// Renders one map with its colour bar to `path`, one column wide.
pub fn draw_map(path: &Path, format: FigureFormat, spec: &MapSpec<'_>) -> Result<()> {
    draw_map_labelled(path, format, spec, "y (cm)")
}

/// [`draw_map`] with the horizontal axis labelled `x_label` (e.g. `r (cm)`).
pub fn draw_map_labelled(
    path: &Path,
    format: FigureFormat,
    spec: &MapSpec<'_>,
    x_label: &str,
) -> Result<()> {
    let range = color_range(&[spec.field], spec.clip_quantile);
    let fig = MapFigure::new(
        vec![MapPanel {
            title: spec.title.to_string(),
            letter: None,
            field: spec.field,
            grid: spec.grid,
            height_cm: spec.height_cm,
            interfaces: spec.interfaces,
            overlays: spec.overlays,
            materials: spec.materials,
        }],
        spec.colorbar.iter().map(|s| s.to_string()).collect(),
        range,
        layout::COLUMN_CM,
    )
    .with_x_label(x_label);
    super::save(&fig, path, format)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shared_range_spans_both_fields() {
        let a = Array2::from_shape_fn((4, 5), |(j, c)| (j * 5 + c) as f64);
        let b = Array2::from_shape_fn((4, 5), |(j, c)| 100.0 + (j * 5 + c) as f64);
        let (lo, hi) = color_range(&[&a, &b], 1.0);
        assert_eq!((lo, hi), (0.0, 119.0));
        // The same value gets the same colour in either panel, and each
        // panel alone would have had another scale.
        assert_ne!(color_range(&[&a], 1.0), (lo, hi));
        assert_eq!(color_of(19.0, (lo, hi)), color_of(19.0, (lo, hi)));
        assert_ne!(
            color_of(19.0, (lo, hi)),
            color_of(19.0, color_range(&[&a], 1.0))
        );
        // The quantile clip is over the union: the 50th percentile of 0..119.
        let (_, mid) = color_range(&[&a, &b], 0.5);
        assert!(
            (mid - 19.0).abs() < 1e-9 || (mid - 100.0).abs() < 1e-9,
            "{mid}"
        );
    }

    #[test]
    fn two_panels_share_one_scale_and_one_colour_bar() {
        let g = Grid {
            ny: 5,
            nz: 4,
            dy: 1.0,
            dz: 1.0,
            y0: -2.5,
        };
        let a = Array2::from_shape_fn((4, 5), |(j, c)| (j * 5 + c) as f64);
        let b = a.mapv(|v| v * 3.0);
        let panel = |f| MapPanel {
            title: String::new(),
            letter: Some("(a)".into()),
            field: f,
            grid: &g,
            height_cm: 4.0,
            interfaces: &[],
            overlays: &[],
            materials: &[],
        };
        let range = color_range(&[&a, &b], 1.0);
        let fig = MapFigure::new(vec![panel(&a), panel(&b)], vec!["γ".into()], range, 17.0);
        let u = fig.underlays();
        // Two maps and one colour bar.
        assert_eq!(u.len(), 3);
        assert_eq!(u[2].rect, fig.layout.colorbar);
        // a[j=3, c=4] = 19 and b[j=1, c=1] = 18: neighbouring values, the
        // same scale, so nearly the same colour; a's maximum is not b's.
        let px = |u: &Underlay, row: usize, c: usize| {
            let i = (row * 5 + c) * 3;
            (u.rgb[i], u.rgb[i + 1], u.rgb[i + 2])
        };
        let want = color_of(19.0, range);
        assert_eq!(px(&u[0], 0, 4), (want.0, want.1, want.2));
        let top_b = color_of(57.0, range);
        assert_eq!(px(&u[1], 0, 4), (top_b.0, top_b.1, top_b.2));
        assert_ne!(px(&u[0], 0, 4), px(&u[1], 0, 4));
        // A value present in both panels has one colour.
        assert_eq!(px(&u[0], 3, 3), px(&u[1], 3, 1));
    }
}
