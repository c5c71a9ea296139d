//! Context-Geometry Fusion (CGI-Stereo's hourglass block) as one kernel,
//! one disparity level at a time. With `x` the cost volume `[C, D, H, W]`
//! and `c` the context `[C, H, W]` (broadcast over the levels):
//!
//! ```text
//! a = x + c;  s = gate(att(a));  y = agg(s * c + x)
//! ```
//!
//! where `att` and `agg` are 3D convolutions of kernel depth 1 (so each
//! level only reads its own level) and `gate` a 1x1x1 convolution with a
//! sigmoid. Unfused, `a`, `att(a)`, `s`, `s * c` and `s * c + x` are five
//! whole volumes (the broadcast context a sixth, read five times); here each
//! level's `a` and its results live in two planes of work memory. Every
//! element is computed as by the unfused steps, roundings included (each
//! sum and product is stored in the activation type before the next step
//! reads it), so the result is bit-identical.
//!
//! With [`Cgf::winograd`] the two 5x5 convolutions run by F(2x2, 5x5)
//! ([`crate::conv::winograd`]) on transformed weights, with f32 work memory
//! of their own; the result is then bit-identical to the unfused steps
//! computed that way.

use core::num::NonZeroUsize;

use crate::conv::winograd::{winograd_par, Winograd};
use crate::conv::{conv_par, Conv};
use crate::element::{narrow_slice, widen_slice};
use crate::error::ensure;
use crate::parallel::{bands, run_each, split_units, Parallel, Planes, Rows, Sequential, MAX_TASKS};
use crate::{Element, Error};

/// Shapes of the block; the three convolutions are given for one level
/// (`input == output == [1, height, width]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cgf {
    /// Channels of the volume and of the context.
    pub channels: usize,
    /// Disparity levels.
    pub levels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// The attention convolution (activation fused).
    pub att: Conv,
    /// The 1x1 gate convolution (sigmoid fused).
    pub gate: Conv,
    /// The aggregation convolution (activation fused).
    pub agg: Conv,
    /// Bands of levels that may be computed at once (at least 1), each with
    /// its own two planes of work memory: the levels are independent, so
    /// with more than one task each task takes whole levels.
    pub bands: usize,
    /// Compute `att` and `agg` by F(2x2, 5x5): their weights are then in
    /// the transformed layout ([`Winograd::w_len`] elements), and
    /// [`Self::winograd_work_len`] f32 elements of work go with them.
    pub winograd: bool,
}

impl Cgf {
    /// Elements of one level of every channel.
    pub const fn plane(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Multiply-accumulates of the three convolutions over all levels.
    pub const fn macs(&self) -> usize {
        (self.att.macs(false) + self.gate.macs(false) + self.agg.macs(false)) * self.levels
    }

    /// Work elements: two planes per band.
    pub const fn work_len(&self) -> usize {
        2 * self.plane() * if self.bands > 1 { self.bands } else { 1 }
    }

    /// f32 work elements for the F(2x2, 5x5) convolutions: one band of rows
    /// per band of levels (0 without [`Self::winograd`]).
    pub const fn winograd_work_len(&self) -> usize {
        if !self.winograd {
            return 0;
        }
        let (a, g) = (
            Winograd { conv: self.att, bands: 1, tile: 2 }.band_work_len(),
            Winograd { conv: self.agg, bands: 1, tile: 2 }.band_work_len(),
        );
        (if a > g { a } else { g }) * if self.bands > 1 { self.bands } else { 1 }
    }

    /// True when the convolutions map one level of `channels` channels onto
    /// itself and the slice lengths match (`x` and `y` volumes, `c` one level).
    pub const fn check(&self, x: usize, c: usize, w: [usize; 3], y: usize, work: [usize; 2]) -> bool {
        let level = [1, self.height, self.width];
        let mut ok = true;
        let convs = [self.att, self.gate, self.agg];
        let mut i = 0;
        while i < 3 {
            let k = &convs[i];
            ok = ok
                && k.batch == 1
                && k.c_in == self.channels
                && k.c_out == self.channels
                && k.input[0] == level[0]
                && k.input[1] == level[1]
                && k.input[2] == level[2]
                && k.output[0] == level[0]
                && k.output[1] == level[1]
                && k.output[2] == level[2]
                && k.check(self.plane(), k.w_len(), self.channels, self.plane());
            // The gate (i == 1) is never transformed.
            ok = ok
                && if self.winograd && i != 1 {
                    let wk = Winograd { conv: *k, bands: 1, tile: 2 };
                    Winograd::applies(k) && w[i] == wk.w_len()
                } else {
                    w[i] == k.w_len()
                };
            i += 1;
        }
        ok && x == self.plane() * self.levels
            && y == x
            && c == self.plane()
            && work[0] == self.work_len()
            && work[1] == self.winograd_work_len()
    }
}

/// `y = agg(gate(att(x + c)) * c + x)`, level by level; see the module.
/// With one task or one band the convolutions split their work over `par`'s
/// tasks; otherwise the levels are cut into up to [`Cgf::bands`] bands, each
/// a task. `att`, `gate`, `agg` are each a weight and a bias; `wwork` is
/// the f32 work of the F(2x2, 5x5) convolutions (empty without
/// [`Cgf::winograd`]).
#[allow(clippy::too_many_arguments)]
pub fn cgf_par<Q: Parallel + ?Sized, E: Element, W: Element>(
    par: &Q,
    p: &Cgf,
    x: &[E],
    c: &[E],
    att: (&[W], &[f32]),
    gate: (&[W], &[f32]),
    agg: (&[W], &[f32]),
    y: &mut [E],
    work: &mut [E],
    wwork: &mut [f32],
) -> Result<(), Error> {
    let lens = [att.0.len(), gate.0.len(), agg.0.len()];
    let ok = p.check(x.len(), c.len(), lens, y.len(), [work.len(), wwork.len()])
        && att.1.len() == p.channels
        && gate.1.len() == p.channels
        && agg.1.len() == p.channels;
    ensure(ok, "cgf")?;
    let bad = Error::Shape { kernel: "cgf" };
    let hw = p.height * p.width;
    let ws = [att, gate, agg];
    let tasks = par.tasks().clamp(1, MAX_TASKS).min(p.bands.max(1)).min(p.levels);
    if tasks <= 1 {
        let mut out = Planes::new(y, 0, p.levels, hw);
        return levels(par, p, (x, c), ws, &mut out, 0..p.levels, (work, wwork, p.bands));
    }
    let mut results = [Ok(()); MAX_TASKS];
    {
        let mut parts = bands(y, p.channels, p.levels, hw, tasks).ok_or(bad)?;
        let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
        let (mut rest, mut wrest) = (work, wwork);
        let wband = p.winograd_work_len() / p.bands.max(1);
        for (part, result) in parts.iter_mut().zip(results.iter_mut()) {
            let (mine, tail) = rest.split_at_mut_checked(2 * p.plane()).ok_or(bad)?;
            rest = tail;
            let (wmine, wtail) = wrest.split_at_mut_checked(wband).ok_or(bad)?;
            wrest = wtail;
            let range = part.range();
            let job = move || *result = levels(&Sequential, p, (x, c), ws, part, range.clone(), (mine, wmine, 1));
            if jobs.push(job).is_err() {
                return Err(bad);
            }
        }
        run_each(par, &mut jobs);
    }
    results.iter().try_for_each(|r| *r)
}

/// Levels `range` into `y` (`[channel][level]` rows of `height * width`),
/// with two planes of `work`, and `wwork` for `wbands` bands of rows of the
/// F(2x2, 5x5) convolutions.
fn levels<Q: Parallel + ?Sized, E: Element, W: Element, R: Rows<E>>(
    par: &Q,
    p: &Cgf,
    (x, c): (&[E], &[E]),
    [att, gate, agg]: [(&[W], &[f32]); 3],
    y: &mut R,
    range: core::ops::Range<usize>,
    (work, wwork, wbands): (&mut [E], &mut [f32], usize),
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "cgf" };
    let hw = NonZeroUsize::new(p.height * p.width).ok_or(bad)?;
    let (a, rest) = work.split_at_mut_checked(p.plane()).ok_or(bad)?;
    let b = rest.get_mut(..p.plane()).ok_or(bad)?;
    for d in range {
        combine(par, (hw, p.levels, d), a, c, x, |_, cv, xv| cv + xv)?;
        five_by_five(par, p, (&p.att, wbands), att, a, b, wwork)?;
        conv_par(par, &p.gate, b, gate.0, Some(gate.1), a)?;
        // The product is stored (rounded) before the sum reads it, as unfused.
        combine(par, (hw, p.levels, d), a, c, x, |s, cv, xv| E::from_f32(s * cv).to_f32() + xv)?;
        five_by_five(par, p, (&p.agg, wbands), agg, a, b, wwork)?;
        for (ch, bc) in b.chunks_exact(hw.get()).enumerate() {
            for (o, v) in y.row_mut(ch, d).ok_or(bad)?.iter_mut().zip(bc) {
                *o = *v;
            }
        }
    }
    Ok(())
}

/// `y = k(x)` for the attention or aggregation convolution `k`: by F(2x2,
/// 5x5) in `wbands` bands of rows with [`Cgf::winograd`], else directly.
fn five_by_five<Q: Parallel + ?Sized, E: Element, W: Element>(
    par: &Q,
    p: &Cgf,
    (k, wbands): (&Conv, usize),
    (w, b): (&[W], &[f32]),
    x: &[E],
    y: &mut [E],
    wwork: &mut [f32],
) -> Result<(), Error> {
    if p.winograd {
        let wk = Winograd { conv: *k, bands: wbands, tile: 2 };
        let work = wwork.get_mut(..wk.work_len()).ok_or(Error::Shape { kernel: "cgf" })?;
        winograd_par(par, &wk, x, w, Some(b), y, work)
    } else {
        conv_par(par, k, x, w, Some(b), y)
    }
}

/// `a = f(a, c, x)` for each channel plane of `a` (`c` the same planes, `x`
/// their level `d` in the volume `[channel][levels][hw]`), the channels
/// split over `par`'s tasks.
fn combine<Q: Parallel + ?Sized, E: Element>(
    par: &Q,
    (hw, levels, d): (NonZeroUsize, usize, usize),
    a: &mut [E],
    c: &[E],
    x: &[E],
    f: impl Fn(f32, f32, f32) -> f32 + Sync,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "cgf" };
    let n = hw.get();
    split_units(par, a, hw, |ch0, part| {
        // `hw.get()`, not the captured `n`: only the `NonZeroUsize` tells the
        // compiler that `chunks_exact_mut` cannot panic (with `n` the
        // Cortex-M7 image kept a reachable `panic_fmt`).
        for (k, ac) in part.chunks_exact_mut(hw.get()).enumerate() {
            let ch = ch0 + k;
            let cc = c.get(ch * n..(ch + 1) * n).ok_or(bad)?;
            let at = (ch * levels + d) * n;
            let xc = x.get(at..at + n).ok_or(bad)?;
            elementwise(ac, cc, xc, &f);
        }
        Ok(())
    })
}

/// `o = f(o, c, x)` element by element, converting 64 at a time.
fn elementwise<E: Element>(o: &mut [E], c: &[E], x: &[E], f: impl Fn(f32, f32, f32) -> f32) {
    const N: usize = 64;
    let (mut of, mut cf, mut xf) = ([0f32; N], [0f32; N], [0f32; N]);
    for ((oc, cc), xc) in o.chunks_mut(N).zip(c.chunks(N)).zip(x.chunks(N)) {
        widen_slice(oc, &mut of);
        widen_slice(cc, &mut cf);
        widen_slice(xc, &mut xf);
        for ((ov, cv), xv) in of.iter_mut().zip(&cf).zip(&xf) {
            *ov = f(*ov, *cv, *xv);
        }
        narrow_slice(&of, oc);
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use half::f16;

    use super::*;
    use crate::conv::{conv, Activation, WeightLayout};
    use crate::elementwise::{binary, Binary, BinaryOp};
    use crate::testutil::{to_f16, values};

    fn conv3d(ch: usize, [d, h, w]: [usize; 3], k: usize, act: Activation) -> Conv {
        Conv {
            batch: 1,
            c_in: ch,
            c_out: ch,
            groups: 1,
            input: [d, h, w],
            output: [d, h, w],
            kernel: [1, k, k],
            stride: [1, 1, 1],
            dilation: [1, 1, 1],
            pad: [0, k / 2, k / 2],
            act,
            layout: WeightLayout::Onnx,
        }
    }

    #[test]
    fn the_fused_block_is_bit_identical_to_its_steps() {
        fused_matches_steps(8, false);
    }

    #[test]
    fn with_winograd_the_fused_block_is_bit_identical_to_its_steps_by_winograd() {
        // 9 channels: a whole and a partial block of output channels.
        fused_matches_steps(9, true);
    }

    /// The block against its unfused steps, the 5x5 convolutions direct or
    /// by F(2x2, 5x5) (`winograd`, weights of the transformed length), for
    /// any split into tasks and bands.
    fn fused_matches_steps(ch: usize, winograd: bool) {
        let (d, h, w) = (5, 6, 11);
        let five = |act| {
            let k = conv3d(ch, [d, h, w], 5, act);
            if winograd {
                Conv { layout: WeightLayout::Blocked, ..k }
            } else {
                k
            }
        };
        let (att, gate, agg) = (
            five(Activation::LeakyRelu(0.01)),
            conv3d(ch, [d, h, w], 1, Activation::Sigmoid),
            five(Activation::LeakyRelu(0.01)),
        );
        let one = |k: Conv| Conv { input: [1, h, w], output: [1, h, w], ..k };
        let w_len = |i: usize, k: &Conv| {
            if winograd && i != 1 {
                Winograd { conv: one(*k), bands: 1, tile: 2 }.w_len()
            } else {
                k.w_len()
            }
        };
        let x = to_f16(&values(1, ch * d * h * w));
        let c = to_f16(&values(2, ch * h * w));
        let ws: Vec<Vec<f16>> =
            [&att, &gate, &agg].iter().enumerate().map(|(i, k)| to_f16(&values(3 + i as u64, w_len(i, k)))).collect();
        let bs: Vec<Vec<f32>> = (0..3).map(|i| values(7 + i, ch)).collect();
        // The unfused steps: broadcast add, convolution, gate, product, add, convolution.
        let vol = ch * d * h * w;
        let bcast = |op| Binary {
            op,
            out: [1, 1, 1, 1, ch, d, h * w],
            a: [1, 1, 1, 1, ch, d, h * w],
            b: [1, 1, 1, 1, ch, 1, h * w],
        };
        // The 5x5 convolutions by F(2x2, 5x5) level by level (as one 3D
        // convolution of kernel depth 1 they would be the same).
        let run = |k: &Conv, i: usize, src: &[f16]| {
            let mut out = vec![f16::ZERO; vol];
            if winograd && i != 1 {
                let wk = Winograd { conv: one(*k), bands: 1, tile: 2 };
                let mut work = vec![0f32; wk.work_len()];
                let (mut level, mut got) = (vec![f16::ZERO; ch * h * w], vec![f16::ZERO; ch * h * w]);
                for z in 0..d {
                    for ci in 0..ch {
                        level[ci * h * w..][..h * w].copy_from_slice(&src[(ci * d + z) * h * w..][..h * w]);
                    }
                    winograd_par(&crate::Sequential, &wk, &level, &ws[i], Some(&bs[i]), &mut got, &mut work).unwrap();
                    for co in 0..ch {
                        out[(co * d + z) * h * w..][..h * w].copy_from_slice(&got[co * h * w..][..h * w]);
                    }
                }
            } else {
                conv(k, src, &ws[i], Some(&bs[i]), &mut out).unwrap();
            }
            out
        };
        let mut a = vec![f16::ZERO; vol];
        binary(&bcast(BinaryOp::Add), &x, &c, &mut a).unwrap();
        let s = run(&gate, 1, &run(&att, 0, &a));
        let mut m = vec![f16::ZERO; vol];
        binary(&bcast(BinaryOp::Mul), &s, &c, &mut m).unwrap();
        let same = Binary {
            op: BinaryOp::Add,
            out: [1, 1, 1, 1, 1, 1, vol],
            a: [1, 1, 1, 1, 1, 1, vol],
            b: [1, 1, 1, 1, 1, 1, vol],
        };
        let mut sum = vec![f16::ZERO; vol];
        binary(&same, &m, &x, &mut sum).unwrap();
        let want = run(&agg, 2, &sum);
        let p = Cgf {
            channels: ch,
            levels: d,
            height: h,
            width: w,
            att: one(att),
            gate: one(gate),
            agg: one(agg),
            bands: 3,
            winograd,
        };
        let mut got = vec![f16::ZERO; vol];
        let mut work = vec![f16::ZERO; p.work_len()];
        let mut wwork = vec![f32::NAN; p.winograd_work_len()];
        let (wa, wg, wy) = ((&ws[0][..], &bs[0][..]), (&ws[1][..], &bs[1][..]), (&ws[2][..], &bs[2][..]));
        cgf_par(&crate::Sequential, &p, &x, &c, wa, wg, wy, &mut got, &mut work, &mut wwork).unwrap();
        let bits = |v: &[f16]| v.iter().map(|e| e.to_bits()).collect::<Vec<u16>>();
        assert_eq!(bits(&got), bits(&want));
        // Split over any number of tasks, run in any order: the same bits,
        // with bands of levels (3) and with one band, whose element-wise
        // steps and convolutions split instead (1).
        for (bands, tasks) in [(3, 2), (3, 3), (3, 7), (1, 2), (1, 3), (1, 7)] {
            let q = Cgf { bands, ..p };
            let (mut split, mut work) = (vec![f16::ZERO; vol], vec![f16::ZERO; q.work_len()]);
            let mut wwork = vec![f32::NAN; q.winograd_work_len()];
            let par = crate::testutil::Backwards(tasks);
            cgf_par(&par, &q, &x, &c, wa, wg, wy, &mut split, &mut work, &mut wwork).unwrap();
            assert_eq!(bits(&split), bits(&want), "{bands} bands, {tasks} tasks");
        }
        // Work of the wrong length, or (with Winograd) direct-length weights, is refused.
        let mut wwork = vec![0f32; p.winograd_work_len() + 1];
        assert!(cgf_par(&crate::Sequential, &p, &x, &c, wa, wg, wy, &mut got, &mut work, &mut wwork).is_err());
        if winograd {
            let direct = to_f16(&values(9, att.w_len()));
            let mut wwork = vec![0f32; p.winograd_work_len()];
            let wa = (&direct[..], &bs[0][..]);
            assert!(cgf_par(&crate::Sequential, &p, &x, &c, wa, wg, wy, &mut got, &mut work, &mut wwork).is_err());
        }
    }
}
