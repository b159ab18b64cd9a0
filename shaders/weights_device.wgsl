// Weights source "device" of the solve kernel (prepended to solve.wgsl).
//
// Input: the base cost c0 of every bond (`graph` section off_base_cost, f32
// bits), the realization, its medium's Philox key and noise amplitude (the
// job table entry `item`), the header `lat`. Output: realization k's bond weights in its slice
// of `weights`, bit-identical to `Medium::fill_weights` (src/medium.rs):
//   x = Philox4x32-10([j, k_lo, k_hi, "Bond"], key)[i] for bond 4j + i,
//   v = f32(x >> 8) * 2^-23 - 1   (exact: a 24-bit integer, a power of two,
//                                  and a difference on the same 2^-23 grid),
//   w = c0 * (1 + delta * v)      (two correctly rounded f32 operations).
// Integer arithmetic only for the generator (the 32x32 -> 64 multiply of
// Philox via 16-bit limbs, WGSL has no u64). The product delta * v and the
// weight pass through an integer XOR with a runtime zero (`params.zero`)
// before they are used, so no compiler can contract them into an FMA with
// the following addition (naga emits no NoContraction decorations). The
// weights are stored, and read back after a barrier by the solve, which
// adds each to a distance with a single f32 addition as in the host mode.
//
// Rust side: `GpuOptions::device_weights`; the Params field zero, the
// WorkItem's k, key0, key1 and delta_bits, the GraphHeader's off_base_cost.

@group(0) @binding(2) var<storage, read_write> weights: array<f32>;

const PHILOX_M0: u32 = 0xD2511F53u;
const PHILOX_M1: u32 = 0xCD9E8D57u;
const PHILOX_W0: u32 = 0x9E3779B9u;
const PHILOX_W1: u32 = 0xBB67AE85u;
const STREAM_BONDS: u32 = 0x426F6E64u;

// High word of the 64-bit product a * b, from 16-bit limbs.
fn mulhi(a: u32, b: u32) -> u32 {
    let al = a & 0xFFFFu;
    let ah = a >> 16u;
    let bl = b & 0xFFFFu;
    let bh = b >> 16u;
    let ll = al * bl;
    let lh = al * bh;
    let hl = ah * bl;
    let hh = ah * bh;
    // At most 3 * 0xFFFF: no overflow.
    let mid = (ll >> 16u) + (lh & 0xFFFFu) + (hl & 0xFFFFu);
    return hh + (lh >> 16u) + (hl >> 16u) + (mid >> 16u);
}

fn philox4x32_10(ctr: vec4<u32>, key: vec2<u32>) -> vec4<u32> {
    var c = ctr;
    var k = key;
    for (var round = 0u; round < 10u; round++) {
        if round > 0u {
            k = k + vec2<u32>(PHILOX_W0, PHILOX_W1);
        }
        let lo0 = PHILOX_M0 * c.x;
        let hi0 = mulhi(PHILOX_M0, c.x);
        let lo1 = PHILOX_M1 * c.z;
        let hi1 = mulhi(PHILOX_M1, c.z);
        c = vec4<u32>(hi1 ^ c.y ^ k.x, lo1, hi0 ^ c.w ^ k.y, lo0);
    }
    return c;
}

// One weight from 32 random bits and the bond's base cost.
fn bond_weight(x: u32, c0: f32, delta: f32) -> f32 {
    let v = f32(x >> 8u) * (1.0 / 8388608.0) - 1.0;
    let dv = bitcast<f32>(bitcast<u32>(delta * v) ^ params.zero);
    let xi = 1.0 + dv;
    return bitcast<f32>(bitcast<u32>(c0 * xi) ^ params.zero);
}

// Fills the realization's weights; all invocations, then a barrier (call
// from uniform control flow).
fn weights_prepare(lid: u32, r: u32, wbase: u32) {
    let k_lo = item.k_lo;
    let k_hi = item.k_hi;
    let key = vec2<u32>(item.key0, item.key1);
    let delta = bitcast<f32>(item.delta_bits);
    let nb = lat.bonds;
    let base = lat.off_base_cost;
    for (var j = lid; j < (nb + 3u) / 4u; j += WG_SIZE) {
        let x = philox4x32_10(vec4<u32>(j, k_lo, k_hi, STREAM_BONDS), key);
        let b = 4u * j;
        weights[wbase + b] = bond_weight(x.x, bitcast<f32>(graph[base + b]), delta);
        if b + 1u < nb {
            weights[wbase + b + 1u] = bond_weight(x.y, bitcast<f32>(graph[base + b + 1u]), delta);
        }
        if b + 2u < nb {
            weights[wbase + b + 2u] = bond_weight(x.z, bitcast<f32>(graph[base + b + 2u]), delta);
        }
        if b + 3u < nb {
            weights[wbase + b + 3u] = bond_weight(x.w, bitcast<f32>(graph[base + b + 3u]), delta);
        }
    }
    storageBarrier();
    workgroupBarrier();
}
