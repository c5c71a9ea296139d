//! Fitting an arbitrary image pair to the compiled resolution.
//!
//! A pair larger than the compiled `H x W` is downscaled by the smallest
//! integer factor `k` that makes it fit (box filter over `k x k` blocks), so
//! disparities shrink by exactly `k`; the result (or a smaller pair as it is)
//! is placed at the top-left and padded by replicating the last row and
//! column. The network's output is cropped back to the valid region and its
//! disparities multiplied by `k`, then upsampled `k x` (nearest) to the
//! original size.

use crate::image::Rgb;

/// A pair prepared for the network.
#[derive(Debug, Clone)]
pub struct Fitted {
    /// Left image, `h x w` RGB8 interleaved.
    pub left: Vec<u8>,
    /// Right image.
    pub right: Vec<u8>,
    /// Downscale factor (1 = none).
    pub factor: usize,
    /// Valid rows of the fitted image (before padding).
    pub valid_h: usize,
    /// Valid columns.
    pub valid_w: usize,
    /// Original size.
    pub orig: (usize, usize),
}

fn downscale(img: &Rgb, k: usize) -> Rgb {
    let (w, h) = (img.width.div_ceil(k), img.height.div_ceil(k));
    let mut data = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            let mut n = 0;
            for yy in y * k..((y + 1) * k).min(img.height) {
                for xx in x * k..((x + 1) * k).min(img.width) {
                    let p = img.pixel(xx, yy);
                    for c in 0..3 {
                        acc[c] += p[c] as u32;
                    }
                    n += 1;
                }
            }
            for c in 0..3 {
                data[(y * w + x) * 3 + c] = ((acc[c] + n / 2) / n) as u8;
            }
        }
    }
    Rgb { width: w, height: h, data }
}

fn pad(img: &Rgb, h: usize, w: usize) -> Vec<u8> {
    let mut out = vec![0u8; h * w * 3];
    for y in 0..h {
        for x in 0..w {
            let p = img.pixel(x.min(img.width - 1), y.min(img.height - 1));
            out[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&p);
        }
    }
    out
}

/// Prepare a pair (same size required) for an `h x w` network.
pub fn fit(left: &Rgb, right: &Rgb, h: usize, w: usize) -> anyhow::Result<Fitted> {
    if (left.width, left.height) != (right.width, right.height) {
        anyhow::bail!("left is {}x{} but right is {}x{}", left.width, left.height, right.width, right.height);
    }
    if left.width == 0 || left.height == 0 {
        anyhow::bail!("empty image");
    }
    let k = left.height.div_ceil(h).max(left.width.div_ceil(w)).max(1);
    let (l, r) = if k > 1 { (downscale(left, k), downscale(right, k)) } else { (left.clone(), right.clone()) };
    Ok(Fitted {
        left: pad(&l, h, w),
        right: pad(&r, h, w),
        factor: k,
        valid_h: l.height,
        valid_w: l.width,
        orig: (left.height, left.width),
    })
}

impl Fitted {
    /// The network's `h x w` disparity back at the original size, in original pixels.
    pub fn restore(&self, disparity: &[f32], w: usize) -> Vec<f32> {
        let (oh, ow) = self.orig;
        let k = self.factor;
        let mut out = vec![0f32; oh * ow];
        for y in 0..oh {
            for x in 0..ow {
                let (sy, sx) = ((y / k).min(self.valid_h - 1), (x / k).min(self.valid_w - 1));
                out[y * ow + x] = disparity[sy * w + sx] * k as f32;
            }
        }
        out
    }
}

/// Interleaved RGB8 to the network's normalised planar f32 input (ImageNet statistics).
pub fn normalised_planar(rgb: &[u8], h: usize, w: usize) -> Vec<f32> {
    const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
    const STD: [f32; 3] = [0.229, 0.224, 0.225];
    let mut out = vec![0f32; 3 * h * w];
    for i in 0..h * w {
        for c in 0..3 {
            out[c * h * w + i] = (rgb[i * 3 + c] as f32 / 255.0 - MEAN[c]) / STD[c];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_pairs_shrink_by_an_integer_factor_and_restore() {
        let img = Rgb { width: 10, height: 5, data: (0..150).map(|v| v as u8).collect() };
        let f = fit(&img, &img, 4, 4).unwrap();
        assert_eq!((f.factor, f.valid_w, f.valid_h), (3, 4, 2));
        let disp = vec![1.0f32; 16];
        let back = f.restore(&disp, 4);
        assert_eq!(back.len(), 50);
        assert!(back.iter().all(|v| *v == 3.0));
        let small = fit(&img, &img, 8, 16).unwrap();
        assert_eq!(small.factor, 1);
        // Padding replicates the last column.
        // Row 0, column 12 (past the image width 10).
        assert_eq!(&small.left[36..39], &img.data[27..30]);
    }
}
