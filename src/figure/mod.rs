//! Figures for a paper: colour maps of a field over the cell's cross-section
//! ([`map`]), the Snell-ratio plot and the top-surface profiles ([`plots`]),
//! as PNG, SVG or PDF ([`mod@format`]).
//!
//! Every figure is laid out in physical units ([`layout`]): a width of one
//! journal column (8.5 cm) or two, text in points (tick labels 8 pt, axis
//! labels 9 pt, so they stay legible when the figure is printed at that
//! width), drawn on a 300 dpi pixel grid. Maps have equal aspect — 1 cm of y
//! is as many pixels as 1 cm of z — so angles on the figure are the angles
//! in the cell. Axes are drawn here (ticks outside, a frame), plotters
//! provides the backends and the text. The font (DejaVu Sans, see
//! `assets/`) is compiled in, so figures look the same on every machine and
//! need no system fonts, in the PNG and in the PDF alike.

pub mod format;
pub mod layout;
pub mod map;
pub mod plots;

use std::sync::{Once, OnceLock};

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::error::{Error, Result};

pub use format::{FigureFormat, save};
pub use layout::Rect;
pub use map::{MapFigure, MapPanel, MapSpec, MaterialLabel, Overlay, draw_map, draw_map_labelled};
pub use plots::{CouettePoint, Profile, SnellPoint, draw_couette, draw_profiles, draw_snell};

/// The family name the compiled-in font is registered under.
pub(crate) const FONT: &str = "sans-serif";

/// The compiled-in font (DejaVu Sans).
pub(crate) const FONT_DATA: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in and known to parse; a failure here would only
        // lose text, and the call below reports it as an error when drawing.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, FONT_DATA);
    });
}

/// (ascent − descent) / em of the compiled-in font. plotters' bitmap text
/// (ab_glyph) scales a font so that ascent − descent is the requested size,
/// its SVG text writes `font-size` = size / 1.24; [`Pen`] undoes both so that
/// a size in points is the em size in every format.
pub fn font_height_per_em() -> f64 {
    static H: OnceLock<f64> = OnceLock::new();
    *H.get_or_init(|| {
        ttf_parser::Face::parse(FONT_DATA, 0).map_or(1.164, |f| {
            f64::from(f.ascender() - f.descender()) / f64::from(f.units_per_em())
        })
    })
}

/// Turns sizes in points into plotters' sizes for one backend.
#[derive(Clone, Copy, Debug)]
pub struct Pen {
    /// Backend pixels per point ([`layout::PX_PER_PT`]).
    pub px_per_pt: f64,
    /// plotters' font size per em pixel for this backend.
    pub font_per_em: f64,
}

impl Pen {
    /// The pen of the bitmap backend.
    pub fn bitmap() -> Self {
        Pen {
            px_per_pt: layout::PX_PER_PT,
            font_per_em: font_height_per_em(),
        }
    }

    /// The pen of the SVG backend (and of the PDF made from it).
    pub fn svg() -> Self {
        Pen {
            px_per_pt: layout::PX_PER_PT,
            font_per_em: 1.24,
        }
    }

    /// Pixels of `pt` points.
    pub fn px(&self, pt: f64) -> f64 {
        pt * self.px_per_pt
    }

    /// Whole pixels of `pt` points (at least 1).
    pub fn ipx(&self, pt: f64) -> u32 {
        self.px(pt).round().max(1.0) as u32
    }

    /// A text style of `pt` points (em size), anchored by `h`, `v`.
    pub fn text(&self, pt: f64, color: RGBColor, h: HPos, v: VPos) -> TextStyle<'static> {
        TextStyle {
            font: (FONT, self.px(pt) * self.font_per_em).into_font(),
            color: color.to_backend_color(),
            pos: Pos::new(h, v),
        }
    }

    /// A line style of `pt` points width.
    pub fn line(&self, color: RGBColor, pt: f64) -> ShapeStyle {
        color.stroke_width(self.ipx(pt))
    }
}

/// A raster image drawn beneath everything else (a colour map, a colour
/// bar's gradient), stretched over `rect` without smoothing.
#[derive(Clone, Debug)]
pub struct Underlay {
    /// Where it goes (backend pixels).
    pub rect: Rect,
    /// Its width in image pixels.
    pub width: u32,
    /// Its height in image pixels.
    pub height: u32,
    /// RGB bytes, row 0 at the top.
    pub rgb: Vec<u8>,
}

/// A figure: a size, raster underlays, and vector content drawn over them.
pub trait Figure {
    /// Size in pixels at [`layout::DPI`].
    fn size_px(&self) -> (u32, u32);
    /// Raster images drawn first.
    fn underlays(&self) -> Vec<Underlay>;
    /// Draws everything else.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, pen: &Pen) -> Result<()>
    where
        DB::ErrorType: 'static;
}

pub(crate) fn draw_err(e: impl std::fmt::Display) -> Error {
    Error::Runtime(format!("drawing figure: {e}"))
}

/// A number for a tick label: as few decimals as the step needs, and a true
/// minus sign.
pub fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10() - 1e-9).ceil().max(0.0) as usize + usize::from(is_half_step(step))
    };
    let s = format!(
        "{:.*}",
        decimals,
        if v.abs() < step * 1e-9 { 0.0 } else { v }
    );
    s.replace('-', "\u{2212}")
}

/// True for steps like 0.25 or 2.5 that need one more decimal than their
/// power of ten.
fn is_half_step(step: f64) -> bool {
    let m = step / 10f64.powf(step.log10().floor());
    (m - 2.5).abs() < 1e-6
}

/// Tick positions: the largest "nice" step (1, 2, 2.5 or 5 × 10^k) that
/// still gives at least `target` − 1 ticks in `[lo, hi]`. Returns (ticks,
/// step).
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return (vec![lo], 1.0);
    }
    let ticks = |step: f64| {
        let first = (lo / step - 1e-9).ceil() as i64;
        let last = (hi / step + 1e-9).floor() as i64;
        (first..=last)
            .map(|i| i as f64 * step)
            .collect::<Vec<f64>>()
    };
    let want = target.max(2) - 1;
    let top = 10f64.powf(span.log10().ceil());
    let mut best = top;
    'decades: for k in 0..20 {
        let p = top / 10f64.powi(k);
        for m in [5.0, 2.5, 2.0, 1.0] {
            let step = m * p;
            if step <= top && ticks(step).len() >= want {
                best = step;
                break 'decades;
            }
        }
    }
    (ticks(best), best)
}

/// A rectangle of data coordinates mapped onto a pixel rectangle.
#[derive(Clone, Copy, Debug)]
pub struct Axes {
    /// The plot area (backend pixels).
    pub rect: Rect,
    /// Data range along x.
    pub x: (f64, f64),
    /// Data range along y (upward).
    pub y: (f64, f64),
}

impl Axes {
    /// Backend pixel of the data point (x, y) (sub-pixel).
    pub fn map_f(&self, x: f64, y: f64) -> (f64, f64) {
        let r = self.rect;
        (
            f64::from(r.x) + (x - self.x.0) / (self.x.1 - self.x.0) * f64::from(r.w),
            f64::from(r.y) + (self.y.1 - y) / (self.y.1 - self.y.0) * f64::from(r.h),
        )
    }

    /// Backend pixel of the data point (x, y).
    pub fn map(&self, x: f64, y: f64) -> (i32, i32) {
        let (a, b) = self.map_f(x, y);
        (a.round() as i32, b.round() as i32)
    }

    /// The frame, ticks outside at the bottom and left with their labels,
    /// and the axis labels.
    pub fn draw_frame<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        pen: &Pen,
        x_label: &str,
        y_label: &str,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let r = self.rect;
        let line = pen.line(BLACK, layout::AXIS_LINE_PT);
        let tick = pen.px(layout::TICK_LEN_PT).round() as i32;
        let (x0, y0, x1, y1) = (
            r.x as i32,
            r.y as i32,
            (r.x + r.w) as i32,
            (r.y + r.h) as i32,
        );
        let (xt, xs) = nice_ticks(self.x.0, self.x.1, layout::TARGET_TICKS);
        let (yt, ys) = nice_ticks(self.y.0, self.y.1, layout::TARGET_TICKS);
        let gap = pen.px(layout::LABEL_GAP_PT).round() as i32;
        let tick_style = pen.text(layout::TICK_PT, BLACK, HPos::Center, VPos::Top);
        for &v in &xt {
            let (px, _) = self.map(v, self.y.0);
            root.draw(&PathElement::new(vec![(px, y1), (px, y1 + tick)], line))
                .map_err(draw_err)?;
            root.draw(&Text::new(
                tick_label(v, xs),
                (px, y1 + tick + gap),
                tick_style.clone(),
            ))
            .map_err(draw_err)?;
        }
        let tick_style = pen.text(layout::TICK_PT, BLACK, HPos::Right, VPos::Center);
        let mut widest = 0u32;
        for &v in &yt {
            let (_, py) = self.map(self.x.0, v);
            root.draw(&PathElement::new(vec![(x0, py), (x0 - tick, py)], line))
                .map_err(draw_err)?;
            let s = tick_label(v, ys);
            widest = widest.max(root.estimate_text_size(&s, &tick_style).map_or(0, |d| d.0));
            root.draw(&Text::new(s, (x0 - tick - gap, py), tick_style.clone()))
                .map_err(draw_err)?;
        }
        root.draw(&Rectangle::new([(x0, y0), (x1, y1)], line))
            .map_err(draw_err)?;
        let label = pen.text(layout::LABEL_PT, BLACK, HPos::Center, VPos::Top);
        let tick_h = pen.px(layout::TICK_PT * 1.2).round() as i32;
        root.draw(&Text::new(
            x_label.to_string(),
            ((x0 + x1) / 2, y1 + tick + 2 * gap + tick_h),
            label.clone(),
        ))
        .map_err(draw_err)?;
        let label = pen
            .text(layout::LABEL_PT, BLACK, HPos::Center, VPos::Bottom)
            .transform(FontTransform::Rotate270);
        root.draw(&Text::new(
            y_label.to_string(),
            (x0 - tick - 2 * gap - widest as i32, (y0 + y1) / 2),
            label,
        ))
        .map_err(draw_err)?;
        Ok(())
    }
}

/// How a legend entry's sample is drawn.
#[derive(Clone, Copy, Debug)]
pub enum Sample {
    /// A solid line.
    Line(RGBColor, f64),
    /// A dashed line (colour, width pt).
    Dashed(RGBColor, f64),
    /// A white line with a dark edge (the interface on a map).
    Outlined,
    /// A marker: filled (true) or open circle.
    Marker(RGBColor, bool),
}

/// One legend entry.
#[derive(Clone, Debug)]
pub struct LegendEntry {
    /// What it shows.
    pub sample: Sample,
    /// Its text.
    pub label: String,
}

/// Dash and gap of dashed lines (pt).
pub(crate) const DASH_PT: (f64, f64) = (3.0, 2.0);

/// Draws a polyline in the given sample's style (backend pixels).
pub(crate) fn draw_styled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    pen: &Pen,
    pts: &[(f64, f64)],
    sample: Sample,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let ipts: Vec<(i32, i32)> = pts
        .iter()
        .map(|&(x, y)| (x.round() as i32, y.round() as i32))
        .collect();
    match sample {
        Sample::Line(c, w) => root
            .draw(&PathElement::new(ipts, pen.line(c, w)))
            .map_err(draw_err),
        Sample::Outlined => {
            root.draw(&PathElement::new(
                ipts.clone(),
                pen.line(RGBColor(20, 20, 20), layout::INTERFACE_PT * 2.2),
            ))
            .map_err(draw_err)?;
            root.draw(&PathElement::new(
                ipts,
                pen.line(WHITE, layout::INTERFACE_PT),
            ))
            .map_err(draw_err)
        }
        Sample::Dashed(c, w) => {
            for seg in dashes(pts, pen.px(DASH_PT.0), pen.px(DASH_PT.1)) {
                let s: Vec<(i32, i32)> = seg
                    .iter()
                    .map(|&(x, y)| (x.round() as i32, y.round() as i32))
                    .collect();
                root.draw(&PathElement::new(s, pen.line(c, w)))
                    .map_err(draw_err)?;
            }
            Ok(())
        }
        Sample::Marker(c, filled) => {
            for &p in &ipts {
                draw_marker(root, pen, p, c, filled)?;
            }
            Ok(())
        }
    }
}

/// A circle marker at a backend pixel.
pub(crate) fn draw_marker<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    pen: &Pen,
    p: (i32, i32),
    c: RGBColor,
    filled: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let r = pen.ipx(layout::MARKER_PT / 2.0);
    if filled {
        root.draw(&Circle::new(p, r, c.filled()))
    } else {
        root.draw(&Circle::new(p, r, WHITE.filled()))
            .map_err(draw_err)?;
        root.draw(&Circle::new(p, r, pen.line(c, 0.8)))
    }
    .map_err(draw_err)
}

/// Splits a polyline into dashes of length `on` separated by `off` (pixels),
/// the pattern running on across vertices.
pub fn dashes(pts: &[(f64, f64)], on: f64, off: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let (mut drawing, mut left) = (true, on);
    if let Some(&p) = pts.first() {
        cur.push(p);
    }
    for w in pts.windows(2) {
        let (mut a, b) = (w[0], w[1]);
        let mut len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        while len > 0.0 {
            let t = left.min(len);
            let q = (a.0 + (b.0 - a.0) * t / len, a.1 + (b.1 - a.1) * t / len);
            if drawing {
                cur.push(q);
            }
            left -= t;
            len -= t;
            a = q;
            if left <= 1e-9 {
                if drawing {
                    out.push(std::mem::take(&mut cur));
                } else {
                    cur = vec![a];
                }
                drawing = !drawing;
                left = if drawing { on } else { off };
            }
        }
    }
    if drawing && cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// Size (pixels) of a legend box holding `entries`.
pub(crate) fn legend_size(pen: &Pen, entries: &[LegendEntry]) -> (u32, u32) {
    let w = entries
        .iter()
        .map(|e| layout::text_width_pt(&e.label, layout::LEGEND_PT))
        .fold(0.0, f64::max);
    let w = layout::LEGEND_PAD_PT * 3.0 + layout::LEGEND_SAMPLE_PT + w;
    let h = layout::LEGEND_PAD_PT * 2.0 + entries.len() as f64 * layout::LEGEND_PT * 1.35;
    (pen.ipx(w), pen.ipx(h))
}

/// Draws a legend box with its top-left corner at `at` (pixels).
pub(crate) fn draw_legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    pen: &Pen,
    at: (i32, i32),
    entries: &[LegendEntry],
    frame: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (w, h) = legend_size(pen, entries);
    if frame {
        root.draw(&Rectangle::new(
            [at, (at.0 + w as i32, at.1 + h as i32)],
            WHITE.filled(),
        ))
        .map_err(draw_err)?;
        root.draw(&Rectangle::new(
            [at, (at.0 + w as i32, at.1 + h as i32)],
            pen.line(RGBColor(120, 120, 120), 0.4),
        ))
        .map_err(draw_err)?;
    }
    let pad = pen.px(layout::LEGEND_PAD_PT);
    let row = pen.px(layout::LEGEND_PT * 1.35);
    let sample = pen.px(layout::LEGEND_SAMPLE_PT);
    for (i, e) in entries.iter().enumerate() {
        let y = f64::from(at.1) + pad + row * (i as f64 + 0.5);
        let x = f64::from(at.0) + pad;
        match e.sample {
            Sample::Marker(c, filled) => draw_marker(
                root,
                pen,
                ((x + sample / 2.0).round() as i32, y.round() as i32),
                c,
                filled,
            )?,
            s => draw_styled(root, pen, &[(x, y), (x + sample, y)], s)?,
        }
        root.draw(&Text::new(
            e.label.clone(),
            ((x + sample + pad).round() as i32, y.round() as i32),
            pen.text(layout::LEGEND_PT, BLACK, HPos::Left, VPos::Center),
        ))
        .map_err(draw_err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks_cover_the_range_with_round_steps() {
        let (t, s) = nice_ticks(-2.1, 2.1, 5);
        assert_eq!(s, 1.0);
        assert_eq!(t, vec![-2.0, -1.0, 0.0, 1.0, 2.0]);
        let (t, s) = nice_ticks(0.0, 1.37, 5);
        assert!((s - 0.25).abs() < 1e-12, "{s}");
        assert_eq!(t.len(), 6);
        assert_eq!(nice_ticks(0.0, 4.5, 5).1, 1.0);
        assert_eq!(nice_ticks(0.0, 1.05, 5).1, 0.25);
        assert_eq!(nice_ticks(1.45, 1.87, 5).1, 0.1);
        assert_eq!(nice_ticks(38.0, 72.0, 5).1, 10.0);
        assert_eq!(tick_label(0.25, s), "0.25");
        assert_eq!(tick_label(-1.0, 1.0), "\u{2212}1");
        assert_eq!(tick_label(1e-17, 0.5), "0.0");
    }

    #[test]
    fn dashes_alternate_and_keep_their_length() {
        let d = dashes(&[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], 3.0, 1.0);
        // 20 px of path: dashes at [0,3], [4,7], [8,11], [12,15], [16,19].
        assert_eq!(d.len(), 5);
        let len = |s: &Vec<(f64, f64)>| {
            s.windows(2)
                .map(|w| ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt())
                .sum::<f64>()
        };
        for s in &d {
            assert!((len(s) - 3.0).abs() < 1e-9);
        }
        // The third dash turns the corner.
        assert_eq!(d[2].len(), 3);
    }

    #[test]
    fn bitmap_text_has_the_cap_height_of_its_point_size() {
        // An 8 pt "H" drawn at 300 dpi: DejaVu Sans' cap height is
        // 1493/2048 em, so 8 pt × 300/72 px/pt × 0.729 = 24.3 px tall.
        register_font();
        let (w, h) = (200u32, 120u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            let pen = Pen::bitmap();
            root.draw(&Text::new(
                "H",
                (20, 60),
                pen.text(layout::TICK_PT, BLACK, HPos::Left, VPos::Center),
            ))
            .unwrap();
            root.present().unwrap();
        }
        let rows: Vec<u32> = (0..h)
            .filter(|&y| (0..w).any(|x| buf[((y * w + x) * 3) as usize] < 128))
            .collect();
        let tall = f64::from(rows.last().unwrap() - rows.first().unwrap() + 1);
        let want = 8.0 * 300.0 / 72.0 * 1493.0 / 2048.0;
        assert!((tall - want).abs() <= 1.5, "H is {tall} px, want {want:.1}");
    }

    #[test]
    fn pen_sizes_are_em_sizes_in_points() {
        let h = font_height_per_em();
        // DejaVu Sans: (1901 + 483) / 2048.
        assert!((h - 2384.0 / 2048.0).abs() < 1e-9, "{h}");
        let p = Pen::bitmap();
        assert!((p.px(8.0) - 8.0 * 300.0 / 72.0).abs() < 1e-9);
    }
}
