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
//! [`run`] is the f32 form: each tap a fused multiply-add per lane, in the
//! general loop's order (`ky`, then `kx`, zero-padded columns included), and
//! the general loop's activated store, so its bits are the portable path's.
//! The general loop ([`super::depthwise`]) runs a tap over a whole row at a
//! time with a ring of widened rows that a call of one output row cannot
//! reuse; at 64x128 the Cortex-A76 image spent about 36 M instructions there
//! for 6.6 M multiply-adds. The `fp16-arith` builds have an fp16 form
//! (`fp16_depthwise`) on the same geometry.

#![allow(unsafe_code)]

use core::arch::aarch64::*;
use core::num::NonZeroUsize;

use super::{in_coord, load, store_activated, Conv, Part, TILE};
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

/// The output channels and rows of `part` of the depthwise convolution `p`
/// (which [`applies`]) in f32, the portable path's bits. Not inlined: in the
/// convolution loops' body it was compiled with most of its values on the
/// stack.
#[inline(never)]
pub(super) fn run<I: Element, W: Element, O: Element, R: Rows<O>, const ISA: u8>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let in_plane = p.input[0] * p.input[1] * p.input[2];
    let mut bufs = [[0f32; SPAN]; 3];
    for zy in part.rows.clone() {
        for s in segments(p, zy) {
            for buf in bufs.iter_mut() {
                buf.get_mut(..s.lo).unwrap_or_default().fill(0.0);
                buf.get_mut(s.hi..s.len).unwrap_or_default().fill(0.0);
            }
            for c in part.channels.clone() {
                let taps = w.get(c * 9..c * 9 + 9).ok_or(bad)?;
                let mut acc = [b.and_then(|b| b.get(c)).copied().unwrap_or(0.0); SEG];
                for (ky, (start, buf)) in s.starts.iter().zip(bufs.iter_mut()).enumerate() {
                    let Some(start) = start else { continue };
                    let from = c * in_plane + start + s.src0;
                    let src = x.get(from..from + (s.hi - s.lo)).ok_or(bad)?;
                    load::<I, ISA>(src, buf.get_mut(s.lo..s.hi).unwrap_or_default());
                    let wk = [0, 1, 2].map(|k| taps.get(ky * 3 + k).map_or(0.0, |v| v.to_f32()));
                    if p.stride[2] == 1 {
                        taps_row::<1>(&mut acc, buf, wk, s.nw);
                    } else {
                        taps_row::<2>(&mut acc, buf, wk, s.nw);
                    }
                }
                let line = y.row_mut(c, zy).ok_or(bad)?;
                store_activated::<O, ISA>(p.act, &acc, line.get_mut(s.t0..s.t0 + s.nw).ok_or(bad)?);
            }
        }
    }
    Ok(())
}

/// One input row's three taps `wk` on the vectors holding outputs `..nw`
/// of `acc`, from `buf` (the row's columns the segment reads, at column
/// stride `SX`, 1 or 2): `acc + x * w`, fused, tap by tap.
#[inline(always)]
fn taps_row<const SX: usize>(acc: &mut [f32; SEG], buf: &[f32; SPAN], wk: [f32; 3], nw: usize) {
    // SAFETY: vector `v < SEG / 4` reads `buf` up to `4 v + 6` at stride 1
    // and `8 v + 10` at stride 2, below `SPAN`, and writes `acc[4 v..4 v +
    // 4]`, inside `acc`; NEON is every aarch64 target's.
    unsafe {
        let (w0, w1, w2) = (vdupq_n_f32(wk[0]), vdupq_n_f32(wk[1]), vdupq_n_f32(wk[2]));
        let (a, s) = (acc.as_mut_ptr(), buf.as_ptr());
        for v in 0..nw.div_ceil(4).min(SEG / 4) {
            let mut r = vld1q_f32(a.add(4 * v));
            if SX == 1 {
                let at = s.add(4 * v);
                r = vfmaq_f32(r, vld1q_f32(at), w0);
                r = vfmaq_f32(r, vld1q_f32(at.add(1)), w1);
                r = vfmaq_f32(r, vld1q_f32(at.add(2)), w2);
            } else {
                // Output column t reads buffer columns 2t, 2t + 1, 2t + 2:
                // even, odd, then the next even.
                let at = s.add(8 * v);
                let float32x4x2_t(even, odd) = vld2q_f32(at);
                let float32x4x2_t(next, _) = vld2q_f32(at.add(2));
                r = vfmaq_f32(r, even, w0);
                r = vfmaq_f32(r, odd, w1);
                r = vfmaq_f32(r, next, w2);
            }
            vst1q_f32(a.add(4 * v), r);
        }
    }
}
