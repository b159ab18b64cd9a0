//! Analysis: from the ensemble's integer counts to physical fields. D(y,z) is
//! the fraction of realizations in which a cell moved; γ = ½|∇D| by central
//! differences; per row, the zone centre and width are the first moment and
//! the standard deviation of ∂_y D; at the free surface the exit positions
//! give the centre, its standard error and the width.

use ndarray::Array2;
use serde::Serialize;

use crate::engine::ensemble::EnsembleResult;
use crate::engine::raster::Grid;
use crate::error::{Error, Result};
use crate::scenario::{Moving, Scenario};

/// Zone centre and width in one grid row.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CenterRow {
    /// Row centre height (cm).
    pub z_cm: f64,
    /// First moment of ∂_y D (cm).
    pub y_center_cm: f64,
    /// Standard deviation of ∂_y D (cm).
    pub width_cm: f64,
}

/// Fields and zone statistics of a finished ensemble.
#[derive(Clone, Debug)]
pub struct Analysis {
    /// Realizations in the ensemble.
    pub realizations: u64,
    /// Moving-side counts, shape [nz, ny], row 0 at the bottom.
    pub counts: Array2<u64>,
    /// Displacement D = counts / N (units of the slider travel).
    pub displacement: Array2<f64>,
    /// Shear strain γ = ½|∇D| (per cm of slider travel … dimensionless here).
    pub strain: Array2<f64>,
    /// Zone centre and width per row.
    pub centerline: Vec<CenterRow>,
    /// Mean exit position at the free surface (cm).
    pub top_center_cm: f64,
    /// Standard error of the mean exit position (cm), by [`ErrorMethod`].
    pub top_center_stderr_cm: f64,
    /// Standard deviation of the exit position: the top-surface width (cm).
    pub top_width_cm: f64,
    /// Standard error of the top width (cm), by [`ErrorMethod`].
    pub top_width_stderr_cm: f64,
    /// How the standard errors were estimated.
    pub error_method: ErrorMethod,
}

/// How a reported standard error is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorMethod {
    /// Batch means: the scatter between batches, each made of whole lattice
    /// draws (blocks of `lattice.redraw_every` realizations), so it includes
    /// the scatter between point sets as well as between media:
    /// s.e.² = Σ_b n_b (x_b − x)² / ((B' − 1) N) over the B' batches that hold
    /// realizations.
    BatchMeans,
    /// Fewer than two batches hold realizations: the i.i.d. formula
    /// (std / √N for the centre, std / √(2(N − 1)) for the width), which leaves
    /// out the scatter between lattice draws.
    Iid,
}

/// Batch-means standard errors of the mean and of the std of the exit, from
/// the batches' own means and stds (batches without realizations skipped).
fn batch_errors(res: &EnsembleResult) -> Option<(f64, f64)> {
    let used: Vec<_> = res.batch_exits.iter().filter(|b| b.n > 0).collect();
    if used.len() < 2 {
        return None;
    }
    let n = used.iter().map(|b| b.n).sum::<u64>() as f64;
    let (m, s) = (res.exit.mean_cm, res.exit.std_cm);
    let dof = (used.len() - 1) as f64;
    let var_m = used
        .iter()
        .map(|b| b.n as f64 * (b.mean_cm - m).powi(2))
        .sum::<f64>()
        / (dof * n);
    let var_s = used
        .iter()
        .map(|b| b.n as f64 * (b.std_cm - s).powi(2))
        .sum::<f64>()
        / (dof * n);
    Some((var_m.sqrt(), var_s.sqrt()))
}

/// The array `f(row, col)` of shape `(nz, ny)`, as `Array2::from_shape_fn`
/// makes it, in memory reserved fallibly ([`Error::OutOfMemory`] naming
/// `what`): the analysis holds several fields of the grid's size.
fn try_field<T>(
    (nz, ny): (usize, usize),
    what: &str,
    mut f: impl FnMut((usize, usize)) -> T,
) -> Result<Array2<T>> {
    let mut v = Vec::new();
    Error::try_reserve(&mut v, nz * ny, what)?;
    for j in 0..nz {
        for c in 0..ny {
            v.push(f((j, c)));
        }
    }
    Array2::from_shape_vec((nz, ny), v).map_err(|e| Error::Runtime(format!("{what}: {e}")))
}

/// Right-of-path fraction D_right(row, col) of a count array of `n`
/// realizations (row-major, `nz` × `ny`).
pub(crate) fn fractions(counts: &[u64], n: u64, grid: &Grid) -> Array2<f64> {
    Error::or_abort(try_fractions(counts, n, grid))
}

/// [`fractions`] reserved fallibly.
fn try_fractions(counts: &[u64], n: u64, grid: &Grid) -> Result<Array2<f64>> {
    let nf = n.max(1) as f64;
    try_field((grid.nz, grid.ny), "the analysis' fractions", |(j, c)| {
        counts[j * grid.ny + c] as f64 / nf
    })
}

/// Moving-side counts [nz, ny] from right-of-path counts of `n` realizations.
pub(crate) fn moving_counts(right: &[u64], n: u64, grid: &Grid, moving: Moving) -> Array2<u64> {
    Error::or_abort(try_moving_counts(right, n, grid, moving))
}

/// [`moving_counts`] reserved fallibly.
fn try_moving_counts(right: &[u64], n: u64, grid: &Grid, moving: Moving) -> Result<Array2<u64>> {
    try_field((grid.nz, grid.ny), "the analysis' counts", |(j, c)| {
        let r = right[j * grid.ny + c];
        match moving {
            Moving::Right => r,
            Moving::Left => n - r,
        }
    })
}

/// Zone centre and width of each row of a right-of-path fraction field.
///
/// ∂_y D is represented by its jumps: `D[0]` at the left wall, `D[c] − D[c−1]`
/// between columns, `1 − D[ny−1]` at the right wall; these weights sum to 1.
pub fn centerline(d_right: &Array2<f64>, grid: &Grid) -> Vec<CenterRow> {
    (0..grid.nz)
        .map(|j| {
            let row = d_right.row(j);
            let mut m1 = 0.0;
            let mut m2 = 0.0;
            let mut prev = 0.0;
            for c in 0..=grid.ny {
                let cur = if c < grid.ny { row[c] } else { 1.0 };
                let p = cur - prev;
                let y = grid.y0 + c as f64 * grid.dy;
                m1 += p * y;
                m2 += p * y * y;
                prev = cur;
            }
            CenterRow {
                z_cm: grid.z_center(j),
                y_center_cm: m1,
                width_cm: (m2 - m1 * m1).max(0.0).sqrt(),
            }
        })
        .collect()
}

/// γ = ½ |∇D| with central differences inside and one-sided ones at the edges.
pub fn strain(d: &Array2<f64>, grid: &Grid) -> Array2<f64> {
    Error::or_abort(try_strain(d, grid))
}

/// [`strain`] reserved fallibly.
fn try_strain(d: &Array2<f64>, grid: &Grid) -> Result<Array2<f64>> {
    let (nz, ny) = d.dim();
    let deriv = |a: f64, b: f64, span: f64| (b - a) / span;
    try_field((nz, ny), "the analysis' strain", |(j, c)| {
        let gy = if ny == 1 {
            0.0
        } else if c == 0 {
            deriv(d[[j, 0]], d[[j, 1]], grid.dy)
        } else if c == ny - 1 {
            deriv(d[[j, c - 1]], d[[j, c]], grid.dy)
        } else {
            deriv(d[[j, c - 1]], d[[j, c + 1]], 2.0 * grid.dy)
        };
        let gz = if nz == 1 {
            0.0
        } else if j == 0 {
            deriv(d[[0, c]], d[[1, c]], grid.dz)
        } else if j == nz - 1 {
            deriv(d[[j - 1, c]], d[[j, c]], grid.dz)
        } else {
            deriv(d[[j - 1, c]], d[[j + 1, c]], 2.0 * grid.dz)
        };
        0.5 * gy.hypot(gz)
    })
}

/// Analyses a finished ensemble.
pub fn analyse(sc: &Scenario, res: &EnsembleResult) -> Analysis {
    Error::or_abort(try_analyse(sc, res))
}

/// [`analyse`] with its fields (each of the grid's size) reserved
/// fallibly: [`Error::OutOfMemory`] instead of an abort, for a run that
/// must keep its checkpoint when the memory runs out.
pub fn try_analyse(sc: &Scenario, res: &EnsembleResult) -> Result<Analysis> {
    let grid = res.grid;
    let n = res.realizations;
    let right = res.try_total_right_counts()?;
    let d_right = try_fractions(&right, n, &grid)?;
    let counts = try_moving_counts(&right, n, &grid, sc.moving())?;
    drop(right);
    let nf = n.max(1) as f64;
    let displacement = try_field(counts.dim(), "the analysis' displacement", |at| {
        counts[at] as f64 / nf
    })?;
    let strain = try_strain(&displacement, &grid)?;
    let ex = res.exit;
    let (top_center_stderr_cm, top_width_stderr_cm, error_method) = match batch_errors(res) {
        Some((m, s)) => (m, s, ErrorMethod::BatchMeans),
        None => (
            ex.std_cm / nf.sqrt(),
            ex.std_cm / (2.0 * (nf - 1.0)).max(1.0).sqrt(),
            ErrorMethod::Iid,
        ),
    };
    Ok(Analysis {
        realizations: n,
        centerline: centerline(&d_right, &grid),
        counts,
        displacement,
        strain,
        top_center_cm: ex.mean_cm,
        top_center_stderr_cm,
        top_width_cm: ex.std_cm,
        top_width_stderr_cm,
        error_method,
    })
}

/// Error bars of the fields: the standard error of D in every cell and of
/// the centre line's centre and width in every row, estimated like the
/// top-surface errors ([`ErrorMethod`]): batch means when at least two
/// batches hold realizations, else the i.i.d. formulas (binomial
/// √(D(1 − D)/(N − 1)) per cell, width/√N and width/√(2(N − 1)) per row).
/// NaN where no estimate exists (N < 2).
#[derive(Clone, Debug)]
pub struct FieldErrors {
    /// Standard error of the displacement D, shape [nz, ny].
    pub displacement_stderr: Array2<f64>,
    /// Standard error of the centre line's y per row (cm).
    pub center_stderr_cm: Vec<f64>,
    /// Standard error of the zone width per row (cm).
    pub width_stderr_cm: Vec<f64>,
    /// How they were estimated.
    pub error_method: ErrorMethod,
}

/// The error bars of [`analyse`]'s fields, from the per-batch counts.
pub fn field_errors(sc: &Scenario, res: &EnsembleResult) -> FieldErrors {
    let grid = res.grid;
    let n = res.realizations;
    let nf = n as f64;
    let right = res.total_right_counts();
    let all = centerline(&fractions(&right, n, &grid), &grid);
    let d = moving_counts(&right, n, &grid, sc.moving()).mapv(|c| c as f64 / nf.max(1.0));
    let used: Vec<usize> = (0..res.batch_exits.len())
        .filter(|&b| res.batch_exits[b].n > 0)
        .collect();
    if used.len() < 2 {
        let nan_if_few = |v: f64| if n < 2 { f64::NAN } else { v };
        return FieldErrors {
            displacement_stderr: d.mapv(|p| nan_if_few((p * (1.0 - p) / (nf - 1.0)).sqrt())),
            center_stderr_cm: all
                .iter()
                .map(|r| nan_if_few(r.width_cm / nf.sqrt()))
                .collect(),
            width_stderr_cm: all
                .iter()
                .map(|r| nan_if_few(r.width_cm / (2.0 * (nf - 1.0)).sqrt()))
                .collect(),
            error_method: ErrorMethod::Iid,
        };
    }
    let scale = 1.0 / ((used.len() - 1) as f64 * nf);
    let mut var_d = Array2::<f64>::zeros((grid.nz, grid.ny));
    let mut var_c = vec![0.0; grid.nz];
    let mut var_w = vec![0.0; grid.nz];
    for &b in &used {
        let nb = res.batch_exits[b].n;
        let w = nb as f64 * scale;
        let db = moving_counts(&res.right_counts[b], nb, &grid, sc.moving())
            .mapv(|c| c as f64 / nb as f64);
        var_d.zip_mut_with(&(&db - &d), |v, x| *v += w * x * x);
        let rows = centerline(&fractions(&res.right_counts[b], nb, &grid), &grid);
        for (j, (rb, r)) in rows.iter().zip(&all).enumerate() {
            var_c[j] += w * (rb.y_center_cm - r.y_center_cm).powi(2);
            var_w[j] += w * (rb.width_cm - r.width_cm).powi(2);
        }
    }
    FieldErrors {
        displacement_stderr: var_d.mapv(f64::sqrt),
        center_stderr_cm: var_c.into_iter().map(f64::sqrt).collect(),
        width_stderr_cm: var_w.into_iter().map(f64::sqrt).collect(),
        error_method: ErrorMethod::BatchMeans,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(ny: usize, nz: usize) -> Grid {
        Grid {
            ny,
            nz,
            dy: 4.0 / ny as f64,
            dz: 1.0 / nz as f64,
            y0: -2.0,
        }
    }

    #[test]
    fn centre_and_width_of_an_exact_step_and_a_ramp() {
        let g = grid(40, 2);
        // Step at the boundary between columns 24 and 25 → y = −2 + 25·0.1 = 0.5.
        let step = Array2::from_shape_fn((2, 40), |(_, c)| if c >= 25 { 1.0 } else { 0.0 });
        let rows = centerline(&step, &g);
        assert!((rows[0].y_center_cm - 0.5).abs() < 1e-12);
        assert!(rows[0].width_cm < 1e-12);
        // Half the realizations step at 0.5, half at −0.5: centre 0, width 0.5.
        let two = Array2::from_shape_fn((2, 40), |(_, c)| {
            (f64::from(u8::from(c >= 25)) + f64::from(u8::from(c >= 15))) / 2.0
        });
        let rows = centerline(&two, &g);
        assert!(rows[1].y_center_cm.abs() < 1e-12);
        assert!((rows[1].width_cm - 0.5).abs() < 1e-12);
    }

    #[test]
    fn strain_of_a_linear_ramp_is_half_its_slope() {
        let g = grid(20, 5);
        let d = Array2::from_shape_fn((5, 20), |(_, c)| c as f64 * 0.01);
        let s = strain(&d, &g);
        for v in s.iter() {
            assert!((v - 0.5 * 0.01 / g.dy).abs() < 1e-12);
        }
    }
}
