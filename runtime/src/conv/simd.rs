//! Register-blocked inner kernels of the convolution for full channel blocks.
//!
//! Each keeps the [`OC_BLOCK`] accumulators of one group of lanes in vector
//! registers over all taps of a panel, loading each input vector once per
//! tap and broadcasting the tap's weights. Products and sums are rounded
//! separately, in tap order, exactly as the portable path does, so results
//! are bit-identical to it.

#![allow(unsafe_code)]

use super::{OC_BLOCK, TILE};

/// Defines one kernel from an instruction set's vector type, lane count,
/// load/store of exactly `LANES` f32, broadcast, multiply and add.
macro_rules! block_kernel {
    ($(#[$attr:meta])* $name:ident, $lanes:expr, $vec:ty, $zero:expr, $load:expr, $store:expr, $splat:expr, $mul:expr, $add:expr) => {
        $(#[$attr])*
        pub(super) fn $name(
            acc: &mut [[f32; TILE]; OC_BLOCK],
            flat: &[f32],
            offsets: &[usize],
            weights: &[[f32; OC_BLOCK]],
            n: usize,
        ) {
            const L: usize = $lanes;
            for c in (0..n.div_ceil(L)).map(|c| c * L) {
                let mut r: [$vec; OC_BLOCK] = [$zero; OC_BLOCK];
                for (r, a) in r.iter_mut().zip(acc.iter()) {
                    if let Some(a) = a.get(c..c + L).and_then(|a| <&[f32; L]>::try_from(a).ok()) {
                        *r = $load(a);
                    }
                }
                for (&off, ws) in offsets.iter().zip(weights) {
                    let Some(v) = flat.get(off + c..off + c + L).and_then(|v| <&[f32; L]>::try_from(v).ok()) else {
                        continue;
                    };
                    let v = $load(v);
                    for (r, &w) in r.iter_mut().zip(ws) {
                        *r = $add(*r, $mul($splat(w), v));
                    }
                }
                for (r, a) in r.iter().zip(acc.iter_mut()) {
                    if let Some(a) = a.get_mut(c..c + L).and_then(|a| <&mut [f32; L]>::try_from(a).ok()) {
                        $store(a, *r);
                    }
                }
            }
        }
    };
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
mod x86 {
    use core::arch::x86_64::*;

    /// Load 16 lanes.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn load16(s: &[f32; 16]) -> __m512 {
        // SAFETY: the array holds 16 f32; unaligned loads are allowed.
        unsafe { _mm512_loadu_ps(s.as_ptr()) }
    }
    /// Store 16 lanes.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn store16(s: &mut [f32; 16], v: __m512) {
        // SAFETY: the array holds 16 f32; unaligned stores are allowed.
        unsafe { _mm512_storeu_ps(s.as_mut_ptr(), v) }
    }
    /// Load 8 lanes.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) fn load8(s: &[f32; 8]) -> __m256 {
        // SAFETY: the array holds 8 f32; unaligned loads are allowed.
        unsafe { _mm256_loadu_ps(s.as_ptr()) }
    }
    /// Store 8 lanes.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) fn store8(s: &mut [f32; 8], v: __m256) {
        // SAFETY: the array holds 8 f32; unaligned stores are allowed.
        unsafe { _mm256_storeu_ps(s.as_mut_ptr(), v) }
    }
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
use core::arch::x86_64::{
    __m256, __m512, _mm256_add_ps, _mm256_mul_ps, _mm256_set1_ps, _mm256_setzero_ps, _mm512_add_ps, _mm512_mul_ps,
    _mm512_set1_ps, _mm512_setzero_ps,
};

block_kernel!(
    /// AVX-512F: 16 lanes x 8 channels in 8 zmm registers.
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx512f")]
    block_avx512, 16, __m512, _mm512_setzero_ps(), x86::load16, x86::store16, _mm512_set1_ps, _mm512_mul_ps, _mm512_add_ps
);

block_kernel!(
    /// AVX2: 8 lanes x 8 channels in 8 ymm registers.
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx2")]
    block_avx2, 8, __m256, _mm256_setzero_ps(), x86::load8, x86::store8, _mm256_set1_ps, _mm256_mul_ps, _mm256_add_ps
);

#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
mod arm {
    use core::arch::aarch64::*;

    /// Load 4 lanes.
    #[inline]
    #[target_feature(enable = "neon")]
    pub(super) fn load4(s: &[f32; 4]) -> float32x4_t {
        // SAFETY: the array holds 4 f32.
        unsafe { vld1q_f32(s.as_ptr()) }
    }
    /// Store 4 lanes.
    #[inline]
    #[target_feature(enable = "neon")]
    pub(super) fn store4(s: &mut [f32; 4], v: float32x4_t) {
        // SAFETY: the array holds 4 f32.
        unsafe { vst1q_f32(s.as_mut_ptr(), v) }
    }
}

#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
use core::arch::aarch64::{float32x4_t, vaddq_f32, vdupq_n_f32, vmulq_f32};

block_kernel!(
    /// NEON: 4 lanes x 8 channels in 8 q registers (the baseline of aarch64).
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    #[target_feature(enable = "neon")]
    block_neon, 4, float32x4_t, vdupq_n_f32(0.0), arm::load4, arm::store4, vdupq_n_f32, vmulq_f32, vaddq_f32
);
