//! Philox: the counter-based random generator every random number of a run
//! comes from — Philox4x32-10 (Salmon, Moraes, Dror and Shaw, SC'11). A
//! 128-bit counter and a 64-bit key (the master seed) give four 32-bit words;
//! different uses are kept apart by a stream tag in the counter's last word
//! (bond factors in [`crate::engine::medium`], point sets in [`crate::engine::lattice`]).
//! `shaders/weights_device.wgsl` is its WGSL twin for device-side weights.

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

/// Stream tags, the fourth counter word: keeps independent uses apart.
pub(crate) const STREAM_BONDS: u32 = 0x426F_6E64; // "Bond"
pub(crate) const STREAM_LATTICE: u32 = 0x4C61_7474; // "Latt"

#[inline(always)]
fn mulhilo(a: u32, b: u32) -> (u32, u32) {
    let p = u64::from(a) * u64::from(b);
    ((p >> 32) as u32, p as u32)
}

/// Philox4x32 with 10 rounds: four 32-bit outputs for a 128-bit counter and a
/// 64-bit key.
///
/// Always inlined: `Medium::fill_weights` relies on it for its loop to be
/// vectorised across blocks (a call per block runs at a third of the rate).
#[inline(always)]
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

/// The 64-bit master seed as a Philox key.
pub(crate) fn seed_key(seed: u64) -> [u32; 2] {
    [seed as u32, (seed >> 32) as u32]
}

/// Two words derived from (seed, lattice index), for seeding the point-set
/// generator of the isotropic lattice.
pub(crate) fn lattice_key(seed: u64, index: u64) -> [u32; 2] {
    let r = philox4x32(
        [index as u32, (index >> 32) as u32, 0, STREAM_LATTICE],
        seed_key(seed),
    );
    [r[0], r[1]]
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
    fn lattice_keys_differ_by_index_and_seed() {
        assert_ne!(lattice_key(1, 0), lattice_key(1, 1));
        assert_ne!(lattice_key(1, 0), lattice_key(2, 0));
        assert_eq!(lattice_key(5, 3), lattice_key(5, 3));
    }
}
