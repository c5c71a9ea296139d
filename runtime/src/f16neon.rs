//! fp16 <-> f32 of slices with the Advanced SIMD conversions of every aarch64
//! core (`fcvtl`/`fcvtl2`, `fcvtn`/`fcvtn2`, eight values per pair), instead
//! of one scalar conversion per value. Widening is exact; narrowing saturates
//! at ±65504 like [`crate::Element::from_f32`] and then rounds to nearest
//! even (the rounding mode every aarch64 environment starts with, FPCR.RMode
//! = 0), so both give the bits of the bit code for every non-NaN value. The
//! conversions are written as inline assembly: the intrinsics take the f16
//! vector type, which stable Rust does not have.
#![allow(unsafe_code)]
use core::arch::aarch64::*;
use core::arch::asm;

use half::f16;

use crate::Element;

/// Widen `src` into `dst` (the shorter's length), 8 at a time.
#[inline]
pub fn widen(src: &[u16], dst: &mut [f32]) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    let (mut s, mut d) = (src.chunks_exact(8), dst.chunks_exact_mut(8));
    for (s, d) in (&mut s).zip(&mut d) {
        // SAFETY: both chunks hold 8 elements.
        unsafe {
            let (lo, hi) = widen8(vld1q_u16(s.as_ptr()));
            vst1q_f32(d.as_mut_ptr(), lo);
            vst1q_f32(d.as_mut_ptr().add(4), hi);
        }
    }
    for (d, s) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *d = <f16 as Element>::to_f32(f16::from_bits(*s));
    }
}

/// Narrow `src` into `dst` (the shorter's length), 8 at a time.
#[inline]
pub fn narrow(src: &[f32], dst: &mut [u16]) {
    narrow_mapped(src, dst, |v| v);
}

/// [`narrow`] of `f` of each value, applied to each vector in registers
/// before its conversion (an activation fused into the store).
#[inline]
pub fn narrow_mapped(src: &[f32], dst: &mut [u16], f: impl Fn(f32) -> f32 + Copy) {
    let n = src.len().min(dst.len());
    let (src, dst) = (&src[..n], &mut dst[..n]);
    let ((s, s_rest), (d, d_rest)) = (src.as_chunks::<8>(), dst.as_chunks_mut::<8>());
    for (s, d) in s.iter().zip(d) {
        narrow8::<true>(&s.map(f), d);
    }
    for (d, s) in d_rest.iter_mut().zip(s_rest) {
        *d = <f16 as Element>::from_f32(f(*s)).to_bits();
    }
}

/// Eight fp16 values (bits) widened by one `fcvtl`/`fcvtl2` pair: lanes 0..4
/// and 4..8.
#[inline(always)]
pub(crate) fn widen8(x: uint16x8_t) -> (float32x4_t, float32x4_t) {
    let (lo, hi): (float32x4_t, float32x4_t);
    // SAFETY: the asm only converts registers. `lo` is an `out` operand, so
    // it never shares `x`'s register, which the second instruction still
    // reads.
    unsafe {
        asm!(
            "fcvtl {lo:v}.4s, {x:v}.4h",
            "fcvtl2 {hi:v}.4s, {x:v}.8h",
            x = in(vreg) x, lo = out(vreg) lo, hi = lateout(vreg) hi,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    (lo, hi)
}

/// [`narrow`] of values that are fp16 values already (widened from fp16):
/// `fcvtn` alone converts them exactly, with no saturation first. Used by
/// the fp16-arithmetic kernel (feature `fp16-arith`), tested in every build.
#[inline]
#[cfg_attr(not(all(feature = "fp16-arith", target_feature = "fp16")), allow(dead_code))]
pub fn narrow_exact(src: &[f32], dst: &mut [u16]) {
    let n = src.len().min(dst.len());
    let ((s, s_rest), (d, d_rest)) = (src[..n].as_chunks::<8>(), dst[..n].as_chunks_mut::<8>());
    for (s, d) in s.iter().zip(d) {
        narrow8::<false>(s, d);
    }
    narrow(s_rest, d_rest);
}

/// Lanes `lanes` of the row of `v` that starts at `row`, narrowed in place
/// (rounded to nearest even, without [`narrow`]'s saturation: as in the fp16
/// arithmetic that reads them, a value past ±65504 becomes an infinity;
/// NaN stays NaN): lane `l` (the f32 `v[row + l]`) becomes the fp16 value at
/// u16 index `2 * row + l` of `v`'s memory, the first half of the row's
/// bytes. Front to back, eight lanes at a time, each loaded before anything
/// is stored over it: a lane's u16 slot lies at half its f32 offset from the
/// row's start. The last eight may reach past `lanes.end` (where `v` holds
/// them): slots up to the next multiple of eight get whatever the f32 lanes
/// after the range hold, and f32 lanes below half that multiple may be
/// overwritten. So a row written in pieces (the Winograd transform's tile
/// rows) is narrowed piece by piece in order, each right after it is
/// written: a later piece's values are written after the slots, and its
/// slots narrowed after its values. The fp16-arithmetic Winograd products
/// (feature `fp16-arith`) read their transformed input so, without a second
/// buffer.
#[inline(always)]
#[cfg_attr(not(all(feature = "fp16-arith", target_feature = "fp16")), allow(dead_code))]
pub(crate) fn narrow_in_place(v: &mut [f32], row: usize, lanes: core::ops::Range<usize>) {
    let held = v.len().saturating_sub(row);
    let mut l = lanes.start;
    let base = v.as_mut_ptr();
    while l < lanes.end && l + 8 <= held {
        // SAFETY: f32 lanes `row + l..row + l + 8` lie inside `v` (`row + l +
        // 8 <= v.len()`), and so do u16 indices `2 row + l..2 row + l + 8`
        // (bytes below `4 row + 2 l + 16 <= 4 (row + l + 8)`); u16's
        // alignment divides f32's. `narrow8_at` loads its eight values
        // before it stores.
        unsafe { narrow8_at::<false>(base.add(row + l), base.cast::<u16>().add(2 * row + l)) };
        l += 8;
    }
    while l < lanes.end.min(held) {
        // SAFETY: as above, for the one lane `l`: the f32 is read before its
        // (lower or equal) u16 slot is written.
        unsafe {
            let h = f16::from_f32(base.add(row + l).read()).to_bits();
            base.cast::<u16>().add(2 * row + l).write(h);
        }
        l += 1;
    }
}

/// Eight values narrowed by one `fcvtn`/`fcvtn2` pair, saturated at ±65504
/// first where `SATURATE`.
#[inline(always)]
fn narrow8<const SATURATE: bool>(s: &[f32; 8], d: &mut [u16; 8]) {
    // SAFETY: both arrays hold 8 elements.
    unsafe { narrow8_at::<SATURATE>(s.as_ptr(), d.as_mut_ptr()) }
}

/// [`narrow8`] from and to pointers, which may overlap: all eight values are
/// loaded before the store.
///
/// # Safety
/// `s` must be valid for reading 8 f32 and `d` for writing 8 u16.
#[inline(always)]
unsafe fn narrow8_at<const SATURATE: bool>(s: *const f32, d: *mut u16) {
    // SAFETY: the caller's bounds; the asm only converts registers. `h` is
    // an `out` operand, so it never shares `b`'s register, which the second
    // instruction reads after the first wrote `h`.
    unsafe {
        let (mut a, mut b) = (vld1q_f32(s), vld1q_f32(s.add(4)));
        if SATURATE {
            let (lo, hi) = (vdupq_n_f32(-65504.0), vdupq_n_f32(65504.0));
            // fmax / fmin return NaN when an operand is NaN: NaN stays NaN.
            (a, b) = (vminq_f32(vmaxq_f32(a, lo), hi), vminq_f32(vmaxq_f32(b, lo), hi));
        }
        let h: uint16x8_t;
        asm!(
            "fcvtn {h:v}.4h, {a:v}.4s",
            "fcvtn2 {h:v}.8h, {b:v}.4s",
            a = in(vreg) a, b = in(vreg) b, h = out(vreg) h,
            options(pure, nomem, nostack, preserves_flags),
        );
        vst1q_u16(d, h);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::element::narrow_f16_bits;

    #[test]
    fn every_f16_widens_to_halfs_value() {
        let src: [u16; 1 << 16] = core::array::from_fn(|i| i as u16);
        let mut dst = [0f32; 1 << 16];
        widen(&src, &mut dst);
        for (&h, &v) in src.iter().zip(&dst) {
            let want = f16::from_bits(h).to_f32();
            if want.is_nan() {
                assert!(v.is_nan(), "{h:#06x}");
            } else {
                assert_eq!(v.to_bits(), want.to_bits(), "{h:#06x}");
            }
        }
    }

    #[test]
    fn narrowing_gives_the_bit_codes_bits() {
        // Every f16 rounding boundary and its neighbours (both signs, the
        // saturation bound, infinities, NaNs), plus a stride through all f32,
        // 16 Ki values at a time.
        for chunk in 0..16 {
            let vals: [f32; 1 << 14] = core::array::from_fn(|j| {
                let i = (chunk << 14) + j;
                let m = f16::from_bits((i >> 2) as u16).to_f32().to_bits();
                f32::from_bits(match i & 3 {
                    0 => m.wrapping_add(1 << 12),
                    1 => m.wrapping_add((1 << 12) - 1),
                    2 => m.wrapping_add((1 << 12) + 1),
                    _ => (i as u32).wrapping_mul(16_411),
                })
            });
            let mut got = [0u16; 1 << 14];
            narrow(&vals, &mut got);
            for (&v, &g) in vals.iter().zip(&got) {
                if v.is_nan() {
                    assert!(f16::from_bits(g).is_nan(), "{v:e}");
                } else {
                    assert_eq!(g, narrow_f16_bits(v.clamp(-65504.0, 65504.0)), "{:#010x} {v:e}", v.to_bits());
                }
            }
        }
    }

    #[test]
    fn every_length_converts_every_element_and_nothing_past_it() {
        for n in 0..40 {
            let src: [u16; 40] = core::array::from_fn(|i| f16::from_f32(i as f32 + 0.5).to_bits());
            let mut wide = [-1f32; 41];
            widen(&src[..n], &mut wide[..n]);
            assert!(wide[..n].iter().enumerate().all(|(i, &v)| v == i as f32 + 0.5), "{n}");
            assert!(wide[n..].iter().all(|&v| v == -1.0), "{n}");
            let mut back = [0xffffu16; 41];
            narrow(&wide[..n], &mut back[..n]);
            assert_eq!(&back[..n], &src[..n], "{n}");
            assert!(back[n..].iter().all(|&b| b == 0xffff), "{n}");
        }
    }

    #[test]
    fn exact_narrowing_gives_every_f16_back() {
        let bits: [u16; 1 << 16] = core::array::from_fn(|i| i as u16);
        let mut wide = [0f32; 1 << 16];
        widen(&bits, &mut wide);
        let mut back = [0u16; 1 << 16];
        // 5 values fewer than a whole vector: the scalar tail too.
        narrow_exact(&wide[..(1 << 16) - 5], &mut back[..(1 << 16) - 5]);
        for (i, (&h, &g)) in bits.iter().zip(&back).take((1 << 16) - 5).enumerate() {
            if f16::from_bits(h).is_nan() {
                assert!(f16::from_bits(g).is_nan(), "{i}");
            } else {
                assert_eq!(g, h, "{h:#06x}");
            }
        }
    }

    #[test]
    fn mapped_narrowing_narrows_the_mapped_values() {
        let f = |v: f32| if v < 0.0 { v * 0.25 } else { v.min(3.0) };
        let src: [f32; 40] = core::array::from_fn(|i| i as f32 * 0.37 - 7.0);
        for n in 0..40 {
            let mut got = [0xffffu16; 41];
            narrow_mapped(&src[..n], &mut got[..n], f);
            for (i, (&g, &v)) in got.iter().zip(&src).take(n).enumerate() {
                assert_eq!(g, f16::from_f32(f(v)).to_bits(), "{n} values, value {i}");
            }
            assert!(got[n..].iter().all(|&b| b == 0xffff), "{n}");
        }
    }

    /// Rows narrowed in place piece by piece as the Winograd transform
    /// writes them (tile rows of `n` lanes one after another, each written
    /// and then narrowed, in whole vectors of eight): every u16 slot
    /// `2 row + l` holds the fp16 bits of the row's lane `l` (rounded to
    /// nearest even, past ±65504 an infinity), whatever the pieces' sizes.
    #[test]
    fn narrowing_in_place_keeps_every_lane_of_every_piece() {
        const LANES: usize = 32;
        for n in [1, 3, 5, 8, 11, 16, 32] {
            const ROWS: usize = 4;
            let before: [f32; ROWS * LANES + 8] =
                core::array::from_fn(|i| (i as f32 * 0.37 - 40.0) * if i % 13 == 0 { 4000.0 } else { 1.0 });
            let (mut v, rows) = ([f32::NAN; ROWS * LANES + 8], ROWS);
            // As the transform does: each piece written, then narrowed.
            for row in (0..rows).map(|r| r * LANES) {
                for start in (0..LANES).step_by(n) {
                    let piece = row + start..row + (start + n).min(LANES);
                    v[piece.clone()].copy_from_slice(&before[piece.clone()]);
                    narrow_in_place(&mut v, row, piece.start - row..piece.end - row);
                }
            }
            // Little-endian: u16 slot `i` is the low (even `i`) or high half
            // of f32 `i / 2`.
            let slot = |i: usize| (v[i / 2].to_bits() >> (16 * (i % 2))) as u16;
            for r in 0..rows {
                for l in 0..LANES {
                    let want = f16::from_f32(before[r * LANES + l]).to_bits();
                    assert_eq!(slot(2 * r * LANES + l), want, "pieces of {n}, row {r}, lane {l}");
                }
            }
        }
    }
}
