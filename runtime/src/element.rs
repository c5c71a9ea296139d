//! Storage element types: fp16 activations, f32 where precision demands, i64 indices.

use half::f16;

/// The element type of the [`TensorData`](crate::TensorData) a probe receives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// IEEE binary16.
    F16,
    /// IEEE binary32.
    F32,
    /// Signed 64-bit integer (TopK indices).
    I64,
}

/// A type a tensor can be stored as. Kernels compute in f32 and convert on
/// load and store.
pub trait Element: bytemuck::Pod + Default + Send + Sync + 'static {
    /// Significant bits of a value widened to f32 (f16: 11, f32: 24; i64:
    /// 24, as it widens to f32). The product of two values whose bits sum to
    /// at most 24 is exact in f32, so rounding it before a sum gives the same
    /// bits as a fused multiply-add.
    const SIGNIFICAND_BITS: u32;

    /// Widen to f32 (exact for f16 and f32).
    fn to_f32(self) -> f32;
    /// Narrow from f32: f16 rounds to nearest even and saturates at ±65504
    /// (so activations never become infinite); i64 truncates toward zero,
    /// saturating (NaN becomes 0).
    fn from_f32(v: f32) -> Self;
    /// Wrap a slice for a [`Probe`](crate::Probe).
    fn probe_data(data: &[Self]) -> crate::TensorData<'_>;

    /// Convert `src` into `dst` element by element (stops at the shorter).
    #[inline]
    fn load(src: &[Self], dst: &mut [f32]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = s.to_f32();
        }
    }

    /// Convert `src` into `dst` element by element (stops at the shorter).
    #[inline]
    fn store(src: &[f32], dst: &mut [Self]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = Self::from_f32(*s);
        }
    }

    /// The elements as fp16 bit patterns when `Self` is f16 (for kernels
    /// that convert with vector instructions), else `None`.
    #[inline]
    fn f16_bits(_: &[Self]) -> Option<&[u16]> {
        None
    }

    /// [`Element::f16_bits`], writable.
    #[inline]
    fn f16_bits_mut(_: &mut [Self]) -> Option<&mut [u16]> {
        None
    }
}

impl Element for f16 {
    const SIGNIFICAND_BITS: u32 = 11;

    #[inline(always)]
    fn to_f32(self) -> f32 {
        // With FEAT_FP16 (e.g. `-C target-cpu=cortex-a76`) `half` converts with
        // one hardware `fcvt`; elsewhere the branch-free bit code. Both are exact.
        #[cfg(all(target_arch = "aarch64", target_feature = "fp16"))]
        {
            f16::to_f32(self)
        }
        #[cfg(not(all(target_arch = "aarch64", target_feature = "fp16")))]
        {
            widen_f16_bits(self.to_bits())
        }
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        // `clamp` keeps NaN as NaN; its bounds are constants, so it cannot panic.
        let v = v.clamp(-65504.0, 65504.0);
        // Round to nearest even either way (the tests compare the bit code with `half`).
        #[cfg(all(target_arch = "aarch64", target_feature = "fp16"))]
        {
            f16::from_f32(v)
        }
        #[cfg(not(all(target_arch = "aarch64", target_feature = "fp16")))]
        {
            f16::from_bits(narrow_f16_bits(v))
        }
    }
    fn probe_data(data: &[Self]) -> crate::TensorData<'_> {
        crate::TensorData::F16(data)
    }
    #[inline]
    fn f16_bits(src: &[Self]) -> Option<&[u16]> {
        bytemuck::try_cast_slice(src).ok()
    }
    #[inline]
    fn f16_bits_mut(dst: &mut [Self]) -> Option<&mut [u16]> {
        bytemuck::try_cast_slice_mut(dst).ok()
    }
}

/// Widen `src` into `dst` (the shorter's length) like [`Element::load`]; in
/// std builds on x86_64 with F16C and on every aarch64 build, fp16 is
/// converted by vector instructions (the same values).
#[inline]
#[allow(unsafe_code)]
pub fn widen_slice<E: Element>(src: &[E], dst: &mut [f32]) {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if let Some(bits) = E::f16_bits(src) {
        if std::is_x86_feature_detected!("f16c") && std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU reports the features the function enables.
            return unsafe { crate::f16c::widen_f16c(bits, dst) };
        }
    }
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    if let Some(bits) = E::f16_bits(src) {
        return crate::f16neon::widen(bits, dst);
    }
    E::load(src, dst)
}

/// Narrow `src` into `dst` (the shorter's length) like [`Element::store`]; in
/// std builds on x86_64 with F16C and on every aarch64 build, fp16 is
/// converted by vector instructions (the same bits for every non-NaN value,
/// after the same saturation).
#[inline]
#[allow(unsafe_code)]
pub fn narrow_slice<E: Element>(src: &[f32], dst: &mut [E]) {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if std::is_x86_feature_detected!("f16c") && std::is_x86_feature_detected!("avx2") {
        if let Some(bits) = E::f16_bits_mut(dst) {
            // SAFETY: the CPU reports the features the function enables.
            return unsafe { crate::f16c::narrow_f16c(src, bits) };
        }
    }
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    if let Some(bits) = E::f16_bits_mut(dst) {
        return crate::f16neon::narrow(src, bits);
    }
    E::store(src, dst)
}

/// f32 -> f16 bits, rounding to nearest even, without branches so that a
/// loop of it vectorises. Equal to `f16::from_f32` for every non-NaN input
/// (overflow gives infinity); NaN gives a quiet NaN.
#[inline(always)]
pub fn narrow_f16_bits(v: f32) -> u16 {
    let x = v.to_bits();
    let sign = (x >> 16) & 0x8000;
    let a = x & 0x7fff_ffff;
    // |v| >= 65536 (or inf / NaN): infinity, or a quiet NaN keeping the top payload bits.
    let big = if a > 0x7f80_0000 { 0x7e00 | ((a >> 13) & 0x3ff) } else { 0x7c00 };
    // |v| < 2^-14: adding 0.5 makes the FPU round at the f16 subnormal ulp
    // (2^-24); the low bits of the sum are then the f16 bits.
    let tiny = (f32::from_bits(a) + 0.5).to_bits().wrapping_sub(0x3f00_0000);
    // Normal: rebias the exponent (127 -> 15) and round the 13 dropped bits
    // to nearest even; a carry into the exponent is the correct result.
    let odd = (a >> 13) & 1;
    let normal = a.wrapping_sub(112 << 23).wrapping_add(0xfff + odd) >> 13;
    let mag = if a >= 0x4780_0000 {
        big
    } else if a < 0x3880_0000 {
        tiny
    } else {
        normal
    };
    (sign | mag) as u16
}

/// Exact f16 -> f32 from the bits, without branches so that a loop of it
/// vectorises (half's software path branches per value; hardware conversion
/// is not in the baseline of x86_64 or Armv7-M). Equal to `f16::to_f32` for
/// every value; NaNs stay NaN with their payload.
#[inline(always)]
pub fn widen_f16_bits(h: u16) -> f32 {
    let h = u32::from(h);
    let sign = (h & 0x8000) << 16;
    let exp = (h >> 10) & 0x1f;
    let man = h & 0x3ff;
    // Normal numbers: rebias the exponent (15 -> 127).
    let normal = ((exp + 112) << 23) | (man << 13);
    // Inf / NaN: all-ones exponent.
    let special = 0x7f80_0000 | (man << 13);
    // Zero and subnormals: man * 2^-24, exact in f32 (integer conversion, no
    // denormal arithmetic).
    let small = (man as f32 * (1.0 / 16_777_216.0)).to_bits();
    // Select with masks, not branches, so that scalar code stays branch-free too.
    let zero = 0u32.wrapping_sub(u32::from(exp == 0));
    let inf = 0u32.wrapping_sub(u32::from(exp == 0x1f));
    let mag = (small & zero) | (special & inf) | (normal & !(zero | inf));
    f32::from_bits(sign | mag)
}

impl Element for f32 {
    const SIGNIFICAND_BITS: u32 = 24;

    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
    fn probe_data(data: &[Self]) -> crate::TensorData<'_> {
        crate::TensorData::F32(data)
    }
}

impl Element for i64 {
    const SIGNIFICAND_BITS: u32 = 24;

    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        // `as` saturates and maps NaN to 0: no UB, no panic.
        v as i64
    }
    fn probe_data(data: &[Self]) -> crate::TensorData<'_> {
        crate::TensorData::I64(data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fp16_stores_saturate_and_keep_nan() {
        assert_eq!(<f16 as Element>::from_f32(1e9).to_f32(), 65504.0);
        assert_eq!(<f16 as Element>::from_f32(-70000.0).to_f32(), -65504.0);
        assert!(<f16 as Element>::from_f32(f32::NAN).is_nan());
        assert_eq!(<f16 as Element>::from_f32(0.1).to_bits(), f16::from_f32(0.1).to_bits());
        assert_eq!(<i64 as Element>::from_f32(f32::NAN), 0);
        assert_eq!(<i64 as Element>::from_f32(-2.7), -2);
    }

    #[test]
    fn bit_narrowing_equals_half() {
        // Every 61st f32 pattern (70 M values, every exponent and sign) plus
        // each f16 rounding boundary and its neighbours.
        let boundaries = (0..=u16::MAX).flat_map(|h| {
            let m = f16::from_bits(h).to_f32().to_bits();
            [m, m.wrapping_add(1 << 12), m.wrapping_add((1 << 12) - 1), m.wrapping_add((1 << 12) + 1)]
        });
        for x in (0..=u32::MAX).step_by(61).chain(boundaries) {
            let v = f32::from_bits(x);
            let want = f16::from_f32(v);
            let got = narrow_f16_bits(v);
            if v.is_nan() {
                assert!(f16::from_bits(got).is_nan(), "{x:#010x}");
            } else {
                assert_eq!(got, want.to_bits(), "{x:#010x} {v:e}");
            }
        }
    }

    #[test]
    fn bit_widening_equals_half_for_every_f16() {
        for bits in 0..=u16::MAX {
            let want = f16::from_bits(bits).to_f32();
            let got = widen_f16_bits(bits);
            if want.is_nan() {
                assert!(got.is_nan(), "{bits:#06x}");
            } else {
                assert_eq!(got.to_bits(), want.to_bits(), "{bits:#06x}");
            }
        }
        let src: [f16; 3] = [f16::from_f32(1.5), f16::from_bits(1), f16::NEG_INFINITY];
        let mut back = [f16::ZERO; 3];
        f16::store(&[1.5, 5.960_464_5e-8, f32::NEG_INFINITY], &mut back);
        assert_eq!(back.map(f16::to_bits), [0x3e00, 1, 0xfbff], "saturating store");
        let mut dst = [0f32; 3];
        f16::load(&src, &mut dst);
        assert_eq!(dst, [1.5, 5.960_464_5e-8, f32::NEG_INFINITY]);
    }
}
