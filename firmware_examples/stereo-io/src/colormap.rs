//! Disparity to colour: a perceptually ordered ramp from dark blue (0 px)
//! through cyan, green and yellow to dark red (`max` px and above); unknown
//! (non-finite) pixels are black. A 12-pixel colour bar under the image shows
//! the ramp from 0 (left) to `max` (right).

use crate::image::Rgb;

const STOPS: [(f32, [f32; 3]); 7] = [
    (0.0, [0.05, 0.03, 0.35]),
    (0.15, [0.10, 0.25, 0.85]),
    (0.35, [0.05, 0.75, 0.90]),
    (0.5, [0.25, 0.90, 0.35]),
    (0.65, [0.95, 0.90, 0.15]),
    (0.85, [0.95, 0.40, 0.05]),
    (1.0, [0.50, 0.02, 0.02]),
];

/// Colour of `t` in [0, 1].
pub fn ramp(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let i = STOPS.iter().position(|(s, _)| *s >= t).unwrap_or(STOPS.len() - 1).max(1);
    let (s0, c0) = STOPS[i - 1];
    let (s1, c1) = STOPS[i];
    let f = if s1 > s0 { (t - s0) / (s1 - s0) } else { 0.0 };
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = ((c0[c] + (c1[c] - c0[c]) * f) * 255.0 + 0.5) as u8;
    }
    out
}

/// Colour-map `disparity` (`width x height`) with 0..`max` px, plus the colour bar.
pub fn render(disparity: &[f32], width: usize, height: usize, max: f32) -> Rgb {
    const BAR: usize = 12;
    let mut data = Vec::with_capacity(width * (height + BAR) * 3);
    for v in disparity {
        data.extend_from_slice(&if v.is_finite() { ramp(*v / max) } else { [0, 0, 0] });
    }
    for _ in 0..BAR {
        for x in 0..width {
            data.extend_from_slice(&ramp(x as f32 / (width.max(2) - 1) as f32));
        }
    }
    Rgb { width, height: height + BAR, data }
}
