//! Camera input: interleaved 8-bit RGB to the network's normalised planar input.

use crate::error::ensure;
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
    ensure(p.check(x.len(), lut.len(), y.len()), "rgb8_to_planar")?;
    let plane = p.h * p.w;
    for c in 0..3 {
        let table = lut.get(c * 256..(c + 1) * 256).ok_or(Error::Shape { kernel: "rgb8_to_planar" })?;
        let dst = y.get_mut(c * plane..(c + 1) * plane).ok_or(Error::Shape { kernel: "rgb8_to_planar" })?;
        for (d, px) in dst.iter_mut().zip(x.chunks_exact(3)) {
            let v = px.get(c).map_or(0, |v| *v as usize);
            *d = O::from_f32(table.get(v).copied().unwrap_or(0.0));
        }
    }
    Ok(())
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
    let n = 3 * h * w;
    ensure(y.len() == n, "input")?;
    fn pick<T>(index: usize, left: T, right: T) -> T {
        if index == 0 {
            left
        } else {
            right
        }
    }
    match *images {
        Images::F32 { left, right } => {
            let x = pick(index, left, right);
            ensure(x.len() == n, "input")?;
            for (d, s) in y.iter_mut().zip(x) {
                *d = O::from_f32(finite_or_zero(*s));
            }
            Ok(())
        }
        Images::F16 { left, right } => {
            let x = pick(index, left, right);
            ensure(x.len() == n, "input")?;
            for (d, s) in y.iter_mut().zip(x) {
                *d = O::from_f32(finite_or_zero(s.to_f32()));
            }
            Ok(())
        }
        Images::Rgb8 { left, right } => rgb8_to_planar(&Rgb8 { h, w }, lut, pick(index, left, right), y),
    }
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
}
