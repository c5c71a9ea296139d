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
    /// Sum of the squared differences from the host's disparity.
    pub sum_sq_diff: f64,
    /// Sum of the squares of the host's disparity.
    pub sum_sq_ref: f64,
    /// Sum of the |differences| from the host's disparity.
    pub sum_abs_diff: f64,
}

impl Check {
    /// True when every pixel is bit-identical to the host's.
    pub fn passed(&self) -> bool {
        self.mismatches == 0
    }

    /// Relative L2 difference from the host's disparity.
    pub fn rel_l2(&self) -> f64 {
        sqrt(self.sum_sq_diff / self.sum_sq_ref.max(f64::MIN_POSITIVE))
    }

    /// Mean |difference| from the host's disparity (px).
    pub fn mean_abs_diff(&self) -> f64 {
        self.sum_abs_diff / self.pixels.max(1) as f64
    }

    /// This comparison held to a relative L2 difference of at most `tol`
    /// from the host's disparity instead of bit-identity (a build that
    /// computes in another precision than the host, as with the runtime's
    /// `fp16-arith` feature).
    pub fn within(self, tol: f64) -> Within {
        Within { check: self, tol }
    }
}

/// A [`Check`] held to a relative L2 tolerance ([`Check::within`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Within {
    /// The comparison.
    pub check: Check,
    /// Largest relative L2 difference that passes.
    pub tol: f64,
}

impl Within {
    /// True when the relative L2 difference is within the tolerance (a NaN
    /// fails).
    pub fn passed(&self) -> bool {
        self.check.rel_l2() <= self.tol
    }
}

/// Square root by Newton's iteration (no_std has no `f64::sqrt`); NaN for
/// negative or NaN input.
fn sqrt(v: f64) -> f64 {
    if v.is_nan() || v < 0.0 {
        return f64::NAN;
    }
    if v == 0.0 || v.is_infinite() {
        return v;
    }
    let mut x = if v > 1.0 { v } else { 1.0 };
    for _ in 0..200 {
        let next = 0.5 * (x + v / x);
        if next >= x {
            break;
        }
        x = next;
    }
    x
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
        sum_sq_diff: 0.0,
        sum_sq_ref: 0.0,
        sum_abs_diff: 0.0,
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
        let diff = (*d as f64) - (want as f64);
        c.sum_sq_diff += diff * diff;
        c.sum_abs_diff += diff.abs();
        c.sum_sq_ref += (want as f64) * (want as f64);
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

impl fmt::Display for Within {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.check;
        let (min, max, mean) = (Milli(c.min as f64), Milli(c.max as f64), Milli(c.mean));
        writeln!(f, "disparity: checksum fnv1a={:016x} min={min} max={max} mean={mean} px", c.checksum)?;
        // Relative figures in thousandths of a percent (integer formatting only).
        let (rel, tol) = (Milli(c.rel_l2() * 100.0), Milli(self.tol * 100.0));
        let verdict = if self.passed() { "PASS" } else { "FAIL" };
        write!(
            f,
            "{verdict}: disparity rel L2 {rel} % (tolerance {tol} %) from the host's, {} of {} pixels differ (mean |diff| {} px, max {})",
            c.mismatches,
            c.pixels,
            Milli(c.mean_abs_diff()),
            Milli(c.max_diff as f64)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes(v: &[f32]) -> [u8; 16] {
        let mut out = [0u8; 16];
        for (o, x) in out.chunks_exact_mut(4).zip(v) {
            o.copy_from_slice(&x.to_le_bytes());
        }
        out
    }

    #[test]
    fn square_roots_are_exact_for_squares_and_nan_for_negatives() {
        for v in [0.0, 1.0, 4.0, 0.25, 1e-6, 2.5e7] {
            assert!((sqrt(v * v) - v).abs() <= 1e-15 * v, "{v}");
        }
        assert!(sqrt(-1.0).is_nan() && sqrt(f64::NAN).is_nan());
    }

    #[test]
    fn the_tolerance_holds_the_relative_l2_difference() {
        let host = bytes(&[3.0, 4.0, 0.0, 0.0]);
        let same = check(&[3.0, 4.0, 0.0, 0.0], &host);
        assert!(same.passed() && same.within(0.0).passed());
        // |diff| = 0.5 against |host| = 5: rel L2 0.1.
        let off = check(&[3.0, 4.5, 0.0, 0.0], &host);
        assert!(!off.passed());
        assert!((off.rel_l2() - 0.1).abs() < 1e-12);
        assert!(off.within(0.11).passed() && !off.within(0.09).passed());
        assert!((off.mean_abs_diff() - 0.125).abs() < 1e-12);
        let nan = check(&[f32::NAN, 4.0, 0.0, 0.0], &host);
        assert!(!nan.within(1e9).passed());
    }
}
