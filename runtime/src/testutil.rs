//! Helpers for the kernels' unit tests: deterministic data, error measures
//! and a task runner that reverses the order.

extern crate std;
use std::vec::Vec;

use half::f16;

/// Deterministic pseudo-random values in [-1, 1) (64-bit LCG).
pub fn values(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 23) as f32) - 1.0
        })
        .collect()
}

/// Runs a split kernel's tasks last to first, to catch any dependence on
/// their order or count.
pub struct Backwards(pub usize);

impl crate::Parallel for Backwards {
    fn tasks(&self) -> usize {
        self.0
    }
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        tasks.iter_mut().rev().for_each(|t| t());
    }
}

/// Round to fp16 storage.
pub fn to_f16(v: &[f32]) -> Vec<f16> {
    v.iter().map(|x| f16::from_f32(*x)).collect()
}

/// Widen fp16 to f64 (the reference works on exactly the values the kernel sees).
pub fn f16_to_f64(v: &[f16]) -> Vec<f64> {
    v.iter().map(|x| x.to_f64()).collect()
}

/// Assert `got` (fp16 storage, f32 accumulation) equals the f64 reference
/// within one fp16 rounding of the result plus f32 accumulation error.
///
/// Kernel inputs are the fp16 values themselves, so the only differences are
/// the f32 accumulation (relative 2^-24 per term, bounded by `terms * 2^-24 *
/// magnitude`) and the final rounding to fp16 (half an ulp: 2^-11 relative).
pub fn assert_close_f16(got: &[f16], want: &[f64], magnitude: &[f64], terms: usize, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, ((g, w), m)) in got.iter().zip(want).zip(magnitude).enumerate() {
        let acc_err = terms as f64 * m * 2f64.powi(-24);
        let tol = w.abs() * 2f64.powi(-11) + acc_err + 2f64.powi(-24);
        let g = g.to_f64();
        assert!((g - w).abs() <= tol, "{what}[{i}]: got {g}, want {w} (tol {tol})");
    }
}
