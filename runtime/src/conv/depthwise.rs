//! Depthwise convolutions (one input and one output channel per group, as in
//! MobileNetV2's 3x3 layers): one channel at a time, from each converted input
//! row straight into one tile of accumulators, without the general loop's
//! channel blocks, panel and eight-wide weight vectors, of which a depthwise
//! group would use one lane. On the x86_64 hosts (where an fp16 value is
//! widened in software) a channel's weights are widened once per call, not
//! once per tile and row.
//! The taps are applied in the general loop's order (`kz`, `ky`, `kx`) with
//! the same rounding, so the bits are the same.

use core::num::NonZeroUsize;

use super::{fma_row, gather, in_coord, load, store, Conv, Part, Span, HALO, ROW, TILE};
use crate::parallel::Rows;
use crate::{Element, Error};

/// Taps of a channel widened once for all its tiles (more, as in a 7x7x7
/// kernel, are widened where they are used). Only on the x86_64 hosts: on
/// the firmware targets, whose rows are narrow and whose pairs call this once
/// per output row, it did not pay (at 64x128: +0.07 % on the Cortex-M7, +1 %
/// on the Cortex-A76, whose `fcvt` widens a weight in one instruction; on the
/// Cortex-A53 +0.02 % or -0.14 % depending on the rest of the build).
const WIDE_TAPS: usize = if super::X86_HOST { 32 } else { 0 };

/// Widened input rows kept for the next output row: a 3-tall kernel's rows.
const RING: usize = 3;

/// Whether [`run`] computes `p`: a (non-transposed) convolution with one
/// input and one output channel per group.
pub(super) const fn applies(p: &Conv, transposed: bool) -> bool {
    !transposed && p.groups > 0 && p.c_in == p.groups && p.c_out == p.groups
}

/// The output channels and rows of `part`, channel by channel.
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
    let [Some(sz), Some(sy), Some(sx)] = p.stride.map(NonZeroUsize::new) else { return Err(bad) };
    let [id, ih, iw] = p.input;
    let [_, oh, ow] = p.output;
    let oh_nz = NonZeroUsize::new(oh).ok_or(bad)?;
    let [kd, kh, kw] = p.kernel;
    let in_plane = id * ih * iw;
    let dx = p.dilation[2];
    let reuse = sx.get() == 1 && kw > 0 && (kw - 1) * dx <= HALO;
    let ksize = kd * kh * kw;
    // Stride 2 with a kernel extent inside the halo: columns split by parity.
    let phases = !reuse && sx.get() == 2 && kw > 0 && (kw - 1) * dx <= HALO;
    let mut span = Span::new();
    let mut buf = [0f32; ROW];
    let mut wide = [0f32; 2 * ROW];
    // Widened rows (stride 2: even columns, then odd ones from `ROW`).
    let mut ring = [[0f32; 2 * ROW]; RING];
    let (mut acc, mut out) = ([0f32; TILE], [0f32; TILE]);
    for c in part.channels.clone() {
        let bias = b.and_then(|b| b.get(c)).copied().unwrap_or(0.0);
        // With one channel per group both weight layouts are `[c, kd, kh,
        // kw]`: the channel's taps are one slice.
        let taps = w.get(c * ksize..(c + 1) * ksize).ok_or(bad)?;
        let mut wide_taps = [0f32; WIDE_TAPS];
        let cached = ksize <= WIDE_TAPS;
        if cached {
            load::<W, ISA>(taps, &mut wide_taps);
        }
        let weight = |tap: usize| {
            if cached {
                wide_taps.get(tap).copied().unwrap_or(0.0)
            } else {
                taps.get(tap).map_or(0.0, |v| v.to_f32())
            }
        };
        // Tiles outside rows: the rows a tile's taps read were widened for
        // the row before (kept in `ring`, keyed by their offset in the
        // input), so each input row is widened once per tile, not once per
        // vertical tap, and a tap reads values stored long before.
        for t0 in (0..ow).step_by(TILE) {
            let n = TILE.min(ow - t0);
            let mut tags = [usize::MAX; RING];
            let mut oldest = 0;
            for zy in part.rows.clone() {
                let (oz, oy) = (zy / oh_nz, zy % oh_nz);
                acc.fill(bias);
                for kz in 0..kd {
                    let Some(iz) = in_coord(oz, kz, sz, p.dilation[0], p.pad[0], id) else { continue };
                    for ky in 0..kh {
                        let Some(iy) = in_coord(oy, ky, sy, p.dilation[1], p.pad[1], ih) else { continue };
                        let start = c * in_plane + (iz * ih + iy) * iw;
                        let row = x.get(start..start + iw).ok_or(bad)?;
                        let tap0 = (kz * kh + ky) * kw;
                        if reuse || phases {
                            let slot = match tags.iter().position(|t| *t == start) {
                                Some(s) => s,
                                None => {
                                    let s = oldest;
                                    oldest = (oldest + 1) % RING;
                                    let (Some(tag), Some(line)) = (tags.get_mut(s), ring.get_mut(s)) else {
                                        return Err(bad);
                                    };
                                    *tag = start;
                                    let (first, second) = line.split_at_mut(ROW);
                                    if reuse {
                                        // One converted row serves every horizontal tap.
                                        let from = t0 as isize - p.pad[2] as isize;
                                        gather::<I, ISA>(row, start, first, from, 1, n + (kw - 1) * dx, &mut span);
                                    } else {
                                        // Stride 2: one converted stretch, split into its
                                        // even and odd columns.
                                        let from = (t0 * 2) as isize - p.pad[2] as isize;
                                        let len = 2 * (n - 1) + (kw - 1) * dx + 1;
                                        gather::<I, ISA>(row, start, &mut wide, from, 1, len, &mut span);
                                        for ((e, o), pair) in
                                            first.iter_mut().zip(second.iter_mut()).zip(wide.chunks_exact(2))
                                        {
                                            if let [a, b] = *pair {
                                                (*e, *o) = (a, b);
                                            }
                                        }
                                    }
                                    s
                                }
                            };
                            let line = ring.get(slot).ok_or(bad)?;
                            for kx in 0..kw {
                                // Tap `kx` reads from column `kx * dx` of the row, or, at
                                // stride 2, of its even or odd columns from `kx * dx / 2`.
                                let at = if reuse { kx * dx } else { kx * dx / 2 + ROW * (kx * dx % 2) };
                                let v = line.get(at..at + TILE).and_then(|v| <&[f32; TILE]>::try_from(v).ok());
                                fma_row::<I, W>(&mut acc, v.ok_or(bad)?, weight(tap0 + kx), n);
                            }
                        } else {
                            for kx in 0..kw {
                                let from = (t0 * sx.get() + kx * dx) as isize - p.pad[2] as isize;
                                let v = buf.first_chunk_mut::<TILE>().ok_or(bad)?;
                                gather::<I, ISA>(row, start, v, from, sx.get(), n, &mut span);
                                fma_row::<I, W>(&mut acc, v, weight(tap0 + kx), n);
                            }
                        }
                    }
                }
                p.act.apply_all(&acc, &mut out, n);
                let dst = y.row_mut(c, zy).and_then(|line| line.get_mut(t0..t0 + n)).ok_or(bad)?;
                store::<O, ISA>(&out, dst);
            }
        }
    }
    Ok(())
}
