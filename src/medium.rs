//! Medium: the random bond factors of realization k, as a pure function of
//! (seed, k, bond). The generator is Philox4x32-10 (Salmon et al., SC'11), a
//! counter-based generator: any realization can be produced on its own, on any
//! thread or device, without a shared sequential stream.
//!
//! Weights are f32: ξ = 1 + Δ·v with v = (x >> 8)·2⁻²³ − 1 ∈ [−1, 1) exactly
//! representable, then w = c0 · ξ (one multiply). Every operation is a single
//! correctly rounded f32 operation, so the same weights come out of any IEEE
//! machine.

use crate::scenario::Scenario;

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

/// Stream tags, the fourth counter word: keeps independent uses apart.
const STREAM_BONDS: u32 = 0x426F_6E64; // "Bond"
const STREAM_LATTICE: u32 = 0x4C61_7474; // "Latt"

#[inline(always)]
fn mulhilo(a: u32, b: u32) -> (u32, u32) {
    let p = u64::from(a) * u64::from(b);
    ((p >> 32) as u32, p as u32)
}

/// Philox4x32 with 10 rounds: four 32-bit outputs for a 128-bit counter and a
/// 64-bit key.
#[inline]
pub fn philox4x32(ctr: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let mut c = ctr;
    let mut k = key;
    for round in 0..10 {
        if round > 0 {
            k[0] = k[0].wrapping_add(W0);
            k[1] = k[1].wrapping_add(W1);
        }
        let (hi0, lo0) = mulhilo(M0, c[0]);
        let (hi1, lo1) = mulhilo(M1, c[2]);
        c = [hi1 ^ c[1] ^ k[0], lo1, hi0 ^ c[3] ^ k[1], lo0];
    }
    c
}

fn seed_key(seed: u64) -> [u32; 2] {
    [seed as u32, (seed >> 32) as u32]
}

/// Two words derived from (seed, lattice index), for seeding the point-set
/// generator of the isotropic lattice.
pub fn philox_key_stream(seed: u64, index: u64) -> [u32; 2] {
    let r = philox4x32(
        [index as u32, (index >> 32) as u32, 0, STREAM_LATTICE],
        seed_key(seed),
    );
    [r[0], r[1]]
}

/// Maps 32 random bits to v ∈ [−1, 1) exactly (24 significant bits).
#[inline(always)]
pub fn signed_unit(x: u32) -> f32 {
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
    /// Bond b takes word b % 4 of Philox block b / 4. Blocks are generated
    /// eight at a time in lane-parallel form so that the compiler can
    /// vectorise the multiplications; the values are those of [`philox4x32`].
    pub fn fill_weights(&self, k: u64, base_cost: &[f32], out: &mut [f32]) {
        assert_eq!(base_cost.len(), out.len());
        let (klo, khi) = (k as u32, (k >> 32) as u32);
        let delta = self.delta;
        let mut c0 = base_cost.chunks_exact(32);
        let mut w = out.chunks_exact_mut(32);
        let mut block = 0u32;
        for (c, o) in (&mut c0).zip(&mut w) {
            let r = philox8(block, klo, khi, self.key);
            for lane in 0..8 {
                for i in 0..4 {
                    let xi = 1.0 + delta * signed_unit(r[i][lane]);
                    o[4 * lane + i] = c[4 * lane + i] * xi;
                }
            }
            block += 8;
        }
        for (j, (c, o)) in c0
            .remainder()
            .chunks(4)
            .zip(w.into_remainder().chunks_mut(4))
            .enumerate()
        {
            let r = philox4x32([block + j as u32, klo, khi, STREAM_BONDS], self.key);
            for i in 0..c.len() {
                o[i] = c[i] * (1.0 + delta * signed_unit(r[i]));
            }
        }
    }
}

/// Eight consecutive Philox blocks (counters `first..first + 8`) of one
/// realization, word-major: `out[word][lane]`.
#[inline]
fn philox8(first: u32, klo: u32, khi: u32, key: [u32; 2]) -> [[u32; 8]; 4] {
    let mut c0: [u32; 8] = std::array::from_fn(|l| first + l as u32);
    let mut c1 = [klo; 8];
    let mut c2 = [khi; 8];
    let mut c3 = [STREAM_BONDS; 8];
    let mut k = key;
    for round in 0..10 {
        if round > 0 {
            k[0] = k[0].wrapping_add(W0);
            k[1] = k[1].wrapping_add(W1);
        }
        for l in 0..8 {
            let p0 = u64::from(M0) * u64::from(c0[l]);
            let p1 = u64::from(M1) * u64::from(c2[l]);
            let (hi0, lo0) = ((p0 >> 32) as u32, p0 as u32);
            let (hi1, lo1) = ((p1 >> 32) as u32, p1 as u32);
            let n0 = hi1 ^ c1[l] ^ k[0];
            let n2 = hi0 ^ c3[l] ^ k[1];
            c0[l] = n0;
            c1[l] = lo1;
            c2[l] = n2;
            c3[l] = lo0;
        }
    }
    [c0, c1, c2, c3]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn philox_matches_the_random123_known_answers() {
        assert_eq!(
            philox4x32([0; 4], [0; 2]),
            [0x6627_e8d5, 0xe169_c58d, 0xbc57_ac4c, 0x9b00_dbd8]
        );
        assert_eq!(
            philox4x32([u32::MAX; 4], [u32::MAX; 2]),
            [0x408f_276d, 0x41c8_3b0e, 0xa20b_c7c6, 0x6d54_51fd]
        );
        assert_eq!(
            philox4x32(
                [0x243f_6a88, 0x85a3_08d3, 0x1319_8a2e, 0x0370_7344],
                [0xa409_3822, 0x299f_31d0]
            ),
            [0xd16c_fe09, 0x94fd_cceb, 0x5001_e420, 0x2412_6ea1]
        );
    }

    #[test]
    fn lane_parallel_fill_equals_the_scalar_generator() {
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
