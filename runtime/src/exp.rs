//! `e^x` in f32 without branches, so that loops of it vectorise (the softmax,
//! sigmoid epilogues, the top-2 weights), and with the same bits on every
//! target: only additions, multiplications and bit operations, each rounded
//! once (Rust never contracts them into fused multiply-adds).
//!
//! Range reduction `x = n ln2 + r`, `|r| <= ln2 / 2`, with `ln2` split in two
//! so that `n * ln2_hi` is exact, then a degree-6 polynomial (Cephes' `expf`
//! coefficients) and the exponent bits of `2^n`. Within 2 ulp of the exact
//! value on `[-87.3, 88.7]` (tested against `libm::expf`); below that it
//! returns 0 (libm gives subnormals there, which fp16 storage flushes anyway),
//! above it infinity; NaN stays NaN.

/// `e^x` (see the module documentation for its accuracy).
#[inline(always)]
pub fn expf(x: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding it rounds to an integer (ties to even) in the low bits.
    const ROUND: f32 = 12_582_912.0;
    const LO: f32 = -87.33;
    const HI: f32 = 88.72;
    let c = x.clamp(LO, HI);
    let t = c * LOG2E + ROUND;
    let n = t - ROUND;
    let r = c - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_2e-4;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    // 2^n from the integer in t's low mantissa bits (n in -126..=128 after the clamp).
    let k = (t.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    // Two factors, so that n = 128 (x near 88.72) does not overflow the exponent field.
    let half = k >> 1;
    let s1 = f32::from_bits(((half + 127) as u32) << 23);
    let s2 = f32::from_bits(((k - half + 127) as u32) << 23);
    let v = e * s1 * s2;
    if x.is_nan() {
        x
    } else if x < LO {
        0.0
    } else if x > HI {
        f32::INFINITY
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::expf;

    /// Distance in units in the last place between two positive finite floats.
    fn ulps(a: f32, b: f32) -> u32 {
        a.to_bits().abs_diff(b.to_bits())
    }

    #[test]
    fn within_two_ulp_of_libm() {
        let mut worst = (0, 0.0);
        for i in 0..=2_000_000u32 {
            let x = -87.3 + (88.7 + 87.3) * i as f32 / 2_000_000.0;
            let d = ulps(expf(x), libm::expf(x));
            if d > worst.0 {
                worst = (d, x);
            }
        }
        assert!(worst.0 <= 2, "{} ulp at x = {}", worst.0, worst.1);
        assert_eq!(expf(0.0), 1.0);
        assert_eq!(expf(-100.0), 0.0);
        assert_eq!(expf(100.0), f32::INFINITY);
        assert_eq!(expf(f32::INFINITY), f32::INFINITY);
        assert_eq!(expf(f32::NEG_INFINITY), 0.0);
        assert!(expf(f32::NAN).is_nan());
    }
}
