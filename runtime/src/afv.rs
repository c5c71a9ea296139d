//! The Attention Feature Volume as one kernel, streamed over disparity levels.
//!
//! Unfused, the block is: normalise the left and right matching features per
//! pixel, take the mean over channels of their product at every shift `d`
//! (zero where `x < d`) into a `1 x D x H x W` correlation volume, run the
//! corr stem (a `kd x kh x kw` convolution from 1 channel to `cs`) over it,
//! multiply by the semantic attention (`cs x H x W`, broadcast over D), and
//! aggregate each level with a `1 x kh' x kw'` convolution.
//!
//! Fused, only the output volume exists: per level `d` the kernel keeps the
//! `kd` correlation planes the stem needs in a sliding window, runs the stem
//! on that window (one output plane per channel), applies the attention, runs
//! the aggregation on the `cs x H x W` result and copies each output channel's
//! plane into the volume. The correlation levels are computed [`GROUP`] at a
//! time, each row of the features read once for all of them, into a buffer
//! ahead of the window. The normalisation is computed once per pixel (its
//! reciprocal, in f32), not once per level. Work memory is
//! [`Afv::norms_len`] f32 and [`Afv::work_len`] elements, a few planes.

use core::num::NonZeroUsize;

use crate::conv::{self, conv_par, Conv};
use crate::element::{narrow_slice, widen_slice};
use crate::error::ensure;
use crate::parallel::{run_each, split_units, Parallel, MAX_TASKS};
#[cfg(all(feature = "std", target_arch = "x86_64"))]
use crate::prefetch;
use crate::{Element, Error};

/// A 3D convolution that consumes the aggregated volume, streamed with it:
/// the volume then never exists, only a window of `conv.kernel[0]` levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Next {
    /// The convolution for one output level: `agg.c_out` input channels,
    /// input `[kd, H, W]` (the window), output `[1, H', W']`, no padding along
    /// disparity.
    pub conv: Conv,
    /// Output levels.
    pub levels: usize,
    /// Stride along disparity.
    pub stride: usize,
    /// Begin padding along disparity.
    pub pad: usize,
}

impl Next {
    const fn plane(&self) -> usize {
        self.conv.output[1] * self.conv.output[2]
    }
}

/// Shapes of the fused block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Afv {
    /// Channels of each matching feature map (`C`).
    pub channels: usize,
    /// Disparity levels (`D`).
    pub levels: usize,
    /// Height of the feature maps.
    pub height: usize,
    /// Width of the feature maps.
    pub width: usize,
    /// Added to each L2 norm before dividing by it.
    pub eps: f32,
    /// The corr stem for one level: 1 input channel, input `[kd, H, W]` (the
    /// window of levels `d - kd/2 ..= d + kd/2`), output `[1, H, W]`, no
    /// padding along disparity (levels outside `0..D` are zero planes).
    pub stem: Conv,
    /// The aggregation for one level: `stem.c_out` input channels, input and
    /// output `[1, H, W]`.
    pub agg: Conv,
    /// The consumer convolution fused in, if any: the output is then its volume.
    pub next: Option<Next>,
}

impl Afv {
    /// Elements of one plane.
    pub const fn plane(&self) -> usize {
        self.height * self.width
    }
    /// Elements of each matching feature map.
    pub const fn feature_len(&self) -> usize {
        self.channels * self.plane()
    }
    /// Elements of the semantic attention (`stem.c_out x H x W`).
    pub const fn attention_len(&self) -> usize {
        self.stem.c_out * self.plane()
    }
    /// Elements of the output volume (`agg.c_out x D x H x W`, or the
    /// consumer's volume when one is fused).
    pub const fn out_len(&self) -> usize {
        match &self.next {
            Some(n) => n.conv.c_out * n.levels * n.plane(),
            None => self.agg.c_out * self.levels * self.plane(),
        }
    }
    /// f32 work elements: the two reciprocal-norm planes.
    pub const fn norms_len(&self) -> usize {
        2 * self.plane()
    }
    /// Work elements in the activation type: the correlation window, the
    /// [`GROUP`] levels computed ahead of it, the attended stem output, the
    /// aggregated level and, with a consumer, its window and one output level.
    pub const fn work_len(&self) -> usize {
        let own = (self.stem.kernel[0] + GROUP + self.stem.c_out + self.agg.c_out) * self.plane();
        match &self.next {
            Some(n) => own + self.agg.c_out * n.conv.kernel[0] * self.plane() + n.conv.c_out * n.plane(),
            None => own,
        }
    }
    /// Multiply-accumulates of the three convolutions.
    pub const fn macs(&self) -> usize {
        let own = (self.stem.macs(false) + self.agg.macs(false)) * self.levels;
        match &self.next {
            Some(n) => own + n.conv.macs(false) * n.levels,
            None => own,
        }
    }

    /// True when the parameters are consistent and the slice lengths match
    /// (every convolution carries a bias; `next_w` is 0 without a consumer).
    #[allow(clippy::too_many_arguments)]
    pub const fn check(
        &self,
        left: usize,
        right: usize,
        attention: usize,
        stem_w: usize,
        agg_w: usize,
        next_w: usize,
        out: usize,
        norms: usize,
        work: usize,
    ) -> bool {
        let (s, a, hw) = (&self.stem, &self.agg, self.plane());
        let kd = s.kernel[0];
        let (h, w) = (self.height, self.width);
        let next_ok = match &self.next {
            Some(n) => {
                let c = &n.conv;
                n.stride > 0
                    && c.batch == 1
                    && c.c_in == a.c_out
                    && c.stride[0] == 1
                    && c.dilation[0] == 1
                    && c.pad[0] == 0
                    && c.output[0] == 1
                    && is_plane(c.input, c.kernel[0], h, w)
                    && c.check(a.c_out * c.kernel[0] * hw, next_w, c.c_out, c.c_out * n.plane())
            }
            None => next_w == 0,
        };
        self.channels > 0
            && self.levels > 0
            && hw > 0
            && s.batch == 1
            && s.c_in == 1
            && kd % 2 == 1
            && s.stride[0] == 1
            && s.dilation[0] == 1
            && s.pad[0] == 0
            && is_plane(s.input, kd, h, w)
            && is_plane(s.output, 1, h, w)
            && s.check(kd * hw, stem_w, s.c_out, s.c_out * hw)
            && a.batch == 1
            && a.c_in == s.c_out
            && a.kernel[0] == 1
            && a.pad[0] == 0
            && is_plane(a.input, 1, h, w)
            && is_plane(a.output, 1, h, w)
            && a.check(s.c_out * hw, agg_w, a.c_out, a.c_out * hw)
            && next_ok
            && left == self.feature_len()
            && right == self.feature_len()
            && attention == self.attention_len()
            && out == self.out_len()
            && norms == self.norms_len()
            && work == self.work_len()
    }
}

/// `v == [d, h, w]`.
const fn is_plane(v: [usize; 3], d: usize, h: usize, w: usize) -> bool {
    v[0] == d && v[1] == h && v[2] == w
}

/// Reciprocal of `||x[:, p]||_2 + eps` for every pixel `p` of a `[C, H, W]` map.
fn inverse_norms<E: Element>(x: &[E], hw: NonZeroUsize, eps: f32, inv: &mut [f32]) {
    inv.fill(0.0);
    for ch in x.chunks_exact(hw.get()) {
        for (s, v) in inv.iter_mut().zip(ch) {
            let v = v.to_f32();
            *s += v * v;
        }
    }
    for s in inv.iter_mut() {
        *s = 1.0 / (libm::sqrtf(*s) + eps);
    }
}

/// Correlation levels computed in one pass over the matching features: each
/// row of both maps is read and widened once for this many levels, not once
/// per level (the features are far larger than the caches nearest the core).
pub const GROUP: usize = 8;

/// The correlation levels, computed [`GROUP`] at a time into a buffer ahead
/// of the window that consumes them one by one.
struct Correlation<'a, E> {
    p: &'a Afv,
    left: &'a [E],
    right: &'a [E],
    /// Inverse norms of the left and right features.
    inv: (&'a [f32], &'a [f32]),
    /// Levels `held .. held + GROUP`, row-interleaved: row `y` of level
    /// `held + g` at `(y * GROUP + g) * W`, so that a band of rows of all
    /// of them is one contiguous stretch.
    ahead: &'a mut [E],
    held: Option<usize>,
}

impl<E: Element> Correlation<'_, E> {
    /// Plane of level `level` of the normalised correlation into `slot`;
    /// zero outside `0..levels` and where `x < level`. A level past the held
    /// group computes the group that starts with it, its rows split into
    /// bands over `par`'s tasks.
    fn level<Q: Parallel + ?Sized>(&mut self, par: &Q, level: isize, slot: &mut [E]) {
        let p = self.p;
        let d = match usize::try_from(level) {
            Ok(d) if d < p.levels && d < p.width => d,
            _ => {
                slot.fill(E::default());
                return;
            }
        };
        let first = match self.held {
            Some(h) if (h..h + GROUP).contains(&d) => h,
            _ => {
                self.compute(par, d);
                self.held = Some(d);
                d
            }
        };
        let w = p.width;
        let g = d - first;
        for (y, row) in slot.chunks_mut(w).take(p.height).enumerate() {
            copy(row, self.ahead.get((y * GROUP + g) * w..).unwrap_or_default());
        }
    }

    /// Levels `first .. first + GROUP` into `ahead`.
    fn compute<Q: Parallel + ?Sized>(&mut self, par: &Q, first: usize) {
        let p = self.p;
        let tasks = par.tasks().clamp(1, MAX_TASKS).min(p.height).max(1);
        let band_rows = p.height.div_ceil(tasks);
        let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
        let mut rest = &mut self.ahead[..];
        for t in 0..tasks {
            let len = (band_rows * GROUP * p.width).min(rest.len());
            let Some((part, tail)) = rest.split_at_mut_checked(len) else { return };
            rest = tail;
            let band =
                Band { p, left: self.left, right: self.right, inv: self.inv, level: first, first: t * band_rows };
            let job = move || correlation_rows(band, part);
            if jobs.push(job).is_err() {
                return;
            }
        }
        run_each(par, &mut jobs);
    }
}

/// The inputs of one band of a group of correlation levels: levels
/// `level .. level + GROUP`, rows from `first` on.
#[derive(Clone, Copy)]
struct Band<'a, E> {
    p: &'a Afv,
    left: &'a [E],
    right: &'a [E],
    /// Inverse norms of the left and right features.
    inv: (&'a [f32], &'a [f32]),
    level: usize,
    first: usize,
}

/// The band's rows of a group of correlation levels into `out` (as many rows
/// as it holds, row-interleaved as in [`Correlation::ahead`]): on AVX-512 or
/// AVX2 where the CPU has it (std builds on x86_64; the same operations, so
/// the same bits), else as compiled.
#[allow(unsafe_code)]
fn correlation_rows<E: Element>(band: Band<E>, out: &mut [E]) {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if std::is_x86_feature_detected!("f16c") {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU reports the features the function enables.
            return unsafe { correlation_rows_avx512(band, out) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU reports the features the function enables.
            return unsafe { correlation_rows_avx2(band, out) };
        }
    }
    correlation_rows_body::<E, { conv::BASE_ISA }>(band, out)
}

/// [`correlation_rows_body`] compiled for AVX-512F and F16C.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f,f16c")]
fn correlation_rows_avx512<E: Element>(band: Band<E>, out: &mut [E]) {
    correlation_rows_body::<E, { conv::AVX512 }>(band, out)
}

/// [`correlation_rows_body`] compiled for AVX2 and F16C.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,f16c")]
fn correlation_rows_avx2<E: Element>(band: Band<E>, out: &mut [E]) {
    correlation_rows_body::<E, { conv::AVX2 }>(band, out)
}

/// The loops of [`correlation_rows`]: per row and stretch of `COLS`
/// columns, each channel's left stretch and the right stretch that all the
/// group's shifts read are widened once (by `ISA`'s conversions, inlined),
/// and each level's products summed over channels in channel order
/// (multiply, then add: no fused step, so every build gives the same bits);
/// then scaled by both inverse norms and `1 / C` and narrowed.
#[inline(always)]
fn correlation_rows_body<E: Element, const ISA: u8>(band: Band<E>, out: &mut [E]) {
    /// Columns of a stretch.
    const COLS: usize = 64;
    let Band { p, left, right, inv: (inv_l, inv_r), level, first } = band;
    // Rows by index and `get`, dividing only by non-zero sizes: nothing here
    // can panic.
    let (Some(hw), Some(row_len)) = (NonZeroUsize::new(p.plane()), NonZeroUsize::new(GROUP * p.width)) else {
        return;
    };
    let w = p.width;
    let (mut lf, mut rf) = ([0f32; COLS], [0f32; COLS + GROUP - 1]);
    let mut acc = [[0f32; COLS]; GROUP];
    let mut o32 = [0f32; COLS];
    let scale = 1.0 / p.channels as f32;
    for (j, rows) in out.chunks_exact_mut(row_len.get()).enumerate() {
        let at = (first + j) * w;
        for x0 in (0..w).step_by(COLS) {
            let n = COLS.min(w - x0);
            // Right columns `x - d` for the stretch's `x` and the group's `d`
            // run from `x0 - lag`; those left of the image read zero (only
            // the products where `x < d` use them).
            let lag = level + GROUP - 1;
            let skip = lag.saturating_sub(x0).min(n + GROUP - 1);
            let (r_at, r_len) = (at + (x0 + skip).saturating_sub(lag), n + GROUP - 1 - skip);
            rf.get_mut(..skip).unwrap_or_default().fill(0.0);
            for a in acc.iter_mut() {
                a.fill(0.0);
            }
            for (lc, rc) in left.chunks_exact(hw.get()).zip(right.chunks_exact(hw.get())) {
                // The same stretches of the band's next row, asked for now:
                // 96 channel planes read a few lines each outrun the hardware
                // prefetchers, and the loads below waited on memory.
                #[cfg(all(feature = "std", target_arch = "x86_64"))]
                {
                    prefetch::lines(lc, at + w + x0, n);
                    prefetch::lines(rc, r_at + w, r_len);
                }
                conv::load::<E, ISA>(
                    lc.get(at + x0..at + x0 + n).unwrap_or_default(),
                    lf.get_mut(..n).unwrap_or_default(),
                );
                let r = rc.get(r_at..r_at + r_len).unwrap_or_default();
                conv::load::<E, ISA>(r, rf.get_mut(skip..skip + r_len).unwrap_or_default());
                for (g, a) in acc.iter_mut().enumerate() {
                    // Level `level + g` reads right column `x - level - g`.
                    let r = rf.get(GROUP - 1 - g..GROUP - 1 - g + COLS).unwrap_or_default();
                    for ((a, l), r) in a.iter_mut().zip(&lf).zip(r) {
                        *a += l * r;
                    }
                }
            }
            for (g, a) in acc.iter().enumerate() {
                let d = level + g;
                let dst = rows.get_mut(g * w + x0..g * w + x0 + n).unwrap_or_default();
                // Columns `x < d` are zero, and all of a level past the last.
                if d >= p.levels || d >= x0 + n {
                    dst.fill(E::default());
                    continue;
                }
                let lo = d.max(x0);
                let Some((head, tail)) = dst.split_at_mut_checked(lo - x0) else { continue };
                head.fill(E::default());
                let (il, ir) = (inv_l.get(at + lo..).unwrap_or_default(), inv_r.get(at + lo - d..).unwrap_or_default());
                let a = a.get(lo - x0..n).unwrap_or_default();
                for (((o, a), il), ir) in o32.iter_mut().zip(a).zip(il).zip(ir) {
                    *o = *a * il * ir * scale;
                }
                narrow_slice(o32.get(..tail.len()).unwrap_or_default(), tail);
            }
        }
    }
}

/// Copy `src` into `dst` (up to the shorter; never panics).
fn copy<E: Copy>(dst: &mut [E], src: &[E]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s;
    }
}

/// Values per step of the attention product in [`Levels::aggregate`].
const ATT_CHUNK: usize = 64;

/// The aggregated volume, one level at a time.
struct Levels<'a, Q: ?Sized, E, W> {
    par: &'a Q,
    p: &'a Afv,
    corr: Correlation<'a, E>,
    attention: &'a [E],
    stem: (&'a [W], &'a [f32]),
    agg: (&'a [W], &'a [f32]),
    /// Correlation planes of levels `centre - kd/2 ..= centre + kd/2`.
    window: &'a mut [E],
    centre: isize,
    stem_out: &'a mut [E],
    /// The last aggregated level (`agg.c_out` planes).
    agg_out: &'a mut [E],
}

impl<Q: Parallel + ?Sized, E: Element, W: Element> Levels<'_, Q, E, W> {
    /// Aggregate level `d` into `agg_out`; levels must come in increasing order.
    fn aggregate(&mut self, d: usize) -> Result<(), Error> {
        let (p, hw) = (self.p, self.p.plane());
        let kd = p.stem.kernel[0];
        let half = (kd / 2) as isize;
        while self.centre < d as isize {
            // Slide the correlation window one level on.
            for s in 1..kd {
                let Some((lo, hi)) = self.window.split_at_mut_checked(s * hw) else {
                    return Err(Error::Shape { kernel: "afv" });
                };
                copy(lo.get_mut((s - 1) * hw..).unwrap_or_default(), hi);
            }
            self.centre += 1;
            let last = self.window.get_mut((kd - 1) * hw..).unwrap_or_default();
            self.corr.level(self.par, self.centre + half, last);
        }
        conv_par(self.par, &p.stem, self.window, self.stem.0, Some(self.stem.1), self.stem_out)?;
        // The attention, ATT_CHUNK values at a time through f32 with the
        // slice conversions (vector instructions where there are some):
        // one rounding of the exact product, as value by value, at a
        // fraction of the scalar conversions' cost. Channel planes are
        // split over the tasks.
        let attention = self.attention;
        let plane = NonZeroUsize::new(hw).ok_or(Error::Shape { kernel: "afv" })?;
        split_units(self.par, self.stem_out, plane, |ch0, part| {
            let (mut v32, mut a32) = ([0f32; ATT_CHUNK], [0f32; ATT_CHUNK]);
            let att = attention.get(ch0 * hw..).unwrap_or_default();
            for (v, a) in part.chunks_mut(ATT_CHUNK).zip(att.chunks(ATT_CHUNK)) {
                widen_slice(v, &mut v32);
                widen_slice(a, &mut a32);
                for (x, y) in v32.iter_mut().zip(&a32) {
                    *x *= *y;
                }
                narrow_slice(v32.get(..v.len()).unwrap_or_default(), v);
            }
            Ok(())
        })?;
        conv_par(self.par, &p.agg, self.stem_out, self.agg.0, Some(self.agg.1), self.agg_out)
    }
}

/// The fused Attention Feature Volume: `out[k, d] = agg(attention * stem(corr[d-kd/2 ..= d+kd/2]))[k]`,
/// or, with [`Afv::next`], that convolution of it. The convolutions split
/// their output channels over `par`'s tasks.
#[allow(clippy::too_many_arguments)]
pub fn afv_par<Q: Parallel + ?Sized, E: Element, W: Element>(
    par: &Q,
    p: &Afv,
    left: &[E],
    right: &[E],
    attention: &[E],
    stem: (&[W], &[f32]),
    agg: (&[W], &[f32]),
    next: Option<(&[W], &[f32])>,
    out: &mut [E],
    norms: &mut [f32],
    work: &mut [E],
) -> Result<(), Error> {
    let next_w = next.map_or(0, |n| n.0.len());
    let ok = p.check(
        left.len(),
        right.len(),
        attention.len(),
        stem.0.len(),
        agg.0.len(),
        next_w,
        out.len(),
        norms.len(),
        work.len(),
    ) && stem.1.len() == p.stem.c_out
        && agg.1.len() == p.agg.c_out
        && match (&p.next, next) {
            (Some(n), Some((_, b))) => b.len() == n.conv.c_out,
            (None, None) => true,
            _ => false,
        };
    ensure(ok, "afv")?;
    let bad = Error::Shape { kernel: "afv" };
    let hw_nz = NonZeroUsize::new(p.plane()).ok_or(bad)?;
    let hw = hw_nz.get();
    let kd = p.stem.kernel[0];
    let half = (kd / 2) as isize;
    let (inv_l, inv_r) = norms.split_at_mut_checked(hw).ok_or(bad)?;
    inverse_norms(left, hw_nz, p.eps, inv_l);
    inverse_norms(right, hw_nz, p.eps, inv_r);
    let (window, rest) = work.split_at_mut_checked(kd * hw).ok_or(bad)?;
    let (ahead, rest) = rest.split_at_mut_checked(GROUP * hw).ok_or(bad)?;
    let (stem_out, rest) = rest.split_at_mut_checked(p.stem.c_out * hw).ok_or(bad)?;
    let (agg_out, rest) = rest.split_at_mut_checked(p.agg.c_out * hw).ok_or(bad)?;
    let mut corr = Correlation { p, left, right, inv: (inv_l, inv_r), ahead, held: None };
    for (k, slot) in window.chunks_exact_mut(hw_nz.get()).enumerate() {
        corr.level(par, k as isize - half, slot);
    }
    let mut levels = Levels { par, p, corr, attention, stem, agg, window, centre: 0, stem_out, agg_out };
    let (Some(n), Some((next_w, next_b))) = (&p.next, next) else {
        for d in 0..p.levels {
            levels.aggregate(d)?;
            for (k, plane) in levels.agg_out.chunks_exact(hw_nz.get()).enumerate() {
                let at = (k * p.levels + d) * hw;
                copy(out.get_mut(at..).unwrap_or_default(), plane);
            }
        }
        return Ok(());
    };
    // Stream the consumer: its window holds aggregated levels
    // `o * stride - pad ..` for output level `o`, channel-major.
    let kn = n.conv.kernel[0];
    let (nwin, nout) = rest.split_at_mut_checked(p.agg.c_out * kn * hw).ok_or(bad)?;
    let np = NonZeroUsize::new(n.plane()).ok_or(bad)?;
    let chan_len = NonZeroUsize::new(kn * hw).ok_or(bad)?;
    for o in 0..n.levels {
        for j in 0..kn {
            let reuse = o > 0 && j + n.stride < kn;
            let level = (o * n.stride + j) as isize - n.pad as isize;
            for (k, chan) in nwin.chunks_exact_mut(chan_len.get()).enumerate() {
                let (lo, hi) = chan.split_at_mut_checked((j + 1) * hw).ok_or(bad)?;
                let slot = lo.get_mut(j * hw..).unwrap_or_default();
                if reuse {
                    copy(slot, hi.get((n.stride - 1) * hw..).unwrap_or_default());
                } else if level < 0 || level >= p.levels as isize {
                    slot.fill(E::default());
                } else {
                    if k == 0 {
                        levels.aggregate(level as usize)?;
                    }
                    copy(slot, levels.agg_out.get(k * hw..).unwrap_or_default());
                }
            }
        }
        conv_par(par, &n.conv, nwin, next_w, Some(next_b), nout)?;
        for (k, plane) in nout.chunks_exact(np.get()).enumerate() {
            let at = (k * n.levels + o) * np.get();
            copy(out.get_mut(at..).unwrap_or_default(), plane);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::format;
    use std::vec;
    use std::vec::Vec;

    use super::*;
    use crate::conv::{Activation, WeightLayout};
    use crate::testutil::{values, Backwards};

    /// The unfused block in f64, straight from its definition.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        p: &Afv,
        l: &[f32],
        r: &[f32],
        att: &[f32],
        sw: &[f32],
        sb: &[f32],
        aw: &[f32],
        ab: &[f32],
    ) -> Vec<f64> {
        let (c, dl, h, w) = (p.channels, p.levels, p.height, p.width);
        let hw = h * w;
        let norm = |x: &[f32], i: usize| -> f64 {
            (0..c).map(|k| (x[k * hw + i] as f64).powi(2)).sum::<f64>().sqrt() + p.eps as f64
        };
        let mut corr = vec![0f64; dl * hw];
        for d in 0..dl {
            for y in 0..h {
                for x in d..w {
                    let (i, j) = (y * w + x, y * w + x - d);
                    let s: f64 = (0..c).map(|k| l[k * hw + i] as f64 * r[k * hw + j] as f64).sum();
                    corr[d * hw + i] = s / (norm(l, i) * norm(r, j)) / c as f64;
                }
            }
        }
        let leaky = |v: f64| if v < 0.0 { 0.1 * v } else { v };
        let (cs, [kd, kh, kw]) = (p.stem.c_out, p.stem.kernel);
        let mut vol = vec![0f64; cs * dl * hw];
        for o in 0..cs {
            for d in 0..dl {
                for y in 0..h {
                    for x in 0..w {
                        let mut s = sb[o] as f64;
                        for a in 0..kd {
                            for b in 0..kh {
                                for e in 0..kw {
                                    let (dd, yy, xx) = (
                                        d as isize + a as isize - (kd / 2) as isize,
                                        y as isize + b as isize - p.stem.pad[1] as isize,
                                        x as isize + e as isize - p.stem.pad[2] as isize,
                                    );
                                    if dd < 0
                                        || yy < 0
                                        || xx < 0
                                        || dd >= dl as isize
                                        || yy >= h as isize
                                        || xx >= w as isize
                                    {
                                        continue;
                                    }
                                    let v = corr[dd as usize * hw + yy as usize * w + xx as usize];
                                    s += sw[((o * kd + a) * kh + b) * kw + e] as f64 * v;
                                }
                            }
                        }
                        vol[(o * dl + d) * hw + y * w + x] = leaky(s) * att[o * hw + y * w + x] as f64;
                    }
                }
            }
        }
        let (co, [_, gh, gw]) = (p.agg.c_out, p.agg.kernel);
        let mut out = vec![0f64; co * dl * hw];
        for o in 0..co {
            for d in 0..dl {
                for y in 0..h {
                    for x in 0..w {
                        let mut s = ab[o] as f64;
                        for i in 0..cs {
                            for b in 0..gh {
                                for e in 0..gw {
                                    let (yy, xx) = (
                                        y as isize + b as isize - p.agg.pad[1] as isize,
                                        x as isize + e as isize - p.agg.pad[2] as isize,
                                    );
                                    if yy < 0 || xx < 0 || yy >= h as isize || xx >= w as isize {
                                        continue;
                                    }
                                    let v = vol[(i * dl + d) * hw + yy as usize * w + xx as usize];
                                    s += aw[((o * cs + i) * gh + b) * gw + e] as f64 * v;
                                }
                            }
                        }
                        out[(o * dl + d) * hw + y * w + x] = leaky(s);
                    }
                }
            }
        }
        out
    }

    fn case(c: usize, levels: usize, h: usize, w: usize, cs: usize, co: usize) -> Afv {
        let conv = |c_in, c_out, kernel: [usize; 3], input: [usize; 3]| Conv {
            batch: 1,
            c_in,
            c_out,
            groups: 1,
            input,
            output: [1, h, w],
            kernel,
            stride: [1; 3],
            dilation: [1; 3],
            pad: [0, kernel[1] / 2, kernel[2] / 2],
            act: Activation::LeakyRelu(0.1),
            layout: WeightLayout::Onnx,
        };
        Afv {
            channels: c,
            levels,
            height: h,
            width: w,
            eps: 1e-5,
            stem: conv(1, cs, [3, 3, 3], [3, h, w]),
            agg: conv(cs, co, [1, 5, 5], [1, h, w]),
            next: None,
        }
    }

    /// `[ci, D, H, W]` -> LeakyReLU(conv3d) with a 3x3x3 kernel, stride 2, pad 1, in f64.
    fn conv3d_s2(x: &[f64], ci: usize, dims: [usize; 3], w: &[f32], b: &[f32], co: usize) -> (Vec<f64>, [usize; 3]) {
        let od = dims.map(|n| (n + 2 - 3) / 2 + 1);
        let mut y = vec![0f64; co * od[0] * od[1] * od[2]];
        for o in 0..co {
            for (z, row) in y[o * od[0] * od[1] * od[2]..].chunks_mut(od[1] * od[2]).take(od[0]).enumerate() {
                for (yy, line) in row.chunks_mut(od[2]).enumerate() {
                    for (xx, v) in line.iter_mut().enumerate() {
                        let mut s = b[o] as f64;
                        for i in 0..ci {
                            for t in 0..27 {
                                let q = [z * 2 + t / 9, yy * 2 + t / 3 % 3, xx * 2 + t % 3];
                                if q.iter().zip(&dims).any(|(q, n)| *q < 1 || *q > *n) {
                                    continue;
                                }
                                let at = ((i * dims[0] + q[0] - 1) * dims[1] + q[1] - 1) * dims[2] + q[2] - 1;
                                s += w[(o * ci + i) * 27 + t] as f64 * x[at];
                            }
                        }
                        *v = if s < 0.0 { 0.1 * s } else { s };
                    }
                }
            }
        }
        (y, od)
    }

    /// Deterministic inputs of case `p`: features, attention, stem and aggregation weights and biases.
    struct Data {
        l: Vec<f32>,
        r: Vec<f32>,
        att: Vec<f32>,
        sw: Vec<f32>,
        sb: Vec<f32>,
        aw: Vec<f32>,
        ab: Vec<f32>,
    }

    fn data(p: &Afv) -> Data {
        let (c, cs, co, hw) = (p.channels, p.stem.c_out, p.agg.c_out, p.plane());
        Data {
            l: values(1, c * hw),
            r: values(2, c * hw),
            att: values(3, cs * hw),
            sw: values(4, cs * 27),
            sb: values(5, cs),
            aw: values(6, co * cs * 25),
            ab: values(7, co),
        }
    }

    /// The kernel's output, and the reference volume before any consumer.
    fn fused_and_reference(p: &Afv, d: &Data, next: Option<(&[f32], &[f32])>) -> (Vec<f32>, Vec<f64>) {
        let mut out = vec![0f32; p.out_len()];
        let mut norms = vec![0f32; p.norms_len()];
        let mut work = vec![0f32; p.work_len()];
        let (stem, agg) = ((&d.sw[..], &d.sb[..]), (&d.aw[..], &d.ab[..]));
        afv_par(&crate::Sequential, p, &d.l, &d.r, &d.att, stem, agg, next, &mut out, &mut norms, &mut work).unwrap();
        // Split over tasks (correlation rows, convolution channels or rows): the same bits.
        for tasks in [2, 3, 7] {
            let mut split = vec![0f32; p.out_len()];
            afv_par(&Backwards(tasks), p, &d.l, &d.r, &d.att, stem, agg, next, &mut split, &mut norms, &mut work)
                .unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&split), bits(&out), "split over {tasks} tasks");
        }
        (out, reference(p, &d.l, &d.r, &d.att, &d.sw, &d.sb, &d.aw, &d.ab))
    }

    /// f32 arithmetic over a few hundred terms per output: within 1e-5 of the result's scale.
    fn assert_close(got: &[f32], want: &[f64], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let scale = want.iter().fold(0f64, |m, v| m.max(v.abs())).max(1e-3);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((*g as f64 - w).abs() <= 1e-5 * scale, "{what}: element {i}: {g} vs {w}");
        }
    }

    #[test]
    fn a_fused_consumer_convolution_sees_the_whole_volume() {
        // Even and odd level counts, so that the last window reads padding or not.
        for (levels, h, w) in [(6, 4, 8), (5, 6, 6)] {
            let (c, cs, co, cn) = (4, 8, 8, 16);
            let mut p = case(c, levels, h, w, cs, co);
            let (ho, wo) = (h.div_ceil(2), w.div_ceil(2));
            let next = Conv {
                batch: 1,
                c_in: co,
                c_out: cn,
                groups: 1,
                input: [3, h, w],
                output: [1, ho, wo],
                kernel: [3, 3, 3],
                stride: [1, 2, 2],
                dilation: [1; 3],
                pad: [0, 1, 1],
                act: Activation::LeakyRelu(0.1),
                layout: WeightLayout::Onnx,
            };
            p.next = Some(Next { conv: next, levels: levels.div_ceil(2), stride: 2, pad: 1 });
            let d = data(&p);
            let (nw, nb) = (values(8, cn * co * 27), values(9, cn));
            let (out, vol) = fused_and_reference(&p, &d, Some((&nw, &nb)));
            let (want, od) = conv3d_s2(&vol, co, [levels, h, w], &nw, &nb, cn);
            assert_eq!(od, [levels.div_ceil(2), ho, wo]);
            assert_close(&out, &want, &format!("{levels} levels"));
        }
    }

    #[test]
    fn fused_volume_matches_the_unfused_definition() {
        // Levels at, below and above the width; a channel count off the SIMD
        // blocks; more levels than a group (the last one partial) on rows of
        // two stretches (the second partial), and groups that pass the width.
        for (c, levels, h, w, cs, co) in
            [(5, 6, 4, 9, 8, 8), (3, 4, 3, 3, 3, 2), (7, 1, 2, 5, 8, 16), (3, 19, 2, 70, 8, 8), (2, 12, 3, 10, 8, 8)]
        {
            let p = case(c, levels, h, w, cs, co);
            let (out, want) = fused_and_reference(&p, &data(&p), None);
            assert_close(&out, &want, &format!("case {c}x{levels}x{h}x{w}"));
        }
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let p = case(5, 6, 4, 9, 8, 8);
        let v = vec![0f32; 4096];
        let mut out = vec![0f32; p.out_len()];
        let mut norms = vec![0f32; p.norms_len()];
        let mut work = vec![0f32; p.work_len() - 1];
        let hw = p.plane();
        let r = afv_par(
            &crate::Sequential,
            &p,
            &v[..5 * hw],
            &v[..5 * hw],
            &v[..8 * hw],
            (&v[..8 * 27], &v[..8]),
            (&v[..8 * 8 * 25], &v[..8]),
            None,
            &mut out,
            &mut norms,
            &mut work,
        );
        assert_eq!(r, Err(Error::Shape { kernel: "afv" }));
    }
}
