//! Pointwise convolutions (1x1x1 kernel, stride 1, no padding, one group: the
//! projections of the inverted residuals and, where rows are narrow, their
//! expansions; see [`applies`] for which): a matrix product over the pixels, so a
//! tile is [`TILE`] consecutive pixels of the flattened plane, across row
//! ends, and an output row narrower than a tile (16 or 32 columns at the
//! coarse scales) does not leave most of the lanes idle. Each tile's input
//! channels are widened [`CHUNK`] at a time into one panel that every channel
//! block of up to [`SUPER`] reads in the register kernels, without the
//! general loop's per-row tap lists, phases and flushes.
//!
//! The taps (the input channels) are applied in the general loop's order
//! with the same rounding, so the bits are the same.

use core::num::NonZeroUsize;

use super::{
    apply_half, apply_taps, half_rows, half_weights, init_block, load, store, store_activated, Conv, Layout, Part,
    Reads, Run, FP16_ARITH, OC_BLOCK, SUPER, TILE,
};
use crate::parallel::Rows;
use crate::{Element, Error};

/// Input channels widened into one panel (8 KiB of f32).
pub(super) const CHUNK: usize = 32;

/// Weights (input channel, block) of one super-block widened once per call
/// on the x86_64 hosts (64 KiB of stack), where an fp16 value is widened by
/// a vector conversion per 8 and each tile would otherwise widen them again;
/// the firmware targets widen per tile, as before.
const WEIGHT_CACHE: usize = if super::X86_HOST { 2048 } else { 0 };

/// Whether [`run`] computes `p`: a (non-transposed) convolution with a
/// 1x1x1 kernel, unit stride, no padding and one group, that has at most as
/// many output channels as input channels, rows narrower than a tile, or
/// (on the x86_64 hosts) the weights of a super-block within
/// [`WEIGHT_CACHE`], or (with fp16 arithmetic) every one: its fp16
/// stretches are [`CHUNK`] input channels whatever the rows, so a layer computed
/// in row windows (the streamed pair) gives the bits of the whole layer.
/// Without that cache the general loop was faster for the
/// expansions of wide rows (one AVX-512 core, best of 30: 24->144 at 64x128
/// 0.99 against 1.28 ms, 16->96 at 128x256 2.8 against 5.4 ms; 32->192 at
/// 32x64 0.38 against 0.44), where this kernel won on narrow rows (160->960
/// at 8x16 0.53 against 0.94, 96->576 at 16x32 0.82 against 1.22) and on the
/// projections (32->16 at 128x256 0.55-0.67 against 0.79, 576->96 at 16x32
/// 0.66-0.72 against 0.83, 960->160 at 8x16 0.48 against 0.92). With it
/// (stop 48, one AVX2 core, best of 20 in three alternating rounds, general
/// loop against this kernel), the expansions of the 384x1248 network: 16->96
/// at 192x624 12.3-13.6 against 11.0-12.3 ms, 24->144 at 96x312 5.8-6.0
/// against 5.0-5.1, 32->192 at 48x156 2.1-2.4 against 1.6-1.7, 64->384 at
/// 24x78 2.1-2.3 against 1.5-1.6; callgrind: 127.2 against 113.7, 64.4
/// against 54.1, 26.0 against 20.9 and 25.6 against 18.6 M instructions.
pub(super) const fn applies(p: &Conv, transposed: bool) -> bool {
    !transposed
        && p.groups == 1
        && p.kernel[0] == 1
        && p.kernel[1] == 1
        && p.kernel[2] == 1
        && p.stride[0] == 1
        && p.stride[1] == 1
        && p.stride[2] == 1
        && p.pad[0] == 0
        && p.pad[1] == 0
        && p.pad[2] == 0
        && p.input[0] == p.output[0]
        && p.input[1] == p.output[1]
        && p.input[2] == p.output[2]
        && (p.c_in >= p.c_out || p.output[2] < TILE || cache_fits(p) || FP16_ARITH)
}

/// Whether the weights of every super-block of `p` fit [`WEIGHT_CACHE`].
const fn cache_fits(p: &Conv) -> bool {
    let blocks = p.c_out.div_ceil(OC_BLOCK);
    let per_super = if blocks < SUPER { blocks } else { SUPER };
    per_super * p.c_in <= WEIGHT_CACHE
}

/// The output channels and rows of `part`, as a product of the weights with
/// the part's pixels.
#[inline(always)]
pub(super) fn run<I: Element, W: Element, O: Element, R: Rows<O>, const ISA: u8>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let ow = NonZeroUsize::new(p.output[2]).ok_or(bad)?;
    let plane = p.output[0] * p.output[1] * ow.get();
    let lay = Layout { layout: p.layout, transposed: false, cin_g: p.c_in, cout_g: p.c_out, ksize: 1 };
    let mut panel = [[0f32; TILE]; CHUNK];
    let mut offsets = [0usize; CHUNK];
    // A block's fp16 weights for the fp16-arithmetic kernel (none in other builds).
    let mut ws16 = [[0u16; OC_BLOCK]; if FP16_ARITH { CHUNK } else { 0 }];
    // Rows widened from fp16 narrow back exactly.
    let exact = I::SIGNIFICAND_BITS <= 11;
    // The panel as fp16 bits for the fp16-arithmetic kernel (none in other builds).
    let mut half = [0u16; if FP16_ARITH { CHUNK * TILE } else { 0 }];
    for (i, o) in offsets.iter_mut().enumerate() {
        *o = i * TILE;
    }
    let mut ws = [[0f32; OC_BLOCK]; CHUNK];
    // The weights of a super-block, widened once for all its tiles where they fit.
    let mut cache = [[0f32; OC_BLOCK]; WEIGHT_CACHE];
    // Each tile reads 128 B from each of up to 32 channel planes, more
    // streams than the hardware prefetchers follow: on large inputs the
    // widening loads waited on memory. Asking for the next tile's lines
    // took, on one AVX2 core (minima of 8), 32->16 at 24x48x156 from 8.2 to
    // 5.9 ms and 144->24 at 96x312 from 5.6 to 4.0 ms; an input in L2
    // (960->160 at 12x39) gained nothing, hence [`crate::prefetch::worth`].
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    let prefetch = crate::prefetch::worth(x);
    let mut acc = [[[0f32; TILE]; OC_BLOCK]; SUPER];
    let (first, last) = (part.rows.start * ow.get(), part.rows.end * ow.get());
    for sb in part.channels.clone().step_by(OC_BLOCK * SUPER) {
        let sb_end = part.channels.end.min(sb + OC_BLOCK * SUPER);
        let blocks = (sb_end - sb).div_ceil(OC_BLOCK);
        let cached = blocks * p.c_in <= WEIGHT_CACHE;
        if cached {
            let all = [Run { first: 0, len: p.c_in, linear: 0 }];
            for (j, ws) in cache.chunks_exact_mut(p.c_in.max(1)).enumerate().take(blocks) {
                let oc0 = sb + j * OC_BLOCK;
                lay.widen_taps::<W, ISA>(w, (0, oc0, OC_BLOCK.min(sb_end - oc0)), &all, ws);
            }
        }
        // Every block of the super-block full and fp16-arithmetic: see
        // [`half_in_place`].
        let direct = FP16_ARITH && !cached && (sb_end - sb).is_multiple_of(OC_BLOCK) && I::f16_bits(x).is_some();
        for q0 in (first..last).step_by(TILE) {
            let n = TILE.min(last - q0);
            for (j, a) in acc.iter_mut().enumerate().take(blocks) {
                let oc0 = sb + j * OC_BLOCK;
                init_block(a, b, oc0, OC_BLOCK.min(sb_end - oc0), n);
            }
            for c0 in (0..p.c_in).step_by(CHUNK) {
                let k = CHUNK.min(p.c_in - c0);
                if direct {
                    // The fp16-arithmetic kernel reads the input's rows where they
                    // are: no widened panel and no narrowed copy of it.
                    let input = (I::f16_bits(x).unwrap_or_default(), plane);
                    if half_in_place(&lay, w, input, (c0, q0, k), (sb, blocks), &mut acc, &mut ws16, n) {
                        continue;
                    }
                }
                for (i, row) in panel.iter_mut().enumerate().take(k) {
                    let at = (c0 + i) * plane + q0;
                    let src = x.get(at..at + n).ok_or(bad)?;
                    #[cfg(all(feature = "std", target_arch = "x86_64"))]
                    if prefetch {
                        crate::prefetch::lines(x, at + TILE, TILE);
                    }
                    load::<I, ISA>(src, row.get_mut(..n).unwrap_or_default());
                }
                let used = half_rows(panel.get(..k).unwrap_or_default(), n.div_ceil(8) * 8, exact, &mut half);
                // One fp16 stretch per chunk of input channels.
                let ends = [k];
                let reads =
                    Reads::new(panel.as_flattened(), offsets.get(..k).unwrap_or_default()).with_half(used, &ends);
                let taps = [Run { first: 0, len: k, linear: c0 }];
                for (j, a) in acc.iter_mut().enumerate().take(blocks) {
                    let oc0 = sb + j * OC_BLOCK;
                    if reads.fp16() {
                        if let Some(ws16) = half_weights(&lay, w, (0, oc0), (&taps, k), cached, &mut ws16) {
                            apply_half(a, &reads, ws16, n);
                            continue;
                        }
                    }
                    let nb = OC_BLOCK.min(sb_end - oc0);
                    let ws = if cached {
                        let at = j * p.c_in + c0;
                        cache.get(at..at + k).unwrap_or_default()
                    } else {
                        let ws = ws.get_mut(..k).unwrap_or_default();
                        lay.widen_taps::<W, ISA>(w, (0, oc0, nb), &taps, ws);
                        ws
                    };
                    apply_taps::<I, W, ISA>(a, &reads, ws, nb, n);
                }
            }
            let at = (q0 / ow, q0 % ow);
            for (j, a) in acc.iter().enumerate().take(blocks) {
                let oc0 = sb + j * OC_BLOCK;
                store_tile::<O, R, ISA>(a, y, p, (oc0, OC_BLOCK.min(sb_end - oc0)), at, n, ow)?;
            }
        }
    }
    Ok(())
}

/// The chunk of `k` input channels from `c0` of the fp16 input `bits`
/// (planes of `plane` pixels), pixels from `q0`, applied to the `blocks` full blocks of
/// the super-block at channel `sb` by the fp16-arithmetic kernel, reading the
/// rows in place (the same fp16 values that the panel would hold narrowed
/// back exactly; the lanes past `n` that the kernel computes are other
/// pixels' and never stored). False, with nothing done, where a row's tile
/// would reach past the input or the weights are not fp16 as stored: the
/// caller then builds the panel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn half_in_place<W: Element>(
    lay: &Layout,
    w: &[W],
    (bits, plane): (&[u16], usize),
    (c0, q0, k): (usize, usize, usize),
    (sb, blocks): (usize, usize),
    acc: &mut [[[f32; TILE]; OC_BLOCK]; SUPER],
    ws16: &mut [[u16; OC_BLOCK]],
    n: usize,
) -> bool {
    let first = c0 * plane + q0;
    let mut offsets = [0usize; CHUNK];
    for (i, o) in offsets.iter_mut().enumerate().take(k) {
        *o = first + i * plane;
    }
    let offsets = offsets.get(..k).unwrap_or_default();
    let ends = [k];
    let most = first + k.saturating_sub(1) * plane;
    let reads = Reads::with_most(&[], offsets, most).with_half(bits, &ends);
    if !reads.fp16() {
        return false;
    }
    let taps = [Run { first: 0, len: k, linear: c0 }];
    // The last block's weights end past every other's: where they are
    // there, every block's are, and no accumulator is touched otherwise.
    let last = sb + blocks.saturating_sub(1) * OC_BLOCK;
    if half_weights(lay, w, (0, last), (&taps, k), false, ws16).is_none() {
        return false;
    }
    for (j, a) in acc.iter_mut().enumerate().take(blocks) {
        if let Some(ws) = half_weights(lay, w, (0, sb + j * OC_BLOCK), (&taps, k), false, ws16) {
            apply_half(a, &reads, ws, n);
        }
    }
    true
}

/// Apply the activation to lanes `..n` of the `nb` channels of `acc` and
/// store them at `n` pixels from `(row, col)` on of channels `oc0..`, row
/// piece by row piece.
#[inline(always)]
fn store_tile<O: Element, R: Rows<O>, const ISA: u8>(
    acc: &[[f32; TILE]; OC_BLOCK],
    y: &mut R,
    p: &Conv,
    (oc0, nb): (usize, usize),
    (row, col): (usize, usize),
    n: usize,
    ow: NonZeroUsize,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    if col + n <= ow.get() {
        // The tile is one row piece: the activation in the store.
        for (o, a) in acc.iter().enumerate().take(nb) {
            let dst = y.row_mut(oc0 + o, row).ok_or(bad)?.get_mut(col..col + n).ok_or(bad)?;
            store_activated::<O, ISA>(p.act, a, dst);
        }
        return Ok(());
    }
    let mut out = [0f32; TILE];
    for (o, a) in acc.iter().enumerate().take(nb) {
        p.act.apply_all(a, &mut out, n);
        let (mut lane, mut row, mut col) = (0, row, col);
        while lane < n {
            let len = (ow.get() - col).min(n - lane);
            let line = y.row_mut(oc0 + o, row).ok_or(bad)?;
            let dst = line.get_mut(col..col + len).ok_or(bad)?;
            store::<O, ISA>(out.get(lane..lane + len).unwrap_or_default(), dst);
            (lane, row, col) = (lane + len, row + 1, 0);
        }
    }
    Ok(())
}
