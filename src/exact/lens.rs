//! The granular lens (docs/model.md §4.9): without gravity, an interface
//! shaped so that a continuum of slip paths from the split to the free
//! surface cost the same. The split's material μ₁ fills an ellipse with a
//! focus at the split S and eccentricity e = μ₂/μ₁ < 1; the weaker material
//! μ₂ lies outside it. A straight leg S→X in μ₁ followed by a vertical leg
//! X→(y_X, H) in μ₂ costs
//!
//! ```text
//! μ₁ r + μ₂ (H − z) = K   on the conic   r = p + e z,  i.e.  r(θ) = p / (1 − e cos θ)
//! ```
//!
//! (r = |SX|, θ the angle of SX from the vertical, p the semi-latus rectum),
//! so every X on the upper arc gives the same cost K = μ₁ p + μ₂ H, and no
//! path to the surface costs less. The `lens` preset's polygon is
//! [`Lens::vertices`] of the preset's parameters.

use crate::error::{Error, Result};
use crate::scenario::polygon::Point;

/// A lens: the two frictions, the cell height, the split and the lens
/// half-width (the ellipse's semi-minor axis b, half the width of the
/// surface band of equal-cost exits).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lens {
    /// Friction μ₁ of the split's material (inside the ellipse).
    pub mu_split: f64,
    /// Friction μ₂ < μ₁ of the material above (outside the ellipse).
    pub mu_above: f64,
    /// Filling height H (cm).
    pub height_cm: f64,
    /// Split position y_s (cm): the focus is (y_s, 0).
    pub split_cm: f64,
    /// Semi-minor axis b (cm): exits in [y_s − b, y_s + b] cost the same.
    pub half_width_cm: f64,
}

impl Lens {
    /// Checks the parameters: 0 < μ₂ < μ₁, H > 0, and a half-width for
    /// which the ellipse stays below the free surface, b ≤ H √((1 − e)/(1 + e))
    /// (an ellipse cut by the surface would let the straight path to the
    /// surface inside it undercut K, docs/model.md §4.9).
    pub fn new(
        mu_split: f64,
        mu_above: f64,
        height_cm: f64,
        split_cm: f64,
        half_width_cm: f64,
    ) -> Result<Self> {
        if !(mu_above > 0.0 && mu_above < mu_split && mu_split.is_finite()) {
            return Err(Error::scenario(
                "lens frictions",
                format!("mu_split = {mu_split}, mu_above = {mu_above}"),
                "0 < mu_above < mu_split (the weaker material above the ellipse)",
            ));
        }
        if !(height_cm.is_finite() && height_cm > 0.0 && split_cm.is_finite()) {
            return Err(Error::scenario(
                "lens height_cm",
                height_cm,
                "a finite height > 0 and a finite split",
            ));
        }
        let lens = Lens {
            mu_split,
            mu_above,
            height_cm,
            split_cm,
            half_width_cm,
        };
        let max_b = lens.max_half_width_cm();
        if !(half_width_cm > 0.0 && half_width_cm <= max_b) {
            return Err(Error::scenario(
                "lens half_width_cm",
                half_width_cm,
                format!(
                    "a half-width in (0, {max_b:.6}] cm: H sqrt((1 - e)/(1 + e)), where the \
                     ellipse's top touches the free surface"
                ),
            ));
        }
        Ok(lens)
    }

    /// Eccentricity e = μ₂ / μ₁.
    pub fn eccentricity(&self) -> f64 {
        self.mu_above / self.mu_split
    }

    /// Semi-latus rectum p = b √(1 − e²) (cm): r at θ = 90°, where the
    /// ellipse crosses the bottom.
    pub fn semi_latus_cm(&self) -> f64 {
        let e = self.eccentricity();
        self.half_width_cm * (1.0 - e * e).sqrt()
    }

    /// Top of the ellipse, p / (1 − e) above the split (cm).
    pub fn top_cm(&self) -> f64 {
        self.semi_latus_cm() / (1.0 - self.eccentricity())
    }

    /// The largest half-width whose ellipse stays in the cell:
    /// H √((1 − e)/(1 + e)) (cm).
    pub fn max_half_width_cm(&self) -> f64 {
        let e = self.eccentricity();
        self.height_cm * ((1.0 - e) / (1.0 + e)).sqrt()
    }

    /// The common cost K = μ₁ p + μ₂ H of the two-leg paths (per unit
    /// pressure).
    pub fn cost(&self) -> f64 {
        self.mu_split * self.semi_latus_cm() + self.mu_above * self.height_cm
    }

    /// The ellipse point at angle θ from the vertical (radians, positive
    /// toward +y): S + r(θ)(sin θ, cos θ) with r = p / (1 − e cos θ).
    pub fn point(&self, theta: f64) -> Point {
        let r = self.semi_latus_cm() / (1.0 - self.eccentricity() * theta.cos());
        [self.split_cm + r * theta.sin(), r * theta.cos()]
    }

    /// `n` vertices θ_k = 2πk/n, k = 0..n: the inscribed polygon of the
    /// ellipse, starting at its top and running toward +y (clockwise in the
    /// (y, z) plane). The part below z = 0 lies outside the cell and is
    /// clipped away.
    pub fn vertices(&self, n: usize) -> Vec<Point> {
        (0..n)
            .map(|k| self.point(std::f64::consts::TAU * k as f64 / n as f64))
            .collect()
    }

    /// Cost of the two-leg path through `x`: μ₁|S X| + μ₂ (H − z_X).
    pub fn two_leg_cost(&self, x: Point) -> f64 {
        let r = (x[0] - self.split_cm).hypot(x[1]);
        self.mu_split * r + self.mu_above * (self.height_cm - x[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Region, Scenario};

    fn preset_lens() -> (Scenario, Lens, Vec<Point>) {
        let sc = Scenario::preset("lens", &[]).unwrap();
        let mu = |name: &str| {
            sc.resolved()
                .iter()
                .find(|m| m.name == name)
                .unwrap()
                .friction
        };
        let [Region::Polygon { vertices_cm, .. }] = sc.layout.regions.as_slice() else {
            panic!("the lens preset has one polygon region");
        };
        let lens = Lens::new(
            mu("corundum"),
            mu("glass"),
            sc.cell.height_cm,
            sc.cell.split_cm,
            2.0,
        )
        .unwrap();
        (sc.clone(), lens, vertices_cm.clone())
    }

    #[test]
    fn the_preset_holds_the_formula_s_vertices() {
        let (_, lens, v) = preset_lens();
        let want = lens.vertices(v.len());
        assert!(v.len() >= 64);
        for (k, (a, b)) in v.iter().zip(&want).enumerate() {
            assert!(
                (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12,
                "vertex {k}: preset {a:?}, formula {b:?} (regenerate with scripts/lens-vertices.py)"
            );
        }
    }

    #[test]
    fn snell_turns_every_ray_from_the_focus_vertical() {
        // At X on the upper arc, the tangential components of μ₁ r̂ (incoming
        // from S) and μ₂ ẑ (outgoing, vertical) agree, and both cross the
        // ellipse outward: Snell's law with β = 0 from the vertical.
        let lens = Lens::new(0.6544, 0.4020, 4.5, 0.3, 1.9).unwrap();
        let e = lens.eccentricity();
        for k in 1..200 {
            let theta = std::f64::consts::PI * (f64::from(k) / 100.0 - 1.0);
            let x = lens.point(theta);
            // Tangent dX/dθ of r(θ)(sin θ, cos θ).
            let r = lens.semi_latus_cm() / (1.0 - e * theta.cos());
            let dr = -r * r * e * theta.sin() / lens.semi_latus_cm();
            let t = [
                dr * theta.sin() + r * theta.cos(),
                dr * theta.cos() - r * theta.sin(),
            ];
            let tn = t[0].hypot(t[1]);
            let (ty, tz) = (t[0] / tn, t[1] / tn);
            let rhat = [(x[0] - lens.split_cm) / r, x[1] / r];
            let tangential_in = lens.mu_split * (rhat[0] * ty + rhat[1] * tz);
            let tangential_out = lens.mu_above * tz;
            assert!(
                (tangential_in - tangential_out).abs() < 1e-12,
                "θ = {theta}"
            );
            // Outward normal (clockwise parametrisation: n = (−t_z, t_y)
            // points away from the focus); both rays leave the ellipse on
            // the arc above the widest point.
            let n = [-tz, ty];
            let out = n[0] * rhat[0] + n[1] * rhat[1];
            assert!(out > 0.0, "θ = {theta}: the normal points inward");
            let centre_z = lens.semi_latus_cm() * e / (1.0 - e * e);
            if x[1] > centre_z + 1e-9 {
                assert!(n[1] > 0.0, "θ = {theta}: vertical ray points back in");
            }
            assert!((lens.two_leg_cost(x) - lens.cost()).abs() < 1e-12);
        }
    }

    #[test]
    fn the_half_width_is_bounded_by_the_surface() {
        let lens = Lens::new(0.6544, 0.4020, 4.5, 0.0, 1.0).unwrap();
        let b = lens.max_half_width_cm();
        let top = Lens::new(0.6544, 0.4020, 4.5, 0.0, b).unwrap();
        assert!((top.top_cm() - 4.5).abs() < 1e-12);
        // At the limit the top of the ellipse is on the surface and K = μ₁ H,
        // the cost of the vertical path in μ₁.
        assert!((top.cost() - 0.6544 * 4.5).abs() < 1e-12);
        for bad in [b * 1.0001, 0.0, -1.0, f64::NAN] {
            let e = Lens::new(0.6544, 0.4020, 4.5, 0.0, bad).unwrap_err();
            assert!(e.to_string().contains("half_width_cm"), "{e}");
        }
        assert!(Lens::new(0.4, 0.6, 4.5, 0.0, 1.0).is_err());
    }
}
