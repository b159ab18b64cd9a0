//! Medium: the random bond factors of realization k, as a pure function of
//! (seed, k, bond), drawn from the counter-based generator in
//! [`crate::engine::philox`]: any realization can be produced on its own, on any
//! thread or device, without a shared sequential stream.
//!
//! Weights are f32: ξ = 1 + Δ·v with v = (x >> 8)·2⁻²³ − 1 ∈ [−1, 1) exactly
//! representable, then w = c0 · ξ (one multiply). Every operation is a single
//! correctly rounded f32 operation, so the same weights come out of any IEEE
//! machine.

use crate::engine::philox::{STREAM_BONDS, philox4x32, seed_key};
use crate::scenario::Scenario;

/// Maps 32 random bits to v ∈ [−1, 1) exactly (24 significant bits).
#[inline(always)]
pub(crate) fn signed_unit(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 8_388_608.0) - 1.0
}

/// The random medium of one scenario: seed and noise amplitude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Medium {
    key: [u32; 2],
    delta: f32,
}

impl Medium {
    /// The medium described by a validated scenario.
    pub fn new(sc: &Scenario) -> Self {
        Medium {
            key: seed_key(sc.ensemble.seed),
            delta: sc.noise.delta as f32,
        }
    }

    /// Philox key (seed words), for device-side generators.
    pub fn key(&self) -> [u32; 2] {
        self.key
    }

    /// Noise amplitude Δ as f32.
    pub fn delta(&self) -> f32 {
        self.delta
    }

    /// Bond weights w_b = c0_b · ξ_b(k) of realization `k` into `out`.
    ///
    /// Bond b takes word b % 4 of Philox block b / 4. The loop is written one
    /// block at a time so that LLVM's loop vectoriser can run several blocks
    /// side by side (SSE2 `pmuludq` on any x86-64): 2.5–3× the rate of the
    /// hand-laid eight-block form this replaced, which defeated it
    /// (docs/gpu.md §6.1 has the measurements).
    pub fn fill_weights(&self, k: u64, base_cost: &[f32], out: &mut [f32]) {
        assert_eq!(base_cost.len(), out.len());
        let (klo, khi) = (k as u32, (k >> 32) as u32);
        let delta = self.delta;
        let weight = |c: f32, x: u32| c * (1.0 + delta * signed_unit(x));
        let mut c0 = base_cost.chunks_exact(4);
        let mut w = out.chunks_exact_mut(4);
        for (block, (c, o)) in (&mut c0).zip(&mut w).enumerate() {
            let r = philox4x32([block as u32, klo, khi, STREAM_BONDS], self.key);
            for i in 0..4 {
                o[i] = weight(c[i], r[i]);
            }
        }
        let (c, o) = (c0.remainder(), w.into_remainder());
        if !c.is_empty() {
            let block = (base_cost.len() / 4) as u32;
            let r = philox4x32([block, klo, khi, STREAM_BONDS], self.key);
            for ((o, &c), &x) in o.iter_mut().zip(c).zip(&r) {
                *o = weight(c, x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fill_equals_the_generator_bond_by_bond() {
        let sc = Scenario::preset("homogeneous", &[]).unwrap();
        let m = Medium::new(&sc);
        for len in [0usize, 3, 31, 32, 33, 100, 1027] {
            let c0: Vec<f32> = (0..len).map(|i| 0.01 + i as f32 * 1e-3).collect();
            let mut w = vec![0.0; len];
            let k = 0x1_0000_0007;
            m.fill_weights(k, &c0, &mut w);
            for b in 0..len {
                let r = philox4x32(
                    [(b / 4) as u32, k as u32, (k >> 32) as u32, STREAM_BONDS],
                    m.key,
                );
                let xi = 1.0 + m.delta * signed_unit(r[b % 4]);
                assert_eq!(w[b].to_bits(), (c0[b] * xi).to_bits(), "len {len} bond {b}");
            }
        }
    }

    #[test]
    fn signed_unit_covers_minus_one_to_one() {
        assert_eq!(signed_unit(0), -1.0);
        assert_eq!(signed_unit(u32::MAX), 1.0 - 1.0 / 8_388_608.0);
        assert_eq!(signed_unit(0x8000_0000), 0.0);
    }

    #[test]
    fn weights_are_positive_bounded_and_a_pure_function_of_k() {
        let sc = Scenario::preset("homogeneous", &["noise.delta=0.9".into()]).unwrap();
        let m = Medium::new(&sc);
        let c0 = vec![0.25f32; 1001];
        let (mut a, mut b) = (vec![0.0; 1001], vec![0.0; 1001]);
        m.fill_weights(7, &c0, &mut a);
        m.fill_weights(8, &c0, &mut b);
        assert_ne!(a, b);
        let mut again = vec![0.0; 1001];
        m.fill_weights(7, &c0, &mut again);
        assert_eq!(a, again);
        assert!(
            a.iter()
                .all(|&w| w > 0.25 * 0.1 * 0.999 && w < 0.25 * 1.9 * 1.001)
        );
        let mean = a.iter().map(|&w| f64::from(w)).sum::<f64>() / a.len() as f64;
        assert!((mean - 0.25).abs() < 0.02, "{mean}");
    }
}
