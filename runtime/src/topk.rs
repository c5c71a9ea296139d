//! Top-k selection along one axis (ONNX TopK with `sorted = 1`).

use core::num::NonZeroUsize;

use crate::error::ensure;
use crate::parallel::{split_units, Parallel, Sequential};
use crate::{Element, Error};

/// Select the `k` largest (or smallest) values along the middle axis of
/// `[outer, len, inner]`; values and indices are `[outer, k, inner]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopK {
    /// Product of the axes before the selection axis.
    pub outer: usize,
    /// Length of the selection axis.
    pub len: usize,
    /// Product of the axes after it.
    pub inner: usize,
    /// How many to select (at most [`MAX_K`]).
    pub k: usize,
    /// Largest (true) or smallest (false).
    pub largest: bool,
}

/// The largest `k` supported (the selection buffer lives on the stack).
pub const MAX_K: usize = 64;

impl TopK {
    /// True when `k` is supported and the slice lengths match.
    pub const fn check(&self, x_len: usize, values_len: usize, indices_len: usize) -> bool {
        self.k > 0
            && self.k <= MAX_K
            && self.k <= self.len
            && x_len == self.outer * self.len * self.inner
            && values_len == self.outer * self.k * self.inner
            && indices_len == values_len
    }
}

/// Top-k, sorted best first; equal values keep the lower index first (as ONNX
/// specifies). NaN never ranks above a number.
pub fn topk<I: Element, V: Element>(p: &TopK, x: &[I], values: &mut [V], indices: &mut [i64]) -> Result<(), Error> {
    ensure(p.check(x.len(), values.len(), indices.len()), "topk")?;
    let mut store = [(0f32, 0usize); MAX_K];
    let best = store.get_mut(..p.k).ok_or(Error::Shape { kernel: "topk" })?;
    for o in 0..p.outer {
        for i in 0..p.inner {
            let base = o * p.len * p.inner + i;
            select(p.len, p.largest, |j| x.get(base + j * p.inner).map_or(0.0, |v| v.to_f32()), best);
            for (r, (v, j)) in best.iter().enumerate() {
                let at = (o * p.k + r) * p.inner + i;
                if let (Some(dv), Some(di)) = (values.get_mut(at), indices.get_mut(at)) {
                    *dv = V::from_f32(*v);
                    *di = *j as i64;
                }
            }
        }
    }
    Ok(())
}

/// The `best.len()` best of the `len` values `value(j)` into `best`, sorted
/// best first as `(value, index)`; equal values keep the lower index first,
/// NaN ranks after every number.
fn select(len: usize, largest: bool, value: impl Fn(usize) -> f32, best: &mut [(f32, usize)]) {
    // `a` ranks strictly before `b`.
    let better = |a: f32, b: f32| !a.is_nan() && (b.is_nan() || if largest { a > b } else { a < b });
    let mut n = 0usize;
    for j in 0..len {
        let v = value(j);
        let pos = if n < best.len() {
            n += 1;
            n - 1
        } else if best.last().is_some_and(|last| better(v, last.0)) {
            n - 1
        } else {
            continue;
        };
        if let Some(slot) = best.get_mut(pos) {
            *slot = (v, j);
        }
        // Bubble up past strictly worse entries only, so ties keep index order.
        let mut q = pos;
        while q > 0 && q < best.len() && better(best[q].0, best[q - 1].0) {
            best.swap(q, q - 1);
            q -= 1;
        }
    }
}

/// The top-k disparity regression (CGI-Stereo's last step at 1/4 scale) as
/// one kernel: for every position of `[outer, len, inner]`, the `k` largest
/// values along the middle axis, their softmax, and the sum of each index
/// times its weight: `y[o, i] = sum_r softmax(top_k)[r] * index_r`. Every
/// intermediate is rounded to the input's type where the unfused steps
/// (TopK, Softmax, Cast, Mul, ReduceSum) store theirs, and computed by the
/// same formulas, so the result is bit-identical to them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopKRegression {
    /// Product of the axes before the ranked axis.
    pub outer: usize,
    /// Length of the ranked axis (the disparity levels).
    pub len: usize,
    /// Product of the axes after it.
    pub inner: usize,
    /// How many values to weigh (at most [`MAX_K`]).
    pub k: usize,
}

impl TopKRegression {
    /// True when `k` is supported and the slice lengths match.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        self.k > 0
            && self.k <= MAX_K
            && self.k <= self.len
            && x_len == self.outer * self.len * self.inner
            && y_len == self.outer * self.inner
    }
}

/// See [`TopKRegression`].
pub fn regression<I: Element, O: Element>(p: &TopKRegression, x: &[I], y: &mut [O]) -> Result<(), Error> {
    regression_par(&Sequential, p, x, y)
}

/// [`regression`] with the output positions split into runs over `par`'s
/// tasks; each position is computed by the same code for any split.
pub fn regression_par<Q: Parallel + ?Sized, I: Element, O: Element>(
    par: &Q,
    p: &TopKRegression,
    x: &[I],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "topk_regression")?;
    split_units(par, y, NonZeroUsize::MIN, |first, part| positions(p, x, first, part))
}

/// Output positions `first..` (`[outer, inner]` flattened) into `y`.
fn positions<I: Element, O: Element>(p: &TopKRegression, x: &[I], first: usize, y: &mut [O]) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "topk_regression" };
    let inner = NonZeroUsize::new(p.inner).ok_or(bad)?;
    let mut store = [(0f32, 0usize); MAX_K];
    let best = store.get_mut(..p.k).ok_or(bad)?;
    // The unfused intermediates have the activation type, the ranked input's.
    let round = |v: f32| I::from_f32(v).to_f32();
    for (n, out) in y.iter_mut().enumerate() {
        let (o, i) = ((first + n) / inner, (first + n) % inner);
        let base = o * p.len * p.inner + i;
        select(p.len, true, |j| x.get(base + j * p.inner).map_or(0.0, |v| v.to_f32()), best);
        // As the unfused Softmax: max, exponentials and their sum in f32, then each over the sum.
        let max = best.iter().fold(f32::NEG_INFINITY, |m, (v, _)| m.max(round(*v)));
        let sum = best.iter().fold(0f32, |s, (v, _)| s + crate::exp::expf(round(*v) - max));
        // As the unfused Cast, Mul and ReduceSum: weight and index rounded, product rounded, summed in f32.
        let acc = best.iter().fold(0f32, |a, (v, j)| {
            let w = round(crate::exp::expf(round(*v) - max) / sum);
            a + round(round(*j as f32) * w)
        });
        *out = O::from_f32(acc);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use super::*;
    use crate::testutil::values;

    fn reference(col: &[f32], k: usize, largest: bool) -> Vec<usize> {
        let mut idx: Vec<usize> = (0..col.len()).collect();
        // Stable sort: ties keep index order.
        idx.sort_by(|a, b| {
            let (x, y) = (col[*a], col[*b]);
            if largest {
                y.partial_cmp(&x).unwrap()
            } else {
                x.partial_cmp(&y).unwrap()
            }
        });
        idx.truncate(k);
        idx
    }

    #[test]
    fn topk_against_sorting_with_ties() {
        let (outer, len, inner) = (2, 48, 5);
        // Quantised values create many ties.
        let x: Vec<f32> = values(9, outer * len * inner).iter().map(|v| (v * 4.0).round()).collect();
        for (k, largest) in [(1, true), (2, true), (5, false), (48, true)] {
            let p = TopK { outer, len, inner, k, largest };
            let mut v = vec![0f32; outer * k * inner];
            let mut ix = vec![0i64; outer * k * inner];
            topk(&p, &x, &mut v, &mut ix).unwrap();
            for o in 0..outer {
                for i in 0..inner {
                    let col: Vec<f32> = (0..len).map(|j| x[(o * len + j) * inner + i]).collect();
                    let want = reference(&col, k, largest);
                    for (r, w) in want.iter().enumerate() {
                        let at = (o * k + r) * inner + i;
                        assert_eq!(ix[at] as usize, *w, "k={k} rank {r}");
                        assert_eq!(v[at], col[*w]);
                    }
                }
            }
        }
    }

    #[test]
    fn nan_does_not_win() {
        let x = [f32::NAN, 1.0, 3.0, f32::NAN, 2.0];
        let p = TopK { outer: 1, len: 5, inner: 1, k: 2, largest: true };
        let mut v = [0f32; 2];
        let mut ix = [0i64; 2];
        topk(&p, &x, &mut v, &mut ix).unwrap();
        assert_eq!(ix, [2, 4]);
    }

    #[test]
    fn the_regression_is_bit_identical_to_its_unfused_steps() {
        use crate::elementwise::{binary, unary, Binary, BinaryOp, Unary, UnaryOp};
        use crate::reduce::{reduce, Reduce, ReduceOp};
        use crate::softmax::{softmax, Softmax};
        use half::f16;
        let (outer, len, inner, k) = (2, 48, 37, 2);
        let x = crate::testutil::to_f16(&values(11, outer * len * inner).iter().map(|v| v * 8.0).collect::<Vec<f32>>());
        let n = outer * k * inner;
        let (mut v, mut ix) = (vec![f16::ZERO; n], vec![0i64; n]);
        topk(&TopK { outer, len, inner, k, largest: true }, &x, &mut v, &mut ix).unwrap();
        let mut w = vec![f16::ZERO; n];
        softmax(&Softmax { outer, len: k, inner, log: false }, &v, &mut w).unwrap();
        let mut c = vec![f16::ZERO; n];
        unary(&Unary { op: UnaryOp::Cast, len: n }, &ix, &mut c).unwrap();
        let mut m = vec![f16::ZERO; n];
        let flat = [1, 1, 1, 1, 1, 1, n];
        binary(&Binary { op: BinaryOp::Mul, out: flat, a: flat, b: flat }, &c, &w, &mut m).unwrap();
        let mut want = vec![f16::ZERO; outer * inner];
        reduce(&Reduce { op: ReduceOp::Sum, outer, len: k, inner }, &m, &mut want).unwrap();
        let mut got = vec![f16::ZERO; outer * inner];
        let p = TopKRegression { outer, len, inner, k };
        regression(&p, &x, &mut got).unwrap();
        let bits = |t: &[f16]| t.iter().map(|e| e.to_bits()).collect::<Vec<u16>>();
        assert_eq!(bits(&got), bits(&want));
        // Split over any number of tasks, run in any order: the same bits.
        for tasks in [2, 3, 7] {
            let mut split = vec![f16::ZERO; outer * inner];
            regression_par(&crate::testutil::Backwards(tasks), &p, &x, &mut split).unwrap();
            assert_eq!(bits(&split), bits(&want), "{tasks} tasks");
        }
    }
}
