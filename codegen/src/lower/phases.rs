//! A transposed convolution of stride 2, kernel 4 and padding 1, lowered as
//! an ordinary convolution to its output phases plus an interleaving copy,
//! where that is faster than the transposed kernel ([`PhaseSplit::pays_off`]).
//!
//! Output element `o = 2m + p` of such an axis receives kernel taps `k = 1, 3`
//! from inputs `m, m - 1` (phase `p = 0`) or taps `k = 0, 2` from inputs
//! `m + 1, m` (phase 1). So every phase is a 2-tap convolution of the input
//! with padding 1, whose output `j` reads inputs `j - 1 + t` with kernel tap
//! `k = 3 - p - 2t`: phase `p`'s element `m` is its output `m + p`, and each
//! phase has one output more than the input along the axis. With `n` such
//! axes the `c_out * 2^n` phase channels are one convolution that reads each
//! input stretch once for all of them. Every tap is one of the transposed
//! kernel's (no zeros); the extra output row, column and slice cost
//! `prod (len + 1) / len` times the multiply-adds. `totals:` still counts the
//! transposed convolution's. With Winograd on, the phase convolution (kernel
//! 2 on each split axis) runs by F(2x2, 2x2) where that pays off
//! (`Winograd::pays_off`).
//!
//! Until stop 44 the phases were 3-tap convolutions with zero taps (output as
//! long as the input, `(3/2)^n` times the multiply-adds), used only where the
//! phase channels fit one channel block: the network's last 3D layer, 16 to 1
//! channel (6.8 ms at 256x512 by the transposed kernel, a block kernel with
//! one of its eight channels in use).

use cgi_stereo_runtime as rt;
use rt::conv::{Conv, OC_BLOCK};
use rt::layout::Strided;
use rt::shape::MAX_RANK;

/// Taps of a phase convolution per split axis.
const TAPS: usize = 2;
/// Input channels from which a 2D split pays off ([`PhaseSplit::pays_off`]).
const MIN_CHANNELS_IN_2D: usize = 128;

/// A transposed convolution computed by phases.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PhaseSplit {
    /// The transposed convolution.
    pub transposed: Conv,
    /// The ordinary convolution to the phase channels (`oc * phases + q`,
    /// phase `q` the split axes' parities in order, the last one lowest).
    pub conv: Conv,
    /// The spatial axes (of the runtime's three) split into two phases.
    pub split: [bool; 3],
}

impl PhaseSplit {
    /// The split of transposed convolution `p`, where it applies: one image,
    /// one group, every spatial axis either unused (length and kernel 1) or
    /// of stride 2, kernel 4, dilation 1, begin padding 1 and an output twice
    /// the input, and `c_out * 2^axes` channels in one block.
    pub fn of(p: &Conv, speed: bool) -> Option<Self> {
        if p.batch != 1 || p.groups != 1 {
            return None;
        }
        let mut split = [false; 3];
        for (a, s) in split.iter_mut().enumerate() {
            let unused = p.input[a] == 1 && p.output[a] == 1 && p.kernel[a] == 1 && p.pad[a] == 0;
            let halving = p.kernel[a] == 4
                && p.stride[a] == 2
                && p.dilation[a] == 1
                && p.pad[a] == 1
                && p.output[a] == 2 * p.input[a];
            if !unused && !halving {
                return None;
            }
            *s = halving;
        }
        let phases = 1usize << split.iter().filter(|s| **s).count();
        if phases == 1 || !Self::pays_off(p, phases, speed) {
            return None;
        }
        let per_axis = |on: usize, off: usize| split.map(|s| if s { on } else { off });
        let mut output = p.input;
        for (o, s) in output.iter_mut().zip(split) {
            *o += usize::from(s);
        }
        let conv = Conv {
            c_out: p.c_out * phases,
            output,
            kernel: per_axis(TAPS, 1),
            stride: [1; 3],
            dilation: [1; 3],
            pad: per_axis(1, 0),
            ..*p
        };
        let s = PhaseSplit { transposed: *p, conv, split };
        (s.interleave_axes().len() <= MAX_RANK).then_some(s)
    }

    /// Whether the phases beat the transposed kernel for `p` (split into
    /// `phases`): where the phase channels fit one channel block (the
    /// transposed kernel would run a block for a few channels), and with
    /// `speed` (the generator's Winograd option, the host build that trades
    /// arena for speed) also in 3D (`phases == 8`) and in 2D from
    /// [`MIN_CHANNELS_IN_2D`] input channels. Without `speed` those stay
    /// with the transposed kernel: the 3D 32 -> 16 layer's phase tensor,
    /// live beside the concatenation after it, raised the default arena at
    /// 256x512 from 6,727,424 to 6,827,264 bytes, past the 12 MiB of arena
    /// plus weights.
    ///
    /// Stop 44 timed the network's transposed convolutions alone on one AVX2
    /// core (minima of 15 runs, the interleaving copy not included) and in
    /// the network (per-step minima, copy included). At 256x512 the 3D ones
    /// took 0.35-0.82 of the transposed kernel's time alone (0.35: 16 -> 1),
    /// the 2D ones from 160 and 192 channels 0.79-0.85, but 2D 64 -> 24
    /// 1.28, 32 -> 32 1.12 and 64 -> 9 (the superpixel head, with the copy)
    /// 1.03.
    fn pays_off(p: &Conv, phases: usize, speed: bool) -> bool {
        p.c_out * phases <= OC_BLOCK || (speed && (phases == 8 || p.c_in >= MIN_CHANNELS_IN_2D))
    }

    /// Phase channels per output channel.
    pub fn phases(&self) -> usize {
        self.conv.c_out / self.transposed.c_out
    }

    /// The phase convolution's weights in ONNX order (`[c_out * phases,
    /// c_in, taps..]`) from the transposed convolution's (`[c_in, c_out,
    /// 4..]`).
    pub fn weights(&self, transposed: &[f64]) -> Vec<f64> {
        let (c_in, c_out, phases) = (self.conv.c_in, self.transposed.c_out, self.phases());
        let [kd, kh, kw] = self.transposed.kernel;
        let [td, th, tw] = self.conv.kernel;
        let mut w = vec![0.0; c_out * phases * c_in * td * th * tw];
        for oc in 0..c_out {
            for q in 0..phases {
                let parity = self.parities(q);
                for ci in 0..c_in {
                    for (t, [tz, ty, tx]) in taps([td, th, tw]).enumerate() {
                        let k = |a: usize, t: usize| {
                            if self.split[a] {
                                (3 - parity[a].min(1)).checked_sub(2 * t)
                            } else {
                                Some(0)
                            }
                        };
                        let (Some(kz), Some(ky), Some(kx)) = (k(0, tz), k(1, ty), k(2, tx)) else { continue };
                        let src = ((ci * c_out + oc) * kd + kz) * kh * kw + ky * kw + kx;
                        let dst = ((oc * phases + q) * c_in + ci) * td * th * tw + t;
                        if let (Some(d), Some(v)) = (w.get_mut(dst), transposed.get(src)) {
                            *d = *v;
                        }
                    }
                }
            }
        }
        w
    }

    /// The parity of each axis in phase `q` (0 on axes not split).
    fn parities(&self, q: usize) -> [usize; 3] {
        let mut bit = self.split.iter().filter(|s| **s).count();
        self.split.map(|s| {
            if !s {
                return 0;
            }
            bit -= 1;
            (q >> bit) & 1
        })
    }

    /// The copy from the phase channels into the transposed convolution's
    /// output: output axes `[oc, m_z, p_z, m_y, p_y, m_x, p_x]` (axes of length
    /// 1 left out), each with its stride in the phase channels.
    pub fn interleave(&self) -> Strided {
        let axes = self.interleave_axes();
        let mut out = [1; MAX_RANK];
        let mut strides = [0; MAX_RANK];
        let lead = MAX_RANK.saturating_sub(axes.len());
        for (i, (len, stride)) in axes.into_iter().enumerate() {
            if let (Some(o), Some(s)) = (out.get_mut(lead + i), strides.get_mut(lead + i)) {
                (*o, *s) = (len, stride as isize);
            }
        }
        Strided { out, x_len: self.conv.y_len(), start: 0, strides }
    }

    /// `(length, stride)` of each output axis of [`Self::interleave`].
    fn interleave_axes(&self) -> Vec<(usize, usize)> {
        let [d, h, w] = self.conv.output;
        let plane = d * h * w;
        let along = [h * w, w, 1];
        let mut axes = vec![(self.transposed.c_out, self.phases() * plane)];
        let mut weight = self.phases();
        for ((len, along), split) in self.conv.output.into_iter().zip(along).zip(self.split) {
            if split {
                // Output `2m + p` is phase `p`'s element `m + p`.
                weight /= 2;
                axes.push((len.saturating_sub(1), along));
                axes.push((2, weight * plane + along));
            } else {
                axes.push((len, along));
            }
        }
        axes.retain(|(len, _)| *len != 1);
        axes
    }
}

/// Every `[z, y, x]` below `k`, the last fastest (ONNX tap order).
fn taps(k: [usize; 3]) -> impl Iterator<Item = [usize; 3]> {
    (0..k[0]).flat_map(move |z| (0..k[1]).flat_map(move |y| (0..k[2]).map(move |x| [z, y, x])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt::conv::{Activation, WeightLayout};

    /// A transposed convolution of stride 2, kernel 4, padding 1 over `input`
    /// (`[1, h, w]` for 2D).
    fn transposed(c_in: usize, c_out: usize, input: [usize; 3]) -> Conv {
        let on = |a: usize, v: usize, off: usize| if input[a] > 1 || a > 0 { v } else { off };
        let axes = [0, 1, 2];
        Conv {
            batch: 1,
            c_in,
            c_out,
            groups: 1,
            input,
            output: axes.map(|a| input[a] * on(a, 2, 1)),
            kernel: axes.map(|a| on(a, 4, 1)),
            stride: axes.map(|a| on(a, 2, 1)),
            dilation: [1; 3],
            pad: axes.map(|a| on(a, 1, 0)),
            act: Activation::None,
            layout: WeightLayout::Blocked,
        }
    }

    /// Direct transposed convolution (ONNX semantics) in f64, no bias.
    fn reference(p: &Conv, x: &[f64], w: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; p.y_len()];
        for ci in 0..p.c_in {
            for i in taps(p.input) {
                let v = x[((ci * p.input[0] + i[0]) * p.input[1] + i[1]) * p.input[2] + i[2]];
                for oc in 0..p.c_out {
                    for (t, k) in taps(p.kernel).enumerate() {
                        let o: Option<Vec<usize>> = (0..3)
                            .map(|a| (i[a] * p.stride[a] + k[a]).checked_sub(p.pad[a]).filter(|o| *o < p.output[a]))
                            .collect();
                        let Some(o) = o else { continue };
                        let at = ((oc * p.output[0] + o[0]) * p.output[1] + o[1]) * p.output[2] + o[2];
                        y[at] += v * w[(ci * p.c_out + oc) * p.kernel.iter().product::<usize>() + t];
                    }
                }
            }
        }
        y
    }

    /// Ordinary convolution of stride 1 (ONNX semantics) in f64, no bias.
    fn direct(p: &Conv, x: &[f64], w: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; p.y_len()];
        let ksize: usize = p.kernel.iter().product();
        for oc in 0..p.c_out {
            for o in taps(p.output) {
                let mut s = 0.0;
                for ci in 0..p.c_in {
                    for (t, k) in taps(p.kernel).enumerate() {
                        let i: Option<Vec<usize>> =
                            (0..3).map(|a| (o[a] + k[a]).checked_sub(p.pad[a]).filter(|i| *i < p.input[a])).collect();
                        let Some(i) = i else { continue };
                        let v = x[((ci * p.input[0] + i[0]) * p.input[1] + i[1]) * p.input[2] + i[2]];
                        s += v * w[(oc * p.c_in + ci) * ksize + t];
                    }
                }
                y[((oc * p.output[0] + o[0]) * p.output[1] + o[1]) * p.output[2] + o[2]] = s;
            }
        }
        y
    }

    /// Apply a strided copy (as `rt::layout::strided` does) in f64.
    fn copy(s: &Strided, x: &[f64]) -> Vec<f64> {
        let n: usize = s.out.iter().product();
        (0..n)
            .map(|mut flat| {
                let mut at = s.start;
                for a in (0..MAX_RANK).rev() {
                    at += (flat % s.out[a]) as isize * s.strides[a];
                    flat /= s.out[a];
                }
                x[at as usize]
            })
            .collect()
    }

    fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut h = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        (0..n)
            .map(|_| {
                h = h.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((h >> 33) as f64 / (1u64 << 31) as f64) - 0.5
            })
            .collect()
    }

    #[test]
    fn phases_then_interleave_equal_the_transposed_convolution() {
        let cases = [
            (3, 1, [3, 4, 5]),
            (2, 2, [1, 3, 4]),
            (2, 1, [1, 5, 2]),
            (3, 2, [1, 1, 6]),
            (2, 3, [2, 3, 4]),
            (128, 9, [1, 3, 4]),
        ];
        for (c_in, c_out, input) in cases {
            let p = transposed(c_in, c_out, input);
            let s = PhaseSplit::of(&p, true).unwrap_or_else(|| panic!("{input:?} {c_out} should split"));
            let x = values(p.x_len(), 1);
            let w = values(p.w_len(), 2);
            let want = reference(&p, &x, &w);
            let got = copy(&s.interleave(), &direct(&s.conv, &x, &s.weights(&w)));
            assert_eq!(got.len(), want.len());
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!((g - w).abs() < 1e-12, "{input:?} c_out {c_out}: y[{i}] = {g}, want {w}");
            }
        }
    }

    #[test]
    fn only_stride_two_kernel_four_padding_one_where_it_pays_off() {
        let p = transposed(4, 1, [3, 4, 5]);
        let fast = |c: &Conv| PhaseSplit::of(c, true).is_some();
        assert!(fast(&p) && PhaseSplit::of(&p, false).is_some(), "3D to one block of phases: always");
        assert!(fast(&Conv { c_out: 2, ..p }), "3D to 16 phase channels: with speed");
        assert!(PhaseSplit::of(&Conv { c_out: 2, ..p }, false).is_none(), "3D to 16 phase channels: not without");
        assert!(!fast(&Conv { pad: [1, 1, 0], output: [6, 8, 9], ..p }), "padding 0");
        assert!(!fast(&Conv { kernel: [4, 4, 3], output: [6, 8, 9], ..p }), "kernel 3");
        assert!(!fast(&Conv { groups: 2, c_in: 4, c_out: 2, ..p }), "groups");
        assert!(!fast(&Conv { dilation: [1, 2, 1], ..p }), "dilation");
        assert!(PhaseSplit::of(&transposed(4, 2, [1, 4, 5]), false).is_some(), "2D to one block of phases");
        assert!(fast(&transposed(128, 9, [1, 64, 128])), "2D from 128 channels, with speed");
        assert!(
            PhaseSplit::of(&transposed(128, 9, [1, 64, 128]), false).is_none(),
            "2D from 128 channels, not without"
        );
        assert!(!fast(&transposed(64, 9, [1, 64, 128])), "2D 64 -> 9 (the superpixel head)");
        assert!(!fast(&transposed(32, 32, [1, 64, 128])), "2D 32 -> 32");
    }
}
