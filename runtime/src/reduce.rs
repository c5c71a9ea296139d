//! Reductions over one group of contiguous axes: `x[outer, len, inner] -> y[outer, inner]`.

use crate::error::ensure;
use crate::{Element, Error};

/// A reduction, accumulated in f32.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReduceOp {
    /// Sum.
    Sum,
    /// Arithmetic mean.
    Mean,
    /// Euclidean norm `sqrt(sum x^2)`.
    L2,
    /// Sum of squares.
    SumSquare,
    /// Maximum.
    Max,
    /// Minimum.
    Min,
}

/// Reduce the middle axis of `[outer, len, inner]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reduce {
    /// The reduction.
    pub op: ReduceOp,
    /// Product of the axes before the reduced ones.
    pub outer: usize,
    /// Product of the reduced axes.
    pub len: usize,
    /// Product of the axes after the reduced ones.
    pub inner: usize,
}

impl Reduce {
    /// True when the slice lengths match.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        x_len == self.outer * self.len * self.inner && y_len == self.outer * self.inner
    }
}

/// Reduction kernel. Rows of `inner` elements are accumulated in an f32 stack
/// buffer, so the reduced axis is read contiguously. An empty axis gives the
/// identity (0 for sums and norms, -inf / +inf for max / min, NaN for the mean).
pub fn reduce<I: Element, O: Element>(p: &Reduce, x: &[I], y: &mut [O]) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "reduce")?;
    const CHUNK: usize = 256;
    let mut acc = [0f32; CHUNK];
    let mut row = [0f32; CHUNK];
    let init = match p.op {
        ReduceOp::Max => f32::NEG_INFINITY,
        ReduceOp::Min => f32::INFINITY,
        _ => 0.0,
    };
    for o in 0..p.outer {
        for i0 in (0..p.inner).step_by(CHUNK) {
            let n = CHUNK.min(p.inner - i0);
            acc.iter_mut().take(n).for_each(|a| *a = init);
            for k in 0..p.len {
                let start = (o * p.len + k) * p.inner + i0;
                let src = x.get(start..start + n).ok_or(Error::Shape { kernel: "reduce" })?;
                I::load(src, &mut row);
                let pairs = acc.iter_mut().zip(row.iter()).take(n);
                match p.op {
                    ReduceOp::Sum | ReduceOp::Mean => pairs.for_each(|(a, v)| *a += *v),
                    ReduceOp::L2 | ReduceOp::SumSquare => pairs.for_each(|(a, v)| *a += *v * *v),
                    ReduceOp::Max => pairs.for_each(|(a, v)| *a = a.max(*v)),
                    ReduceOp::Min => pairs.for_each(|(a, v)| *a = a.min(*v)),
                }
            }
            let start = o * p.inner + i0;
            let dst = y.get_mut(start..start + n).ok_or(Error::Shape { kernel: "reduce" })?;
            let scale = 1.0 / p.len as f32;
            for (d, a) in dst.iter_mut().zip(acc.iter()) {
                let v = match p.op {
                    ReduceOp::Mean => *a * scale,
                    ReduceOp::L2 => libm::sqrtf(*a),
                    _ => *a,
                };
                *d = O::from_f32(v);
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
    use crate::testutil::{to_f16, values};

    #[test]
    fn all_reductions_against_f64() {
        let (outer, len, inner) = (3, 5, 300);
        let x = to_f16(&values(3, outer * len * inner));
        for op in [ReduceOp::Sum, ReduceOp::Mean, ReduceOp::L2, ReduceOp::SumSquare, ReduceOp::Max, ReduceOp::Min] {
            let mut y = vec![0f32; outer * inner];
            reduce(&Reduce { op, outer, len, inner }, &x, &mut y).unwrap();
            for o in 0..outer {
                for i in 0..inner {
                    let col: std::vec::Vec<f64> = (0..len).map(|k| x[(o * len + k) * inner + i].to_f64()).collect();
                    let want = match op {
                        ReduceOp::Sum => col.iter().sum(),
                        ReduceOp::Mean => col.iter().sum::<f64>() / len as f64,
                        ReduceOp::L2 => col.iter().map(|v| v * v).sum::<f64>().sqrt(),
                        ReduceOp::SumSquare => col.iter().map(|v| v * v).sum(),
                        ReduceOp::Max => col.iter().cloned().fold(f64::MIN, f64::max),
                        ReduceOp::Min => col.iter().cloned().fold(f64::MAX, f64::min),
                    };
                    let got = y[o * inner + i] as f64;
                    assert!((got - want).abs() < 1e-6, "{op:?}: {got} vs {want}");
                }
            }
        }
    }
}
