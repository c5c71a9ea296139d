//! Softmax over one axis of `[outer, len, inner]`.

use crate::error::ensure;
use crate::{Element, Error};

/// Softmax (or log-softmax) along the middle axis of `[outer, len, inner]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Softmax {
    /// Product of the axes before the softmax axis.
    pub outer: usize,
    /// Length of the softmax axis.
    pub len: usize,
    /// Product of the axes after it.
    pub inner: usize,
    /// Log-softmax instead of softmax.
    pub log: bool,
}

impl Softmax {
    /// True when the slice lengths match.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        let n = self.outer * self.len * self.inner;
        self.len > 0 && x_len == n && y_len == n
    }
}

/// Numerically stable softmax: `exp(x - max) / sum`, all in f32.
pub fn softmax<I: Element, O: Element>(p: &Softmax, x: &[I], y: &mut [O]) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "softmax")?;
    for o in 0..p.outer {
        for i in 0..p.inner {
            let base = o * p.len * p.inner + i;
            let at = |k: usize| x.get(base + k * p.inner).map_or(0.0, |v| v.to_f32());
            let mut max = f32::NEG_INFINITY;
            for k in 0..p.len {
                max = max.max(at(k));
            }
            let mut sum = 0.0;
            for k in 0..p.len {
                sum += libm::expf(at(k) - max);
            }
            let log_sum = libm::logf(sum);
            for k in 0..p.len {
                let v = at(k) - max;
                let out = if p.log { v - log_sum } else { libm::expf(v) / sum };
                if let Some(d) = y.get_mut(base + k * p.inner) {
                    *d = O::from_f32(out);
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;

    use super::*;
    use crate::testutil::values;

    #[test]
    fn softmax_against_f64() {
        let (outer, len, inner) = (2, 9, 7);
        let x: std::vec::Vec<f32> = values(5, outer * len * inner).iter().map(|v| v * 30.0).collect();
        for log in [false, true] {
            let mut y = vec![0f32; x.len()];
            softmax(&Softmax { outer, len, inner, log }, &x, &mut y).unwrap();
            for o in 0..outer {
                for i in 0..inner {
                    let idx = |k: usize| (o * len + k) * inner + i;
                    let m = (0..len).map(|k| x[idx(k)] as f64).fold(f64::MIN, f64::max);
                    let s: f64 = (0..len).map(|k| (x[idx(k)] as f64 - m).exp()).sum();
                    for k in 0..len {
                        let e = (x[idx(k)] as f64 - m).exp() / s;
                        let want = if log { e.ln() } else { e };
                        assert!(
                            (y[idx(k)] as f64 - want).abs() < 1e-5 * (1.0 + want.abs()),
                            "{} vs {}",
                            y[idx(k)],
                            want
                        );
                    }
                }
            }
        }
    }
}
