//! Softmax over one axis of `[outer, len, inner]`.

use crate::element::{narrow_slice, widen_slice};
use crate::error::ensure;
use crate::exp::expf;
use crate::parallel::{bands, run_each, Band, Parallel, Rows, Sequential, MAX_TASKS};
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
    softmax_par(&Sequential, p, x, y)
}

/// Positions of the inner axis computed together (their exponentials are kept).
const CHUNK: usize = 64;
/// The longest softmax axis whose exponentials are kept (longer ones are
/// recomputed, position by position).
const KEEP: usize = 16;

/// [`softmax`] with the inner axis split into bands over `par`'s tasks; every
/// value is computed by the same code for any split.
pub fn softmax_par<Q: Parallel + ?Sized, I: Element, O: Element>(
    par: &Q,
    p: &Softmax,
    x: &[I],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "softmax")?;
    let bad = Error::Shape { kernel: "softmax" };
    // The inner axis as `rows x width` with `width` dividing it, at most CHUNK.
    let width = (1..=CHUNK.min(p.inner)).rev().find(|w| p.inner.is_multiple_of(*w)).unwrap_or(1);
    let rows = p.inner / width;
    let tasks = par.tasks().clamp(1, MAX_TASKS).min(rows).max(1);
    let mut parts = bands(y, p.outer * p.len, rows, width, tasks).ok_or(bad)?;
    let mut results = [Ok(()); MAX_TASKS];
    let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
    for (part, result) in parts.iter_mut().zip(results.iter_mut()) {
        let job = move || *result = band(p, x, part, width);
        jobs.push(job).map_err(|_| bad)?;
    }
    run_each(par, &mut jobs);
    drop(jobs);
    results.iter().try_for_each(|r| *r)
}

/// The rows of one band: `width` consecutive inner positions at a time.
/// The first [`KEEP`] inputs of the axis are widened once and replaced by
/// their exponentials; the values of longer axes are widened again where
/// needed. Lanes past `width` hold values that are never stored.
fn band<I: Element, O: Element>(p: &Softmax, x: &[I], y: &mut Band<'_, O>, width: usize) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "softmax" };
    let mut kept = [[0f32; CHUNK]; KEEP];
    let (mut tmp, mut out) = ([0f32; CHUNK], [0f32; CHUNK]);
    for row in y.range() {
        for o in 0..p.outer {
            let pos = row * width;
            // Input `k` at this row's positions, widened into `dst`.
            let load = |k: usize, dst: &mut [f32; CHUNK]| {
                let at = (o * p.len + k) * p.inner + pos;
                if let Some(src) = x.get(at..at + width) {
                    widen_slice(src, dst);
                }
            };
            let mut max = [f32::NEG_INFINITY; CHUNK];
            for k in 0..p.len {
                let v = if let Some(v) = kept.get_mut(k) { v } else { &mut tmp };
                load(k, v);
                for (m, v) in max.iter_mut().zip(v.iter()) {
                    *m = m.max(*v);
                }
            }
            let mut sum = [0f32; CHUNK];
            for k in 0..p.len {
                let v = if let Some(v) = kept.get_mut(k) {
                    v
                } else {
                    load(k, &mut tmp);
                    &mut tmp
                };
                for ((s, m), v) in sum.iter_mut().zip(&max).zip(v.iter_mut()) {
                    *v = expf(*v - m);
                    *s += *v;
                }
            }
            let mut log_sum = [0f32; CHUNK];
            if p.log {
                for (l, s) in log_sum.iter_mut().zip(&sum) {
                    *l = libm::logf(*s);
                }
            }
            for k in 0..p.len {
                if p.log {
                    load(k, &mut tmp);
                    for (d, ((v, m), l)) in out.iter_mut().zip(tmp.iter().zip(&max).zip(&log_sum)) {
                        *d = *v - m - l;
                    }
                } else if let Some(e) = kept.get(k) {
                    for (d, (e, s)) in out.iter_mut().zip(e.iter().zip(&sum)) {
                        *d = e / s;
                    }
                } else {
                    load(k, &mut tmp);
                    for (d, ((v, m), s)) in out.iter_mut().zip(tmp.iter().zip(&max).zip(&sum)) {
                        *d = expf(*v - m) / s;
                    }
                }
                let dst = y.row_mut(o * p.len + k, row).ok_or(bad)?;
                narrow_slice(out.get(..width).unwrap_or_default(), dst);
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
    use crate::testutil::{values, Backwards};

    #[test]
    fn softmax_against_f64() {
        for (outer, len, inner, log) in [(2, 9, 7, false), (2, 9, 7, true), (1, 20, 130, false), (3, 4, 67, true)] {
            let x: std::vec::Vec<f32> = values(5, outer * len * inner).iter().map(|v| v * 30.0).collect();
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

    #[test]
    fn any_split_gives_the_same_bits() {
        for (len, inner) in [(9, 640), (20, 96), (3, 5)] {
            let x = values(8, 2 * len * inner);
            let p = Softmax { outer: 2, len, inner, log: false };
            let mut one = vec![0f32; x.len()];
            softmax(&p, &x, &mut one).unwrap();
            for tasks in [2, 3, MAX_TASKS] {
                let mut many = vec![0f32; x.len()];
                softmax_par(&Backwards(tasks), &p, &x, &mut many).unwrap();
                assert!(one.iter().zip(&many).all(|(a, b)| a.to_bits() == b.to_bits()), "{len}x{inner}, {tasks} tasks");
            }
        }
    }
}
