//! Mixed precision where fp16 is unsafe: run the all-f32 build of the same
//! graph (the same kernels; the suite checks it against tract) on calibration
//! pairs, record every tensor's range, and keep in f32 each tensor whose
//! values would overflow fp16 or whose whole range is subnormal in fp16.
//!
//! Why those two rules: a normal fp16 value is stored with a relative error of
//! at most 2^-11, so relative to a tensor's largest magnitude `S` the error is
//! at most 2^-11 * S; a subnormal one with an absolute error of at most 2^-25,
//! which is below 2^-11 * S unless `S < 2^-14`. So subnormal values (many
//! softmax and sigmoid outputs are) cost nothing at the tensor's own scale;
//! precision is only lost when the whole tensor is below 2^-14, and range
//! only when it nears 65504. (The subnormal share is still reported.)
//!
//! The calibration pairs are synthesised here (textured layers at several
//! depths, see [`synthetic_pairs`]), never taken from an evaluation set
//! (Middlebury, KITTI, ETH3D, Scene Flow): choosing precision is choosing a
//! setting, and settings are not picked on evaluation data.

use std::collections::BTreeMap;

use cgi_stereo_runtime as rt;

use crate::compile::Compiled;
use crate::error::Result;
use crate::execute;

/// Largest magnitude a tensor may reach in calibration and stay fp16: a
/// quarter of fp16's largest finite value (65504), as headroom for inputs the
/// calibration did not see.
pub const FP16_SAFE_MAX: f32 = 16384.0;

/// Smallest normal fp16 magnitude (2^-14): a tensor whose largest magnitude
/// is below it (and not zero) loses precision at its own scale.
pub const FP16_MIN_NORMAL: f32 = 6.103_515_6e-5;

/// What calibration saw of one tensor, over all pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorRange {
    /// ONNX name.
    pub name: String,
    /// Largest magnitude.
    pub max_abs: f32,
    /// Fraction of non-zero values below [`FP16_MIN_NORMAL`] in magnitude.
    pub subnormal_fraction: f64,
    /// Whether it is kept in f32, and why.
    pub keep_f32: Option<&'static str>,
}

/// The calibration of a build.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Pairs it ran.
    pub pairs: usize,
    /// Every computed float tensor, by name.
    pub tensors: Vec<TensorRange>,
}

impl Calibration {
    /// Names of the tensors to keep in f32.
    pub fn keep_f32(&self) -> Vec<String> {
        self.tensors.iter().filter(|t| t.keep_f32.is_some()).map(|t| t.name.clone()).collect()
    }
}

#[derive(Default)]
struct Ranges {
    /// name -> (max |x|, non-zero count, subnormal count)
    seen: BTreeMap<String, (f32, u64, u64)>,
}

impl rt::Probe for Ranges {
    fn tensor(&mut self, name: &str, _shape: &[usize], data: rt::TensorData<'_>) {
        let rt::TensorData::F32(v) = data else { return };
        let e = self.seen.entry(name.to_string()).or_insert((0.0, 0, 0));
        for x in v.iter().map(|x| x.abs()) {
            // NaN compares false everywhere and so is counted nowhere.
            e.0 = e.0.max(x);
            if x > 0.0 {
                e.1 += 1;
                if x < FP16_MIN_NORMAL {
                    e.2 += 1;
                }
            }
        }
    }
}

/// `n` synthetic RGB8 pairs (interleaved, `h x w`): a smooth random texture
/// as background and textured rectangles in front of it, each layer shifted in
/// the right view by its own disparity (0 to `w / 8` pixels).
pub fn synthetic_pairs(h: usize, w: usize, n: usize) -> Vec<(Vec<u8>, Vec<u8>)> {
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut next = move |m: usize| {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 33) as usize) % m.max(1)
    };
    (0..n)
        .map(|_| {
            // Layers: (x0, y0, x1, y1, disparity, texture seed); the first is the background.
            let mut layers = vec![(0, 0, w, h, next(w / 32 + 1), next(1 << 16))];
            for _ in 0..4 {
                let (x0, y0) = (next(w), next(h));
                let (x1, y1) = ((x0 + 8 + next(w / 2)).min(w), (y0 + 8 + next(h / 2)).min(h));
                layers.push((x0, y0, x1, y1, next(w / 8 + 1), next(1 << 16)));
            }
            let texel = |seed: usize, x: usize, y: usize, c: usize| -> u8 {
                // Smooth value noise: a hashed lattice every 4 px, blended bilinearly.
                let hash = |i: usize, j: usize| {
                    let mut v = (i.wrapping_mul(73_856_093)
                        ^ j.wrapping_mul(19_349_663)
                        ^ seed.wrapping_mul(83_492_791)) as u64;
                    v ^= v >> 13;
                    v = v.wrapping_mul(0x5bd1_e995);
                    ((v >> 16) % 256) as f32
                };
                let (gx, gy) = (x / 4, y / 4);
                let (fx, fy) = ((x % 4) as f32 / 4.0, (y % 4) as f32 / 4.0);
                let k = c * 7919;
                let a = hash(gx + k, gy) * (1.0 - fx) + hash(gx + 1 + k, gy) * fx;
                let b = hash(gx + k, gy + 1) * (1.0 - fx) + hash(gx + 1 + k, gy + 1) * fx;
                (a * (1.0 - fy) + b * fy) as u8
            };
            let render = |shifted: bool| -> Vec<u8> {
                let mut img = vec![0u8; h * w * 3];
                for (y, row) in img.chunks_exact_mut(w * 3).enumerate() {
                    for (x, px) in row.chunks_exact_mut(3).enumerate() {
                        // The front-most layer covering this pixel (in the right view the
                        // layer appears `d` pixels to the left).
                        let hit = layers.iter().rev().find(|(x0, y0, x1, y1, d, _)| {
                            let xs = if shifted { x + d } else { x };
                            xs >= *x0 && xs < *x1 && y >= *y0 && y < *y1
                        });
                        if let Some(&(_, _, _, _, d, seed)) = hit {
                            let xs = if shifted { x + d } else { x };
                            for (c, v) in px.iter_mut().enumerate() {
                                *v = texel(seed, xs, y, c);
                            }
                        }
                    }
                }
                img
            };
            (render(false), render(true))
        })
        .collect()
}

/// Calibrate with the all-f32 build `reference` on `pairs` (RGB8 at its resolution).
pub fn run(reference: &Compiled, pairs: &[(Vec<u8>, Vec<u8>)]) -> Result<Calibration> {
    let mut ranges = Ranges::default();
    for (left, right) in pairs {
        let images = rt::image::Images::Rgb8 { left, right };
        execute::run(reference, images, &mut ranges)?;
    }
    let tensors = ranges
        .seen
        .into_iter()
        .map(|(name, (max_abs, nonzero, tiny))| {
            let subnormal_fraction = if nonzero == 0 { 0.0 } else { tiny as f64 / nonzero as f64 };
            let keep_f32 = if max_abs > FP16_SAFE_MAX || max_abs.is_nan() {
                Some("range")
            } else if max_abs > 0.0 && max_abs < FP16_MIN_NORMAL {
                Some("underflow")
            } else {
                None
            };
            TensorRange { name, max_abs, subnormal_fraction, keep_f32 }
        })
        .collect();
    Ok(Calibration { pairs: pairs.len(), tensors })
}
