//! Depthwise 3x3 convolutions in fp16 arithmetic (feature `fp16-arith`,
//! aarch64 with FEAT_FP16), MobileNetV2's layers: eight outputs of a row per
//! vector, each tap one `fmla .8h` on the fp16 input as stored, from the
//! bias (rounded to fp16) in the order `ky`, `kx`, then the activation in
//! fp16 and the store, with no widening, ring or per-tap f32 pass.
//!
//! The geometry (which input rows and columns a segment of an output row
//! reads) and the buffers are [`super::depthwise3x3`]'s, whose f32 form the
//! other aarch64 builds run; here the buffers hold the fp16 input as stored
//! (no widening) and eight lanes take one instruction per tap. At 64x128
//! the Cortex-A76 `fp16-arith` image ran 264.2 M instructions with the f32
//! form and 261.9 M with this one (measured before the two shared their
//! driver, [`depthwise3x3::run`]).
//!
//! A sum of nine taps and the bias rounds to fp16 ten times, under the
//! [`super::fp16_arith::STRETCH`] taps of a stretch that the error model of
//! `fp16-arith` allows for (see the firmware's `FP16_ARITH_REL_L2`). The
//! activation's bounds must be fp16 values, so that clamping the rounded sum
//! is rounding the clamped one. A value past ±65504 becomes an infinity, as
//! in every fp16 sum of this mode. Other activations and element types take
//! the f32 form; other kernels and the portable path the general loop.

#![allow(unsafe_code)]

use core::arch::aarch64::*;
use core::arch::asm;
use core::marker::PhantomData;

use half::f16;

use super::depthwise3x3::{self, Form, Lanes, SEG};
use super::{Activation, Conv, Part};
use crate::parallel::Rows;
use crate::{Element, Error};

/// The activation as fp16 bounds `(lo, hi)` (`Some(None)` for none, which
/// keeps NaN; `hi` infinite for ReLU), or `None` where it is not a clamp by
/// fp16 values.
fn bounds(act: Activation) -> Option<Option<(u16, u16)>> {
    const INF: u16 = 0x7c00;
    let exact = |v: f32| {
        let h = f16::from_f32(v);
        (h.to_f32() == v).then_some(h.to_bits())
    };
    match act {
        Activation::None => Some(None),
        Activation::Relu => Some(Some((0, INF))),
        Activation::Clip(lo, hi) => Some(Some((exact(lo)?, exact(hi)?))),
        Activation::LeakyRelu(_) | Activation::Sigmoid => None,
    }
}

/// Whether [`run`] computes `p`: a layer of [`super::depthwise3x3::applies`]
/// with a clamping activation by fp16 bounds.
pub(super) fn applies(p: &Conv) -> bool {
    super::depthwise3x3::applies(p) && bounds(p.act).is_some()
}

/// The output channels and rows of `part` of the depthwise convolution `p`
/// (which [`applies`]), `None` where an element type is not f16 (then the
/// f32 form runs).
pub(super) fn run<I: Element, W: Element, O: Element, R: Rows<O>>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
) -> Option<Result<(), Error>> {
    let (x, w) = (I::f16_bits(x)?, W::f16_bits(w)?);
    // O is f16 exactly when its empty slice has fp16 bits.
    O::f16_bits_mut(&mut [])?;
    let clamp = bounds(p.act)?;
    Some(depthwise3x3::run(p, part, &mut HalfForm { x, w, b, y, clamp, out: PhantomData }))
}

/// fp16 lanes (as bits), eight per vector, in fp16 arithmetic.
struct F16x8;

impl Lanes for F16x8 {
    type V = u16;
    type Vec = uint16x8_t;
    const N: usize = 8;
    #[inline(always)]
    unsafe fn load(p: *const u16) -> uint16x8_t {
        // SAFETY: the caller's bound.
        unsafe { vld1q_u16(p) }
    }
    #[inline(always)]
    unsafe fn load_pairs(p: *const u16) -> (uint16x8_t, uint16x8_t) {
        // SAFETY: the caller's bound.
        let uint16x8x2_t(even, odd) = unsafe { vld2q_u16(p) };
        (even, odd)
    }
    #[inline(always)]
    unsafe fn store(p: *mut u16, v: uint16x8_t) {
        // SAFETY: the caller's bound.
        unsafe { vst1q_u16(p, v) }
    }
    #[inline(always)]
    fn splat(v: u16) -> uint16x8_t {
        // SAFETY: registers only.
        unsafe { vdupq_n_u16(v) }
    }
    /// `fmla .8h`: fp16 arithmetic, one rounding.
    #[inline(always)]
    fn fma(r: uint16x8_t, x: uint16x8_t, w: uint16x8_t) -> uint16x8_t {
        let mut r = r;
        // SAFETY: registers only; FEAT_FP16 is the build's target feature
        // (this module exists only where its target enables it).
        unsafe {
            asm!(
                "fmla {r:v}.8h, {x:v}.8h, {w:v}.8h",
                r = inout(vreg) r, x = in(vreg) x, w = in(vreg) w,
                options(pure, nomem, nostack, preserves_flags),
            );
        }
        r
    }
}

/// The fp16 form: input and weights as stored, the bias rounded to fp16,
/// the clamp in fp16.
struct HalfForm<'a, O, R> {
    x: &'a [u16],
    w: &'a [u16],
    b: Option<&'a [f32]>,
    y: &'a mut R,
    clamp: Option<(u16, u16)>,
    out: PhantomData<O>,
}

impl<O: Element, R: Rows<O>> Form for HalfForm<'_, O, R> {
    type L = F16x8;
    #[inline(always)]
    fn start(&self, c: usize) -> u16 {
        f16::from_f32(self.b.and_then(|b| b.get(c)).copied().unwrap_or(0.0)).to_bits()
    }
    #[inline(always)]
    fn taps(&self, c: usize, ky: usize) -> [u16; 3] {
        // With one channel per group both weight layouts are `[c, 1, 3, 3]`.
        [0, 1, 2].map(|k| self.w.get(c * 9 + ky * 3 + k).copied().unwrap_or(0))
    }
    #[inline(always)]
    fn copy(&self, from: usize, dst: &mut [u16]) -> bool {
        let Some(src) = self.x.get(from..from + dst.len()) else { return false };
        for (d, s) in dst.iter_mut().zip(src) {
            *d = *s;
        }
        true
    }
    /// Lanes `..nw` of `acc`, clamped to `[lo, hi]` where the form has them
    /// (NaN becomes `lo`, as the f32 path's `max` then `min` do).
    #[inline(always)]
    fn store(&mut self, acc: &[u16; SEG], c: usize, zy: usize, t0: usize, nw: usize) -> Result<(), Error> {
        let bad = Error::Shape { kernel: "conv" };
        let line = self.y.row_mut(c, zy).ok_or(bad)?;
        let dst = O::f16_bits_mut(line).ok_or(bad)?.get_mut(t0..t0 + nw).ok_or(bad)?;
        let (chunks, rest) = dst.as_chunks_mut::<8>();
        let mut last = [0u16; 8];
        for (i, d) in chunks.iter_mut().chain(core::iter::once(&mut last)).enumerate() {
            let Some(v) = acc.get(8 * i..8 * i + 8) else { break };
            // SAFETY: `v` and `d` hold 8 u16; registers otherwise; FEAT_FP16 as above.
            unsafe {
                let mut r = vld1q_u16(v.as_ptr());
                if let Some((lo, hi)) = self.clamp {
                    let (l, h) = (vdupq_n_u16(lo), vdupq_n_u16(hi));
                    asm!(
                        "fmaxnm {r:v}.8h, {r:v}.8h, {l:v}.8h",
                        "fminnm {r:v}.8h, {r:v}.8h, {h:v}.8h",
                        r = inout(vreg) r, l = in(vreg) l, h = in(vreg) h,
                        options(pure, nomem, nostack, preserves_flags),
                    );
                }
                vst1q_u16(d.as_mut_ptr(), r);
            }
        }
        for (d, s) in rest.iter_mut().zip(&last) {
            *d = *s;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use half::f16;

    use crate::conv::depthwise3x3::SEG;
    use crate::conv::{conv, conv_par, run_image_body, Activation, Conv, Part, WeightLayout, PORTABLE};
    use crate::parallel::Planes;
    use crate::testutil::{to_f16, values, Backwards};

    /// A depthwise 3x3 layer of `c` channels on `[d, h, w]` input planes.
    fn layer(c: usize, [d, h, w]: [usize; 3], stride: [usize; 2], pad: [usize; 2], act: Activation) -> Conv {
        let out = |i: usize, s: usize, p: usize| (i + 2 * p - 3) / s + 1;
        Conv {
            batch: 1,
            c_in: c,
            c_out: c,
            groups: c,
            input: [d, h, w],
            output: [d, out(h, stride[0], pad[0]), out(w, stride[1], pad[1])],
            kernel: [1, 3, 3],
            stride: [1, stride[0], stride[1]],
            dilation: [1, 1, 1],
            pad: [0, pad[0], pad[1]],
            act,
            layout: WeightLayout::Blocked,
        }
    }

    /// The kernel's arithmetic in software: from the bias rounded to fp16,
    /// each tap inside the input (`ky`, then `kx`) a multiply-add computed
    /// exactly in f64 (the product of two fp16 values and an fp16 addend of
    /// these magnitudes fit its 53 bits) and rounded once to fp16, as `fmla
    /// .8h` does; then the clamp in fp16.
    fn model(p: &Conv, x: &[f16], w: &[f16], b: Option<&[f32]>) -> Vec<u16> {
        let [d, ih, iw] = p.input;
        let [_, oh, ow] = p.output;
        let mut y = Vec::with_capacity(p.y_len());
        for c in 0..p.c_out {
            for z in 0..d {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut s = f16::from_f32(b.map_or(0.0, |b| b[c]));
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let iy = (oy * p.stride[1] + ky) as isize - p.pad[1] as isize;
                                let ix = (ox * p.stride[2] + kx) as isize - p.pad[2] as isize;
                                if iy < 0 || ix < 0 || iy >= ih as isize || ix >= iw as isize {
                                    continue;
                                }
                                let xv = x[((c * d + z) * ih + iy as usize) * iw + ix as usize].to_f64();
                                let wv = w[c * 9 + ky * 3 + kx].to_f64();
                                s = f16::from_f64(xv.mul_add(wv, s.to_f64()));
                            }
                        }
                        let v = match p.act {
                            Activation::Relu => s.max(f16::ZERO),
                            Activation::Clip(lo, hi) => s.max(f16::from_f32(lo)).min(f16::from_f32(hi)),
                            _ => s,
                        };
                        y.push(v.to_bits());
                    }
                }
            }
        }
        y
    }

    fn bits(v: &[f16]) -> Vec<u16> {
        v.iter().map(|h| h.to_bits()).collect()
    }

    /// The layers give the model's bits for every output: strides 1 and 2
    /// along rows and columns, padding 1 and 0, rows of 1-150 columns (more
    /// than one segment of [`SEG`]), several depth slices, with and without
    /// bias, each activation it takes. The bits differ from the portable
    /// path's (the fp16 path ran) and are the same for any split over tasks.
    #[test]
    fn fp16_depthwise_matches_the_fp16_model_bit_for_bit() {
        let clip = Activation::Clip(0.0, 6.0);
        let cases = [
            (layer(5, [1, 6, 9], [1, 1], [1, 1], clip), true),
            (layer(3, [1, 7, 150], [1, 1], [1, 1], Activation::None), true),
            (layer(4, [1, 8, 131], [2, 2], [1, 1], clip), false),
            (layer(6, [2, 5, 4], [1, 2], [1, 1], Activation::Relu), true),
            (layer(2, [1, 9, 1], [2, 1], [1, 1], clip), true),
            (layer(3, [1, 6, 70], [1, 1], [0, 0], Activation::None), true),
            (layer(7, [1, 4, 8], [1, 2], [0, 1], clip), true),
        ];
        const { assert!(SEG < 150 / 2, "a case spans several segments") };
        let mut differs = false;
        for (i, (p, bias)) in cases.iter().enumerate() {
            assert!(super::applies(p), "case {i}");
            // Values of a few units, so that the sums reach past ReLU6's 6.
            let x = to_f16(&values(80 + i as u64, p.x_len()).iter().map(|v| 4.0 * v).collect::<Vec<_>>());
            let w = to_f16(&values(90 + i as u64, p.w_len()));
            let b = values(100 + i as u64, p.c_out);
            let b = bias.then_some(&b[..]);
            let mut y = vec![f16::ZERO; p.y_len()];
            conv(p, &x, &w, b, &mut y).unwrap();
            let want = model(p, &x, &w, b);
            for (j, (g, m)) in bits(&y).iter().zip(&want).enumerate() {
                assert_eq!(g, m, "case {i}: output {j}: {} != {}", f16::from_bits(*g), f16::from_bits(*m));
            }
            let mut portable = vec![f16::ZERO; p.y_len()];
            let rows = p.output[0] * p.output[1];
            let mut out = Planes::new(&mut portable, 0, rows, p.output[2]);
            let all = Part { channels: 0..p.c_out, rows: 0..rows };
            run_image_body::<f16, f16, f16, _, PORTABLE>(p, &x, &w, b, &mut out, false, all).unwrap();
            differs |= bits(&portable) != bits(&y);
            for tasks in [2, 3, 7] {
                let mut split = vec![f16::ZERO; p.y_len()];
                conv_par(&Backwards(tasks), p, &x, &w, b, &mut split).unwrap();
                assert_eq!(bits(&split), bits(&y), "case {i}: {tasks} tasks");
            }
        }
        assert!(differs, "every case gave the portable path's bits: the fp16 path did not run");
    }

    /// Activations that are not a clamp by fp16 values, and other kernels,
    /// keep the general loop.
    #[test]
    fn fp16_depthwise_leaves_other_layers_to_the_general_loop() {
        let clip = Activation::Clip(0.0, 6.0);
        assert!(!super::applies(&layer(4, [1, 6, 9], [1, 1], [1, 1], Activation::LeakyRelu(0.1))));
        assert!(!super::applies(&layer(4, [1, 6, 9], [1, 1], [1, 1], Activation::Clip(0.0, 6.1))));
        assert!(!super::applies(&Conv { stride: [1, 1, 3], ..layer(4, [1, 6, 9], [1, 1], [1, 1], clip) }));
        assert!(!super::applies(&Conv { kernel: [1, 5, 5], ..layer(4, [1, 6, 9], [1, 1], [1, 1], clip) }));
        assert!(!super::applies(&Conv { dilation: [1, 2, 2], ..layer(4, [1, 6, 9], [1, 1], [1, 1], clip) }));
    }
}
