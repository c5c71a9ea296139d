//! Fixed-rank shapes for the general (broadcasting, strided) kernels.

/// Every general kernel works on 7-d shapes; lower ranks are padded with
/// leading 1s by the generator. Seven since stop 44: the copy that
/// interleaves a 3D transposed convolution's phases has an output channel
/// axis and a position and a phase axis per spatial axis.
pub const MAX_RANK: usize = 7;

/// A shape padded to [`MAX_RANK`] dimensions.
pub type Shape = [usize; MAX_RANK];

/// Number of elements of `s`.
pub const fn numel(s: &Shape) -> usize {
    let mut n = 1;
    let mut i = 0;
    while i < MAX_RANK {
        n *= s[i];
        i += 1;
    }
    n
}

/// Row-major strides of `s`.
pub const fn strides(s: &Shape) -> Shape {
    let mut st = [0; MAX_RANK];
    let mut acc = 1;
    let mut i = MAX_RANK;
    while i > 0 {
        i -= 1;
        st[i] = acc;
        acc *= s[i];
    }
    st
}

/// The multi-index of row `row` of `s` (rows: the last axis; the index's
/// last axis is 0), in the order [`next_outer`] walks them; past the last
/// row the leading axis runs past its extent.
pub(crate) fn row_index(row: usize, s: &Shape) -> Shape {
    let mut idx = [0; MAX_RANK];
    let mut rest = row;
    let mut axis = MAX_RANK - 1;
    while axis > 1 {
        axis -= 1;
        // `checked_*`: an extent of 0 (no rows) gives no division to panic on.
        idx[axis] = rest.checked_rem(s[axis]).unwrap_or(0);
        rest = rest.checked_div(s[axis]).unwrap_or(0);
    }
    idx[0] = rest;
    idx
}

/// Advance the multi-index `idx` over the first `MAX_RANK - 1` axes of `s`
/// (the last axis is the kernels' inner loop). Returns false when done.
#[inline]
pub(crate) fn next_outer(idx: &mut Shape, s: &Shape) -> bool {
    next_leading(idx, s, MAX_RANK - 1)
}

/// Advance the multi-index `idx` over the first `axes` axes of `s` (the
/// others are inner loops). Returns false when done.
#[inline]
pub(crate) fn next_leading(idx: &mut Shape, s: &Shape, axes: usize) -> bool {
    let mut axis = axes.min(MAX_RANK);
    while axis > 0 {
        axis -= 1;
        idx[axis] += 1;
        if idx[axis] < s[axis] {
            return true;
        }
        idx[axis] = 0;
    }
    false
}

/// Dot product of an index with strides (signed).
#[inline]
pub(crate) fn offset(idx: &Shape, strides: &[isize; MAX_RANK]) -> isize {
    let mut o = 0;
    for (i, s) in idx.iter().zip(strides) {
        o += *i as isize * *s;
    }
    o
}
