//! fp16 <-> f32 of slices with the x86_64 conversion instructions (F16C,
//! AVX-512F), for std builds that found them at run time. Widening is exact;
//! narrowing rounds to nearest even after the same saturation at ±65504 as
//! [`crate::Element::from_f32`], so both give the bits of the bit code for
//! every non-NaN value.
#![allow(unsafe_code)]
use core::arch::x86_64::*;

/// Widen `src` into `dst` (the shorter's length), 16 at a time, with tails
/// as in [`by_vectors`]; a slice shorter than 16 goes to [`widen_f16c`].
#[inline]
#[target_feature(enable = "avx512f,f16c")]
pub fn widen_avx512(src: &[u16], dst: &mut [f32]) {
    by_vectors(src, dst, |s, d| widen16(s, d), |s, d| widen_f16c(s, d));
}

/// Widen `src` into `dst` (the shorter's length), 8 at a time, with tails as
/// in [`by_vectors`]; a slice shorter than 8 goes through a zeroed vector.
#[inline]
#[target_feature(enable = "avx2,f16c")]
pub fn widen_f16c(src: &[u16], dst: &mut [f32]) {
    by_vectors(src, dst, |s, d| widen8(s, d), |s, d| through_buffer(s, d, |s, d| widen8(s, d)));
}

/// Narrow `f` of each value of `src` into `dst` (the shorter's length), 16
/// at a time, with tails as in [`by_vectors`]; `f` is applied to each vector
/// in registers before its conversion (an activation fused into the store,
/// or the identity). A slice shorter than 16 goes to [`narrow_mapped_f16c`].
#[inline]
#[target_feature(enable = "avx512f,f16c")]
pub fn narrow_mapped_avx512(src: &[f32], dst: &mut [u16], f: impl Fn(f32) -> f32 + Copy) {
    by_vectors(src, dst, |s, d| narrow16(&s.map(f), d), |s, d| narrow_mapped_f16c(s, d, f));
}

/// Narrow `src` into `dst` (the shorter's length): [`narrow_mapped_f16c`] of
/// the identity.
#[inline]
#[target_feature(enable = "avx2,f16c")]
pub fn narrow_f16c(src: &[f32], dst: &mut [u16]) {
    narrow_mapped_f16c(src, dst, |v| v);
}

/// Narrow `f` of each value of `src` into `dst` (the shorter's length), 8 at
/// a time, with tails as in [`by_vectors`]; `f` is applied to each vector in
/// registers before its conversion (an activation fused into the store, or
/// the identity). A slice shorter than 8 goes through a zeroed vector.
#[inline]
#[target_feature(enable = "avx2,f16c")]
pub fn narrow_mapped_f16c(src: &[f32], dst: &mut [u16], f: impl Fn(f32) -> f32 + Copy) {
    let narrow = |s: &[f32; 8], d: &mut [u16; 8]| narrow8(&s.map(f), d);
    by_vectors(src, dst, narrow, |s, d| through_buffer(s, d, narrow));
}

/// Apply `convert`, one vector of `N` values, over `src` and `dst` (the
/// shorter's length): whole vectors, then a tail as the last `N` again
/// (overlapping, the same values); a slice shorter than `N` goes to `short`.
/// Inlined into each caller, so the closures are compiled with the caller's
/// target features.
#[inline(always)]
fn by_vectors<S, D, const N: usize>(
    src: &[S],
    dst: &mut [D],
    convert: impl Fn(&[S; N], &mut [D; N]),
    short: impl FnOnce(&[S], &mut [D]),
) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    if n < N {
        return short(src, dst);
    }
    for (s, d) in src.chunks_exact(N).zip(dst.chunks_exact_mut(N)) {
        if let (Ok(s), Ok(d)) = (s.try_into(), d.try_into()) {
            convert(s, d);
        }
    }
    if !n.is_multiple_of(N) {
        let s = src.get(n - N..).and_then(|s| s.try_into().ok());
        let d = dst.get_mut(n - N..).and_then(|d| d.try_into().ok());
        if let (Some(s), Some(d)) = (s, d) {
            convert(s, d);
        }
    }
}

/// `convert` of the first `N` or fewer values of `src` into `dst` through
/// zeroed buffers of `N` (for a slice shorter than a vector).
#[inline(always)]
fn through_buffer<S, D, const N: usize>(src: &[S], dst: &mut [D], convert: impl FnOnce(&[S; N], &mut [D; N]))
where
    S: Copy + Default,
    D: Copy + Default,
{
    let (mut s, mut d) = ([S::default(); N], [D::default(); N]);
    s.iter_mut().zip(src).for_each(|(b, v)| *b = *v);
    convert(&s, &mut d);
    dst.iter_mut().zip(d).for_each(|(o, v)| *o = v);
}

/// Widen 16 values.
#[inline]
#[target_feature(enable = "avx512f,f16c")]
fn widen16(s: &[u16; 16], d: &mut [f32; 16]) {
    // SAFETY: both arrays hold 16 elements; unaligned access is allowed.
    unsafe { _mm512_storeu_ps(d.as_mut_ptr(), _mm512_cvtph_ps(_mm256_loadu_si256(s.as_ptr().cast()))) };
}

/// Widen 8 values.
#[inline]
#[target_feature(enable = "avx2,f16c")]
fn widen8(s: &[u16; 8], d: &mut [f32; 8]) {
    // SAFETY: both arrays hold 8 elements; unaligned access is allowed.
    unsafe { _mm256_storeu_ps(d.as_mut_ptr(), _mm256_cvtph_ps(_mm_loadu_si128(s.as_ptr().cast()))) };
}

/// Narrow 16 values, saturating at ±65504.
#[inline]
#[target_feature(enable = "avx512f,f16c")]
fn narrow16(s: &[f32; 16], d: &mut [u16; 16]) {
    let (lo, hi) = (_mm512_set1_ps(-65504.0), _mm512_set1_ps(65504.0));
    // SAFETY: both arrays hold 16 elements; unaligned access is allowed.
    unsafe {
        // max / min return their second operand when one is NaN: NaN stays NaN.
        let v = _mm512_min_ps(hi, _mm512_max_ps(lo, _mm512_loadu_ps(s.as_ptr())));
        let h = _mm512_cvtps_ph::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(v);
        _mm256_storeu_si256(d.as_mut_ptr().cast(), h);
    }
}

/// Narrow 8 values, saturating at ±65504.
#[inline]
#[target_feature(enable = "avx2,f16c")]
fn narrow8(s: &[f32; 8], d: &mut [u16; 8]) {
    let (lo, hi) = (_mm256_set1_ps(-65504.0), _mm256_set1_ps(65504.0));
    // SAFETY: both arrays hold 8 elements; unaligned access is allowed.
    unsafe {
        let v = _mm256_min_ps(hi, _mm256_max_ps(lo, _mm256_loadu_ps(s.as_ptr())));
        _mm_storeu_si128(d.as_mut_ptr().cast(), _mm256_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(v));
    }
}

#[cfg(all(test, feature = "std", target_arch = "x86_64"))]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use half::f16;

    use super::*;
    use crate::Element;

    /// Every length up to three vectors: whole vectors, overlapped tails and
    /// slices shorter than one vector.
    #[test]
    fn every_length_converts_every_element() {
        if !(std::is_x86_feature_detected!("f16c") && std::is_x86_feature_detected!("avx2")) {
            return;
        }
        let avx512 = std::is_x86_feature_detected!("avx512f");
        for n in 0..48 {
            let halves: Vec<u16> = (0..n as u16).map(|i| 0x3c00 + 37 * i).collect();
            let floats: Vec<f32> = halves.iter().map(|&h| f16::from_bits(h).to_f32()).collect();
            let mut wide = std::vec![-1f32; n + 3];
            let mut narrow = std::vec![0xffffu16; n + 3];
            // SAFETY: the CPU reports AVX2 and F16C.
            unsafe { widen_f16c(&halves, &mut wide) };
            assert_eq!(wide[..n], floats[..], "widen_f16c, {n} elements");
            assert_eq!(wide[n..], [-1.0; 3], "widen_f16c wrote past {n}");
            // SAFETY: as above.
            unsafe { narrow_f16c(&floats, &mut narrow) };
            assert_eq!(narrow[..n], halves[..], "narrow_f16c, {n} elements");
            assert_eq!(narrow[n..], [0xffff; 3], "narrow_f16c wrote past {n}");
            if avx512 {
                wide.fill(-1.0);
                narrow.fill(0xffff);
                // SAFETY: the CPU reports AVX-512F and F16C.
                unsafe { widen_avx512(&halves, &mut wide) };
                assert_eq!(wide[..n], floats[..], "widen_avx512, {n} elements");
                assert_eq!(wide[n..], [-1.0; 3], "widen_avx512 wrote past {n}");
                // SAFETY: as above.
                unsafe { narrow_mapped_avx512(&floats, &mut narrow, |v| v) };
                assert_eq!(narrow[..n], halves[..], "narrow_mapped_avx512, {n} elements");
                assert_eq!(narrow[n..], [0xffff; 3], "narrow_mapped_avx512 wrote past {n}");
            }
        }
    }

    /// The mapped narrowing at every length up to three vectors: the bits of
    /// the bit code of each mapped value, nothing written past the slice.
    #[test]
    fn mapped_narrowing_narrows_the_mapped_values() {
        if !(std::is_x86_feature_detected!("f16c") && std::is_x86_feature_detected!("avx2")) {
            return;
        }
        let avx512 = std::is_x86_feature_detected!("avx512f");
        let f = |v: f32| if v < 0.0 { v * 0.25 } else { v.min(3.0) };
        let src: Vec<f32> = (0..48).map(|i| i as f32 * 0.37 - 7.0).collect();
        for n in 0..48 {
            let want: Vec<u16> = src[..n].iter().map(|&v| f16::from_f32(f(v)).to_bits()).collect();
            let mut got = std::vec![0xffffu16; n + 3];
            // SAFETY: the CPU reports AVX2 and F16C.
            unsafe { narrow_mapped_f16c(&src[..n], &mut got, f) };
            assert_eq!(got[..n], want[..], "narrow_mapped_f16c, {n} elements");
            assert_eq!(got[n..], [0xffff; 3], "narrow_mapped_f16c wrote past {n}");
            if avx512 {
                got.fill(0xffff);
                // SAFETY: the CPU reports AVX-512F and F16C.
                unsafe { narrow_mapped_avx512(&src[..n], &mut got, f) };
                assert_eq!(got[..n], want[..], "narrow_mapped_avx512, {n} elements");
                assert_eq!(got[n..], [0xffff; 3], "narrow_mapped_avx512 wrote past {n}");
            }
        }
    }

    #[test]
    fn conversion_instructions_give_the_bits_of_the_bit_code() {
        if !(std::is_x86_feature_detected!("f16c") && std::is_x86_feature_detected!("avx2")) {
            return;
        }
        let avx512 = std::is_x86_feature_detected!("avx512f");
        let halves: Vec<u16> = (0..=u16::MAX).collect();
        let want: Vec<f32> = halves.iter().map(|&h| f16::from_bits(h).to_f32()).collect();
        let mut got = std::vec![0f32; halves.len() + 5];
        // SAFETY: the CPU reports AVX2 and F16C (and AVX-512F for the second call).
        unsafe { widen_f16c(&halves, &mut got) };
        let same = |a: f32, b: f32| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        assert!(got.iter().zip(&want).all(|(a, b)| same(*a, *b)), "widen_f16c");
        if avx512 {
            // SAFETY: as above.
            unsafe { widen_avx512(&halves[3..], &mut got) };
            assert!(got.iter().zip(&want[3..]).all(|(a, b)| same(*a, *b)), "widen_avx512");
        }
        // Every 251st f32 pattern, each f16 rounding boundary and its neighbours, overflow.
        let boundaries = want.iter().flat_map(|m| {
            let m = m.to_bits();
            [m, m.wrapping_add(1 << 12), m.wrapping_add((1 << 12) - 1), m.wrapping_add((1 << 12) + 1)]
        });
        let floats: Vec<f32> = (0..=u32::MAX).step_by(251).chain(boundaries).map(f32::from_bits).collect();
        let want: Vec<u16> = floats.iter().map(|&v| <f16 as Element>::from_f32(v).to_bits()).collect();
        let mut got = std::vec![0u16; floats.len()];
        let same = |a: u16, b: u16| a == b || (f16::from_bits(a).is_nan() && f16::from_bits(b).is_nan());
        // SAFETY: as above.
        unsafe { narrow_f16c(&floats, &mut got) };
        assert!(got.iter().zip(&want).all(|(a, b)| same(*a, *b)), "narrow_f16c");
        if avx512 {
            // SAFETY: as above.
            unsafe { narrow_mapped_avx512(&floats[1..], &mut got, |v| v) };
            assert!(got.iter().zip(&want[1..]).all(|(a, b)| same(*a, *b)), "narrow_mapped_avx512");
        }
    }
}
