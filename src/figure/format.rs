//! Writing a [`Figure`] as PNG, SVG or PDF.
//!
//! - **PNG**: drawn by plotters' bitmap backend into a buffer at
//!   [`DPI`] and encoded by `png` with a pHYs chunk, so
//!   viewers and LaTeX know the physical size (8.5 cm for one column).
//! - **SVG**: plotters' SVG backend; the root element gets the physical
//!   `width`/`height` in cm over a viewBox in 300 dpi pixels, and the raster
//!   underlays (the colour map, the colour bar's gradient) are embedded as PNG
//!   images with `image-rendering="pixelated"`, so a map of any grid size is
//!   one image, not one rectangle per cell.
//! - **PDF**: that SVG parsed by `usvg` — with the compiled-in DejaVu Sans as
//!   its only font, so no system font is needed — and converted by `svg2pdf`;
//!   text stays text (embedded, subset font).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use base64::Engine as _;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use super::layout::{DPI, PX_PER_CM};
use super::{Figure, Pen, Underlay, draw_err, register_font};
use crate::error::{Error, Result};

/// The file format of figures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FigureFormat {
    /// PNG at 300 dpi with its physical size stated (pHYs).
    #[default]
    Png,
    /// SVG with its physical size in cm.
    Svg,
    /// PDF (vector, fonts embedded).
    Pdf,
}

impl FigureFormat {
    /// The allowed values, for messages.
    pub const ALLOWED: &'static str = "png, svg or pdf";

    /// Parses `png`, `svg` or `pdf`; anything else is an error naming the
    /// flag, the value and what is allowed.
    pub fn parse(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "png" => Ok(Self::Png),
            "svg" => Ok(Self::Svg),
            "pdf" => Ok(Self::Pdf),
            _ => Err(Error::scenario("--figure-format", s, Self::ALLOWED)),
        }
    }

    /// The file extension (without the dot).
    pub fn extension(self) -> &'static str {
        match self {
            Self::Png => "png",
            Self::Svg => "svg",
            Self::Pdf => "pdf",
        }
    }

    /// The format of an existing `dir/stem.EXT` (the first of png, svg, pdf
    /// found), e.g. the maps of a run folder.
    pub fn detect(dir: &Path, stem: &str) -> Option<Self> {
        [Self::Png, Self::Svg, Self::Pdf]
            .into_iter()
            .find(|f| f.path(dir, stem).is_file())
    }

    /// `dir/stem.EXT`.
    pub fn path(self, dir: &Path, stem: &str) -> PathBuf {
        dir.join(format!("{stem}.{}", self.extension()))
    }
}

impl std::fmt::Display for FigureFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.extension())
    }
}

impl std::str::FromStr for FigureFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

/// Writes `fig` to `path` in `format`.
pub fn save<F: Figure>(fig: &F, path: &Path, format: FigureFormat) -> Result<()> {
    let bytes = match format {
        FigureFormat::Png => png_bytes(fig)?,
        FigureFormat::Svg => svg_string(fig)?.into_bytes(),
        FigureFormat::Pdf => pdf_bytes(&svg_string(fig)?)?,
    };
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// Nearest-neighbour copy of an underlay into an RGB buffer of width `bw`.
fn paint(buf: &mut [u8], bw: u32, bh: u32, u: &Underlay) {
    let r = u.rect;
    for py in r.y..(r.y + r.h).min(bh) {
        let sy = (((f64::from(py - r.y) + 0.5) / f64::from(r.h) * f64::from(u.height)) as u32)
            .min(u.height - 1);
        for px in r.x..(r.x + r.w).min(bw) {
            let sx = (((f64::from(px - r.x) + 0.5) / f64::from(r.w) * f64::from(u.width)) as u32)
                .min(u.width - 1);
            let s = ((sy * u.width + sx) * 3) as usize;
            let d = ((py * bw + px) * 3) as usize;
            buf[d..d + 3].copy_from_slice(&u.rgb[s..s + 3]);
        }
    }
}

/// PNG bytes of RGB pixels, with pixels per metre stated when `dpi` is set.
pub fn encode_png(rgb: &[u8], w: u32, h: u32, dpi: Option<f64>) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        if let Some(dpi) = dpi {
            let ppm = (dpi / 0.0254).round() as u32;
            enc.set_pixel_dims(Some(png::PixelDimensions {
                xppu: ppm,
                yppu: ppm,
                unit: png::Unit::Meter,
            }));
        }
        let mut wr = enc.write_header().map_err(draw_err)?;
        wr.write_image_data(rgb).map_err(draw_err)?;
        wr.finish().map_err(draw_err)?;
    }
    Ok(out)
}

fn png_bytes<F: Figure>(fig: &F) -> Result<Vec<u8>> {
    register_font();
    let (w, h) = fig.size_px();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    for u in fig.underlays() {
        paint(&mut buf, w, h, &u);
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        fig.draw(&root, &Pen::bitmap())?;
        root.present().map_err(draw_err)?;
    }
    encode_png(&buf, w, h, Some(DPI))
}

/// The figure as an SVG document (physical size in cm).
pub fn svg_string<F: Figure>(fig: &F) -> Result<String> {
    register_font();
    let (w, h) = fig.size_px();
    let mut body = String::new();
    {
        let root = SVGBackend::with_string(&mut body, (w, h)).into_drawing_area();
        fig.draw(&root, &Pen::svg())?;
        root.present().map_err(draw_err)?;
    }
    // plotters writes the root element on the first line; replace it by one
    // with the physical size, then put the white page and the underlays
    // beneath everything plotters drew.
    let rest = body.split_once('\n').map_or("", |(_, r)| r);
    let mut out = format!(
        "<svg width=\"{:.4}cm\" height=\"{:.4}cm\" viewBox=\"0 0 {w} {h}\" \
         xmlns=\"http://www.w3.org/2000/svg\" xmlns:xlink=\"http://www.w3.org/1999/xlink\">\n\
         <rect x=\"0\" y=\"0\" width=\"{w}\" height=\"{h}\" fill=\"#FFFFFF\"/>\n",
        f64::from(w) / PX_PER_CM,
        f64::from(h) / PX_PER_CM
    );
    for u in fig.underlays() {
        let png = encode_png(&u.rgb, u.width, u.height, None)?;
        let r = u.rect;
        out.push_str(&format!(
            "<image x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" \
             image-rendering=\"pixelated\" xlink:href=\"data:image/png;base64,{}\"/>\n",
            r.x,
            r.y,
            r.w,
            r.h,
            base64::engine::general_purpose::STANDARD.encode(png)
        ));
    }
    out.push_str(rest);
    Ok(out)
}

/// The font database of the PDF conversion: the compiled-in font only, as
/// the family every generic name resolves to.
fn fontdb() -> Arc<usvg::fontdb::Database> {
    static DB: std::sync::OnceLock<Arc<usvg::fontdb::Database>> = std::sync::OnceLock::new();
    DB.get_or_init(|| {
        let mut db = usvg::fontdb::Database::new();
        db.load_font_data(super::FONT_DATA.to_vec());
        let family = db
            .faces()
            .next()
            .and_then(|f| f.families.first().map(|(n, _)| n.clone()))
            .unwrap_or_else(|| "DejaVu Sans".into());
        db.set_sans_serif_family(family.clone());
        db.set_serif_family(family.clone());
        db.set_monospace_family(family);
        Arc::new(db)
    })
    .clone()
}

/// Parses an SVG document as the PDF conversion does (with the compiled-in
/// font).
pub fn parse_svg(svg: &str) -> Result<usvg::Tree> {
    let opts = usvg::Options {
        fontdb: fontdb(),
        font_family: "DejaVu Sans".into(),
        dpi: 96.0,
        ..usvg::Options::default()
    };
    usvg::Tree::from_str(svg, &opts).map_err(|e| Error::Runtime(format!("figure SVG: {e}")))
}

/// PDF bytes of an SVG document, at its physical size.
pub fn pdf_bytes(svg: &str) -> Result<Vec<u8>> {
    let tree = parse_svg(svg)?;
    // usvg sizes the tree in CSS pixels (96 per inch); the PDF page is in
    // points.
    svg2pdf::to_pdf(
        &tree,
        svg2pdf::ConversionOptions::default(),
        svg2pdf::PageOptions { dpi: 96.0 },
    )
    .map_err(|e| Error::Runtime(format!("figure PDF: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_parse_and_name_their_files() {
        assert_eq!(FigureFormat::parse("PDF").unwrap(), FigureFormat::Pdf);
        assert_eq!("svg".parse::<FigureFormat>().unwrap(), FigureFormat::Svg);
        let e = FigureFormat::parse("jpeg").unwrap_err().to_string();
        assert!(
            e.contains("--figure-format") && e.contains("jpeg") && e.contains("pdf"),
            "{e}"
        );
        assert_eq!(
            FigureFormat::Svg.path(Path::new("d"), "strain"),
            Path::new("d/strain.svg")
        );
        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(FigureFormat::detect(tmp.path(), "strain"), None);
        std::fs::write(tmp.path().join("strain.pdf"), b"%PDF-").unwrap();
        assert_eq!(
            FigureFormat::detect(tmp.path(), "strain"),
            Some(FigureFormat::Pdf)
        );
    }

    #[test]
    fn png_states_its_resolution() {
        let png = encode_png(&[0u8; 2 * 3 * 3], 2, 3, Some(300.0)).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(png));
        let reader = dec.read_info().unwrap();
        let dims = reader.info().pixel_dims.unwrap();
        assert_eq!(dims.unit, png::Unit::Meter);
        assert_eq!(dims.xppu, 11811);
        assert_eq!(dims.yppu, 11811);
    }
}
