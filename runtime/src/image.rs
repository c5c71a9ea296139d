//! Camera input: interleaved 8-bit RGB to the network's normalised planar input.

use core::num::NonZeroUsize;

use crate::error::ensure;
use crate::parallel::{split_units, Parallel, Sequential};
use crate::{Element, Error};

/// An `h x w` interleaved RGB8 image (`h * w * 3` bytes, row-major).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb8 {
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
}

impl Rgb8 {
    /// True when the lengths match (the table has 3 x 256 entries).
    pub const fn check(&self, x_len: usize, lut_len: usize, y_len: usize) -> bool {
        x_len == self.h * self.w * 3 && lut_len == 768 && y_len == self.h * self.w * 3
    }
}

/// `y[c, i] = lut[c * 256 + x[i * 3 + c]]`: the table holds the normalised value
/// `(v / 255 - mean[c]) / std[c]` of every byte, computed by the generator in
/// f32, so the result equals normalising in f32 and rounding once.
pub fn rgb8_to_planar<O: Element>(p: &Rgb8, lut: &[f32], x: &[u8], y: &mut [O]) -> Result<(), Error> {
    rgb8_to_planar_par(&Sequential, p, lut, x, y)
}

/// [`rgb8_to_planar`] with the output rows (of every channel plane) split
/// over `par`'s tasks; each value is the same for any split.
pub fn rgb8_to_planar_par<Q: Parallel + ?Sized, O: Element>(
    par: &Q,
    p: &Rgb8,
    lut: &[f32],
    x: &[u8],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), lut.len(), y.len()), "rgb8_to_planar")?;
    // Non-zero so the row split and the plane index provably cannot panic.
    let (Some(w), Some(h)) = (NonZeroUsize::new(p.w), NonZeroUsize::new(p.h)) else { return Ok(()) };
    split_units(par, y, w, |first, part| {
        let bad = Error::Shape { kernel: "rgb8_to_planar" };
        // The current channel's table, already in the output type (each
        // entry rounded as the value it stands for would be).
        let (mut table, mut loaded) = ([O::default(); 256], None);
        for (r, dst) in (first..).zip(part.chunks_exact_mut(w.get())) {
            // Output row `r` is row `r % h` of channel plane `r / h`.
            let (c, row) = (r / h, r % h);
            if loaded != Some(c) {
                let values = lut.get(c * 256..(c + 1) * 256).ok_or(bad)?;
                for (t, v) in table.iter_mut().zip(values) {
                    *t = O::from_f32(*v);
                }
                loaded = Some(c);
            }
            let src = x.get(row * w.get() * 3..(row + 1) * w.get() * 3).ok_or(bad)?;
            for (d, px) in dst.iter_mut().zip(src.chunks_exact(3)) {
                // A byte indexes the 256 entries: no bounds check remains.
                *d = px.get(c).and_then(|v| table.get(usize::from(*v))).copied().unwrap_or_default();
            }
        }
        Ok(())
    })
}

/// The two input images of one inference, in one of the supported formats.
#[derive(Debug, Clone, Copy)]
pub enum Images<'a> {
    /// Normalised planar f32, `[3, H, W]` each.
    F32 {
        /// Left (reference) view.
        left: &'a [f32],
        /// Right view.
        right: &'a [f32],
    },
    /// Normalised planar f16, `[3, H, W]` each.
    F16 {
        /// Left (reference) view.
        left: &'a [half::f16],
        /// Right view.
        right: &'a [half::f16],
    },
    /// Interleaved 8-bit RGB, `[H, W, 3]` each; normalised through the table.
    Rgb8 {
        /// Left (reference) view.
        left: &'a [u8],
        /// Right view.
        right: &'a [u8],
    },
}

/// Convert image `index` (0 = left, 1 = right) of `images`, `h x w` pixels,
/// into the network's normalised planar input `y` (`3 * h * w`). Non-finite
/// float inputs are made harmless: NaN becomes 0 (the mean colour) and ±inf
/// saturates like every fp16 store, so hostile images give finite disparity.
pub fn convert<O: Element>(
    images: &Images<'_>,
    index: usize,
    h: usize,
    w: usize,
    lut: &[f32],
    y: &mut [O],
) -> Result<(), Error> {
    convert_par(&Sequential, images, index, h, w, lut, y)
}

/// [`convert`] with the output split over `par`'s tasks (by rows of `w`
/// values); each value is the same for any split.
pub fn convert_par<Q: Parallel + ?Sized, O: Element>(
    par: &Q,
    images: &Images<'_>,
    index: usize,
    h: usize,
    w: usize,
    lut: &[f32],
    y: &mut [O],
) -> Result<(), Error> {
    let n = 3 * h * w;
    ensure(y.len() == n, "input")?;
    fn pick<T>(index: usize, left: T, right: T) -> T {
        if index == 0 {
            left
        } else {
            right
        }
    }
    // Non-zero so the split provably cannot panic (an empty image has
    // nothing to convert).
    let Some(unit) = NonZeroUsize::new(w) else { return Ok(()) };
    match *images {
        Images::F32 { left, right } => floats(par, pick(index, left, right), unit, y, |s| *s),
        Images::F16 { left, right } => floats(par, pick(index, left, right), unit, y, |s| s.to_f32()),
        Images::Rgb8 { left, right } => rgb8_to_planar_par(par, &Rgb8 { h, w }, lut, pick(index, left, right), y),
    }
}

/// `y = finite_or_zero(value(x))` element by element (equal lengths), split
/// over `par`'s tasks in runs of `unit`: the planar float formats.
fn floats<Q: Parallel + ?Sized, S: Sync, O: Element>(
    par: &Q,
    x: &[S],
    unit: NonZeroUsize,
    y: &mut [O],
    value: impl Fn(&S) -> f32 + Sync,
) -> Result<(), Error> {
    ensure(x.len() == y.len(), "input")?;
    split_units(par, y, unit, |first, part| {
        let src = x.get(first * unit.get()..).unwrap_or_default();
        for (d, s) in part.iter_mut().zip(src) {
            *d = O::from_f32(finite_or_zero(value(s)));
        }
        Ok(())
    })
}

/// NaN to 0, ±inf to ±65504 (f16's largest), anything else unchanged.
#[inline]
fn finite_or_zero(v: f32) -> f32 {
    if v.is_nan() {
        0.0
    } else {
        v.clamp(-65504.0, 65504.0)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use super::*;
    use half::f16;

    #[test]
    fn non_finite_float_inputs_are_sanitised() {
        let x = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1.5, 1e30, -0.25];
        let images = Images::F32 { left: &x, right: &x };
        let mut y = [f16::ZERO; 6];
        convert(&images, 0, 1, 2, &[0.0; 768], &mut y).unwrap();
        assert_eq!(y.map(|v| v.to_f32()), [0.0, 65504.0, -65504.0, 1.5, 65504.0, -0.25]);
        let mut y32 = [0f32; 6];
        convert(&images, 1, 1, 2, &[0.0; 768], &mut y32).unwrap();
        assert_eq!(y32, [0.0, 65504.0, -65504.0, 1.5, 65504.0, -0.25]);
    }

    #[test]
    fn lookup_is_exact_normalisation() {
        let mean = [0.485f32, 0.456, 0.406];
        let std = [0.229f32, 0.224, 0.225];
        let lut: Vec<f32> = (0..768).map(|i| ((i % 256) as f32 / 255.0 - mean[i / 256]) / std[i / 256]).collect();
        let x: Vec<u8> = vec![0, 128, 255, 10, 20, 30];
        let mut y = vec![f16::ZERO; 6];
        rgb8_to_planar(&Rgb8 { h: 1, w: 2 }, &lut, &x, &mut y).unwrap();
        for px in 0..2 {
            for c in 0..3 {
                let want = f16::from_f32((x[px * 3 + c] as f32 / 255.0 - mean[c]) / std[c]);
                assert_eq!(y[c * 2 + px], want);
            }
        }
    }

    #[test]
    fn a_split_over_tasks_gives_every_format_its_planar_values() {
        // 5 x 7 pixels: 15 output rows of 7, split over 1 to 7 tasks.
        let (h, w) = (5, 7);
        let lut: Vec<f32> = (0..768).map(|i| i as f32 * 0.25 - 96.0).collect();
        let rgb: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 256) as u8).collect();
        let floats: Vec<f32> = crate::testutil::values(9, h * w * 3).iter().map(|v| v * 4.0).collect();
        let halves = crate::testutil::to_f16(&floats);
        for tasks in 1..8 {
            let par = crate::testutil::Backwards(tasks);
            let mut y = vec![0f32; h * w * 3];
            convert_par(&par, &Images::Rgb8 { left: &rgb, right: &[] }, 0, h, w, &lut, &mut y).unwrap();
            for (k, v) in y.iter().enumerate() {
                let (c, px) = (k / (h * w), k % (h * w));
                assert_eq!(*v, lut[c * 256 + rgb[px * 3 + c] as usize], "rgb8, {tasks} tasks, value {k}");
            }
            let mut y = vec![f16::ZERO; h * w * 3];
            convert_par(&par, &Images::F32 { left: &[], right: &floats }, 1, h, w, &lut, &mut y).unwrap();
            assert_eq!(y, halves, "f32, {tasks} tasks");
            let mut y = vec![0f32; h * w * 3];
            convert_par(&par, &Images::F16 { left: &halves, right: &[] }, 0, h, w, &lut, &mut y).unwrap();
            assert!(y.iter().zip(&halves).all(|(a, b)| *a == b.to_f32()), "f16, {tasks} tasks");
        }
    }
}
