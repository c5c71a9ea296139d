//! Nearest-neighbour resize as a gather through per-axis index tables.
//!
//! The generator evaluates the ONNX coordinate transformation and nearest
//! rounding mode for every output coordinate at build time and stores the
//! source index of each axis in the weight blob, so every mode is exact and
//! the kernel is a plain gather.

use crate::error::ensure;
use crate::shape::{self, Shape, MAX_RANK};
use crate::{Element, Error};

/// Shapes of a nearest resize; the index table holds, axis after axis, the
/// source index of every output coordinate (`out[0] + ... + out[5]` entries).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resize {
    /// Input shape.
    pub inp: Shape,
    /// Output shape.
    pub out: Shape,
}

impl Resize {
    /// Entries of the index table.
    pub const fn table_len(&self) -> usize {
        let mut n = 0;
        let mut i = 0;
        while i < MAX_RANK {
            n += self.out[i];
            i += 1;
        }
        n
    }
    /// True when the slice lengths match.
    pub const fn check(&self, x_len: usize, table_len: usize, y_len: usize) -> bool {
        x_len == shape::numel(&self.inp) && table_len == self.table_len() && y_len == shape::numel(&self.out)
    }
}

/// Gather `y[o] = x[table(o)]`; an out-of-range table entry is an error.
pub fn resize_nearest<I: Element, O: Element>(p: &Resize, x: &[I], table: &[i32], y: &mut [O]) -> Result<(), Error> {
    ensure(p.check(x.len(), table.len(), y.len()), "resize")?;
    if y.is_empty() {
        return Ok(());
    }
    let bad = Error::Shape { kernel: "resize" };
    let st = shape::strides(&p.inp);
    let mut starts = [0usize; MAX_RANK];
    let mut acc = 0;
    for (s, n) in starts.iter_mut().zip(p.out.iter()) {
        *s = acc;
        acc += n;
    }
    let src = |axis: usize, o: usize| -> Result<usize, Error> {
        let v = *table.get(starts[axis] + o).ok_or(bad)?;
        if v < 0 || v as usize >= p.inp[axis] {
            return Err(bad);
        }
        Ok(v as usize * st[axis])
    };
    // Non-zero so the row split provably cannot panic.
    let Some(inner_nz) = core::num::NonZeroUsize::new(p.out[MAX_RANK - 1]) else { return Ok(()) };
    let mut idx = [0usize; MAX_RANK];
    let mut rows = y.chunks_exact_mut(inner_nz.get());
    loop {
        let mut base = 0;
        for (axis, i) in idx.iter().enumerate().take(MAX_RANK - 1) {
            base += src(axis, *i)?;
        }
        let row = rows.next().ok_or(bad)?;
        for (o, d) in row.iter_mut().enumerate() {
            let at = base + src(MAX_RANK - 1, o)?;
            *d = O::from_f32(x.get(at).ok_or(bad)?.to_f32());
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

    #[test]
    fn nearest_x4_upsample() {
        let p = Resize { inp: [1, 1, 1, 1, 2, 2, 3], out: [1, 1, 1, 1, 2, 8, 12] };
        let mut table: Vec<i32> = vec![0, 0, 0, 0, 0, 1];
        table.extend((0..8).map(|i| i / 4));
        table.extend((0..12).map(|i| i / 4));
        let x: Vec<f32> = (0..12).map(|v| v as f32).collect();
        let mut y = vec![0f32; 2 * 8 * 12];
        resize_nearest(&p, &x, &table, &mut y).unwrap();
        for c in 0..2 {
            for r in 0..8 {
                for q in 0..12 {
                    assert_eq!(y[(c * 8 + r) * 12 + q], x[(c * 2 + r / 4) * 3 + q / 4]);
                }
            }
        }
    }

    #[test]
    fn out_of_range_table_is_an_error() {
        let p = Resize { inp: [1, 1, 1, 1, 1, 1, 2], out: [1, 1, 1, 1, 1, 1, 2] };
        let table = [0, 0, 0, 0, 0, 0, 0, 2];
        let mut y = [0f32; 2];
        assert!(resize_nearest(&p, &[1f32, 2.0], &table, &mut y).is_err());
    }
}
