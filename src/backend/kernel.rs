//! Kernel facts: the sizes and choices of `shaders/solve.wgsl` that the GPU
//! backend (which plans and packs for it) and its CPU twin (which counts
//! its work) must agree on, written once and free of wgpu, so that the
//! twin builds without the `gpu` feature.

/// Mean of the bond costs (0 for no bonds): what the near–far bucket width
/// is scaled to.
pub fn mean_cost(base_cost: &[f32]) -> f64 {
    base_cost.iter().map(|&c| f64::from(c)).sum::<f64>() / base_cost.len().max(1) as f64
}

/// The near–far bucket width of the kernel: the power of two nearest to
/// `factor` mean bond costs. Rounding keeps the number of distinct
/// pipelines small across random lattices; the width changes only the
/// order of relaxations, never the converged distances.
pub fn near_width(mean_cost: f64, factor: f64) -> f32 {
    let target = (factor * mean_cost).max(f64::from(f32::MIN_POSITIVE));
    2f64.powi(target.log2().round() as i32) as f32
}

/// Words of one active bitmap: enough for `nodes` bits, a power of two so
/// that the kernel's interleaved node → (word, bit) map is a mask and a
/// shift.
pub fn bitmap_words(nodes: u32) -> u32 {
    nodes.div_ceil(32).max(1).next_power_of_two()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_width_is_a_power_of_two_near_the_target() {
        assert_eq!(near_width(mean_cost(&[0.1, 0.3]), 2.0), 0.5);
        assert_eq!(near_width(mean_cost(&[0.02; 5]), 1.0), 2f32.powi(-6));
        assert!(near_width(mean_cost(&[]), 2.0) > 0.0);
    }

    #[test]
    fn bitmap_words_hold_every_node_in_a_power_of_two() {
        for n in [1u32, 31, 32, 33, 7560, 16_384, 65_537] {
            let w = bitmap_words(n);
            assert!(w.is_power_of_two() && w * 32 >= n && (w / 2) * 32 < n.max(33));
        }
    }
}
