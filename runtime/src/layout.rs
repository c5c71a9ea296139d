//! Data movement: concatenation into slices, strided copies (Slice, Transpose,
//! Expand) and constant padding.

use core::num::NonZeroUsize;

use crate::error::ensure;
use crate::parallel::{split_units, Parallel, Sequential};
use crate::shape::{self, Shape, MAX_RANK};
use crate::{Element, Error};

/// Copy one input of a concatenation into its slice of the output:
/// `y[o, offset .. offset + chunk] = x[o, ..]` for each of `outer` rows of
/// `out_chunk` output elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Place {
    /// Product of the axes before the concatenation axis.
    pub outer: usize,
    /// Elements of the input per outer index.
    pub chunk: usize,
    /// Elements of the output per outer index.
    pub out_chunk: usize,
    /// Where the input's chunk starts inside the output's.
    pub offset: usize,
}

impl Place {
    /// True when the input fits its slice and the lengths match.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        self.offset + self.chunk <= self.out_chunk
            && x_len == self.outer * self.chunk
            && y_len == self.outer * self.out_chunk
    }
}

/// Concatenation placement (one input). Between fp16 tensors the values
/// are copied as bit patterns, as [`strided`] copies them (the network's
/// one concatenation at 256x512, two 2 MiB halves: 1.5 ms converting each
/// value through f32).
pub fn place<I: Element, O: Element>(p: &Place, x: &[I], y: &mut [O]) -> Result<(), Error> {
    place_par(&Sequential, p, x, y)
}

/// [`place`] split over `par`'s tasks: by outer rows, or where there is one
/// (the network's concatenation along channels) by runs of the chunk.
pub fn place_par<Q: Parallel + ?Sized, I: Element, O: Element>(
    par: &Q,
    p: &Place,
    x: &[I],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "place")?;
    if let (Some(x), Some(y)) = (I::f16_bits(x), O::f16_bits_mut(y)) {
        return place_split(par, p, x, y, |d, s| d.iter_mut().zip(s).for_each(|(d, s)| *d = *s));
    }
    place_split(par, p, x, y, |d, s| {
        for (d, s) in d.iter_mut().zip(s) {
            *d = O::from_f32(s.to_f32());
        }
    })
}

/// Elements per unit of a split of one chunk.
const CHUNK_UNIT: NonZeroUsize = NonZeroUsize::new(1024).unwrap();

/// The split of [`place_par`], each piece copied by `copy` (equal lengths).
fn place_split<Q: Parallel + ?Sized, S: Sync, D: Send>(
    par: &Q,
    p: &Place,
    x: &[S],
    y: &mut [D],
    copy: impl Fn(&mut [D], &[S]) + Sync,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "place" };
    if p.outer == 1 {
        // One chunk: its slice of the output is contiguous.
        let dst = y.get_mut(p.offset..p.offset + p.chunk).ok_or(bad)?;
        return split_units(par, dst, CHUNK_UNIT, |first, part| {
            copy(part, x.get(first * CHUNK_UNIT.get()..).unwrap_or_default());
            Ok(())
        });
    }
    // Non-zero so the row split provably cannot panic.
    let Some(rows) = NonZeroUsize::new(p.out_chunk) else { return Ok(()) };
    split_units(par, y, rows, |first, part| {
        for (o, row) in (first..).zip(part.chunks_exact_mut(rows.get())) {
            let src = x.get(o * p.chunk..(o + 1) * p.chunk).ok_or(bad)?;
            let dst = row.get_mut(p.offset..p.offset + p.chunk).ok_or(bad)?;
            copy(dst, src);
        }
        Ok(())
    })
}

/// `y[idx] = x[start + sum(idx[k] * strides[k])]`: Slice (any steps), Transpose
/// and Expand (stride 0) are all this copy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Strided {
    /// Output shape.
    pub out: Shape,
    /// Input elements.
    pub x_len: usize,
    /// Input offset of output index 0.
    pub start: isize,
    /// Input stride per output axis (may be 0 or negative).
    pub strides: [isize; MAX_RANK],
}

impl Strided {
    /// True when every addressed input element is in bounds and lengths match.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        if shape::numel(&self.out) == 0 {
            return x_len == self.x_len && y_len == 0;
        }
        let (mut lo, mut hi) = (self.start, self.start);
        let mut i = 0;
        while i < MAX_RANK {
            let span = (self.out[i] as isize - 1) * self.strides[i];
            if span < 0 {
                lo += span;
            } else {
                hi += span;
            }
            i += 1;
        }
        lo >= 0 && hi < self.x_len as isize && x_len == self.x_len && y_len == shape::numel(&self.out)
    }
}

/// Strided copy. fp16 to fp16 copies bit patterns, which is what widening
/// and narrowing each value gives for every finite value (activations are
/// finite: every kernel saturates its fp16 stores).
pub fn strided<I: Element, O: Element>(p: &Strided, x: &[I], y: &mut [O]) -> Result<(), Error> {
    strided_par(&Sequential, p, x, y)
}

/// [`strided`] split over `par`'s tasks by blocks of its last two output
/// axes (each element is copied alike for any split).
pub fn strided_par<Q: Parallel + ?Sized, I: Element, O: Element>(
    par: &Q,
    p: &Strided,
    x: &[I],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "strided")?;
    if let (Some(x), Some(y)) = (I::f16_bits(x), O::f16_bits_mut(y)) {
        return walk(par, p, x, y, |v| v);
    }
    walk(par, p, x, y, |v| O::from_f32(v.to_f32()))
}

/// The copy of [`strided`], each element converted by `f`. The last two
/// axes are the inner loops (a short last axis, such as the two phases an
/// interleave alternates, then does not start each row over; where those two
/// phases are contiguous rows of the source, a block zips the two rows); the
/// blocks they form are split over `par`'s tasks.
fn walk<Q: Parallel + ?Sized, S: Copy + Sync, D: Send>(
    par: &Q,
    p: &Strided,
    x: &[S],
    y: &mut [D],
    f: impl Fn(S) -> D + Sync,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "strided" };
    let [.., rows, inner] = p.out;
    let [.., row_step, step] = p.strides;
    // Non-zero so the splits provably cannot panic.
    let (Some(inner), Some(block)) = (NonZeroUsize::new(inner), NonZeroUsize::new(rows * inner)) else {
        return Ok(());
    };
    split_units(par, y, block, |first, part| {
        // The multi-index of block `first` (its row `first * rows`, whose
        // index on the next-to-last axis is 0).
        let mut idx = shape::row_index(first * rows, &p.out);
        // `rows` consecutive source elements from `at`.
        let source = |at: isize| usize::try_from(at).ok().and_then(|a| x.get(a..a + rows)).ok_or(bad);
        for out in part.chunks_exact_mut(block.get()) {
            let base = p.start + shape::offset(&idx, &p.strides);
            if row_step == 1 && inner.get() == 2 {
                // Two phases interleaved: each a contiguous source row.
                let (even, odd) = (source(base)?, source(base + step)?);
                for ((d, a), b) in out.chunks_exact_mut(2).zip(even).zip(odd) {
                    if let [d0, d1] = d {
                        (*d0, *d1) = (f(*a), f(*b));
                    }
                }
                shape::next_leading(&mut idx, &p.out, MAX_RANK - 2);
                continue;
            }
            for (r, row) in out.chunks_exact_mut(inner.get()).enumerate() {
                let at = base + r as isize * row_step;
                if step == 1 {
                    let src = x.get(at as usize..at as usize + inner.get()).ok_or(bad)?;
                    for (d, s) in row.iter_mut().zip(src) {
                        *d = f(*s);
                    }
                } else {
                    for (t, d) in row.iter_mut().enumerate() {
                        *d = f(*x.get((at + t as isize * step) as usize).ok_or(bad)?);
                    }
                }
            }
            shape::next_leading(&mut idx, &p.out, MAX_RANK - 2);
        }
        Ok(())
    })
}

/// `y[o, j, i] = x[o, table[j], i]`: ONNX Gather with constant indices
/// (normalised to `0..axis` by the generator).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gather {
    /// Product of the axes before the gathered one.
    pub outer: usize,
    /// Length of the gathered axis.
    pub axis: usize,
    /// Product of the axes after it.
    pub inner: usize,
    /// Number of indices.
    pub count: usize,
}

impl Gather {
    /// True when the lengths match.
    pub const fn check(&self, x_len: usize, table_len: usize, y_len: usize) -> bool {
        x_len == self.outer * self.axis * self.inner
            && table_len == self.count
            && y_len == self.outer * self.count * self.inner
    }
}

/// Gather along one axis; an out-of-range index is an error.
pub fn gather<I: Element, O: Element>(p: &Gather, x: &[I], table: &[i32], y: &mut [O]) -> Result<(), Error> {
    ensure(p.check(x.len(), table.len(), y.len()), "gather")?;
    let bad = Error::Shape { kernel: "gather" };
    for o in 0..p.outer {
        for (j, idx) in table.iter().enumerate() {
            let k = usize::try_from(*idx).ok().filter(|k| *k < p.axis).ok_or(bad)?;
            let src = x.get((o * p.axis + k) * p.inner..(o * p.axis + k + 1) * p.inner).ok_or(bad)?;
            let at = (o * p.count + j) * p.inner;
            let dst = y.get_mut(at..at + p.inner).ok_or(bad)?;
            for (d, s) in dst.iter_mut().zip(src) {
                *d = O::from_f32(s.to_f32());
            }
        }
    }
    Ok(())
}

/// Constant padding: `y[o] = x[o - begin]` inside the input, `value` elsewhere.
/// Negative `begin` (or a smaller output) crops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pad {
    /// Input shape.
    pub inp: Shape,
    /// Output shape.
    pub out: Shape,
    /// Padding before each axis (negative crops).
    pub begin: [isize; MAX_RANK],
    /// Fill value.
    pub value: f32,
}

impl Pad {
    /// True when the lengths match.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        x_len == shape::numel(&self.inp) && y_len == shape::numel(&self.out)
    }
}

/// Constant pad.
pub fn pad<I: Element, O: Element>(p: &Pad, x: &[I], y: &mut [O]) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "pad")?;
    if y.is_empty() {
        return Ok(());
    }
    let bad = Error::Shape { kernel: "pad" };
    let st = shape::strides(&p.inp);
    // Non-zero so the row split provably cannot panic.
    let Some(inner_nz) = core::num::NonZeroUsize::new(p.out[MAX_RANK - 1]) else { return Ok(()) };
    let inner = inner_nz.get();
    let in_w = p.inp[MAX_RANK - 1] as isize;
    let b = p.begin[MAX_RANK - 1];
    let fill = O::from_f32(p.value);
    let mut idx = [0usize; MAX_RANK];
    let mut rows = y.chunks_exact_mut(inner_nz.get());
    loop {
        let row = rows.next().ok_or(bad)?;
        // Input row of this output row, if every outer coordinate is inside.
        let mut base = Some(0usize);
        for axis in 0..MAX_RANK - 1 {
            let i = idx[axis] as isize - p.begin[axis];
            base = match base {
                Some(acc) if i >= 0 && i < p.inp[axis] as isize => Some(acc + i as usize * st[axis]),
                _ => None,
            };
        }
        match base {
            None => row.fill(fill),
            Some(base) => {
                // Output columns [lo, hi) map to input columns [lo - b, hi - b).
                let lo = b.clamp(0, inner as isize) as usize;
                let hi = (in_w + b).clamp(lo as isize, inner as isize) as usize;
                let (head, rest) = row.split_at_mut_checked(lo).ok_or(bad)?;
                head.fill(fill);
                let (mid, tail) = rest.split_at_mut_checked(hi - lo).ok_or(bad)?;
                let src0 = base + (lo as isize - b) as usize;
                let src = x.get(src0..src0 + mid.len()).ok_or(bad)?;
                for (d, s) in mid.iter_mut().zip(src) {
                    *d = O::from_f32(s.to_f32());
                }
                tail.fill(fill);
            }
        }
        if !shape::next_outer(&mut idx, &p.out) {
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use super::*;

    fn iota(n: usize) -> Vec<f32> {
        (0..n).map(|v| v as f32).collect()
    }

    #[test]
    fn concat_by_placing_each_input() {
        let a = iota(2 * 2 * 3);
        let b: Vec<f32> = iota(2 * 3).iter().map(|v| 100.0 + v).collect();
        let mut y = vec![0f32; 2 * 3 * 3];
        place(&Place { outer: 2, chunk: 6, out_chunk: 9, offset: 0 }, &a, &mut y).unwrap();
        place(&Place { outer: 2, chunk: 3, out_chunk: 9, offset: 6 }, &b, &mut y).unwrap();
        assert_eq!(&y[..9], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 100.0, 101.0, 102.0]);
        assert_eq!(&y[9..], &[6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 103.0, 104.0, 105.0]);
        // The same between fp16 tensors (bit copies), and from f32 into fp16 (rounded).
        let (a16, b16) = (crate::testutil::to_f16(&a), crate::testutil::to_f16(&b));
        let mut y16 = vec![half::f16::ZERO; 18];
        place(&Place { outer: 2, chunk: 6, out_chunk: 9, offset: 0 }, &a16, &mut y16).unwrap();
        place(&Place { outer: 2, chunk: 3, out_chunk: 9, offset: 6 }, &b16, &mut y16).unwrap();
        assert_eq!(y16.iter().map(|v| v.to_f32()).collect::<Vec<_>>(), y);
        let mut y16 = vec![half::f16::ZERO; 18];
        place(&Place { outer: 2, chunk: 6, out_chunk: 9, offset: 0 }, &[0.1f32; 12], &mut y16).unwrap();
        assert_eq!(y16[1], half::f16::from_f32(0.1));
        assert!(place(&Place { outer: 2, chunk: 6, out_chunk: 9, offset: 4 }, &a16, &mut y16).is_err());
    }

    #[test]
    fn slice_with_negative_step_and_transpose() {
        // x: [3, 4]; y = x[2:0:-1, 1:4:2] -> [[9, 11], [5, 7]]
        let x = iota(12);
        let p = Strided { out: [1, 1, 1, 1, 1, 2, 2], x_len: 12, start: 9, strides: [0, 0, 0, 0, 0, -4, 2] };
        let mut y = vec![0f32; 4];
        strided(&p, &x, &mut y).unwrap();
        assert_eq!(y, [9.0, 11.0, 5.0, 7.0]);
        // Transpose [3, 4] -> [4, 3]
        let p = Strided { out: [1, 1, 1, 1, 1, 4, 3], x_len: 12, start: 0, strides: [0, 0, 0, 0, 0, 1, 4] };
        let mut y = vec![0f32; 12];
        strided(&p, &x, &mut y).unwrap();
        assert_eq!(&y[..6], &[0.0, 4.0, 8.0, 1.0, 5.0, 9.0]);
        // Out-of-bounds strides are refused.
        let p = Strided { out: [1, 1, 1, 1, 1, 4, 4], x_len: 12, start: 0, strides: [0, 0, 0, 0, 0, 4, 1] };
        assert!(strided(&p, &x, &mut [0f32; 16]).is_err());
    }

    #[test]
    fn interleave_phases_in_six_axes() {
        // x: 8 phase planes [2, 3, 4] (phase (pz, py, px) = 4pz + 2py + px);
        // y: [4, 6, 8] with y[2z + pz, 2m + py, 2c + px] = x[phase][z, m, c].
        let plane = 2 * 3 * 4;
        let x = iota(8 * plane);
        let p = Strided {
            out: [1, 2, 2, 3, 2, 4, 2],
            x_len: 8 * plane,
            start: 0,
            strides: [0, 12, 4 * plane as isize, 4, 2 * plane as isize, 1, plane as isize],
        };
        let mut want = vec![0f32; 8 * plane];
        for (z, m, c, q) in
            (0..2).flat_map(|z| (0..3).flat_map(move |m| (0..4).flat_map(move |c| (0..8).map(move |q| (z, m, c, q)))))
        {
            let (pz, py, px) = (q / 4, q / 2 % 2, q % 2);
            want[((2 * z + pz) * 6 + 2 * m + py) * 8 + 2 * c + px] = x[q * plane + (z * 3 + m) * 4 + c];
        }
        let mut y = vec![0f32; 8 * plane];
        strided(&p, &x, &mut y).unwrap();
        assert_eq!(y, want);
        // fp16 to fp16 (bit copies) gives the same.
        let xh: Vec<half::f16> = x.iter().map(|v| half::f16::from_f32(*v)).collect();
        let mut yh = vec![half::f16::ZERO; 8 * plane];
        strided(&p, &xh, &mut yh).unwrap();
        assert!(yh.iter().zip(&want).all(|(a, b)| a.to_f32() == *b));
        // Split over tasks (24 blocks of 8: parts start inside the outer axes).
        for tasks in 2..8 {
            let par = crate::testutil::Backwards(tasks);
            let mut y = vec![0f32; 8 * plane];
            strided_par(&par, &p, &x, &mut y).unwrap();
            assert_eq!(y, want, "{tasks} tasks");
            let mut yh = vec![half::f16::ZERO; 8 * plane];
            strided_par(&par, &p, &xh, &mut yh).unwrap();
            assert!(yh.iter().zip(&want).all(|(a, b)| a.to_f32() == *b), "fp16, {tasks} tasks");
        }
    }

    #[test]
    fn a_split_placement_writes_only_its_slice() {
        // Outer rows (3 of 10, the input at 4..7) and one long chunk (split
        // inside it: 2500 elements at 1000..3500 of 5000), over 1 to 7 tasks.
        let cases = [
            (Place { outer: 3, chunk: 3, out_chunk: 10, offset: 4 }, 30),
            (Place { outer: 1, chunk: 2500, out_chunk: 5000, offset: 1000 }, 5000),
        ];
        for (p, n) in cases {
            // Integers below 2048, exact in fp16.
            let x: Vec<f32> = iota(p.outer * p.chunk).iter().map(|v| v % 2000.0).collect();
            let xh = crate::testutil::to_f16(&x);
            for tasks in 1..8 {
                let par = crate::testutil::Backwards(tasks);
                let mut y = vec![-1f32; n];
                place_par(&par, &p, &x, &mut y).unwrap();
                let mut yh = vec![half::f16::from_f32(-1.0); n];
                place_par(&par, &p, &xh, &mut yh).unwrap();
                for (i, (v, h)) in y.iter().zip(&yh).enumerate() {
                    let (o, j) = (i / p.out_chunk, i % p.out_chunk);
                    let want =
                        if (p.offset..p.offset + p.chunk).contains(&j) { x[o * p.chunk + j - p.offset] } else { -1.0 };
                    assert_eq!((*v, h.to_f32()), (want, want), "{p:?}, {tasks} tasks, element {i}");
                }
            }
        }
    }

    #[test]
    fn gather_rows_by_index() {
        // x: [2, 3, 2]; take axis 1 at [2, 0, 2]
        let x = iota(12);
        let p = Gather { outer: 2, axis: 3, inner: 2, count: 3 };
        let mut y = vec![0f32; 12];
        gather(&p, &x, &[2, 0, 2], &mut y).unwrap();
        assert_eq!(y, [4.0, 5.0, 0.0, 1.0, 4.0, 5.0, 10.0, 11.0, 6.0, 7.0, 10.0, 11.0]);
        assert!(gather(&p, &x, &[3, 0, 0], &mut y).is_err());
    }

    #[test]
    fn pad_and_crop() {
        // x: [2, 3] padded by (1 row before, 2 cols before, 1 col after), then cropped.
        let x = iota(6);
        let p =
            Pad { inp: [1, 1, 1, 1, 1, 2, 3], out: [1, 1, 1, 1, 1, 3, 6], begin: [0, 0, 0, 0, 0, 1, 2], value: -1.0 };
        let mut y = vec![0f32; 18];
        pad(&p, &x, &mut y).unwrap();
        assert_eq!(&y[..6], &[-1.0; 6]);
        assert_eq!(&y[6..12], &[-1.0, -1.0, 0.0, 1.0, 2.0, -1.0]);
        assert_eq!(&y[12..], &[-1.0, -1.0, 3.0, 4.0, 5.0, -1.0]);
        let p =
            Pad { inp: [1, 1, 1, 1, 1, 2, 3], out: [1, 1, 1, 1, 1, 2, 1], begin: [0, 0, 0, 0, 0, 0, -2], value: 0.0 };
        let mut y = vec![0f32; 2];
        pad(&p, &x, &mut y).unwrap();
        assert_eq!(y, [2.0, 5.0]);
    }
}
