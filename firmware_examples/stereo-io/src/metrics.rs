//! Disparity metrics: accuracy against ground truth, and agreement with the
//! fp32 reference.

/// `eval:` metrics over valid pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accuracy {
    /// Mean absolute error (px).
    pub epe: f64,
    /// Share with error > 1 px (%).
    pub bad1: f64,
    /// Share with error > 2 px (%).
    pub bad2: f64,
    /// Share with error > 3 px (%).
    pub bad3: f64,
    /// Pixels counted.
    pub valid: usize,
}

/// Accuracy over pixels with `0 < gt < maxdisp`, finite, and `mask` true where given.
pub fn accuracy(pred: &[f32], gt: &[f32], mask: Option<&[bool]>, maxdisp: f32) -> Accuracy {
    let (mut sum, mut b1, mut b2, mut b3, mut n) = (0.0f64, 0usize, 0usize, 0usize, 0usize);
    for (i, (p, g)) in pred.iter().zip(gt).enumerate() {
        if !(g.is_finite() && *g > 0.0 && *g < maxdisp) || mask.is_some_and(|m| !m[i]) {
            continue;
        }
        let e = (p - g).abs() as f64;
        sum += e;
        b1 += (e > 1.0) as usize;
        b2 += (e > 2.0) as usize;
        b3 += (e > 3.0) as usize;
        n += 1;
    }
    let pct = |c: usize| if n == 0 { 0.0 } else { c as f64 * 100.0 / n as f64 };
    Accuracy { epe: if n == 0 { 0.0 } else { sum / n as f64 }, bad1: pct(b1), bad2: pct(b2), bad3: pct(b3), valid: n }
}

impl std::fmt::Display for Accuracy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "eval: epe_px={:.3} bad1_pct={:.2} bad2_pct={:.2} bad3_pct={:.2} valid_px={}",
            self.epe, self.bad1, self.bad2, self.bad3, self.valid
        )
    }
}

/// `||a - b|| / ||b||` over all elements.
pub fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        num += ((x - y) as f64).powi(2);
        den += (*y as f64).powi(2);
    }
    (num / den.max(f64::MIN_POSITIVE)).sqrt()
}

/// `max |a - b|`.
pub fn max_abs(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).fold(0.0, f64::max)
}

/// Root mean square of `a`.
pub fn rms(a: &[f32]) -> f64 {
    (a.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / a.len().max(1) as f64).sqrt()
}

/// Per pixel of a `[d, n]` cost volume (d levels, n pixels): the indices of the
/// two largest values (ties to the lower index) and the gap from the second
/// to the third largest.
pub fn top2(cost: &[f32], d: usize) -> Vec<([usize; 2], f32)> {
    let n = cost.len() / d.max(1);
    (0..n)
        .map(|p| {
            let mut best = [(f32::NEG_INFINITY, 0usize); 3];
            for k in 0..d {
                let v = cost[k * n + p];
                let mut j = 3;
                while j > 0 && v > best[j - 1].0 {
                    j -= 1;
                }
                if j < 3 {
                    best.copy_within(j..2, j + 1);
                    best[j] = (v, k);
                }
            }
            let mut pair = [best[0].1, best[1].1];
            pair.sort_unstable();
            (pair, best[1].0 - best[2].0)
        })
        .collect()
}

/// Comparison of our disparity with the reference's on the pixels where the
/// two top-2 index sets agree: `(agree %, mean |diff| px, max |diff| px)`.
/// `cost_quarter` selects, for each full-resolution pixel, its quarter-scale pixel.
pub fn agreement(ours: &[f32], reference: &[f32], agree_quarter: &[bool], h: usize, w: usize) -> (f64, f64, f64) {
    let (wq, hq) = (w / 4, h / 4);
    let share = agree_quarter.iter().filter(|a| **a).count() as f64 * 100.0 / agree_quarter.len().max(1) as f64;
    let (mut sum, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
    for y in 0..h {
        for x in 0..w {
            // The context upsampling reads the 3x3 neighbourhood of the quarter pixel.
            let (qy, qx) = (y / 4, x / 4);
            let mut all = true;
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (yy, xx) = (qy as i64 + dy, qx as i64 + dx);
                    if yy >= 0 && xx >= 0 && (yy as usize) < hq && (xx as usize) < wq {
                        all &= agree_quarter[yy as usize * wq + xx as usize];
                    }
                }
            }
            if all {
                let e = (ours[y * w + x] - reference[y * w + x]).abs() as f64;
                sum += e;
                max = max.max(e);
                n += 1;
            }
        }
    }
    (share, if n == 0 { 0.0 } else { sum / n as f64 }, max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accuracy_masks_invalid_and_out_of_range() {
        let gt = [1.0, f32::INFINITY, 10.0, 300.0, 0.0];
        let pred = [1.5, 0.0, 13.5, 0.0, 5.0];
        let a = accuracy(&pred, &gt, None, 192.0);
        assert_eq!(a.valid, 2);
        assert!((a.epe - 2.0).abs() < 1e-9);
        assert_eq!((a.bad1, a.bad3), (50.0, 50.0));
    }

    #[test]
    fn top2_pairs_and_gap() {
        // 4 levels x 2 pixels, level-major: pixel 0 sees 0.1 0.9 0.5 0.2, pixel 1 sees 5 1 3 3.
        let cost = [0.1, 5.0, 0.9, 1.0, 0.5, 3.0, 0.2, 3.0];
        let t = top2(&cost, 4);
        assert_eq!(t[0].0, [1, 2]);
        assert!((t[0].1 - 0.3).abs() < 1e-6);
        // A tie for second place goes to the lower index; the gap to the third is 0.
        assert_eq!(t[1], ([0, 2], 0.0));
    }
}
