//! The register kernel of a full channel block in fp16 arithmetic (feature
//! `fp16-arith`, aarch64 targets with FEAT_FP16, e.g. `-C
//! target-cpu=cortex-a76`): `fmla v.8h, v.8h, v.h[i]` multiplies eight fp16
//! lanes per instruction, twice the lanes of the f32 kernel.
//!
//! Each stretch of at most [`STRETCH`] taps is summed from zero in fp16
//! registers (one rounding to fp16 per multiply-add), then widened and added
//! to the f32 accumulators, so a sum of `K` taps is rounded in fp16 over at
//! most [`STRETCH`] terms and in f32 across stretches. This gives up the
//! bit-identity of every other path (and so is an option, off by default):
//! measured with an emulation of exactly this summation on the host against
//! tract (stop 52), the bundled pair's cost volume at 256x512 went from a
//! relative L2 of 1.7e-3 to 4.8e-3 (tolerance 1.2e-1).
//!
//! The panel's rows are narrowed to fp16 once per flush (`conv::half_rows`),
//! exact where they came from fp16 (the activations of fp16 builds); the
//! weights are used as stored. The Winograd convolutions' products use it
//! too, on their transformed input narrowed in place
//! (`winograd::half_products`). The instructions are
//! inline assembly: stable Rust has no fp16 vector type.

#![allow(unsafe_code)]

use core::arch::aarch64::*;
use core::arch::asm;

use super::{OC_BLOCK, TILE};

/// Most taps summed in fp16 before the sum is added in f32: the general and
/// pointwise callers' stretches are at most this long already (a general
/// loop's group of input channels fills at most a panel's 32 rows with a row
/// per tap, the pointwise kernel's chunk is 32 channels; see
/// `conv::fp16_group`); a Winograd panel's up to 64 taps are cut here.
pub(super) const STRETCH: usize = 32;

/// Lanes per fp16 vector.
const L: usize = 8;

/// Add `w[t][o] * x[offsets[t] + lane]` to `acc[o][lane]` for every tap `t`
/// (weights as fp16 bits),
/// the [`OC_BLOCK`] channels and lanes `..n` (rounded up to whole vectors of
/// eight), where `half` holds the panel's rows as fp16 bits: each stretch of
/// taps up to the next of `ends` (ascending tap indices) summed in fp16, at
/// most [`STRETCH`] taps at a time, then added in f32.
///
/// # Safety
/// The CPU must have FEAT_FP16 (the caller's build enables it), and every
/// offset must have [`TILE`] values of `half` after it (`offset + TILE <=
/// half.len()`).
#[target_feature(enable = "neon,fp16")]
pub(super) unsafe fn block(
    acc: &mut [[f32; TILE]; OC_BLOCK],
    half: &[u16],
    offsets: &[usize],
    ends: &[usize],
    weights: &[[u16; OC_BLOCK]],
    n: usize,
) {
    let lanes = n.min(TILE).div_ceil(L) * L;
    let k = offsets.len().min(weights.len());
    let mut t0 = 0;
    while t0 < k {
        let end = ends.iter().copied().find(|&e| e > t0).unwrap_or(k).min(k);
        let len = STRETCH.min(end - t0);
        let (Some(offs), Some(ws)) = (offsets.get(t0..t0 + len), weights.get(t0..t0 + len)) else { return };
        let mut c = 0;
        while c + 2 * L <= lanes {
            // SAFETY: `c + 2 L <= TILE` and the caller's bound on the offsets.
            unsafe { chunk::<2>(acc, half, offs, ws, c) };
            c += 2 * L;
        }
        if c < lanes {
            // SAFETY: as above, `c + L <= lanes <= TILE`.
            unsafe { chunk::<1>(acc, half, offs, ws, c) };
        }
        t0 += len;
    }
}

/// Lanes `c..c + V * L` of every channel of the block over the taps of one
/// stretch: the sums start from zero in fp16 and are added to `acc` at the end.
///
/// # Safety
/// `c + V * L <= TILE`, every offset has [`TILE`] values of `half` after it,
/// and the CPU has FEAT_FP16.
#[inline]
#[target_feature(enable = "neon,fp16")]
unsafe fn chunk<const V: usize>(
    acc: &mut [[f32; TILE]; OC_BLOCK],
    half: &[u16],
    offsets: &[usize],
    ws: &[[u16; OC_BLOCK]],
    c: usize,
) {
    const { assert!(OC_BLOCK == 8) };
    let mut r = [[vdupq_n_u16(0); V]; OC_BLOCK];
    for (&off, w) in offsets.iter().zip(ws) {
        let mut x = [vdupq_n_u16(0); V];
        for (i, x) in x.iter_mut().enumerate() {
            // SAFETY: `off + c + V * L <= off + TILE <= half.len()` (the
            // caller's bounds).
            *x = unsafe { vld1q_u16(half.as_ptr().add(off + c + i * L)) };
        }
        // SAFETY: `w` holds 8 u16.
        let w = unsafe { vld1q_u16(w.as_ptr()) };
        let [r0, r1, r2, r3, r4, r5, r6, r7] = &mut r;
        // SAFETY (each): fp16 multiply-adds on registers only, on a CPU with
        // FEAT_FP16 (the caller's contract).
        unsafe {
            fmla::<V, 0>(r0, &x, w);
            fmla::<V, 1>(r1, &x, w);
            fmla::<V, 2>(r2, &x, w);
            fmla::<V, 3>(r3, &x, w);
            fmla::<V, 4>(r4, &x, w);
            fmla::<V, 5>(r5, &x, w);
            fmla::<V, 6>(r6, &x, w);
            fmla::<V, 7>(r7, &x, w);
        }
    }
    for (r, a) in r.iter().zip(acc.iter_mut()) {
        for (i, &h) in r.iter().enumerate() {
            let Some(a) = a.get_mut(c + i * L..c + (i + 1) * L) else { continue };
            let (lo, hi) = crate::f16neon::widen8(h);
            // SAFETY: `a` holds 8 f32: elements 0..4 and 4..8.
            unsafe {
                let p = a.as_mut_ptr();
                vst1q_f32(p, vaddq_f32(vld1q_f32(p), lo));
                vst1q_f32(p.add(4), vaddq_f32(vld1q_f32(p.add(4)), hi));
            }
        }
    }
}

/// `r[i] += x[i] * w[LANE]` in fp16 (fused, one rounding) for each vector.
///
/// # Safety
/// The CPU must have FEAT_FP16.
#[inline]
#[target_feature(enable = "neon,fp16")]
unsafe fn fmla<const V: usize, const LANE: usize>(r: &mut [uint16x8_t; V], x: &[uint16x8_t; V], w: uint16x8_t) {
    for (r, &x) in r.iter_mut().zip(x) {
        // SAFETY: registers only; the by-element form takes its element
        // register from v0-v15 (`vreg_low16`).
        unsafe {
            asm!(
                "fmla {r:v}.8h, {x:v}.8h, {w:v}.h[{lane}]",
                r = inout(vreg) *r, x = in(vreg) x, w = in(vreg_low16) w, lane = const LANE,
                options(pure, nomem, nostack, preserves_flags),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use half::f16;

    use super::{block, STRETCH};
    use crate::conv::{OC_BLOCK, TILE};
    use crate::testutil::values;

    /// The kernel's sum, modelled in software: per stretch (taps up to each
    /// of `ends`, at most [`STRETCH`] at a time), from zero, each
    /// multiply-add of fp16 values computed exactly in f64 (the product of
    /// two fp16 values and an fp16 addend of these magnitudes fit its 53
    /// bits) and rounded once to fp16, as `fmla .8h` does; the stretch's sum
    /// then added to the f32 accumulator.
    fn model(acc: f32, taps: &[(f32, f32)], ends: &[usize]) -> f32 {
        let mut out = acc;
        let mut stretches = Vec::new();
        let mut t0 = 0;
        for &e in ends {
            stretches.extend(taps[t0..e].chunks(STRETCH));
            t0 = e;
        }
        for stretch in stretches {
            let mut s = f16::ZERO;
            for &(x, w) in stretch {
                s = f16::from_f64((x as f64).mul_add(w as f64, s.to_f64()));
            }
            out += s.to_f32();
        }
        out
    }

    /// fp16-exact values in about [-1, 1).
    fn halves(seed: u64, n: usize) -> Vec<f32> {
        values(seed, n).into_iter().map(|v| f16::from_f32(v).to_f32()).collect()
    }

    /// The kernel gives the model's bits for every channel and lane, over
    /// one and several stretches (of the list's ends, and of [`STRETCH`] taps
    /// where a stretch is longer), whole and partial vectors of lanes, and
    /// offsets that are not multiples of a vector.
    #[test]
    fn block_matches_the_fp16_model_bit_for_bit() {
        let cases = [(1, 64, 1), (9, 64, 9), (64, 64, 64), (65, 37, 9), (150, 8, 150), (27, 3, 27), (130, 61, 54)];
        for (taps, n, stretch) in cases {
            let mut ends: Vec<usize> = (stretch..taps).step_by(stretch).collect();
            ends.push(taps);
            let rows = 5;
            let width = TILE + 16;
            let flat = halves(taps as u64, rows * width);
            let half: Vec<u16> = flat.iter().map(|&v| f16::from_f32(v).to_bits()).collect();
            let offsets: Vec<usize> = (0..taps).map(|t| (t % rows) * width + (t * 7) % 17).collect();
            let wv = halves(1000 + taps as u64, taps * OC_BLOCK);
            let weights: Vec<[f32; OC_BLOCK]> =
                wv.chunks_exact(OC_BLOCK).map(|c| <[f32; OC_BLOCK]>::try_from(c).unwrap()).collect();
            let bits: Vec<[u16; OC_BLOCK]> = weights.iter().map(|w| w.map(|v| f16::from_f32(v).to_bits())).collect();
            let init = values(7, OC_BLOCK * TILE);
            let mut acc = [[0f32; TILE]; OC_BLOCK];
            for (o, a) in acc.iter_mut().enumerate() {
                a.copy_from_slice(&init[o * TILE..(o + 1) * TILE]);
            }
            let before = acc;
            // SAFETY: the tests run on a CPU with FEAT_FP16 (the build's
            // target), and every offset is at most `4 * width + 16`, so
            // `offset + TILE <= rows * width`.
            unsafe { block(&mut acc, &half, &offsets, &ends, &bits, n) };
            let lanes = n.div_ceil(8) * 8;
            for o in 0..OC_BLOCK {
                for lane in 0..TILE {
                    let got = acc[o][lane];
                    if lane >= lanes {
                        assert_eq!(got.to_bits(), before[o][lane].to_bits(), "lane {lane} past the vectors changed");
                        continue;
                    }
                    let tap_values: Vec<(f32, f32)> =
                        (0..taps).map(|t| (flat[offsets[t] + lane], weights[t][o])).collect();
                    let want = model(before[o][lane], &tap_values, &ends);
                    assert_eq!(got.to_bits(), want.to_bits(), "{taps} taps, channel {o}, lane {lane}: {got} != {want}");
                }
            }
        }
    }

    /// A convolution `c_in -> c_out` with a cube-ish kernel, stride, same padding.
    fn conv_case(c_in: usize, c_out: usize, input: [usize; 3], k: [usize; 3], stride: usize) -> crate::conv::Conv {
        let out = |i: usize, k: usize| (i + 2 * (k / 2) - k) / stride + 1;
        crate::conv::Conv {
            batch: 1,
            c_in,
            c_out,
            groups: 1,
            input,
            output: [out(input[0], k[0]), out(input[1], k[1]), out(input[2], k[2])],
            kernel: k,
            stride: [if k[0] > 1 { stride } else { 1 }, stride, stride],
            dilation: [1, 1, 1],
            pad: [k[0] / 2, k[1] / 2, k[2] / 2],
            act: crate::conv::Activation::None,
            // The fp16-arithmetic kernel's weights are the blocked layout's
            // (as the generator emits them); random ones serve in any layout.
            layout: crate::conv::WeightLayout::Blocked,
        }
    }

    /// The fp16 stretches do not depend on how the work is split: any
    /// number of tasks (by rows or channel blocks) gives the bits of one.
    #[test]
    fn splits_over_tasks_give_the_same_bits() {
        let cases = [
            conv_case(8, 48, [1, 6, 10], [1, 1, 1], 1),
            // One row: split by channel blocks.
            conv_case(8, 48, [1, 1, 10], [1, 1, 1], 1),
            conv_case(16, 40, [1, 1, 30], [1, 3, 3], 1),
            conv_case(40, 24, [1, 9, 70], [1, 1, 1], 1),
            conv_case(16, 32, [1, 9, 13], [1, 3, 3], 1),
            conv_case(12, 24, [1, 12, 9], [1, 3, 3], 2),
            conv_case(8, 16, [4, 6, 11], [3, 3, 3], 1),
            conv_case(4, 16, [1, 7, 80], [1, 5, 5], 1),
        ];
        for (i, p) in cases.iter().enumerate() {
            let x = crate::testutil::to_f16(&values(10 + i as u64, p.x_len()));
            let w = crate::testutil::to_f16(&values(20 + i as u64, p.w_len()));
            let b = values(30 + i as u64, p.c_out);
            let mut one = std::vec![f16::ZERO; p.y_len()];
            crate::conv::conv(p, &x, &w, Some(&b), &mut one).unwrap();
            for tasks in 2..=5 {
                let mut split = std::vec![f16::ZERO; p.y_len()];
                let par = crate::testutil::Backwards(tasks);
                crate::conv::conv_par(&par, p, &x, &w, Some(&b), &mut split).unwrap();
                let bits = |v: &[f16]| v.iter().map(|h| h.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&split), bits(&one), "case {i}, {tasks} tasks");
            }
        }
    }

    /// The pointwise kernel reads its input's rows in place in fp16 builds
    /// (`pointwise::half_in_place`) except where a row's tile would reach
    /// past the input (the last channel's last tile; 4 x 70 pixels in tiles
    /// of 64), where it builds the panel: the same bits as the general
    /// loop, whose stretches a 1x1 kernel shares, for whole and partial
    /// super-blocks, one chunk of input channels and two.
    #[test]
    fn a_1x1_layer_read_in_place_gives_the_general_loops_bits() {
        use crate::conv::{pointwise, run_general, Part, BASE_ISA};
        use crate::parallel::Planes;
        for (i, (c_in, c_out)) in [(40, 16), (24, 48), (64, 40)].into_iter().enumerate() {
            let p = conv_case(c_in, c_out, [1, 4, 70], [1, 1, 1], 1);
            let x = crate::testutil::to_f16(&values(50 + i as u64, p.x_len()));
            let w = crate::testutil::to_f16(&values(60 + i as u64, p.w_len()));
            let b = values(70 + i as u64, p.c_out);
            let all = Part { channels: 0..p.c_out, rows: 0..p.output[1] };
            let run = |general: bool| {
                let mut y = std::vec![f16::ZERO; p.y_len()];
                let mut out = Planes::new(&mut y, 0, p.output[1], p.output[2]);
                let (x, w, b, part) = (&x[..], &w[..], Some(&b[..]), all.clone());
                if general {
                    run_general::<f16, f16, f16, _, BASE_ISA>(&p, x, w, b, &mut out, false, part).unwrap();
                } else {
                    pointwise::run::<f16, f16, f16, _, BASE_ISA>(&p, x, w, b, &mut out, part).unwrap();
                }
                y.iter().map(|h| h.to_bits()).collect::<Vec<_>>()
            };
            assert_eq!(run(false), run(true), "{c_in} -> {c_out}");
        }
    }

    /// A 1x1 kernel's fp16 stretches are the same in the general loop and
    /// in the pointwise kernel (its chunks of input channels), so a layer
    /// gives the same bits through either.
    #[test]
    fn a_1x1_kernel_has_the_pointwise_stretches() {
        let p = conv_case(64, 16, [1, 3, 70], [1, 1, 1], 1);
        assert_eq!(crate::conv::fp16_group(&p, false), crate::conv::pointwise::CHUNK);
    }
}
