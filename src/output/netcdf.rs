//! `result.nc`: one run as a self-describing NetCDF-3 file (CF-1.8), readable
//! with nothing more than `xarray` and `scipy` (`xarray.open_dataset`).
//!
//! The file is the 64-bit-offset variant of NetCDF-3 (what scipy calls
//! version 2), written in memory by the pure-Rust `netcdf3` crate, so the
//! build needs no C library. NetCDF-3 has no 64-bit integers: the counts are
//! stored as `double`, which holds every integer up to 2⁵³ exactly (an
//! ensemble of 2⁵³ realizations takes centuries at 10⁶ /s); a count beyond
//! that is refused with an error rather than rounded. The seed (up to
//! 2⁶³ − 1) is a text attribute. Missing values are NaN, which xarray,
//! netCDF4 and numpy read as missing, with a `comment` saying so; there is no
//! `_FillValue = NaN` attribute because the `netcdf3` writer finds its
//! variables by `==`, which a variable holding a NaN attribute never
//! satisfies. The choices are explained in
//! `docs/results.md` §2; in short, the file holds:
//!
//! - dimensions `z`, `y` (the grid), `batch`, `realization` (when the exits
//!   are kept), `exit_bin`, and the polyline dimensions `interface`,
//!   `interface_node`, `path`, `path_node`;
//! - coordinates `z`, `y` (cell centres, cm), `batch`, `exit_bin_y`;
//! - fields `counts`, `displacement`, `displacement_stderr`, `strain`,
//!   `batch_counts`, `batch_realizations`, `exits`, `exit_histogram`, the top
//!   profile `top_displacement`(`_stderr`), `top_strain`, the centre line
//!   `centerline_y`, `centerline_width` and their `_stderr`;
//! - the interfaces and the noise-free path as CF simple geometries (lines:
//!   `interfaces` / `noise_free_path` containers with `node_count` and
//!   `node_coordinates`);
//! - global attributes: `Conventions`, `title`, `history`, `source`,
//!   `scenario_toml`, `seed`, `realizations`, `shearzone_version`,
//!   `git_commit`, `backend`, `backend_detail`, `command_line`,
//!   `date_created`, `format_version`, `summary_json`.

use std::cell::RefCell;
use std::io::{Cursor, Seek, SeekFrom, Write};
use std::rc::Rc;
use std::time::SystemTime;

use netcdf3::{DataSet, FileWriter, Version};

use crate::engine::ensemble::EnsembleResult;
use crate::error::{Error, Result};
use crate::exact::continuum::ContinuumSolution;
use crate::measure::analysis::{Analysis, field_errors, moving_counts};
use crate::scenario::Scenario;

use super::Summary;

/// The file name in a run folder.
pub const FILE: &str = "result.nc";

/// The git commit shearzone was built from (`unknown` without git).
pub use crate::GIT_COMMIT;

/// The largest count a NetCDF-3 `double` holds exactly: 2⁵³.
pub const MAX_EXACT_COUNT: u64 = 1 << 53;

/// Who made a result and when: what `result.nc` records beside the numbers
/// (the library cannot know the command line; the program passes it).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Provenance {
    /// The command line that made the result, when there is one (the
    /// `shearzone` program passes its arguments; a library caller may pass
    /// its own description or nothing).
    pub command: Option<String>,
    /// When, in UTC, ISO 8601 (`2026-12-15T16:29:31Z`).
    pub date: String,
}

impl Provenance {
    /// The provenance of a result made now by `command`.
    pub fn now(command: Option<String>) -> Self {
        Provenance {
            command,
            date: utc_iso8601(SystemTime::now()),
        }
    }
}

/// `t` in UTC as ISO 8601 to the second (`YYYY-MM-DDThh:mm:ssZ`); times
/// before 1970 are clamped to the epoch.
pub fn utc_iso8601(t: SystemTime) -> String {
    let secs = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Days since 1970-01-01 → civil date (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Everything `result.nc` is made of.
pub(crate) struct NetcdfInput<'a> {
    /// The scenario.
    pub scenario: &'a Scenario,
    /// The ensemble's integers.
    pub ensemble: &'a EnsembleResult,
    /// Its analysis.
    pub analysis: &'a Analysis,
    /// The summary (also stored whole as `summary_json`).
    pub summary: &'a Summary,
    /// The noise-free solution, when there is one.
    pub prediction: Option<&'a ContinuumSolution>,
    /// Command line and date.
    pub provenance: &'a Provenance,
}

/// A `Write + Seek` buffer the writer owns a handle of while the caller
/// keeps another, to read the bytes back after `close`.
#[derive(Clone, Default)]
struct Shared(Rc<RefCell<Cursor<Vec<u8>>>>);

impl Write for Shared {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Shared {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.0.borrow_mut().seek(pos)
    }
}

fn nc_err(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Runtime(format!("{FILE}: {what}: {e:?}"))
}

/// Counts as exact doubles, refusing any beyond 2⁵³.
fn exact(counts: impl Iterator<Item = u64>, what: &str) -> Result<Vec<f64>> {
    counts
        .map(|c| {
            if c > MAX_EXACT_COUNT {
                Err(Error::Runtime(format!(
                    "{FILE}: {what} holds a count of {c}, more than the 2^53 a NetCDF-3 \
                     double stores exactly"
                )))
            } else {
                Ok(c as f64)
            }
        })
        .collect()
}

/// A variable's data, kept until the header is written.
enum Data {
    F64(Vec<f64>),
    F32(Vec<f32>),
    I32(Vec<i32>),
}

/// Builds the data set and its data, then writes both.
struct Builder {
    ds: DataSet,
    data: Vec<(String, Data)>,
}

impl Builder {
    fn dim(&mut self, name: &str, len: usize) -> Result<()> {
        self.ds
            .add_fixed_dim(name, len)
            .map_err(|e| nc_err(name, e))
    }

    fn var(&mut self, name: &str, dims: &[&str], data: Data, attrs: &[(&str, &str)]) -> Result<()> {
        let r = match &data {
            Data::F64(_) => self.ds.add_var_f64(name, dims),
            Data::F32(_) => self.ds.add_var_f32(name, dims),
            Data::I32(_) => self.ds.add_var_i32(name, dims),
        };
        r.map_err(|e| nc_err(name, e))?;
        for (k, v) in attrs {
            self.ds
                .add_var_attr_string(name, k, v)
                .map_err(|e| nc_err(name, e))?;
        }
        self.data.push((name.to_string(), data));
        Ok(())
    }

    /// Says that NaN marks missing values. (No `_FillValue = NaN`: the
    /// `netcdf3` writer finds its variables by `==`, which an attribute
    /// holding NaN never satisfies. NaN needs no fill value: xarray, netCDF4
    /// and numpy read it as missing.)
    fn nan_missing(&mut self, name: &str) -> Result<()> {
        self.ds
            .add_var_attr_string(name, "comment", "NaN where no value exists")
            .map_err(|e| nc_err(name, e))
    }

    fn global(&mut self, name: &str, value: &str) -> Result<()> {
        self.ds
            .add_global_attr_string(name, value)
            .map_err(|e| nc_err(name, e))
    }

    /// One CF simple-geometry container of lines, with its node dimension
    /// and coordinates.
    fn lines(
        &mut self,
        container: &str,
        prefix: &str,
        geometry: &str,
        node: &str,
        lines: &[Vec<[f64; 2]>],
        long_name: &str,
    ) -> Result<()> {
        let nodes: Vec<[f64; 2]> = lines.iter().flatten().copied().collect();
        self.dim(geometry, lines.len())?;
        self.dim(node, nodes.len())?;
        let (ny, nz) = (format!("{prefix}_y"), format!("{prefix}_z"));
        let count = format!("{prefix}_node_count");
        let coords = format!("{ny} {nz}");
        self.var(
            container,
            &[],
            Data::I32(vec![0]),
            &[
                ("geometry_type", "line"),
                ("node_count", &count),
                ("node_coordinates", &coords),
                ("long_name", long_name),
            ],
        )?;
        let counts = lines
            .iter()
            .map(|l| i32::try_from(l.len()).map_err(|e| nc_err(&count, e)))
            .collect::<Result<Vec<_>>>()?;
        self.var(
            &count,
            &[geometry],
            Data::I32(counts),
            &[("long_name", "nodes of each line")],
        )?;
        self.var(
            &ny,
            &[node],
            Data::F64(nodes.iter().map(|p| p[0]).collect()),
            &[
                ("units", "cm"),
                ("long_name", "y of the line's nodes"),
                ("axis", "X"),
            ],
        )?;
        self.var(
            &nz,
            &[node],
            Data::F64(nodes.iter().map(|p| p[1]).collect()),
            &[
                ("units", "cm"),
                ("long_name", "z of the line's nodes"),
                ("axis", "Z"),
            ],
        )
    }

    fn finish(self) -> Result<Vec<u8>> {
        // The image reserved fallibly: the data, and room for the header
        // (names, attributes, `summary_json`) beyond it.
        let data: usize = self
            .data
            .iter()
            .map(|(_, d)| match d {
                Data::F64(v) => v.len() * 8,
                Data::F32(v) => v.len() * 4,
                Data::I32(v) => v.len() * 4,
            })
            .sum();
        let mut image = Vec::new();
        Error::try_reserve(
            &mut image,
            data + (16 << 20),
            "the NetCDF image (result.nc)",
        )?;
        let buf = Shared(Rc::new(RefCell::new(Cursor::new(image))));
        {
            let mut w = FileWriter::open_seek_write(FILE, Box::new(buf.clone()))
                .map_err(|e| nc_err("open", e))?;
            w.set_def(&self.ds, Version::Offset64Bit, 0)
                .map_err(|e| nc_err("header", e))?;
            for (name, data) in &self.data {
                match data {
                    Data::F64(v) => w.write_var_f64(name, v),
                    Data::F32(v) => w.write_var_f32(name, v),
                    Data::I32(v) => w.write_var_i32(name, v),
                }
                .map_err(|e| nc_err(name, e))?;
            }
            w.close().map_err(|e| nc_err("close", e))?;
        }
        // Taken, not copied: the image is the largest buffer of a run's end.
        let bytes = std::mem::take(buf.0.borrow_mut().get_mut());
        Ok(bytes)
    }
}

/// Encodes a run as NetCDF-3 bytes (see the module documentation).
pub(crate) fn encode(f: &NetcdfInput<'_>) -> Result<Vec<u8>> {
    let (sc, ens, a) = (f.scenario, f.ensemble, f.analysis);
    let g = ens.grid;
    let (ny, nz) = (g.ny, g.nz);
    let mut b = Builder {
        ds: DataSet::new(),
        data: Vec::new(),
    };
    b.dim("z", nz)?;
    b.dim("y", ny)?;
    b.var(
        "z",
        &["z"],
        Data::F64((0..nz).map(|j| g.z_center(j)).collect()),
        &[
            ("units", "cm"),
            ("long_name", "height above the cell bottom (row centre)"),
            ("axis", "Z"),
            ("positive", "up"),
        ],
    )?;
    let y_name = if sc.cell.is_axisymmetric() {
        "radius r from the axis (column centre; axisymmetric cell, r in [0, R_out])"
    } else {
        "position across the cell (column centre; the cell spans [-W/2, W/2])"
    };
    b.var(
        "y",
        &["y"],
        Data::F64((0..ny).map(|c| g.y_center(c)).collect()),
        &[("units", "cm"), ("long_name", y_name), ("axis", "X")],
    )?;
    let zy = ["z", "y"];
    b.var(
        "counts",
        &zy,
        Data::F64(exact(a.counts.iter().copied(), "counts")?),
        &[
            ("units", "1"),
            (
                "long_name",
                "realizations in which the cell moved (exact integers)",
            ),
        ],
    )?;
    b.var(
        "displacement",
        &zy,
        Data::F64(a.displacement.iter().copied().collect()),
        &[
            ("units", "1"),
            (
                "long_name",
                "mean displacement D = counts / N in units of the slider travel",
            ),
        ],
    )?;
    let err = field_errors(sc, ens);
    let method = match err.error_method {
        crate::measure::analysis::ErrorMethod::BatchMeans => "batch_means",
        crate::measure::analysis::ErrorMethod::Iid => "iid",
    };
    b.var(
        "displacement_stderr",
        &zy,
        Data::F64(err.displacement_stderr.iter().copied().collect()),
        &[
            ("units", "1"),
            ("long_name", "standard error of the displacement D"),
            ("error_method", method),
        ],
    )?;
    b.nan_missing("displacement_stderr")?;
    b.var(
        "strain",
        &zy,
        Data::F64(a.strain.iter().copied().collect()),
        &[
            ("units", "cm-1"),
            (
                "long_name",
                "shear strain 1/2 |grad D| per unit slider travel (central differences)",
            ),
        ],
    )?;
    let batches = ens.right_counts.len();
    b.dim("batch", batches)?;
    b.var(
        "batch",
        &["batch"],
        Data::I32((0..batches as i32).collect()),
        &[(
            "long_name",
            "batch index: realization k is in batch floor(k / redraw_every) mod batches",
        )],
    )?;
    let mut bc = Vec::new();
    Error::try_reserve(&mut bc, batches * nz * ny, "result.nc's batch_counts")?;
    for (i, counts) in ens.right_counts.iter().enumerate() {
        let n = ens.batch_exits[i].n;
        bc.extend(exact(
            moving_counts(counts, n, &g, sc.moving()).into_iter(),
            "batch_counts",
        )?);
    }
    b.var(
        "batch_counts",
        &["batch", "z", "y"],
        Data::F64(bc),
        &[
            ("units", "1"),
            (
                "long_name",
                "realizations of each batch in which the cell moved",
            ),
        ],
    )?;
    b.var(
        "batch_realizations",
        &["batch"],
        Data::F64(exact(
            ens.batch_exits.iter().map(|x| x.n),
            "batch_realizations",
        )?),
        &[("units", "1"), ("long_name", "realizations in each batch")],
    )?;
    let top = nz - 1;
    b.var(
        "top_displacement",
        &["y"],
        Data::F64(a.displacement.row(top).to_vec()),
        &[
            ("units", "1"),
            (
                "long_name",
                "displacement D along the top row (free surface)",
            ),
        ],
    )?;
    b.var(
        "top_displacement_stderr",
        &["y"],
        Data::F64(err.displacement_stderr.row(top).to_vec()),
        &[
            ("units", "1"),
            ("long_name", "standard error of the top-row displacement"),
            ("error_method", method),
        ],
    )?;
    b.nan_missing("top_displacement_stderr")?;
    b.var(
        "top_strain",
        &["y"],
        Data::F64(a.strain.row(top).to_vec()),
        &[
            ("units", "cm-1"),
            ("long_name", "shear strain along the top row (free surface)"),
        ],
    )?;
    let rows = &a.centerline;
    for (name, values, long_name) in [
        (
            "centerline_y",
            rows.iter().map(|r| r.y_center_cm).collect::<Vec<_>>(),
            "zone centre per row: first moment of dD/dy",
        ),
        (
            "centerline_y_stderr",
            err.center_stderr_cm.clone(),
            "standard error of the zone centre per row",
        ),
        (
            "centerline_width",
            rows.iter().map(|r| r.width_cm).collect(),
            "zone width per row: standard deviation of dD/dy",
        ),
        (
            "centerline_width_stderr",
            err.width_stderr_cm.clone(),
            "standard error of the zone width per row",
        ),
    ] {
        let mut attrs = vec![("units", "cm"), ("long_name", long_name)];
        if name.ends_with("_stderr") {
            attrs.push(("error_method", method));
        }
        b.var(name, &["z"], Data::F64(values), &attrs)?;
        b.nan_missing(name)?;
    }
    b.dim("exit_bin", ens.exit_histogram.len())?;
    b.var(
        "exit_bin_y",
        &["exit_bin"],
        Data::F64(
            (0..ens.exit_histogram.len())
                .map(|c| g.y0 + c as f64 * g.dy)
                .collect(),
        ),
        &[
            ("units", "cm"),
            (
                "long_name",
                "centre of the exit-histogram bin (a column boundary)",
            ),
        ],
    )?;
    b.var(
        "exit_histogram",
        &["exit_bin"],
        Data::F64(exact(ens.exit_histogram.iter().copied(), "exit_histogram")?),
        &[
            ("units", "1"),
            ("long_name", "realizations exiting in each bin"),
            ("coordinates", "exit_bin_y"),
        ],
    )?;
    if let Some(ex) = ens.exits.as_ref().filter(|e| !e.is_empty()) {
        b.dim("realization", ex.len())?;
        b.var(
            "exits",
            &["realization"],
            Data::F32(ex.clone()),
            &[
                ("units", "cm"),
                (
                    "long_name",
                    "exit position y of each realization at the free surface (NaN: not solved or flagged)",
                ),
            ],
        )?;
    }
    let interfaces: Vec<Vec<[f64; 2]>> = sc
        .interface_segments()
        .iter()
        .map(|s| s.iter().map(|p| [p.0, p.1]).collect())
        .collect();
    if !interfaces.is_empty() {
        b.lines(
            "interfaces",
            "interface",
            "interface",
            "interface_node",
            &interfaces,
            "material interfaces clipped to the cell",
        )?;
    }
    if let Some(p) = f.prediction.filter(|p| !p.path.is_empty()) {
        b.lines(
            "noise_free_path",
            "noise_free_path",
            "path",
            "path_node",
            std::slice::from_ref(&p.path),
            "the noise-free (variational) shear zone",
        )?;
    }
    global_attributes(&mut b, f)?;
    b.finish()
}

fn global_attributes(b: &mut Builder, f: &NetcdfInput<'_>) -> Result<()> {
    let (sc, s, p) = (f.scenario, f.summary, f.provenance);
    let version = env!("CARGO_PKG_VERSION");
    let command = p.command.clone().unwrap_or_default();
    b.global("Conventions", "CF-1.8")?;
    b.global(
        "title",
        &format!(
            "shearzone ensemble {} (N = {}): fluctuating narrow band model of a split-bottom shear cell",
            sc.name, s.realizations
        ),
    )?;
    b.global(
        "history",
        &format!(
            "{}: {}",
            p.date,
            if command.is_empty() {
                "shearzone (library call)"
            } else {
                &command
            }
        ),
    )?;
    b.global(
        "source",
        &format!(
            "shearzone {version} (git {GIT_COMMIT}), backend {}",
            s.backend_detail
        ),
    )?;
    b.global(
        "references",
        "Borzsonyi, Unger and Szabo, Phys. Rev. E (2009), arXiv:0906.2090",
    )?;
    b.global("scenario_toml", &sc.to_toml())?;
    b.global("seed", &s.seed.to_string())?;
    b.ds.add_global_attr_f64("realizations", vec![s.realizations as f64])
        .map_err(|e| nc_err("realizations", e))?;
    b.global("shearzone_version", version)?;
    b.global("git_commit", GIT_COMMIT)?;
    b.global("backend", s.backend)?;
    b.global("backend_detail", &s.backend_detail)?;
    b.global("command_line", &command)?;
    b.global("date_created", &p.date)?;
    b.ds.add_global_attr_i32("format_version", vec![super::FORMAT_VERSION as i32])
        .map_err(|e| nc_err("format_version", e))?;
    b.global("complete", if s.complete { "true" } else { "false" })?;
    let json = serde_json::to_string(s).map_err(|e| nc_err("summary_json", e))?;
    b.global("summary_json", &json)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn iso_dates_of_known_instants() {
        let at = |s: u64| utc_iso8601(SystemTime::UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(1_709_251_199), "2024-02-29T23:59:59Z");
        assert_eq!(at(1_797_352_171), "2026-12-15T16:29:31Z");
    }

    #[test]
    fn counts_beyond_two_to_the_53_are_refused() {
        assert_eq!(
            exact([3, MAX_EXACT_COUNT].into_iter(), "x").unwrap(),
            vec![3.0, 9_007_199_254_740_992.0]
        );
        let e = exact([MAX_EXACT_COUNT + 1].into_iter(), "counts").unwrap_err();
        assert!(
            e.to_string()
                .contains("counts holds a count of 9007199254740993")
        );
    }
}
