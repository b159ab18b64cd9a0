//! Noise-free zone of the axisymmetric split-bottom cell against H / R_s
//! (a quick look; the sweep command is the real comparison).
use shearzone::exact::axisym::{AxisymCell, fenistein_van_hecke, solve};

fn main() {
    println!("H/R_s  1-Rc/Rs(noise-free)  dome z_d/R_s  FvH (H/R_s)^2.5");
    for k in 1..=16 {
        let hr = 0.1 * k as f64;
        let c = AxisymCell {
            outer_radius: 14.0,
            split_radius: 8.5,
            height: hr * 8.5,
            hydrostatic: true,
            friction: 0.4,
        };
        let s = solve(&c).expect("valid cell");
        println!(
            "{hr:.1}  {}  {}  {:.4}",
            s.surface_radius_cm
                .map_or("-".into(), |r| format!("{:.4}", 1.0 - r / 8.5)),
            s.dome_height_cm
                .map_or("-".into(), |z| format!("{:.4}", z / 8.5)),
            fenistein_van_hecke(hr)
        );
    }
}
