//! Branch-free `exp`, `sigmoid` and `tanh` for f32 that the compiler vectorises.
//!
//! `libm`'s `expf`/`tanhf` are scalar calls (≈ 5–15 ns each); the GRU gates need three per
//! hidden unit per step, which made them a fifth of a learner update. These are the Cephes
//! single-precision algorithms (range reduction + minimax polynomial), accurate to a few ulp,
//! written without branches or calls so that a loop over them becomes SIMD code.

const LOG2_E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split in a high part exact in f32 and a low correction (Cephes `C1`, `C2`).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// Inputs are clamped to where `exp` is finite and normal.
const EXP_MAX: f32 = 88.0;
const EXP_MIN: f32 = -87.0;
/// 1.5·2²³.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `e^x`, within ≈ 2 ulp of the exact value on `[-87, 88]` (clamped outside).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(EXP_MIN, EXP_MAX);
    // Round x·log2(e) to the nearest integer k without a `floorf` call: adding 1.5·2²³ pushes
    // the fraction out of the mantissa, whose low bits are then k.
    let shifted = x * LOG2_E + ROUND_MAGIC;
    let k = shifted - ROUND_MAGIC; // k as f32
    let k_int = shifted.to_bits() as i32 - ROUND_MAGIC.to_bits() as i32;
    let r = x - k * LN2_HI - k * LN2_LO; // |r| ≤ ln2 / 2
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e_r = p * r * r + r + 1.0;
    let two_k = f32::from_bits(((k_int + 127) as u32) << 23); // 2^k, k ∈ [-126, 127]
    e_r * two_k
}

/// `1 / (1 + e^{-x})`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh(x)`: Cephes `tanhf` — an odd polynomial for `|x| < 0.625`, else
/// `1 − 2 / (e^{2|x|} + 1)` with the sign of `x`.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs();
    let s = x * x;
    let p = -5.704_988_7e-3;
    let p = p * s + 2.063_908_8e-2;
    let p = p * s - 5.373_971_6e-2;
    let p = p * s + 1.333_144_2e-1;
    let p = p * s - 3.333_328e-1;
    let small = x + x * s * p;
    let large = 1.0 - 2.0 / (exp(2.0 * a) + 1.0);
    let large = large.copysign(x);
    if a < 0.625 {
        small
    } else {
        large
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place (same-sign finite floats).
    fn ulps(a: f32, b: f32) -> u32 {
        if a == b {
            return 0;
        }
        let (ia, ib) = (a.to_bits() as i64, b.to_bits() as i64);
        if (a < 0.0) != (b < 0.0) {
            return u32::MAX;
        }
        (ia - ib).unsigned_abs() as u32
    }

    fn grid(lo: f32, hi: f32, n: usize) -> impl Iterator<Item = f32> {
        (0..=n).map(move |i| lo + (hi - lo) * i as f32 / n as f32)
    }

    #[test]
    fn exp_is_within_a_few_ulp_of_f64() {
        let worst = grid(-87.0, 88.0, 200_000)
            .map(|x| ulps(exp(x), (x as f64).exp() as f32))
            .max()
            .unwrap();
        assert!(worst <= 3, "exp worst {worst} ulp");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(-1000.0) > 0.0 && exp(1000.0).is_finite());
    }

    #[test]
    fn sigmoid_and_tanh_match_f64_closely() {
        let mut worst = (0.0f64, 0.0f64);
        for x in grid(-30.0, 30.0, 200_000) {
            let xd = x as f64;
            let s = 1.0 / (1.0 + (-xd).exp());
            worst.0 = worst.0.max((sigmoid(x) as f64 - s).abs() / s.max(1e-30));
            let t = xd.tanh();
            worst.1 = worst.1.max((tanh(x) as f64 - t).abs() / t.abs().max(1e-30));
        }
        assert!(worst.0 < 1e-6, "sigmoid worst relative error {:e}", worst.0);
        assert!(worst.1 < 1e-6, "tanh worst relative error {:e}", worst.1);
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(100.0), 1.0);
        assert_eq!(tanh(-100.0), -1.0);
        assert_eq!(sigmoid(-1000.0).max(0.0), sigmoid(-1000.0));
        assert!((sigmoid(1000.0) - 1.0).abs() < f32::EPSILON);
    }

    #[test]
    fn tanh_is_odd_and_sigmoid_is_symmetric() {
        for x in grid(-10.0, 10.0, 1_000) {
            assert_eq!(tanh(-x), -tanh(x));
            assert!((sigmoid(x) + sigmoid(-x) - 1.0).abs() < 2.0 * f32::EPSILON);
        }
    }
}
