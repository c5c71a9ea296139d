//! Shared by the firmware images: [`check`] compares an inference with the
//! host's result (no_std), and, with feature `build`, [`build::prepare`]
//! generates the kernel and the embedded inputs from a build script.

#![no_std]

#[cfg(feature = "build")]
pub mod build;

use core::fmt;

/// How the device's disparity compares with the host's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Check {
    /// Pixels.
    pub pixels: usize,
    /// Pixels whose bit pattern differs from the host's.
    pub mismatches: usize,
    /// Largest |difference| among them.
    pub max_diff: f32,
    /// FNV-1a over the little-endian bit patterns, pixel by pixel.
    pub checksum: u64,
    /// Smallest disparity (px).
    pub min: f32,
    /// Largest disparity (px).
    pub max: f32,
    /// Mean disparity (px).
    pub mean: f64,
}

impl Check {
    /// True when every pixel is bit-identical to the host's.
    pub fn passed(&self) -> bool {
        self.mismatches == 0
    }
}

/// Compare `disparity` with `expected` (little-endian f32 bytes from the host).
pub fn check(disparity: &[f32], expected: &[u8]) -> Check {
    let mut c = Check {
        pixels: disparity.len(),
        mismatches: 0,
        max_diff: 0.0,
        checksum: 0xcbf2_9ce4_8422_2325,
        min: f32::INFINITY,
        max: f32::NEG_INFINITY,
        mean: 0.0,
    };
    if expected.len() != disparity.len() * 4 {
        c.mismatches = disparity.len();
    }
    let mut sum = 0.0f64;
    for (d, e) in disparity.iter().zip(expected.chunks_exact(4)) {
        let want = f32::from_le_bytes([e[0], e[1], e[2], e[3]]);
        if d.to_bits() != want.to_bits() {
            c.mismatches += 1;
            c.max_diff = c.max_diff.max((d - want).abs());
        }
        for b in d.to_bits().to_le_bytes() {
            c.checksum = (c.checksum ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
        sum += *d as f64;
        c.min = c.min.min(*d);
        c.max = c.max.max(*d);
    }
    c.mean = sum / disparity.len().max(1) as f64;
    c
}

/// A value printed with three decimals using integer arithmetic only, so an
/// image that prints it links no float formatting (and its panic paths).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Milli(pub f64);

impl fmt::Display for Milli {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // `as` saturates (NaN becomes 0): no UB, no panic.
        let m = (self.0 * 1000.0 + if self.0 < 0.0 { -0.5 } else { 0.5 }) as i64;
        let sign = if m < 0 { "-" } else { "" };
        let a = m.unsigned_abs();
        write!(f, "{sign}{}.{:03}", a / 1000, a % 1000)
    }
}

impl fmt::Display for Check {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (min, max, mean) = (Milli(self.min as f64), Milli(self.max as f64), Milli(self.mean));
        writeln!(f, "disparity: checksum fnv1a={:016x} min={min} max={max} mean={mean} px", self.checksum)?;
        if self.passed() {
            write!(f, "PASS: disparity bit-identical to the host's ({} pixels)", self.pixels)
        } else {
            write!(
                f,
                "FAIL: {} of {} pixels differ from the host's (max |diff| {})",
                self.mismatches,
                self.pixels,
                Milli(self.max_diff as f64)
            )
        }
    }
}
