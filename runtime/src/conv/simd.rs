//! Register-blocked inner kernels of the convolution for full channel blocks.
//!
//! Each keeps the [`OC_BLOCK`] accumulators of one or more vectors of lanes in
//! registers over all taps of a panel, loading each input vector once per tap
//! and applying the tap's eight weights to it with fused multiply-adds. The
//! taps are applied in panel order and each step rounds once, exactly as the
//! portable path does with [`crate::fma::mul_add`], so results are
//! bit-identical to it. They read each tap's lanes without a check of their
//! own: [`Reads`] has checked that every offset has a whole tile after it,
//! and no kernel reads past lane [`TILE`] of a tap (`over_lanes!`).

#![allow(unsafe_code)]

use super::{Reads, OC_BLOCK, TILE};

/// The lanes of a tile (`n` rounded up to whole vectors of `lanes`), `vecs`
/// vectors at a time, then (where `vecs` is 4 or more) half as many once,
/// then one at a time: `chunk::<V>(args.., c)` for each first lane `c` (the
/// driver of both kernels below).
macro_rules! over_lanes {
    ($n:expr, $lanes:expr, $vecs:expr, $chunk:ident($($arg:expr),*)) => {{
        const L: usize = $lanes;
        const V: usize = $vecs;
        const H: usize = V / 2;
        let lanes = $n.min(TILE).div_ceil(L) * L;
        let mut c = 0;
        while c + V * L <= lanes {
            $chunk::<V>($($arg,)* c);
            c += V * L;
        }
        if H > 1 && c + H * L <= lanes {
            $chunk::<H>($($arg,)* c);
            c += H * L;
        }
        while c < lanes {
            $chunk::<1>($($arg,)* c);
            c += L;
        }
    }};
}

/// Defines one kernel from an instruction set's target feature, vector type,
/// lane count, vectors kept per channel (`vecs`), load / store of exactly
/// `lanes` f32 and a `tap` function that applies one tap's weights to the
/// accumulators. Lanes are processed `vecs` vectors at a time, the rest of
/// the tile one vector at a time.
macro_rules! block_kernel {
    ($(#[$attr:meta])* $name:ident, $feature:literal, $vec:ty, lanes = $lanes:expr, vecs = $vecs:expr,
     zero = $zero:expr, load = $load:path, store = $store:path, tap = $tap:path) => {
        $(#[$attr])*
        #[target_feature(enable = $feature)]
        pub(super) fn $name(acc: &mut [[f32; TILE]; OC_BLOCK], reads: &Reads, weights: &[[f32; OC_BLOCK]], n: usize) {
            /// Lanes `c..c + V * L` of every channel of the block, over all taps.
            #[inline]
            #[target_feature(enable = $feature)]
            fn chunk<const V: usize>(
                acc: &mut [[f32; TILE]; OC_BLOCK],
                flat: &[f32],
                offsets: &[usize],
                weights: &[[f32; OC_BLOCK]],
                c: usize,
            ) {
                const L: usize = $lanes;
                if c + V * L > TILE {
                    return;
                }
                let mut r: [[$vec; V]; OC_BLOCK] = [[$zero; V]; OC_BLOCK];
                for (r, a) in r.iter_mut().zip(acc.iter()) {
                    let Some(a) = a.get(c..c + V * L) else { continue };
                    for (r, a) in r.iter_mut().zip(a.chunks_exact(L)) {
                        if let Ok(a) = <&[f32; L]>::try_from(a) {
                            *r = $load(a);
                        }
                    }
                }
                // Four taps per iteration (in order): a quarter of the loop control.
                let k = offsets.len().min(weights.len());
                let (offsets, weights) = (offsets.get(..k).unwrap_or_default(), weights.get(..k).unwrap_or_default());
                let ((o4, o1), (w4, w1)) = (offsets.as_chunks::<4>(), weights.as_chunks::<4>());
                for (&[a, b, d, e], [wa, wb, wd, we]) in o4.iter().zip(w4) {
                    apply::<V>(&mut r, flat, a + c, wa);
                    apply::<V>(&mut r, flat, b + c, wb);
                    apply::<V>(&mut r, flat, d + c, wd);
                    apply::<V>(&mut r, flat, e + c, we);
                }
                for (&a, wa) in o1.iter().zip(w1) {
                    apply::<V>(&mut r, flat, a + c, wa);
                }
                for (r, a) in r.iter().zip(acc.iter_mut()) {
                    let Some(a) = a.get_mut(c..c + V * L) else { continue };
                    for (r, a) in r.iter().zip(a.chunks_exact_mut(L)) {
                        if let Ok(a) = <&mut [f32; L]>::try_from(a) {
                            $store(a, *r);
                        }
                    }
                }
            }
            /// One tap on the `V` vectors of lanes from `flat[at..]`, where
            /// `at` is a tap's offset plus `c`, `c + V * L <= TILE`.
            #[inline]
            #[target_feature(enable = $feature)]
            fn apply<const V: usize>(
                r: &mut [[$vec; V]; OC_BLOCK],
                flat: &[f32],
                at: usize,
                ws: &[f32; OC_BLOCK],
            ) {
                const L: usize = $lanes;
                // SAFETY: `at + V * L <= offset + TILE <= flat.len()` (the
                // caller's bound and `Reads::whole`).
                let v = unsafe { flat.get_unchecked(at..at + V * L) };
                let mut x: [$vec; V] = [$zero; V];
                for (x, v) in x.iter_mut().zip(v.chunks_exact(L)) {
                    if let Ok(v) = <&[f32; L]>::try_from(v) {
                        *x = $load(v);
                    }
                }
                $tap(r, &x, ws);
            }
            over_lanes!(n, $lanes, $vecs, chunk(acc, reads.flat, reads.offsets, weights));
        }
    };
}

/// Defines the kernel of a block with one channel (a convolution to one
/// channel, the last of nine): `vecs` vectors of lanes of that channel in
/// registers over all taps, one fused multiply-add per vector and tap with the
/// tap's first weight, `fma(acc, x, w)`.
macro_rules! single_kernel {
    ($(#[$attr:meta])* $name:ident, $feature:literal, $vec:ty, lanes = $lanes:expr, vecs = $vecs:expr,
     zero = $zero:expr, load = $load:path, store = $store:path, fma = $fma:path) => {
        $(#[$attr])*
        #[target_feature(enable = $feature)]
        pub(super) fn $name(acc: &mut [f32; TILE], reads: &Reads, weights: &[[f32; OC_BLOCK]], n: usize) {
            /// Lanes `c..c + V * L` over all taps.
            #[inline]
            #[target_feature(enable = $feature)]
            fn chunk<const V: usize>(
                acc: &mut [f32; TILE],
                flat: &[f32],
                offsets: &[usize],
                weights: &[[f32; OC_BLOCK]],
                c: usize,
            ) {
                const L: usize = $lanes;
                if c + V * L > TILE {
                    return;
                }
                let Some(a) = acc.get_mut(c..c + V * L) else { return };
                let mut r: [$vec; V] = [$zero; V];
                for (r, a) in r.iter_mut().zip(a.chunks_exact(L)) {
                    if let Ok(a) = <&[f32; L]>::try_from(a) {
                        *r = $load(a);
                    }
                }
                for (&off, &[w, ..]) in offsets.iter().zip(weights) {
                    // SAFETY: `c + V * L <= TILE` (checked above) and
                    // `off + TILE <= flat.len()` (`Reads::whole`).
                    let v = unsafe { flat.get_unchecked(off + c..off + c + V * L) };
                    for (r, v) in r.iter_mut().zip(v.chunks_exact(L)) {
                        if let Ok(v) = <&[f32; L]>::try_from(v) {
                            *r = $fma(*r, $load(v), w);
                        }
                    }
                }
                for (r, a) in r.iter().zip(a.chunks_exact_mut(L)) {
                    if let Ok(a) = <&mut [f32; L]>::try_from(a) {
                        $store(a, *r);
                    }
                }
            }
            over_lanes!(n, $lanes, $vecs, chunk(acc, reads.flat, reads.offsets, weights));
        }
    };
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
mod x86 {
    use super::OC_BLOCK;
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
    /// One tap: `r[o][k] = x[k] * w[o] + r[o][k]`, fused.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn tap16<const V: usize>(r: &mut [[__m512; V]; OC_BLOCK], x: &[__m512; V], ws: &[f32; OC_BLOCK]) {
        for (r, &w) in r.iter_mut().zip(ws) {
            let w = _mm512_set1_ps(w);
            for (r, x) in r.iter_mut().zip(x) {
                *r = _mm512_fmadd_ps(*x, w, *r);
            }
        }
    }
    /// `x * w + a`, fused.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn fma16(a: __m512, x: __m512, w: f32) -> __m512 {
        _mm512_fmadd_ps(x, _mm512_set1_ps(w), a)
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
    /// `x * w + a` on 8 lanes, fused.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn fma8(a: __m256, x: __m256, w: f32) -> __m256 {
        _mm256_fmadd_ps(x, _mm256_set1_ps(w), a)
    }
    /// Lanes `c..c + V * 8` of the four channels from `ch` of a block over
    /// all taps, fused: per tap the `V` input vectors are loaded once, and
    /// each weight is broadcast from memory once and multiplied-added into
    /// its channel's `V` accumulators in place (`vfmadd231ps`, the rounding
    /// of `_mm256_fmadd_ps(x, w, r)`). Written out because LLVM, given the
    /// intrinsics, added into the broadcast's register and then copied the
    /// sum back: a register move per multiply-add. With `V = 3` the 12
    /// accumulators, 3 inputs and the broadcast fill the 16 ymm registers.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn half_block<const V: usize>(
        acc: &mut [[f32; super::TILE]; OC_BLOCK / 2],
        flat: &[f32],
        offsets: &[usize],
        weights: &[[f32; OC_BLOCK]],
        ch: usize,
        c: usize,
    ) {
        const { assert!(V >= 1 && V <= 3) };
        if c + V * 8 > super::TILE {
            return;
        }
        let mut r = [[_mm256_setzero_ps(); 3]; OC_BLOCK / 2];
        for (r, a) in r.iter_mut().zip(acc.iter()) {
            let Some(a) = a.get(c..c + V * 8) else { return };
            for (r, a) in r.iter_mut().zip(a.chunks_exact(8)) {
                if let Ok(a) = <&[f32; 8]>::try_from(a) {
                    *r = load8(a);
                }
            }
        }
        let [[a0, b0, d0], [a1, b1, d1], [a2, b2, d2], [a3, b3, d3]] = &mut r;
        for (&off, ws) in offsets.iter().zip(weights) {
            let Some(w) = ws.get(ch..ch + 4) else { continue };
            // SAFETY: `c + V * 8 <= TILE` (checked above) and
            // `off + TILE <= flat.len()` (`Reads::whole`).
            let v = unsafe { flat.get_unchecked(off + c..off + c + V * 8) };
            // SAFETY: `v` holds V * 8 f32 and `w` 4 f32: the loads and
            // broadcasts stay inside them; the instructions are AVX2 / FMA,
            // which this function's target features require; no stack, no
            // flags.
            unsafe {
                match V {
                    3 => {
                        core::arch::asm!(
                            "vmovups {x0}, ymmword ptr [{v}]",
                            "vmovups {x1}, ymmword ptr [{v} + 32]",
                            "vmovups {x2}, ymmword ptr [{v} + 64]",
                            "vbroadcastss {t}, dword ptr [{w}]",
                            "vfmadd231ps {a0}, {x0}, {t}",
                            "vfmadd231ps {b0}, {x1}, {t}",
                            "vfmadd231ps {d0}, {x2}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 4]",
                            "vfmadd231ps {a1}, {x0}, {t}",
                            "vfmadd231ps {b1}, {x1}, {t}",
                            "vfmadd231ps {d1}, {x2}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 8]",
                            "vfmadd231ps {a2}, {x0}, {t}",
                            "vfmadd231ps {b2}, {x1}, {t}",
                            "vfmadd231ps {d2}, {x2}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 12]",
                            "vfmadd231ps {a3}, {x0}, {t}",
                            "vfmadd231ps {b3}, {x1}, {t}",
                            "vfmadd231ps {d3}, {x2}, {t}",
                            v = in(reg) v.as_ptr(),
                            w = in(reg) w.as_ptr(),
                            x0 = out(ymm_reg) _,
                            x1 = out(ymm_reg) _,
                            x2 = out(ymm_reg) _,
                            t = out(ymm_reg) _,
                            a0 = inout(ymm_reg) *a0,
                            a1 = inout(ymm_reg) *a1,
                            a2 = inout(ymm_reg) *a2,
                            a3 = inout(ymm_reg) *a3,
                            b0 = inout(ymm_reg) *b0,
                            b1 = inout(ymm_reg) *b1,
                            b2 = inout(ymm_reg) *b2,
                            b3 = inout(ymm_reg) *b3,
                            d0 = inout(ymm_reg) *d0,
                            d1 = inout(ymm_reg) *d1,
                            d2 = inout(ymm_reg) *d2,
                            d3 = inout(ymm_reg) *d3,
                            options(pure, readonly, nostack, preserves_flags),
                        );
                    }
                    2 => {
                        core::arch::asm!(
                            "vmovups {x0}, ymmword ptr [{v}]",
                            "vmovups {x1}, ymmword ptr [{v} + 32]",
                            "vbroadcastss {t}, dword ptr [{w}]",
                            "vfmadd231ps {a0}, {x0}, {t}",
                            "vfmadd231ps {b0}, {x1}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 4]",
                            "vfmadd231ps {a1}, {x0}, {t}",
                            "vfmadd231ps {b1}, {x1}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 8]",
                            "vfmadd231ps {a2}, {x0}, {t}",
                            "vfmadd231ps {b2}, {x1}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 12]",
                            "vfmadd231ps {a3}, {x0}, {t}",
                            "vfmadd231ps {b3}, {x1}, {t}",
                            v = in(reg) v.as_ptr(),
                            w = in(reg) w.as_ptr(),
                            x0 = out(ymm_reg) _,
                            x1 = out(ymm_reg) _,
                            t = out(ymm_reg) _,
                            a0 = inout(ymm_reg) *a0,
                            a1 = inout(ymm_reg) *a1,
                            a2 = inout(ymm_reg) *a2,
                            a3 = inout(ymm_reg) *a3,
                            b0 = inout(ymm_reg) *b0,
                            b1 = inout(ymm_reg) *b1,
                            b2 = inout(ymm_reg) *b2,
                            b3 = inout(ymm_reg) *b3,
                            options(pure, readonly, nostack, preserves_flags),
                        );
                    }
                    _ => {
                        core::arch::asm!(
                            "vmovups {x0}, ymmword ptr [{v}]",
                            "vbroadcastss {t}, dword ptr [{w}]",
                            "vfmadd231ps {a0}, {x0}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 4]",
                            "vfmadd231ps {a1}, {x0}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 8]",
                            "vfmadd231ps {a2}, {x0}, {t}",
                            "vbroadcastss {t}, dword ptr [{w} + 12]",
                            "vfmadd231ps {a3}, {x0}, {t}",
                            v = in(reg) v.as_ptr(),
                            w = in(reg) w.as_ptr(),
                            x0 = out(ymm_reg) _,
                            t = out(ymm_reg) _,
                            a0 = inout(ymm_reg) *a0,
                            a1 = inout(ymm_reg) *a1,
                            a2 = inout(ymm_reg) *a2,
                            a3 = inout(ymm_reg) *a3,
                            options(pure, readonly, nostack, preserves_flags),
                        );
                    }
                }
            }
        }
        for (r, a) in r.iter().zip(acc.iter_mut()) {
            let Some(a) = a.get_mut(c..c + V * 8) else { return };
            for (r, a) in r.iter().zip(a.chunks_exact_mut(8)) {
                if let Ok(a) = <&mut [f32; 8]>::try_from(a) {
                    store8(a, *r);
                }
            }
        }
    }
}

block_kernel!(
    /// AVX-512F: 2 x 16 lanes x 8 channels in 16 zmm registers.
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    block_avx512, "avx512f", core::arch::x86_64::__m512, lanes = 16, vecs = 2,
    zero = core::arch::x86_64::_mm512_setzero_ps(), load = x86::load16, store = x86::store16, tap = x86::tap16
);

/// AVX2 + FMA: each half of the block's channels over 3 x 8 lanes at a time
/// (12 accumulators), then pairs of vectors, a lone vector only in a tile of
/// 8 lanes, so each broadcast weight serves two or three multiply-adds and
/// each input vector four. Tiles of 32 lanes (every Winograd chunk of 32
/// tiles) so run two pairs instead of a triple and a single: at 256x512 on a
/// Zen 3 EPYC, one thread, the per-step minima of ten alternating probed
/// runs summed to 381.2 ms before and 353.8 after. With all 8
/// channels over one vector (a broadcast per multiply-add), a 3x3 64->64
/// convolution at 128x256 on an AVX2-only AMD EPYC took 95 ms; this way, 81.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma")]
pub(super) fn block_avx2(acc: &mut [[f32; TILE]; OC_BLOCK], reads: &Reads, weights: &[[f32; OC_BLOCK]], n: usize) {
    let (flat, offsets) = (reads.flat, reads.offsets);
    const HALF: usize = OC_BLOCK / 2;
    let lanes = n.min(TILE).div_ceil(8) * 8;
    let (lo, hi) = acc.split_at_mut(HALF);
    for (h, a) in [lo, hi].into_iter().enumerate() {
        let Ok(a) = <&mut [[f32; TILE]; HALF]>::try_from(a) else { return };
        let mut c = 0;
        // Three vectors at a time while that leaves no lone vector: a rest
        // of 32 lanes runs as two pairs (8 independent multiply-adds per
        // broadcast chain, as many as two FMA pipes of latency four need),
        // not as three and one (whose lone vector keeps four).
        while c + 24 <= lanes && lanes - c != 32 {
            x86::half_block::<3>(a, flat, offsets, weights, h * HALF, c);
            c += 24;
        }
        while c + 16 <= lanes {
            x86::half_block::<2>(a, flat, offsets, weights, h * HALF, c);
            c += 16;
        }
        if c < lanes {
            x86::half_block::<1>(a, flat, offsets, weights, h * HALF, c);
        }
    }
}

#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
mod arm {
    use super::OC_BLOCK;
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
    /// `x * w + a` on 4 lanes, fused.
    #[inline]
    #[target_feature(enable = "neon")]
    pub(super) fn fma4(a: float32x4_t, x: float32x4_t, w: f32) -> float32x4_t {
        vfmaq_n_f32(a, x, w)
    }
    /// One tap: the eight weights in two registers, each applied by lane
    /// (`fmla v.4s, v.4s, w.s[i]`, fused), so no broadcast is needed.
    #[inline]
    #[target_feature(enable = "neon")]
    pub(super) fn tap4<const V: usize>(
        r: &mut [[float32x4_t; V]; OC_BLOCK],
        x: &[float32x4_t; V],
        ws: &[f32; OC_BLOCK],
    ) {
        const { assert!(OC_BLOCK == 8) };
        // SAFETY: `ws` holds 8 f32 (asserted above): elements 0..4 and 4..8.
        let (lo, hi) = unsafe { (vld1q_f32(ws.as_ptr()), vld1q_f32(ws.as_ptr().add(4))) };
        let [r0, r1, r2, r3, r4, r5, r6, r7] = r;
        macro_rules! lane {
            ($r:ident, $w:ident, $i:literal) => {
                for (a, x) in $r.iter_mut().zip(x) {
                    *a = vfmaq_laneq_f32::<$i>(*a, *x, $w);
                }
            };
        }
        lane!(r0, lo, 0);
        lane!(r1, lo, 1);
        lane!(r2, lo, 2);
        lane!(r3, lo, 3);
        lane!(r4, hi, 0);
        lane!(r5, hi, 1);
        lane!(r6, hi, 2);
        lane!(r7, hi, 3);
    }
}

block_kernel!(
    /// NEON: 2 x 4 lanes x 8 channels in 16 of the 32 q registers (the
    /// baseline of aarch64).
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    block_neon, "neon", core::arch::aarch64::float32x4_t, lanes = 4, vecs = 2,
    zero = core::arch::aarch64::vdupq_n_f32(0.0), load = arm::load4, store = arm::store4, tap = arm::tap4
);

single_kernel!(
    /// AVX-512F, one channel: 4 x 16 lanes.
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    single_avx512, "avx512f", core::arch::x86_64::__m512, lanes = 16, vecs = 4,
    zero = core::arch::x86_64::_mm512_setzero_ps(), load = x86::load16, store = x86::store16, fma = x86::fma16
);

single_kernel!(
    /// AVX2 + FMA, one channel: 4 x 8 lanes (8 x 8, a whole tile, timed the
    /// same on a Zen 3 EPYC: the 3D transposed convolution to one channel at
    /// 256x512 took 14.8-16.0 ms either way).
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    single_avx2, "avx2,fma", core::arch::x86_64::__m256, lanes = 8, vecs = 4,
    zero = core::arch::x86_64::_mm256_setzero_ps(), load = x86::load8, store = x86::store8, fma = x86::fma8
);

single_kernel!(
    /// NEON, one channel: 4 x 4 lanes (8 x 4 ran 0.5 % more instructions on
    /// the Cortex-A76 image at 64x128, whose one-channel tiles are narrow).
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    single_neon, "neon", core::arch::aarch64::float32x4_t, lanes = 4, vecs = 4,
    zero = core::arch::aarch64::vdupq_n_f32(0.0), load = arm::load4, store = arm::store4, fma = arm::fma4
);
