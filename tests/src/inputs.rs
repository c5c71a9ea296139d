//! Test inputs: the bundled real pair fitted to the resolution, and a
//! deterministic synthetic pair (smooth random texture, right view shifted by
//! a piecewise-constant disparity).

use std::path::PathBuf;

use stereo_demo::{fit, image};

/// A named RGB8 pair at `h x w`, with its normalised planar f32 form (what tract gets).
pub struct Pair {
    /// Name for messages.
    pub name: &'static str,
    /// Left RGB8 interleaved.
    pub left: Vec<u8>,
    /// Right RGB8 interleaved.
    pub right: Vec<u8>,
    /// Left, normalised planar f32.
    pub left_f32: Vec<f32>,
    /// Right, normalised planar f32.
    pub right_f32: Vec<f32>,
}

fn pair(name: &'static str, left: Vec<u8>, right: Vec<u8>, h: usize, w: usize) -> Pair {
    let (left_f32, right_f32) = (fit::normalised_planar(&left, h, w), fit::normalised_planar(&right, h, w));
    Pair { name, left, right, left_f32, right_f32 }
}

/// The Middlebury pair in `samples/`, fitted to `h x w` as the demo does.
pub fn motorcycle(h: usize, w: usize) -> Pair {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../samples/motorcycle");
    let l = image::load_png(&dir.join("left.png")).expect("samples/motorcycle/left.png");
    let r = image::load_png(&dir.join("right.png")).expect("samples/motorcycle/right.png");
    let f = fit::fit(&l, &r, h, w).expect("fit");
    pair("motorcycle", f.left, f.right, h, w)
}

/// A smooth random texture whose right view is shifted left by 4 px in the
/// left half and 12 px in the right half.
pub fn synthetic(h: usize, w: usize) -> Pair {
    let mut s = 0x9e3779b97f4a7c15u64;
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let (tw, th) = (w + 32, h);
    // Coarse noise, box-blurred to a texture with structure at several scales.
    let coarse: Vec<[f32; 3]> = (0..tw * th).map(|_| [next(), next(), next()]).collect();
    let blur = |x: usize, y: usize, r: usize| -> [f32; 3] {
        let mut acc = [0f32; 3];
        let mut n = 0.0;
        for yy in y.saturating_sub(r)..(y + r + 1).min(th) {
            for xx in x.saturating_sub(r)..(x + r + 1).min(tw) {
                for c in 0..3 {
                    acc[c] += coarse[yy * tw + xx][c];
                }
                n += 1.0;
            }
        }
        acc.map(|v| v / n)
    };
    let tex: Vec<[f32; 3]> = (0..tw * th)
        .map(|i| {
            let (x, y) = (i % tw, i / tw);
            let (a, b) = (blur(x, y, 1), blur(x, y, 4));
            [0, 1, 2].map(|c| (0.5 * a[c] + 0.5 * b[c]).clamp(0.0, 1.0))
        })
        .collect();
    let to_u8 = |v: f32| (v * 255.0 + 0.5) as u8;
    let mut left = vec![0u8; h * w * 3];
    let mut right = vec![0u8; h * w * 3];
    for y in 0..h {
        for x in 0..w {
            let d = if x < w / 2 { 4 } else { 12 };
            for c in 0..3 {
                left[(y * w + x) * 3 + c] = to_u8(tex[y * tw + x + 16][c]);
                right[(y * w + x) * 3 + c] = to_u8(tex[y * tw + x + 16 + d][c]);
            }
        }
    }
    pair("synthetic", left, right, h, w)
}
