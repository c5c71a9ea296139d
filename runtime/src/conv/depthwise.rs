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

use super::{fma_row, fma_step, gather, in_coord, load, store_activated, Conv, Part, Span, HALO, ROW, TILE};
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

/// Tiles of [`TILE`] outputs that one row segment computes together. On the
/// x86_64 hosts 4: the work per output row and tap (input coordinates, the
/// ring's lookup, the tap's offset and weight) then serves 256 outputs
/// instead of 64, which at the network's widths (78 to 624 columns) was more
/// than the multiply-adds (callgrind on the 144-channel 3x3 layer at 96x312:
/// 15 of 63 M instructions were the multiply-adds). The firmware targets keep
/// 1, whose rows are narrow and whose stacks are small.
const SUB: usize = if super::X86_HOST { 4 } else { 1 };
/// Outputs of one row segment.
const WIDE: usize = SUB * TILE;
/// Widened columns a segment's taps read (even or odd ones at stride 2).
const WROW: usize = WIDE + HALO;

/// Whether an output row's taps are applied to each tile with its
/// accumulators in registers ([`taps_in_registers`]) where the ring holds
/// all the rows they read: on the x86_64 hosts. The 3x3 layers of the
/// 384x1248 network (ReLU6, one AVX2 core, minima of 30 in three alternating
/// rounds): 144 channels at 96x312 4.77-4.85 -> 4.07-4.18 ms, 192 at 48x156
/// 1.58-1.65 -> 1.41-1.45, 384 at 24x78 1.03-1.08 -> 0.95-1.19, the stride-2
/// 96 to 96x312 5.13-5.41 -> 4.93-5.19 (timed before the ring fix in `run`);
/// callgrind of the four, 133.1 -> 123.6 M instructions (112.6 M since the
/// activation moved into the fp16 store, [`store_activated`]). Off (and not
/// measured on) the firmware targets, whose stacks are small; even off, the
/// restructured loop raised the Cortex-A53 image's count by 0.04 %
/// (360,832,333 -> 360,992,997).
const IN_REGISTERS: bool = super::X86_HOST;
/// Taps of one output row held in a list for [`taps_in_registers`]: the ring's
/// rows times the widest kernel the ring serves (none where
/// [`IN_REGISTERS`] is off, so the firmware's loop keeps no list).
const ROW_TAPS: usize = if IN_REGISTERS { RING * (HALO + 1) } else { 0 };
/// Lanes of a part tile computed together by [`taps_in_registers`].
const PART_LANES: usize = 16;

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
    // On aarch64 the 3x3 layers by row segments (not on the portable path,
    // the reference): in fp16 arithmetic where built, else in f32 with the
    // portable path's bits.
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    if ISA != super::PORTABLE && super::depthwise3x3::applies(p) {
        #[cfg(all(feature = "fp16-arith", target_feature = "fp16"))]
        if super::fp16_depthwise::applies(p) {
            if let Some(done) = super::fp16_depthwise::run(p, x, w, b, y, part.clone()) {
                return done;
            }
        }
        let mut form = super::depthwise3x3::F32Form::<I, W, O, R, ISA>::new(p, x, w, b, y);
        return super::depthwise3x3::run(p, part, &mut form);
    }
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
    // Tap `kx` reads from column `kx * dx` of a ring row, or, at stride 2, of
    // its even or odd columns from `kx * dx / 2`.
    let tap_at = |kx: usize| if reuse { kx * dx } else { kx * dx / 2 + WROW * (kx * dx % 2) };
    // The ring holds every row an output row's taps read: they are listed
    // as the rows are widened and applied after (all `ksize` of them fit the
    // list, which a kernel inside the halo and the ring always does).
    let listed = IN_REGISTERS && (reuse || phases) && kd * kh <= RING && ksize <= ROW_TAPS;
    let mut span = Span::new();
    let mut buf = [0f32; ROW];
    let mut wide = [0f32; 2 * WROW];
    // Widened rows (stride 2: even columns, then odd ones from `WROW`).
    let mut ring = [[0f32; 2 * WROW]; RING];
    let mut acc = [[0f32; TILE]; SUB];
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
        // Segments outside rows: the rows a segment's taps read were widened
        // for the row before (kept in `ring`, keyed by their offset in the
        // input), so each input row is widened once per segment, not once per
        // vertical tap, and a tap reads values stored long before.
        for t0 in (0..ow).step_by(WIDE) {
            let nw = WIDE.min(ow - t0);
            // With one tile per segment (the firmware) both are known, so the
            // loops over a segment's tiles fold away.
            let subs = if SUB == 1 { 1 } else { nw.div_ceil(TILE) };
            // Outputs of the segment's tile `s`.
            let tile_len = |s: usize| if SUB == 1 { nw } else { TILE.min(nw - s * TILE) };
            let mut tags = [usize::MAX; RING];
            let mut oldest = 0;
            for zy in part.rows.clone() {
                let (oz, oy) = (zy / oh_nz, zy % oh_nz);
                acc.iter_mut().take(subs).for_each(|a| a.fill(bias));
                // With `listed`, the row's taps: offsets in the flattened ring and weights.
                let (mut offs, mut wts, mut n_taps) = ([0usize; ROW_TAPS], [0f32; ROW_TAPS], 0);
                // Ring slots listed for this output row, which a new row must not take.
                let mut busy = [false; RING];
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
                                    // The oldest slot that holds none of this
                                    // output row's listed rows (with `listed`
                                    // at most `RING - 1` of them are).
                                    let mut s = oldest;
                                    for _ in 0..RING {
                                        if busy.get(s) != Some(&true) {
                                            break;
                                        }
                                        s = (s + 1) % RING;
                                    }
                                    oldest = (s + 1) % RING;
                                    let (Some(tag), Some(line)) = (tags.get_mut(s), ring.get_mut(s)) else {
                                        return Err(bad);
                                    };
                                    *tag = start;
                                    let (first, second) = line.split_at_mut(WROW);
                                    if reuse {
                                        // One converted row serves every horizontal tap.
                                        let from = t0 as isize - p.pad[2] as isize;
                                        gather::<I, ISA>(row, start, first, from, 1, nw + (kw - 1) * dx, &mut span);
                                    } else {
                                        // Stride 2: one converted stretch, split into its
                                        // even and odd columns.
                                        let from = (t0 * 2) as isize - p.pad[2] as isize;
                                        let len = 2 * (nw - 1) + (kw - 1) * dx + 1;
                                        gather::<I, ISA>(row, start, &mut wide, from, 1, len, &mut span);
                                        split_parity::<ISA>(&wide, first, second, len.div_ceil(2));
                                    }
                                    s
                                }
                            };
                            if listed {
                                if let Some(b) = busy.get_mut(slot) {
                                    *b = true;
                                }
                                for kx in 0..kw {
                                    let (Some(o), Some(w)) = (offs.get_mut(n_taps), wts.get_mut(n_taps)) else {
                                        return Err(bad);
                                    };
                                    (*o, *w) = (slot * 2 * WROW + tap_at(kx), weight(tap0 + kx));
                                    n_taps += 1;
                                }
                                continue;
                            }
                            let line = ring.get(slot).ok_or(bad)?;
                            for kx in 0..kw {
                                let at = tap_at(kx);
                                let wt = weight(tap0 + kx);
                                for (s, a) in acc.iter_mut().enumerate().take(subs) {
                                    let at = at + s * TILE;
                                    let v = line.get(at..at + TILE).and_then(|v| <&[f32; TILE]>::try_from(v).ok());
                                    fma_row::<I, W, ISA>(a, v.ok_or(bad)?, wt, tile_len(s));
                                }
                            }
                        } else {
                            for kx in 0..kw {
                                let wt = weight(tap0 + kx);
                                for (s, a) in acc.iter_mut().enumerate().take(subs) {
                                    let from = ((t0 + s * TILE) * sx.get() + kx * dx) as isize - p.pad[2] as isize;
                                    let v = buf.first_chunk_mut::<TILE>().ok_or(bad)?;
                                    gather::<I, ISA>(row, start, v, from, sx.get(), tile_len(s), &mut span);
                                    fma_row::<I, W, ISA>(a, v, wt, tile_len(s));
                                }
                            }
                        }
                    }
                }
                if listed {
                    let taps = (offs.get(..n_taps).unwrap_or_default(), wts.get(..n_taps).unwrap_or_default());
                    for (s, a) in acc.iter_mut().enumerate().take(subs) {
                        taps_in_registers::<I, W, ISA>(a, ring.as_flattened(), taps, s * TILE, tile_len(s))?;
                    }
                }
                let line = y.row_mut(c, zy).ok_or(bad)?;
                for (s, a) in acc.iter().enumerate().take(subs) {
                    let (o0, n) = (t0 + s * TILE, tile_len(s));
                    store_activated::<O, ISA>(p.act, a, line.get_mut(o0..o0 + n).ok_or(bad)?);
                }
            }
        }
    }
    Ok(())
}

/// The taps `(offs, wts)` (offsets in the flattened ring, weights; in tap
/// order) on lanes `..n` of the tile `acc`, whose lanes start at `base`
/// after each offset. A whole tile's accumulators stay in registers over all
/// taps (eight AVX2 vectors), a part tile's [`PART_LANES`] at a time, where
/// [`fma_row`] loads and stores them once per tap. Each lane takes the taps in
/// the same order with the same rounding ([`fma_step`]), so the bits are
/// those of [`fma_row`] tap by tap.
#[inline(always)]
fn taps_in_registers<I: Element, W: Element, const ISA: u8>(
    acc: &mut [f32; TILE],
    ring: &[f32],
    taps: (&[usize], &[f32]),
    base: usize,
    n: usize,
) -> Result<(), Error> {
    if n == TILE {
        return taps_on_lanes::<I, W, ISA, TILE>(acc, ring, taps, base);
    }
    for (i, a) in acc.as_chunks_mut::<PART_LANES>().0.iter_mut().enumerate().take(n.div_ceil(PART_LANES)) {
        taps_on_lanes::<I, W, ISA, PART_LANES>(a, ring, taps, base + i * PART_LANES)?;
    }
    Ok(())
}

/// The taps `(offs, wts)` on the `L` lanes `r`, which start at `at` after
/// each offset, with `r` held in registers over all of them.
#[inline(always)]
fn taps_on_lanes<I: Element, W: Element, const ISA: u8, const L: usize>(
    r: &mut [f32; L],
    ring: &[f32],
    (offs, wts): (&[usize], &[f32]),
    at: usize,
) -> Result<(), Error> {
    let mut held = *r;
    for (&o, &w) in offs.iter().zip(wts) {
        let v = ring.get(o + at..o + at + L).and_then(|v| <&[f32; L]>::try_from(v).ok());
        for (h, v) in held.iter_mut().zip(v.ok_or(Error::Shape { kernel: "conv" })?) {
            fma_step::<I, W, ISA>(h, *v, w);
        }
    }
    *r = held;
    Ok(())
}

/// Columns `2t` and `2t + 1` of `wide` to `even[t]` and `odd[t]` for the
/// first `pairs` pairs (as many as all three hold). The taps of a stride-2
/// row read only those: lanes past a tile's `n` outputs are never stored.
/// On the x86_64 hosts 8 pairs at a time with AVX2 shuffles; the same
/// values either way.
#[inline(always)]
#[allow(unsafe_code)]
fn split_parity<const ISA: u8>(wide: &[f32], even: &mut [f32], odd: &mut [f32], pairs: usize) {
    let pairs = pairs.min(wide.len() / 2).min(even.len()).min(odd.len());
    #[allow(unused_mut)]
    let mut done = 0;
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if (ISA == super::AVX2 || ISA == super::AVX512) && std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU reports AVX2, the feature the function enables.
        done = unsafe { split_parity_avx2(wide, even, odd, pairs) };
    }
    let (wide, even, odd) = (wide.get(2 * done..).unwrap_or_default(), even.get_mut(done..), odd.get_mut(done..));
    let (Some(even), Some(odd)) = (even, odd) else { return };
    for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(wide.chunks_exact(2)).take(pairs - done) {
        if let [a, b] = *pair {
            (*e, *o) = (a, b);
        }
    }
}

/// [`split_parity`]'s whole vectors of 8 pairs; returns the pairs done.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
fn split_parity_avx2(wide: &[f32], even: &mut [f32], odd: &mut [f32], pairs: usize) -> usize {
    use core::arch::x86_64::*;
    let blocks = pairs / 8;
    let (Some(wide), Some(even), Some(odd)) =
        (wide.get(..16 * blocks), even.get_mut(..8 * blocks), odd.get_mut(..8 * blocks))
    else {
        return 0;
    };
    for ((w, e), o) in wide.chunks_exact(16).zip(even.chunks_exact_mut(8)).zip(odd.chunks_exact_mut(8)) {
        // SAFETY: `w` holds 16 values and `e`, `o` 8 each (exact chunks);
        // the loads and stores are unaligned.
        unsafe {
            let (lo, hi) = (_mm256_loadu_ps(w.as_ptr()), _mm256_loadu_ps(w.as_ptr().add(8)));
            // Within each 128-bit half: [lo0 lo2 hi0 hi2 | lo4 lo6 hi4 hi6], then the
            // middle 64-bit quarters swapped into column order.
            let ev =
                _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(_mm256_shuffle_ps::<0x88>(lo, hi))));
            let od =
                _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(_mm256_shuffle_ps::<0xDD>(lo, hi))));
            _mm256_storeu_ps(e.as_mut_ptr(), ev);
            _mm256_storeu_ps(o.as_mut_ptr(), od);
        }
    }
    8 * blocks
}
