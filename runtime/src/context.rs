//! Context upsampling (CGI-Stereo's last step) as one kernel: every output
//! pixel is the weighted sum, over `taps` superpixel weights, of the source
//! pixels around the one it is upsampled from (nearest, integer factor):
//! `y[Y, X] = sum_k w[k, Y, X] * src[Y / sy + dy_k, X / sx + dx_k]`, with
//! `fill` outside the source. The unfused graph builds the shifted copies of
//! the source (pad, nine slices, concat), upsamples all of them to full
//! resolution, multiplies and sums over the taps; here nothing but the
//! output is written, and the sum is accumulated in f32 with one rounding.

use core::num::NonZeroUsize;

use crate::element::{narrow_slice, widen_slice};
use crate::error::ensure;
use crate::parallel::{split_units, Parallel, Sequential};
use crate::{Element, Error};

/// Most taps one kernel takes (CGI-Stereo: a 3x3 neighbourhood, 9).
pub const MAX_TAPS: usize = 25;

/// Shapes and offsets of a context upsampling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContextUpsample {
    /// Weights per output pixel (`w` is `[taps, height, width]`).
    pub taps: usize,
    /// Source offset `[dy, dx]` of each tap (the first `taps` are used).
    pub offsets: [[i32; 2]; MAX_TAPS],
    /// Value outside the source (the unfused graph's padding value).
    pub fill: f32,
    /// Output rows.
    pub height: usize,
    /// Output columns.
    pub width: usize,
    /// Source rows.
    pub src_height: usize,
    /// Source columns.
    pub src_width: usize,
    /// Upsampling factor `[rows, columns]`: output `Y` comes from source `Y / factor`.
    pub factor: [usize; 2],
}

impl ContextUpsample {
    /// True when the parameters are consistent and the slice lengths match.
    pub const fn check(&self, w_len: usize, src_len: usize, y_len: usize) -> bool {
        let (h, w) = (self.height, self.width);
        self.taps <= MAX_TAPS
            && self.factor[0] > 0
            && self.factor[1] > 0
            && h <= self.src_height * self.factor[0]
            && w <= self.src_width * self.factor[1]
            && w_len == self.taps * h * w
            && src_len == self.src_height * self.src_width
            && y_len == h * w
    }
}

/// `y = sum_k w_k * shifted_k(upsampled(src))`; see the module.
pub fn context_upsample<W: Element, S: Element, O: Element>(
    p: &ContextUpsample,
    w: &[W],
    src: &[S],
    y: &mut [O],
) -> Result<(), Error> {
    context_upsample_par(&Sequential, p, w, src, y)
}

/// [`context_upsample`] with the output rows split into bands over `par`'s
/// tasks; every row is computed by the same code for any split.
pub fn context_upsample_par<Q: Parallel + ?Sized, W: Element, S: Element, O: Element>(
    par: &Q,
    p: &ContextUpsample,
    w: &[W],
    src: &[S],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(w.len(), src.len(), y.len()), "context_upsample")?;
    let width = NonZeroUsize::new(p.width).ok_or(Error::Shape { kernel: "context_upsample" })?;
    split_units(par, y, width, |first, part| rows(p, w, src, first, width, part))
}

/// Output rows `first..` (as many as `y` holds whole) of a checked `p`.
fn rows<W: Element, S: Element, O: Element>(
    p: &ContextUpsample,
    w: &[W],
    src: &[S],
    first: usize,
    width: NonZeroUsize,
    y: &mut [O],
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "context_upsample" };
    let (fy, fx) = (NonZeroUsize::new(p.factor[0]).ok_or(bad)?, NonZeroUsize::new(p.factor[1]).ok_or(bad)?);
    let plane = p.height * p.width;
    let at = |r: isize, c: isize| -> f32 {
        let inside = r >= 0 && c >= 0 && (r as usize) < p.src_height && (c as usize) < p.src_width;
        match inside {
            true => src.get(r as usize * p.src_width + c as usize).map_or(p.fill, |v| v.to_f32()),
            false => p.fill,
        }
    };
    // COLS output columns at a time: the weights are widened and the sums
    // rounded with the slice conversions, and the products vectorise; each
    // sum still adds its taps' products in order from zero.
    let (mut acc, mut wv, mut sv) = ([0f32; COLS], [0f32; COLS], [0f32; COLS]);
    for (yy, row) in (first..p.height).zip(y.chunks_exact_mut(width.get())) {
        let sr = (yy / fy) as isize;
        for (c0, out) in (0..).step_by(COLS).zip(row.chunks_mut(COLS)) {
            let m = out.len();
            let (acc, wv, sv) = (&mut acc[..m], &mut wv[..m], &mut sv[..m]);
            acc.fill(0.0);
            for (k, [dy, dx]) in p.offsets.iter().take(p.taps).enumerate() {
                let start = k * plane + yy * p.width + c0;
                match w.get(start..start + m) {
                    Some(wk) => widen_slice(wk, wv),
                    None => wv.fill(0.0),
                }
                // Lane t reads source column (c0 + t) / fx + dx: one value
                // for each run of fx lanes.
                let r = sr + *dy as isize;
                let (mut sc, mut phase, mut t) = (c0 / fx, c0 % fx, 0);
                while t < m {
                    let run = (fx.get() - phase).min(m - t);
                    sv.get_mut(t..t + run).unwrap_or_default().fill(at(r, sc as isize + *dx as isize));
                    (t, phase, sc) = (t + run, 0, sc + 1);
                }
                for ((a, w), s) in acc.iter_mut().zip(wv.iter()).zip(sv.iter()) {
                    *a += w * s;
                }
            }
            narrow_slice(acc, out);
        }
    }
    Ok(())
}

/// Output columns per step of [`context_upsample`].
const COLS: usize = 64;

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use half::f16;

    use super::*;
    use crate::testutil::{to_f16, values};

    /// The 3x3 neighbourhood in row-major order, as CGI-Stereo's unfold.
    fn neighbourhood() -> [[i32; 2]; MAX_TAPS] {
        let mut o = [[0; 2]; MAX_TAPS];
        for (k, t) in o.iter_mut().take(9).enumerate() {
            *t = [k as i32 / 3 - 1, k as i32 % 3 - 1];
        }
        o
    }

    /// The output written out in f32, pixel by pixel: pad the source with
    /// `fill`, take each tap's shifted plane, upsample it, multiply, sum the
    /// taps in order.
    fn by_definition(p: &ContextUpsample, w: &[f16], src: &[f16]) -> Vec<f32> {
        let (h, wd, sh, sw) = (p.height as i64, p.width as i64, p.src_height as i64, p.src_width as i64);
        let s = |r: i64, c: i64| {
            if (0..sh).contains(&r) && (0..sw).contains(&c) {
                src[(r * sw + c) as usize].to_f32()
            } else {
                p.fill
            }
        };
        let mut out = vec![0f32; (h * wd) as usize];
        for yy in 0..h {
            for xx in 0..wd {
                let mut want = 0f32;
                for (k, [dy, dx]) in p.offsets.iter().take(p.taps).enumerate() {
                    let v = s(yy / p.factor[0] as i64 + *dy as i64, xx / p.factor[1] as i64 + *dx as i64);
                    want += w[(k as i64 * h * wd + yy * wd + xx) as usize].to_f32() * v;
                }
                out[(yy * wd + xx) as usize] = want;
            }
        }
        out
    }

    #[test]
    fn each_pixel_is_the_weighted_sum_of_its_source_neighbourhood() {
        let p = ContextUpsample {
            taps: 9,
            offsets: neighbourhood(),
            fill: 0.0,
            height: 12,
            width: 20,
            src_height: 3,
            src_width: 5,
            factor: [4, 4],
        };
        let w = to_f16(&values(1, 9 * 12 * 20));
        let src = to_f16(&values(2, 15));
        let mut y = vec![0f32; 12 * 20];
        context_upsample(&p, &w, &src, &mut y).unwrap();
        let want = by_definition(&p, &w, &src);
        for (i, (y, want)) in y.iter().zip(&want).enumerate() {
            assert_eq!(y, want, "pixel ({}, {})", i / 20, i % 20);
        }
        // A non-zero fill is used outside the source.
        let q = ContextUpsample { fill: 2.0, taps: 1, offsets: [[-1, 0]; MAX_TAPS], ..p };
        let ones = vec![f16::ONE; 12 * 20];
        let mut z = vec![0f32; 12 * 20];
        context_upsample(&q, &ones, &src, &mut z).unwrap();
        let top: Vec<f32> = z[..4 * 20].to_vec();
        assert!(top.iter().all(|v| *v == 2.0), "{top:?}");
        assert_eq!(z[4 * 20], src[0].to_f32());
    }

    #[test]
    fn rows_wider_than_a_step_with_an_odd_factor() {
        // 150 columns (two steps of 64 and a part), factor 3 (runs of 3 lanes
        // that cross the steps' edges), 5 taps at offsets up to 2 away.
        let mut offsets = [[0; 2]; MAX_TAPS];
        offsets[..5].copy_from_slice(&[[0, 0], [-1, 2], [1, -2], [0, 1], [2, 0]]);
        let p = ContextUpsample {
            taps: 5,
            offsets,
            fill: 0.5,
            height: 6,
            width: 150,
            src_height: 3,
            src_width: 50,
            factor: [2, 3],
        };
        let w = to_f16(&values(3, 5 * 6 * 150));
        let src = to_f16(&values(4, 150));
        let mut y = vec![f16::ZERO; 6 * 150];
        context_upsample(&p, &w, &src, &mut y).unwrap();
        let want = by_definition(&p, &w, &src);
        for (i, (y, want)) in y.iter().zip(&want).enumerate() {
            assert_eq!(*y, f16::from_f32(*want), "pixel ({}, {})", i / 150, i % 150);
        }
        // Rows split over any number of tasks (7: more tasks than rows), run
        // in any order: the same bits.
        for tasks in [2, 4, 7] {
            let mut split = vec![f16::ZERO; 6 * 150];
            context_upsample_par(&crate::testutil::Backwards(tasks), &p, &w, &src, &mut split).unwrap();
            assert!(split.iter().zip(&y).all(|(a, b)| a.to_bits() == b.to_bits()), "{tasks} tasks");
        }
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let p = ContextUpsample {
            taps: 9,
            offsets: neighbourhood(),
            fill: 0.0,
            height: 8,
            width: 8,
            src_height: 2,
            src_width: 2,
            factor: [4, 4],
        };
        let mut y = vec![0f32; 64];
        let r = context_upsample(&p, &vec![0f32; 9 * 64 - 1], &[0f32; 4], &mut y);
        assert_eq!(r, Err(Error::Shape { kernel: "context_upsample" }));
    }
}
