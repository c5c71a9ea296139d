//! Depthwise 3x3 layers on aarch64 (MobileNetV2's; their rows are 4-64
//! columns, up to 960 channels, asked for one output row at a time by the
//! streamed pairs), with the work that depends only on the row found once
//! for all channels: [`segments`] gives, per segment of an output row, the
//! input rows and columns it reads. Each channel then copies (widened) only
//! the columns inside its input rows into three buffers whose padding stays
//! zero, and applies the three taps of each row to vectors of outputs. A
//! strided row is split into even and odd columns by the load itself
//! (`ld2`).
//!
//! [`run`] drives a [`Form`] of the arithmetic. [`F32Form`] is the f32 one:
//! each tap a fused multiply-add per lane, in the general loop's order
//! (`ky`, then `kx`, zero-padded columns included), and the general loop's
//! activated store, so its bits are the portable path's.
//! The general loop ([`super::depthwise`]) runs a tap over a whole row at a
//! time with a ring of widened rows that a call of one output row cannot
//! reuse; at 64x128 the Cortex-A76 fp16 image spent about 34 M instructions
//! there for 6.6 M multiply-adds. The `fp16-arith` builds have an fp16 form
//! (`fp16_depthwise`) on the same geometry.

#![allow(unsafe_code)]

use core::arch::aarch64::*;
use core::marker::PhantomData;
use core::num::NonZeroUsize;

use super::{in_coord, load, store_activated, Activation, Conv, Part, TILE};
use crate::parallel::Rows;
use crate::{Element, Error};

/// Outputs of a row computed together.
pub(super) const SEG: usize = TILE;
/// Input columns a segment reads, with the lanes the last vector's loads
/// reach past them: `2 (SEG - 1) + 3` at stride 2, plus 32.
pub(super) const SPAN: usize = 2 * SEG + 32;

/// Whether the layer is one these kernels compute (the caller has checked
/// that it is depthwise): a 3x3 kernel of one depth, no dilation, column
/// stride 1 or 2.
pub(super) fn applies(p: &Conv) -> bool {
    p.kernel == [1, 3, 3]
        && p.dilation == [1, 1, 1]
        && matches!(p.stride[2], 1 | 2)
        && p.stride[0] > 0
        && p.stride[1] > 0
}

/// The input one segment of an output row reads.
pub(super) struct Segment {
    /// First output column.
    pub t0: usize,
    /// Outputs (at most [`SEG`]).
    pub nw: usize,
    /// Where in a channel's plane each kernel row's input row starts (none
    /// where it lies outside the input).
    pub starts: [Option<usize>; 3],
    /// Buffer columns `lo..hi` of `..len` lie inside the input row (the
    /// others are padding, zero); buffer column `lo` is input column
    /// `src0`.
    pub lo: usize,
    /// See `lo`.
    pub hi: usize,
    /// See `lo`.
    pub len: usize,
    /// See `lo`.
    pub src0: usize,
}

/// The segments of output row `zy` (`oz * oh + oy`) of `p`.
pub(super) fn segments(p: &Conv, zy: usize) -> impl Iterator<Item = Segment> + '_ {
    let [id, ih, iw] = p.input;
    let [_, oh, ow] = p.output;
    let [sz, sy, sx] = p.stride;
    let (oz, oy) = NonZeroUsize::new(oh).map_or((0, 0), |oh| (zy / oh, zy % oh));
    let row = |ky: usize| {
        let iz = in_coord(oz, 0, NonZeroUsize::new(sz)?, 1, p.pad[0], id)?;
        let iy = in_coord(oy, ky, NonZeroUsize::new(sy)?, 1, p.pad[1], ih)?;
        Some((iz * ih + iy) * iw)
    };
    let starts = [row(0), row(1), row(2)];
    (0..ow).step_by(SEG).map(move |t0| {
        let nw = SEG.min(ow - t0);
        // Buffer column `j` is input column `first + j`.
        let first = (t0 * sx) as isize - p.pad[2] as isize;
        let len = ((nw - 1) * sx + 3).min(SPAN);
        // min/max, not clamp: 0 <= lo <= hi <= len.
        let lo = (-first).max(0).min(len as isize) as usize;
        let hi = (iw as isize - first).max(lo as isize).min(len as isize) as usize;
        Segment { t0, nw, starts, lo, hi, len, src0: (first + lo as isize) as usize }
    })
}

/// Vectors of one form's values (in the buffers and accumulators) and the
/// fused multiply-add on them.
pub(super) trait Lanes {
    /// A value.
    type V: Copy + Default;
    /// A vector of [`Lanes::N`] values.
    type Vec: Copy;
    /// Values per vector.
    const N: usize;
    /// The vector of `N` values at `p`.
    ///
    /// # Safety
    /// `p` must be valid for reading `N` values.
    unsafe fn load(p: *const Self::V) -> Self::Vec;
    /// The even and the odd ones of the `2 N` values at `p`.
    ///
    /// # Safety
    /// `p` must be valid for reading `2 N` values.
    unsafe fn load_pairs(p: *const Self::V) -> (Self::Vec, Self::Vec);
    /// Store `v` at `p`.
    ///
    /// # Safety
    /// `p` must be valid for writing `N` values.
    unsafe fn store(p: *mut Self::V, v: Self::Vec);
    /// `v` in every lane.
    fn splat(v: Self::V) -> Self::Vec;
    /// `r + x * w` lane by lane, one rounding.
    fn fma(r: Self::Vec, x: Self::Vec, w: Self::Vec) -> Self::Vec;
}

/// One form of the layer: its input, weights and output as the form's
/// values.
pub(super) trait Form {
    /// The form's values and vectors.
    type L: Lanes;
    /// Channel `c`'s accumulators' start (its bias).
    fn start(&self, c: usize) -> <Self::L as Lanes>::V;
    /// Channel `c`'s three taps of kernel row `ky`.
    fn taps(&self, c: usize, ky: usize) -> [<Self::L as Lanes>::V; 3];
    /// The input from flat index `from` into `dst` (its length); false
    /// where the input is shorter.
    fn copy(&self, from: usize, dst: &mut [<Self::L as Lanes>::V]) -> bool;
    /// Outputs `..nw` of `acc` into row `zy` of channel `c` from column `t0`.
    fn store(
        &mut self,
        acc: &[<Self::L as Lanes>::V; SEG],
        c: usize,
        zy: usize,
        t0: usize,
        nw: usize,
    ) -> Result<(), Error>;
}

/// The output channels and rows of `part` of the depthwise convolution `p`
/// (which [`applies`]) in the form `f`. Not inlined: in the convolution
/// loops' body it was compiled with most of its values on the stack.
#[inline(never)]
pub(super) fn run<F: Form>(p: &Conv, part: Part, f: &mut F) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let in_plane = p.input[0] * p.input[1] * p.input[2];
    let zero = <F::L as Lanes>::V::default();
    let mut bufs = [[zero; SPAN]; 3];
    for zy in part.rows.clone() {
        for s in segments(p, zy) {
            for buf in bufs.iter_mut() {
                buf.get_mut(..s.lo).unwrap_or_default().fill(zero);
                buf.get_mut(s.hi..s.len).unwrap_or_default().fill(zero);
            }
            for c in part.channels.clone() {
                let mut acc = [f.start(c); SEG];
                for (ky, (start, buf)) in s.starts.iter().zip(bufs.iter_mut()).enumerate() {
                    let Some(start) = start else { continue };
                    if !f.copy(c * in_plane + start + s.src0, buf.get_mut(s.lo..s.hi).unwrap_or_default()) {
                        return Err(bad);
                    }
                    let wk = f.taps(c, ky);
                    if p.stride[2] == 1 {
                        taps_row::<F::L, 1>(&mut acc, buf, wk, s.nw);
                    } else {
                        taps_row::<F::L, 2>(&mut acc, buf, wk, s.nw);
                    }
                }
                f.store(&acc, c, zy, s.t0, s.nw)?;
            }
        }
    }
    Ok(())
}

/// One input row's three taps `wk` on the vectors holding outputs `..nw`
/// of `acc`, from `buf` (the row's columns the segment reads, at column
/// stride `SX`, 1 or 2): `acc + x * w`, fused, tap by tap.
#[inline(always)]
fn taps_row<L: Lanes, const SX: usize>(acc: &mut [L::V; SEG], buf: &[L::V; SPAN], wk: [L::V; 3], nw: usize) {
    let n = L::N;
    let (w0, w1, w2) = (L::splat(wk[0]), L::splat(wk[1]), L::splat(wk[2]));
    let (a, s) = (acc.as_mut_ptr(), buf.as_ptr());
    for v in 0..nw.div_ceil(n).min(SEG / n) {
        // SAFETY: with `N` of 4 or 8 and `v < SEG / N`, vector `v` reads
        // `buf` up to `N (v + 1) + 2` at stride 1 and `2 N (v + 1) + 2` at
        // stride 2, at most `2 SEG + 2 < SPAN`, and writes `acc[N v..N (v +
        // 1)]`, inside `acc`.
        unsafe {
            let mut r = L::load(a.add(n * v));
            if SX == 1 {
                let at = s.add(n * v);
                r = L::fma(r, L::load(at), w0);
                r = L::fma(r, L::load(at.add(1)), w1);
                r = L::fma(r, L::load(at.add(2)), w2);
            } else {
                // Output column t reads buffer columns 2t, 2t + 1, 2t + 2:
                // even, odd, then the next even.
                let at = s.add(2 * n * v);
                let (even, odd) = L::load_pairs(at);
                let (next, _) = L::load_pairs(at.add(2));
                r = L::fma(r, even, w0);
                r = L::fma(r, odd, w1);
                r = L::fma(r, next, w2);
            }
            L::store(a.add(n * v), r);
        }
    }
}

/// f32 lanes, four per vector (NEON, every aarch64 target's).
pub(super) struct F32x4;

impl Lanes for F32x4 {
    type V = f32;
    type Vec = float32x4_t;
    const N: usize = 4;
    #[inline(always)]
    unsafe fn load(p: *const f32) -> float32x4_t {
        // SAFETY: the caller's bound.
        unsafe { vld1q_f32(p) }
    }
    #[inline(always)]
    unsafe fn load_pairs(p: *const f32) -> (float32x4_t, float32x4_t) {
        // SAFETY: the caller's bound.
        let float32x4x2_t(even, odd) = unsafe { vld2q_f32(p) };
        (even, odd)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: float32x4_t) {
        // SAFETY: the caller's bound.
        unsafe { vst1q_f32(p, v) }
    }
    #[inline(always)]
    fn splat(v: f32) -> float32x4_t {
        // SAFETY: registers only.
        unsafe { vdupq_n_f32(v) }
    }
    #[inline(always)]
    fn fma(r: float32x4_t, x: float32x4_t, w: float32x4_t) -> float32x4_t {
        // SAFETY: registers only.
        unsafe { vfmaq_f32(r, x, w) }
    }
}

/// The f32 form: the input widened, the weights and bias as f32, the
/// general loop's activated store, so the portable path's bits.
pub(super) struct F32Form<'a, I, W, O, R, const ISA: u8> {
    x: &'a [I],
    w: &'a [W],
    b: Option<&'a [f32]>,
    y: &'a mut R,
    act: Activation,
    out: PhantomData<O>,
}

impl<'a, I: Element, W: Element, O: Element, R: Rows<O>, const ISA: u8> F32Form<'a, I, W, O, R, ISA> {
    /// The form of layer `p`'s data.
    pub(super) fn new(p: &Conv, x: &'a [I], w: &'a [W], b: Option<&'a [f32]>, y: &'a mut R) -> Self {
        F32Form { x, w, b, y, act: p.act, out: PhantomData }
    }
}

impl<I: Element, W: Element, O: Element, R: Rows<O>, const ISA: u8> Form for F32Form<'_, I, W, O, R, ISA> {
    type L = F32x4;
    #[inline(always)]
    fn start(&self, c: usize) -> f32 {
        self.b.and_then(|b| b.get(c)).copied().unwrap_or(0.0)
    }
    #[inline(always)]
    fn taps(&self, c: usize, ky: usize) -> [f32; 3] {
        // With one channel per group both weight layouts are `[c, 1, 3, 3]`.
        [0, 1, 2].map(|k| self.w.get(c * 9 + ky * 3 + k).map_or(0.0, |v| v.to_f32()))
    }
    #[inline(always)]
    fn copy(&self, from: usize, dst: &mut [f32]) -> bool {
        let Some(src) = self.x.get(from..from + dst.len()) else { return false };
        load::<I, ISA>(src, dst);
        true
    }
    #[inline(always)]
    fn store(&mut self, acc: &[f32; SEG], c: usize, zy: usize, t0: usize, nw: usize) -> Result<(), Error> {
        let bad = Error::Shape { kernel: "conv" };
        let line = self.y.row_mut(c, zy).ok_or(bad)?;
        store_activated::<O, ISA>(self.act, acc, line.get_mut(t0..t0 + nw).ok_or(bad)?);
        Ok(())
    }
}
