//! Layout in physical units: pure functions from what a figure shows to
//! where every part goes, in pixels of a [`DPI`] grid.
//!
//! The rules: a figure is one journal column ([`COLUMN_CM`]) or two
//! ([`TWO_COLUMN_CM`]) wide; text sizes are in points, and a point is
//! [`PX_PER_PT`] = DPI / 72 pixels, so the 8 pt tick labels are 8 pt when the
//! figure is printed at its width; maps have one scale, [`MapLayout::px_per_cm`],
//! on both axes (equal aspect) and for every panel.

use super::nice_ticks;

/// Pixels per inch of the PNG (and of the SVG/PDF user units).
pub const DPI: f64 = 300.0;
/// Pixels per point (1 pt = 1/72 in).
pub const PX_PER_PT: f64 = DPI / 72.0;
/// Pixels per cm.
pub const PX_PER_CM: f64 = DPI / 2.54;
/// Width of a single-column figure (cm).
pub const COLUMN_CM: f64 = 8.5;
/// Width of a two-column figure (cm).
pub const TWO_COLUMN_CM: f64 = 17.0;
/// The smallest text anywhere (pt).
pub const MIN_TEXT_PT: f64 = 8.0;
/// Tick labels (pt).
pub const TICK_PT: f64 = 8.0;
/// Axis labels and the colour bar's label (pt).
pub const LABEL_PT: f64 = 9.0;
/// Titles (pt).
pub const TITLE_PT: f64 = 9.0;
/// Panel letters (a), (b) (pt).
pub const LETTER_PT: f64 = 10.0;
/// Legend text (pt).
pub const LEGEND_PT: f64 = 8.0;
/// Material names on a map (pt).
pub const MATERIAL_PT: f64 = 8.0;
/// Length of a tick mark, outside the frame (pt).
pub const TICK_LEN_PT: f64 = 3.0;
/// Gap between a tick and its label, and between label rows (pt).
pub const LABEL_GAP_PT: f64 = 2.0;
/// Width of the frame and tick lines (pt).
pub const AXIS_LINE_PT: f64 = 0.6;
/// Width of the interface line (pt); its dark edge is 2.2 × as wide.
pub const INTERFACE_PT: f64 = 0.9;
/// Width of data lines and overlays (pt).
pub const DATA_LINE_PT: f64 = 1.0;
/// Marker diameter (pt).
pub const MARKER_PT: f64 = 4.5;
/// Padding inside a legend box (pt).
pub const LEGEND_PAD_PT: f64 = 3.0;
/// Length of a legend's line sample (pt).
pub const LEGEND_SAMPLE_PT: f64 = 16.0;
/// Gap between a map and its colour bar (pt).
pub const COLORBAR_GAP_PT: f64 = 5.0;
/// Width of the colour bar (pt).
pub const COLORBAR_W_PT: f64 = 7.0;
/// About this many ticks per axis.
pub const TARGET_TICKS: usize = 5;
/// Outer margin (pt).
const OUTER_PT: f64 = 2.0;
/// Gap between two map panels (pt), besides the second one's axis labels.
const PANEL_GAP_PT: f64 = 8.0;
/// The tallest plot area (cm): taller cells get a narrower figure.
const MAX_PLOT_CM: f64 = 20.0;

/// A pixel rectangle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    /// Left edge.
    pub x: u32,
    /// Top edge.
    pub y: u32,
    /// Width.
    pub w: u32,
    /// Height.
    pub h: u32,
}

impl Rect {
    /// True if the point (pixels) lies inside.
    pub fn contains(&self, p: (f64, f64)) -> bool {
        p.0 >= f64::from(self.x)
            && p.0 <= f64::from(self.x + self.w)
            && p.1 >= f64::from(self.y)
            && p.1 <= f64::from(self.y + self.h)
    }
}

/// Pixels of `pt` points.
pub fn pt(pt: f64) -> f64 {
    pt * PX_PER_PT
}

/// Width (pt) of `text` set in the compiled-in font at `size` pt: the sum of
/// the glyphs' advances (no kerning, as plotters sets it).
pub fn text_width_pt(text: &str, size: f64) -> f64 {
    let Ok(face) = ttf_parser::Face::parse(super::FONT_DATA, 0) else {
        return text.chars().count() as f64 * 0.6 * size;
    };
    let em = f64::from(face.units_per_em());
    text.chars()
        .map(|c| {
            face.glyph_index(c)
                .and_then(|g| face.glyph_hor_advance(g))
                .map_or(0.6 * em, f64::from)
        })
        .sum::<f64>()
        / em
        * size
}

/// The widest tick label of an axis over `range` (pt).
fn widest_tick_pt(range: (f64, f64)) -> f64 {
    let (ticks, step) = nice_ticks(range.0, range.1, TARGET_TICKS);
    ticks
        .iter()
        .map(|&v| text_width_pt(&super::tick_label(v, step), TICK_PT))
        .fold(0.0, f64::max)
}

/// Space left of a plot area for its y tick labels and axis label (pt).
pub fn left_area_pt(y_range: (f64, f64)) -> f64 {
    OUTER_PT + LABEL_PT * 1.2 + 2.0 * LABEL_GAP_PT + widest_tick_pt(y_range) + TICK_LEN_PT
}

/// Space below a plot area for its x tick labels and axis label (pt).
pub fn bottom_area_pt() -> f64 {
    TICK_LEN_PT + 2.0 * LABEL_GAP_PT + TICK_PT * 1.2 + LABEL_PT * 1.25 + OUTER_PT
}

/// What a row of maps with one shared colour bar shows, for [`map_layout`].
#[derive(Clone, Debug)]
pub struct MapLayoutSpec {
    /// Figure width (cm).
    pub width_cm: f64,
    /// Each panel's extent: (y range, z range) in cm.
    pub panels: Vec<((f64, f64), (f64, f64))>,
    /// Each panel has a title line above it.
    pub titles: bool,
    /// A legend row above the maps.
    pub legend: bool,
    /// The colour bar's value range.
    pub colorbar_range: (f64, f64),
    /// Lines of the colour bar's label.
    pub colorbar_lines: usize,
}

/// Where a row of maps and its colour bar go.
#[derive(Clone, Debug, PartialEq)]
pub struct MapLayout {
    /// Figure size (pixels).
    pub size: (u32, u32),
    /// Each panel's plot area.
    pub panels: Vec<Rect>,
    /// The colour bar.
    pub colorbar: Rect,
    /// Pixels per cm, the same along y and z and for every panel.
    pub px_per_cm: f64,
    /// Baseline row of the titles (pixels from the top).
    pub title_y: u32,
    /// Middle of the legend row (pixels from the top).
    pub legend_y: u32,
}

/// Lays out a row of maps with equal aspect and a shared colour bar at the
/// right: each panel's plot area is its extent × `px_per_cm` rounded to
/// whole pixels, so 1 cm of y and 1 cm of z differ by less than one pixel
/// over the whole panel.
pub fn map_layout(spec: &MapLayoutSpec) -> MapLayout {
    let lefts: Vec<f64> = spec
        .panels
        .iter()
        .enumerate()
        .map(|(i, p)| left_area_pt(p.1) + if i > 0 { PANEL_GAP_PT } else { 0.0 })
        .collect();
    let cb_ticks = widest_tick_pt(spec.colorbar_range);
    let right = COLORBAR_GAP_PT
        + COLORBAR_W_PT
        + TICK_LEN_PT
        + LABEL_GAP_PT
        + cb_ticks
        + 2.0 * LABEL_GAP_PT
        + spec.colorbar_lines as f64 * LABEL_PT * 1.25
        + OUTER_PT;
    let fixed_px = pt(lefts.iter().sum::<f64>() + right);
    let total_w_cm: f64 = spec.panels.iter().map(|p| p.0.1 - p.0.0).sum();
    let max_h_cm = spec
        .panels
        .iter()
        .map(|p| p.1.1 - p.1.0)
        .fold(0.0, f64::max);
    let avail = (spec.width_cm * PX_PER_CM - fixed_px).max(pt(72.0));
    let mut scale = avail / total_w_cm;
    if max_h_cm * scale > MAX_PLOT_CM * PX_PER_CM {
        scale = MAX_PLOT_CM * PX_PER_CM / max_h_cm;
    }
    let top_rows = [
        (spec.titles, TITLE_PT.max(LETTER_PT) * 1.3),
        (spec.legend, LEGEND_PT * 1.7),
    ];
    let top = OUTER_PT + top_rows.iter().filter(|r| r.0).map(|r| r.1).sum::<f64>() + 3.0;
    let top_px = pt(top).round() as u32;
    let mut x = 0.0;
    let mut panels = Vec::new();
    for (p, left) in spec.panels.iter().zip(&lefts) {
        x += pt(*left);
        let w = ((p.0.1 - p.0.0) * scale).round() as u32;
        let h = ((p.1.1 - p.1.0) * scale).round() as u32;
        panels.push(Rect {
            x: x.round() as u32,
            y: top_px,
            w,
            h,
        });
        x = x.round() + f64::from(w);
    }
    let h_max = panels.iter().map(|r| r.h).max().unwrap_or(0);
    let colorbar = Rect {
        x: (x + pt(COLORBAR_GAP_PT)).round() as u32,
        y: top_px,
        w: pt(COLORBAR_W_PT).round() as u32,
        h: h_max,
    };
    let width = (x + pt(right)).round() as u32;
    let height = top_px + h_max + pt(bottom_area_pt()).round() as u32;
    let title_y = pt(OUTER_PT + TITLE_PT.max(LETTER_PT) * 1.05).round() as u32;
    let legend_y = pt(OUTER_PT
        + if spec.titles {
            TITLE_PT.max(LETTER_PT) * 1.3
        } else {
            0.0
        }
        + LEGEND_PT * 0.85)
    .round() as u32;
    MapLayout {
        size: (width, height),
        panels,
        colorbar,
        px_per_cm: scale,
        title_y,
        legend_y,
    }
}

/// A corner of a plot area.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Corner {
    /// Top right.
    UpperRight,
    /// Top left.
    UpperLeft,
    /// Bottom right.
    LowerRight,
    /// Bottom left.
    LowerLeft,
}

/// The legend box of `size` in `corner` of `plot`, `inset` pixels in.
pub fn corner_box(plot: Rect, size: (u32, u32), inset: u32, corner: Corner) -> Rect {
    let left = plot.x + inset;
    let right = (plot.x + plot.w).saturating_sub(inset + size.0);
    let top = plot.y + inset;
    let bottom = (plot.y + plot.h).saturating_sub(inset + size.1);
    let (x, y) = match corner {
        Corner::UpperRight => (right, top),
        Corner::UpperLeft => (left, top),
        Corner::LowerRight => (right, bottom),
        Corner::LowerLeft => (left, bottom),
    };
    Rect {
        x,
        y,
        w: size.0,
        h: size.1,
    }
}

/// Where a legend of `size` covers no data: the corner of `plot` whose box
/// (grown by `inset` on every side) holds none of `points` (pixels; pass
/// lines densified, see [`densify`]), trying upper right, upper left, lower
/// right, lower left; `None` when every corner holds some (the legend then
/// goes outside the axes).
pub fn legend_corner(
    plot: Rect,
    size: (u32, u32),
    inset: u32,
    points: &[(f64, f64)],
) -> Option<Corner> {
    if size.0 + 2 * inset > plot.w || size.1 + 2 * inset > plot.h {
        return None;
    }
    [
        Corner::UpperRight,
        Corner::UpperLeft,
        Corner::LowerRight,
        Corner::LowerLeft,
    ]
    .into_iter()
    .find(|&c| {
        let b = corner_box(plot, size, inset, c);
        let grown = Rect {
            x: b.x.saturating_sub(inset),
            y: b.y.saturating_sub(inset),
            w: b.w + 2 * inset,
            h: b.h + 2 * inset,
        };
        !points.iter().any(|&p| grown.contains(p))
    })
}

/// The points of a polyline every `step` pixels or closer, vertices included.
pub fn densify(pts: &[(f64, f64)], step: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = pts.first().copied().into_iter().collect();
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let n = (len / step.max(1e-3)).ceil().clamp(1.0, 1e5) as usize;
        out.extend((1..=n).map(|i| {
            let t = i as f64 / n as f64;
            (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
        }));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refraction_like(width_cm: f64, panels: usize) -> MapLayout {
        map_layout(&MapLayoutSpec {
            width_cm,
            panels: vec![((-2.1, 2.1), (0.0, 4.5)); panels],
            titles: true,
            legend: true,
            colorbar_range: (0.0, 1.37),
            colorbar_lines: 2,
        })
    }

    #[test]
    fn maps_have_equal_aspect_to_within_a_pixel() {
        // With one scale s (px/cm) for both axes, a point (y, z) belongs at
        // s·(y − y0), s·(z1 − z) from the corner; the plot maps it through
        // the rounded panel size instead, which moves it by at most
        // |w − W·s| resp. |h − H·s| pixels: half a pixel.
        let check = |l: &MapLayout, extent: (f64, f64)| {
            for r in &l.panels {
                let s = l.px_per_cm;
                assert!(
                    (f64::from(r.w) - extent.0 * s).abs() <= 0.5 + 1e-9,
                    "{r:?} {s}"
                );
                assert!(
                    (f64::from(r.h) - extent.1 * s).abs() <= 0.5 + 1e-9,
                    "{r:?} {s}"
                );
            }
        };
        for (w, n) in [(COLUMN_CM, 1), (TWO_COLUMN_CM, 2), (12.0, 1)] {
            let l = refraction_like(w, n);
            check(&l, (4.2, 4.5));
            let r = l.panels[0];
            // px per cm along y and along z agree to a pixel over the panel.
            let (sy, sz) = (f64::from(r.w) / 4.2, f64::from(r.h) / 4.5);
            assert!((sy - sz).abs() * 4.5 < 1.0, "{sy} vs {sz} px/cm");
            // The figure is the width asked for, to a pixel or two.
            assert!(
                (f64::from(l.size.0) - w * PX_PER_CM).abs() <= 2.0,
                "{:?}",
                l.size
            );
        }
        // A tall, narrow cell: still equal aspect, the height capped.
        let l = map_layout(&MapLayoutSpec {
            width_cm: COLUMN_CM,
            panels: vec![((-0.5, 0.5), (0.0, 30.0))],
            titles: false,
            legend: false,
            colorbar_range: (0.0, 1.0),
            colorbar_lines: 1,
        });
        check(&l, (1.0, 30.0));
        assert!(f64::from(l.panels[0].h) <= MAX_PLOT_CM * PX_PER_CM + 0.5);
    }

    #[test]
    fn panels_share_one_scale_and_the_colour_bar_sits_beside_them() {
        let l = refraction_like(TWO_COLUMN_CM, 2);
        assert_eq!(l.panels[0].w, l.panels[1].w);
        assert_eq!(l.panels[0].h, l.panels[1].h);
        let last = l.panels[1];
        let gap = f64::from(l.colorbar.x - (last.x + last.w));
        assert!((gap - pt(COLORBAR_GAP_PT)).abs() <= 1.0, "gap {gap} px");
        assert_eq!(l.colorbar.h, last.h);
        assert!(l.colorbar.x + l.colorbar.w < l.size.0);
    }

    #[test]
    fn text_is_at_least_8_pt_at_the_printed_width() {
        // The rule: a size in pt is pt × DPI / 72 pixels on a figure that is
        // printed at size / DPI inches, i.e. at its stated width.
        for s in [
            TICK_PT,
            LABEL_PT,
            TITLE_PT,
            LETTER_PT,
            LEGEND_PT,
            MATERIAL_PT,
        ] {
            assert!(s >= MIN_TEXT_PT, "{s} pt");
        }
        let l = refraction_like(COLUMN_CM, 1);
        let printed_cm = f64::from(l.size.0) / PX_PER_CM;
        assert!((printed_cm - COLUMN_CM).abs() < 0.02);
        assert!((pt(TICK_PT) / PX_PER_CM * 72.0 / 2.54 - TICK_PT).abs() < 1e-9);
        // 8 pt digits are about 0.64 em wide.
        let w = text_width_pt("0123456789", 8.0);
        assert!((w - 10.0 * 0.636 * 8.0).abs() < 1.0, "{w}");
    }

    #[test]
    fn legend_goes_to_a_free_corner_or_outside() {
        let plot = Rect {
            x: 100,
            y: 100,
            w: 400,
            h: 300,
        };
        // A curve along the top edge and down the right: only the lower left
        // is free.
        let curve = densify(&[(100.0, 110.0), (490.0, 110.0), (490.0, 400.0)], 2.0);
        assert_eq!(
            legend_corner(plot, (120, 60), 10, &curve),
            Some(Corner::LowerLeft)
        );
        // A rising diagonal leaves the upper left and lower right free: the
        // first in the order of preference wins.
        let diag = densify(&[(100.0, 400.0), (500.0, 100.0)], 2.0);
        assert_eq!(
            legend_corner(plot, (120, 60), 10, &diag),
            Some(Corner::UpperLeft)
        );
        // Data everywhere: outside.
        let grid: Vec<(f64, f64)> = (0..40)
            .flat_map(|i| (0..30).map(move |j| (100.0 + 10.0 * i as f64, 100.0 + 10.0 * j as f64)))
            .collect();
        assert_eq!(legend_corner(plot, (120, 60), 10, &grid), None);
        // A legend larger than the plot: outside.
        assert_eq!(legend_corner(plot, (420, 60), 10, &[]), None);
    }
}
