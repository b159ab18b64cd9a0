//! Line and point plots: the Snell ratio against the swept parameter
//! (Fig. 4(b)) and the top-surface profiles. Each is one or more stacked
//! panels one column wide; the legend goes into a corner of a panel where it
//! covers no data ([`layout::legend_corner`]), or below the axes when every
//! corner holds some.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::layout::{self, Corner, Rect, pt};
use super::{
    Axes, Figure, FigureFormat, LegendEntry, Pen, Sample, Underlay, draw_err, draw_legend,
    draw_marker, draw_styled, legend_size,
};
use crate::error::Result;

const RED: RGBColor = RGBColor(200, 40, 40);
const BLUE: RGBColor = RGBColor(30, 80, 200);
const GREEN: RGBColor = RGBColor(20, 150, 60);

/// What a panel draws.
#[derive(Clone, Debug)]
enum Series {
    /// A polyline in data coordinates.
    Line(Vec<(f64, f64)>, Sample),
    /// Markers at (x, y) with vertical error bars ±e.
    Points(Vec<(f64, f64, f64)>, RGBColor, bool),
}

#[derive(Clone, Debug)]
struct Panel {
    axes: Axes,
    x_label: String,
    y_label: String,
    series: Vec<Series>,
}

/// A panel before layout: x label, y label, series, x range, y range.
type PanelSpec = (String, String, Vec<Series>, (f64, f64), (f64, f64));

/// Where the legend went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LegendPlace {
    /// In a corner of panel `.0`.
    Inside(usize, Corner),
    /// Below the axes.
    Below,
}

/// Stacked panels sharing a width, and one legend.
#[derive(Clone, Debug)]
pub struct PlotFigure {
    size: (u32, u32),
    panels: Vec<Panel>,
    legend: Vec<LegendEntry>,
    /// Where the legend is drawn.
    pub place: LegendPlace,
    legend_at: (i32, i32),
}

/// Data extent of a panel's series, padded.
fn extent(series: &[Series], pad_x: f64, pad_y: f64) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let mut add = |x: f64, y: f64| {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    };
    for s in series {
        match s {
            Series::Line(p, _) => p.iter().for_each(|&(x, y)| add(x, y)),
            Series::Points(p, ..) => p.iter().for_each(|&(x, y, e)| {
                add(x, y - e);
                add(x, y + e);
            }),
        }
    }
    if !x0.is_finite() {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let px = ((x1 - x0) * pad_x).max(if x1 > x0 { 0.0 } else { 1.0 });
    let py = ((y1 - y0) * pad_y).max(if y1 > y0 {
        0.0
    } else {
        0.05 * y0.abs().max(1.0)
    });
    ((x0 - px, x1 + px), (y0 - py, y1 + py))
}

impl PlotFigure {
    /// Lays out panels (each: x label, y label, series, x range, y range) of
    /// `height_cm` plot height each, one column wide, and places the legend.
    ///
    /// With `headroom`, when no corner is free, the first panel's y range
    /// grows upward by the legend's height so that the legend fits above
    /// the data in the upper right; otherwise it goes below the axes.
    fn new(
        specs: Vec<PanelSpec>,
        height_cm: f64,
        legend: Vec<LegendEntry>,
        headroom: bool,
    ) -> Self {
        let pen = Pen::bitmap();
        let left = specs
            .iter()
            .map(|s| layout::left_area_pt(s.4))
            .fold(0.0, f64::max);
        let right = 8.0;
        let plot_w = (layout::COLUMN_CM * layout::PX_PER_CM - pt(left + right)).round() as u32;
        let plot_h = (height_cm * layout::PX_PER_CM).round() as u32;
        let bottom = pt(layout::bottom_area_pt()).round() as u32;
        let top = pt(6.0).round() as u32;
        let mut y = top;
        let mut panels = Vec::new();
        for (xl, yl, series, xr, yr) in specs {
            panels.push(Panel {
                axes: Axes {
                    rect: Rect {
                        x: pt(left).round() as u32,
                        y,
                        w: plot_w,
                        h: plot_h,
                    },
                    x: xr,
                    y: yr,
                },
                x_label: xl,
                y_label: yl,
                series,
            });
            y += plot_h + bottom + pt(4.0).round() as u32;
        }
        let lsize = legend_size(&pen, &legend);
        let inset = pen.ipx(4.0);
        let mut place = LegendPlace::Below;
        let mut legend_at = (pt(left).round() as i32, y as i32);
        if !legend.is_empty() {
            for (i, p) in panels.iter().enumerate() {
                let pts = pixel_points(p);
                if let Some(c) = layout::legend_corner(p.axes.rect, lsize, inset, &pts) {
                    let b = layout::corner_box(p.axes.rect, lsize, inset, c);
                    place = LegendPlace::Inside(i, c);
                    legend_at = (b.x as i32, b.y as i32);
                    break;
                }
            }
            if place == LegendPlace::Below && headroom {
                let p = &mut panels[0];
                let r = p.axes.rect;
                let need = f64::from(lsize.1 + 3 * inset);
                let (y0, y1) = p.axes.y;
                // The data keep the lower h − need pixels.
                p.axes.y.1 = y0 + (y1 - y0) * f64::from(r.h) / (f64::from(r.h) - need).max(1.0);
                let pts = pixel_points(p);
                if let Some(c) = layout::legend_corner(r, lsize, inset, &pts) {
                    let b = layout::corner_box(r, lsize, inset, c);
                    place = LegendPlace::Inside(0, c);
                    legend_at = (b.x as i32, b.y as i32);
                } else {
                    p.axes.y.1 = y1;
                }
            }
        }
        let mut height = y;
        if place == LegendPlace::Below && !legend.is_empty() {
            height += lsize.1 + pen.ipx(4.0);
        }
        let width = (layout::COLUMN_CM * layout::PX_PER_CM).round() as u32;
        PlotFigure {
            size: (width, height),
            panels,
            legend,
            place,
            legend_at,
        }
    }
}

/// Everything a panel draws, as pixels: lines every 2 px, and each marker
/// and error bar as its outline.
fn pixel_points(p: &Panel) -> Vec<(f64, f64)> {
    let ax = &p.axes;
    let r = pt(layout::MARKER_PT / 2.0 + 1.0);
    let mut out = Vec::new();
    for s in &p.series {
        match s {
            Series::Line(pts, _) => {
                let px: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| ax.map_f(x, y)).collect();
                out.extend(layout::densify(&px, 2.0));
            }
            Series::Points(pts, ..) => {
                for &(x, y, e) in pts {
                    let (a, b) = ax.map_f(x, y + e);
                    let (_, c) = ax.map_f(x, y - e);
                    let (_, m) = ax.map_f(x, y);
                    out.extend(layout::densify(&[(a, b - r), (a, c + r)], 2.0));
                    out.extend(layout::densify(&[(a - r, m), (a + r, m)], 2.0));
                }
            }
        }
    }
    out
}

impl Figure for PlotFigure {
    fn size_px(&self) -> (u32, u32) {
        self.size
    }

    fn underlays(&self) -> Vec<Underlay> {
        Vec::new()
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>, pen: &Pen) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        for p in &self.panels {
            let ax = &p.axes;
            for s in &p.series {
                match s {
                    Series::Line(pts, sample) => {
                        let px: Vec<(f64, f64)> =
                            pts.iter().map(|&(x, y)| ax.map_f(x, y)).collect();
                        draw_styled(root, pen, &px, *sample)?;
                    }
                    Series::Points(pts, color, filled) => {
                        let cap = pen.px(2.0).round() as i32;
                        for &(x, y, e) in pts {
                            if e > 0.0 {
                                let (a, top) = ax.map(x, y + e);
                                let (_, bot) = ax.map(x, y - e);
                                let l = pen.line(*color, 0.8);
                                root.draw(&PathElement::new(vec![(a, top), (a, bot)], l))
                                    .map_err(draw_err)?;
                                for yy in [top, bot] {
                                    root.draw(&PathElement::new(
                                        vec![(a - cap, yy), (a + cap, yy)],
                                        l,
                                    ))
                                    .map_err(draw_err)?;
                                }
                            }
                            draw_marker(root, pen, ax.map(x, y), *color, *filled)?;
                        }
                    }
                }
            }
            ax.draw_frame(root, pen, &p.x_label, &p.y_label)?;
        }
        if !self.legend.is_empty() {
            draw_legend(root, pen, self.legend_at, &self.legend, true)?;
        }
        Ok(())
    }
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

/// The Snell figure (see [`draw_snell`]).
pub fn snell_figure(param: &str, pts: &[SnellPoint], reference: &[(f64, f64)]) -> PlotFigure {
    let mut series = Vec::new();
    let mut legend = Vec::new();
    let mut refs: Vec<(f64, f64)> = reference
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    refs.sort_by(|a, b| a.0.total_cmp(&b.0));
    refs.dedup_by(|a, b| a.0 == b.0);
    let data = [Series::Points(
        pts.iter().map(|p| (p.x, p.ratio, p.stderr)).collect(),
        RED,
        true,
    )];
    let ((x0, x1), _) = extent(&data, 0.08, 0.0);
    let flat = refs.windows(2).all(|w| (w[0].1 - w[1].1).abs() < 1e-12);
    if let Some(&(_, r)) = refs.first() {
        let (line, label) = if flat {
            (vec![(x0, r), (x1, r)], format!("μ ratio {r:.3}"))
        } else {
            (refs.clone(), "μ ratio of each point".to_string())
        };
        series.push(Series::Line(line, Sample::Dashed(BLACK, 0.8)));
        legend.push(LegendEntry {
            sample: Sample::Dashed(BLACK, 0.8),
            label,
        });
    }
    for (gravity, color, name) in [
        (true, RED, "with gravity"),
        (false, BLUE, "without gravity"),
    ] {
        let sel: Vec<(f64, f64, f64)> = pts
            .iter()
            .filter(|p| p.gravity == gravity)
            .map(|p| (p.x, p.ratio, p.stderr))
            .collect();
        if sel.is_empty() {
            continue;
        }
        series.push(Series::Points(sel, color, gravity));
        legend.push(LegendEntry {
            sample: Sample::Marker(color, gravity),
            label: name.into(),
        });
    }
    let ((_, _), (y0, y1)) = extent(&series, 0.0, 0.12);
    let label = if param.ends_with("phi_deg") {
        "interface inclination φ (deg)".to_string()
    } else {
        param.to_string()
    };
    PlotFigure::new(
        vec![(label, "sin α / sin β".into(), series, (x0, x1), (y0, y1))],
        5.0,
        legend,
        true,
    )
}

/// sin α / sin β against the swept parameter, with error bars, both
/// pressure laws, and the friction ratio of each point (`reference`: (x,
/// μ ratio)) as a dashed line — flat when every point has the same ratio
/// (Fig. 4(b)).
pub fn draw_snell(
    path: &Path,
    format: FigureFormat,
    param: &str,
    pts: &[SnellPoint],
    reference: &[(f64, f64)],
) -> Result<()> {
    super::save(&snell_figure(param, pts, reference), path, format)
}

/// One point of [`draw_couette`]: H / R_s, the ensemble's 1 − R_c/R_s with
/// its standard error, and the noise-free one (`None`: a dome).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CouettePoint {
    /// H / R_s.
    pub x: f64,
    /// 1 − R_c / R_s of the ensemble's mean exit.
    pub shift: f64,
    /// Its standard error.
    pub stderr: f64,
    /// 1 − R_c / R_s of the noise-free zone (1 for a dome).
    pub noise_free: Option<f64>,
}

/// The Couette figure (see [`draw_couette`]).
pub fn couette_figure(pts: &[CouettePoint]) -> PlotFigure {
    let data = [Series::Points(
        pts.iter().map(|p| (p.x, p.shift, p.stderr)).collect(),
        RED,
        true,
    )];
    let ((x0, x1), _) = extent(&data, 0.08, 0.0);
    let law: Vec<(f64, f64)> = (0..=100)
        .map(|i| {
            let x = x0.max(0.0) + (x1 - x0.max(0.0)) * f64::from(i) / 100.0;
            (x, x.powf(2.5))
        })
        .collect();
    let nf: Vec<(f64, f64)> = pts
        .iter()
        .filter_map(|p| Some((p.x, p.noise_free?)))
        .collect();
    let series = vec![
        Series::Line(law, Sample::Dashed(BLACK, 0.8)),
        Series::Line(nf, Sample::Line(BLUE, layout::DATA_LINE_PT)),
        Series::Points(
            pts.iter().map(|p| (p.x, p.shift, p.stderr)).collect(),
            RED,
            true,
        ),
    ];
    let legend = vec![
        LegendEntry {
            sample: Sample::Dashed(BLACK, 0.8),
            label: "Fenistein–van Hecke (H/R_s)^(5/2)".into(),
        },
        LegendEntry {
            sample: Sample::Line(BLUE, layout::DATA_LINE_PT),
            label: "noise-free zone".into(),
        },
        LegendEntry {
            sample: Sample::Marker(RED, true),
            label: "ensemble (mean exit ± s.e.)".into(),
        },
    ];
    let ((_, _), (y0, y1)) = extent(&series, 0.0, 0.12);
    PlotFigure::new(
        vec![(
            "filling height H / R_s".into(),
            "1 − R_c / R_s".into(),
            series,
            (x0, x1),
            (y0.min(0.0), y1),
        )],
        5.0,
        legend,
        true,
    )
}

/// The zone's position at the free surface of the axisymmetric split-bottom
/// cell against the filling height, 1 − R_c/R_s against H/R_s: the
/// ensemble's with error bars, the noise-free one, and the
/// Fenistein–van Hecke law (H/R_s)^{5/2} dashed.
pub fn draw_couette(path: &Path, format: FigureFormat, pts: &[CouettePoint]) -> Result<()> {
    super::save(&couette_figure(pts), path, format)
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

/// The profiles figure (see [`draw_profiles`]).
pub fn profiles_figure(profiles: &[Profile]) -> PlotFigure {
    let colors = [RED, BLUE, GREEN];
    let mut specs = Vec::new();
    let all: Vec<Series> = profiles
        .iter()
        .flat_map(|p| {
            [
                Series::Line(p.displacement.clone(), Sample::Line(BLACK, 1.0)),
                Series::Line(p.strain.clone(), Sample::Line(BLACK, 1.0)),
            ]
        })
        .collect();
    let ((x0, x1), _) = extent(&all, 0.0, 0.0);
    for which in 0..2 {
        let mut series = Vec::new();
        let mut ymax: f64 = if which == 0 { 1.0 } else { 0.0 };
        for (i, p) in profiles.iter().enumerate() {
            let c = colors[i % colors.len()];
            let data = if which == 0 {
                &p.displacement
            } else {
                &p.strain
            };
            ymax = ymax.max(
                data.iter()
                    .map(|d| d.1)
                    .filter(|v| v.is_finite())
                    .fold(0.0, f64::max),
            );
            series.push(Series::Line(
                data.clone(),
                Sample::Line(c, layout::DATA_LINE_PT),
            ));
        }
        let ymax = if ymax > 0.0 { ymax * 1.05 } else { 1.0 };
        for (i, p) in profiles.iter().enumerate() {
            if let Some(m) = p.marker_cm {
                let c = colors[i % colors.len()];
                series.push(Series::Line(
                    vec![(m, 0.0), (m, ymax)],
                    Sample::Dashed(c, 0.6),
                ));
            }
        }
        let desc = if which == 0 {
            "D at the top"
        } else {
            "γ at the top (1/cm)"
        };
        specs.push((
            "y (cm)".to_string(),
            desc.to_string(),
            series,
            (x0, x1),
            (0.0, ymax),
        ));
    }
    let mut legend: Vec<LegendEntry> = profiles
        .iter()
        .enumerate()
        .map(|(i, p)| LegendEntry {
            sample: Sample::Line(colors[i % colors.len()], layout::DATA_LINE_PT),
            label: p.label.clone(),
        })
        .collect();
    if profiles.iter().any(|p| p.marker_cm.is_some()) {
        legend.push(LegendEntry {
            sample: Sample::Dashed(RGBColor(90, 90, 90), 0.6),
            label: "measured centre".into(),
        });
    }
    PlotFigure::new(specs, 3.6, legend, false)
}

/// Top-surface displacement and strain profiles, two stacked panels.
pub fn draw_profiles(path: &Path, format: FigureFormat, profiles: &[Profile]) -> Result<()> {
    super::save(&profiles_figure(profiles), path, format)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_snell_legend_covers_no_point_and_the_reference_follows_each_point() {
        let pts: Vec<SnellPoint> = (0..4)
            .flat_map(|i| {
                let x = 40.0 + 10.0 * i as f64;
                [
                    SnellPoint {
                        x,
                        ratio: 1.55 + 0.01 * i as f64,
                        stderr: 0.01,
                        gravity: true,
                    },
                    SnellPoint {
                        x,
                        ratio: 1.62,
                        stderr: 0.01,
                        gravity: false,
                    },
                ]
            })
            .collect();
        let reference: Vec<(f64, f64)> = (0..4)
            .map(|i| (40.0 + 10.0 * i as f64, 1.6 + 0.01 * i as f64))
            .collect();
        let f = snell_figure("layout.regions.0.phi_deg", &pts, &reference);
        let LegendPlace::Inside(0, corner) = f.place else {
            panic!("legend outside: {:?}", f.place)
        };
        let b = layout::corner_box(
            f.panels[0].axes.rect,
            legend_size(&Pen::bitmap(), &f.legend),
            Pen::bitmap().ipx(4.0),
            corner,
        );
        for p in pixel_points(&f.panels[0]) {
            assert!(!b.contains(p), "legend {b:?} covers {p:?}");
        }
        // A per-point reference is drawn through the points, not flat.
        let Series::Line(line, Sample::Dashed(..)) = &f.panels[0].series[0] else {
            panic!("no dashed reference")
        };
        assert_eq!(line, &reference);
        assert!(matches!(f.legend[0].sample, Sample::Dashed(..)));
        // One ratio for all: a flat line across the axes.
        let flat: Vec<(f64, f64)> = (0..4).map(|i| (40.0 + 10.0 * i as f64, 1.628)).collect();
        let f = snell_figure("x", &pts, &flat);
        let Series::Line(line, _) = &f.panels[0].series[0] else {
            panic!()
        };
        assert_eq!(line.len(), 2);
        assert!(line[0].0 < 40.0 && line[1].0 > 70.0 && line[0].1 == 1.628);
    }

    #[test]
    fn profile_legends_avoid_the_curves() {
        // A step from 0 to 1 at y = 0.9 fills the upper right and lower left
        // of the D panel.
        let ys: Vec<f64> = (0..84).map(|c| -2.1 + (c as f64 + 0.5) * 0.05).collect();
        let prof = |c0: f64, label: &str| Profile {
            label: label.into(),
            displacement: ys
                .iter()
                .map(|&y| (y, 1.0 / (1.0 + (-(y - c0) / 0.1).exp())))
                .collect(),
            strain: ys
                .iter()
                .map(|&y| (y, (-(y - c0).powi(2) / 0.02).exp()))
                .collect(),
            marker_cm: Some(c0),
        };
        let f = profiles_figure(&[
            prof(0.9, "refraction (centre 0.899 cm)"),
            prof(-1.1, "deflection (centre −1.12 cm)"),
        ]);
        match f.place {
            LegendPlace::Inside(i, c) => {
                let b = layout::corner_box(
                    f.panels[i].axes.rect,
                    legend_size(&Pen::bitmap(), &f.legend),
                    Pen::bitmap().ipx(4.0),
                    c,
                );
                for p in pixel_points(&f.panels[i]) {
                    assert!(!b.contains(p), "legend {b:?} covers {p:?}");
                }
            }
            LegendPlace::Below => {
                let last = f.panels.last().unwrap().axes.rect;
                assert!(f.legend_at.1 as u32 > last.y + last.h);
            }
        }
    }
}
