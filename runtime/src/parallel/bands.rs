//! Where a split kernel writes: whole rows of a `[planes, rows, width]`
//! tensor (NCHW with `planes = C`, or NCDHW with `rows = D * H`). A split
//! over channels hands each task a run of whole planes ([`Planes`], plain
//! sub-slices); a split over rows hands each task a band of rows across every
//! plane ([`Band`]), which is not one sub-slice of the tensor and so needs the
//! one `unsafe` below.
#![allow(unsafe_code)]

use core::marker::PhantomData;
use core::ops::Range;

use super::MAX_TASKS;

/// Rows of one tensor that a kernel may write.
pub trait Rows<T> {
    /// Row `row` of plane `plane` (`width` elements), or `None` when it is
    /// outside this view.
    fn row_mut(&mut self, plane: usize, row: usize) -> Option<&mut [T]>;
}

/// Planes `first..` of a tensor, as one contiguous slice.
#[derive(Debug)]
pub struct Planes<'a, T> {
    data: &'a mut [T],
    first: usize,
    rows: usize,
    width: usize,
}

impl<'a, T> Planes<'a, T> {
    /// `data` holds planes `first..` of `rows x width` elements each.
    pub fn new(data: &'a mut [T], first: usize, rows: usize, width: usize) -> Self {
        Planes { data, first, rows, width }
    }
}

impl<T> Rows<T> for Planes<'_, T> {
    #[inline]
    fn row_mut(&mut self, plane: usize, row: usize) -> Option<&mut [T]> {
        let p = plane.checked_sub(self.first)?;
        if row >= self.rows {
            return None;
        }
        let start = (p * self.rows + row) * self.width;
        self.data.get_mut(start..start + self.width)
    }
}

/// Rows `range` of every plane of a tensor. The bands made by [`bands`] from
/// one tensor have disjoint row ranges, so they never share an element.
#[derive(Debug)]
pub struct Band<'a, T> {
    ptr: *mut T,
    planes: usize,
    rows: usize,
    width: usize,
    range: Range<usize>,
    _data: PhantomData<&'a mut [T]>,
}

// SAFETY: a band is a unique borrow of its rows (no two bands of a tensor
// overlap, see `bands`), so moving it to another thread is moving a `&mut`
// to those elements, sound when the elements are `Send`.
unsafe impl<T: Send> Send for Band<'_, T> {}

impl<T> Band<'_, T> {
    /// The rows this band may write.
    pub fn range(&self) -> Range<usize> {
        self.range.clone()
    }
}

impl<T> Rows<T> for Band<'_, T> {
    #[inline]
    fn row_mut(&mut self, plane: usize, row: usize) -> Option<&mut [T]> {
        if plane >= self.planes || !self.range.contains(&row) {
            return None;
        }
        let start = (plane * self.rows + row) * self.width;
        // SAFETY: `bands` checked that the tensor holds `planes * rows *
        // width` elements, so `start + width` is in bounds; the row lies in
        // this band's range, which no other band of the tensor contains; and
        // the result borrows `self` mutably, so this band hands out one row at
        // a time.
        Some(unsafe { core::slice::from_raw_parts_mut(self.ptr.add(start), self.width) })
    }
}

/// Cut `data` (`[planes, rows, width]`) into `n` bands of consecutive rows
/// whose sizes differ by at most one. `None` when the length does not match
/// or `n` is not in `1..=MAX_TASKS`.
pub fn bands<T>(
    data: &mut [T],
    planes: usize,
    rows: usize,
    width: usize,
    n: usize,
) -> Option<heapless::Vec<Band<'_, T>, MAX_TASKS>> {
    if data.len() != planes.checked_mul(rows)?.checked_mul(width)? || n == 0 || n > MAX_TASKS {
        return None;
    }
    let ptr = data.as_mut_ptr();
    let mut out = heapless::Vec::new();
    for t in 0..n {
        let range = t * rows / n..(t + 1) * rows / n;
        out.push(Band { ptr, planes, rows, width, range, _data: PhantomData }).ok()?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_cover_every_row_once() {
        let (planes, rows, width) = (3, 7, 5);
        let mut data = [0u32; 105];
        let mut bs = bands(&mut data, planes, rows, width, 3).unwrap();
        for (t, b) in bs.iter_mut().enumerate() {
            for row in 0..rows {
                for plane in 0..planes {
                    match b.row_mut(plane, row) {
                        Some(r) => r.iter_mut().for_each(|v| *v += t as u32 + 1),
                        None => assert!(!b.range().contains(&row)),
                    }
                }
            }
            assert!(b.row_mut(planes, b.range().start).is_none());
        }
        drop(bs);
        let band_of = |r: usize| (0..3).find(|t| t * rows / 3 <= r && r < (t + 1) * rows / 3);
        let want = |i: usize| band_of((i / width) % rows).map(|t| t as u32 + 1);
        assert!(data.iter().enumerate().all(|(i, &v)| Some(v) == want(i)));
        assert!(bands(&mut data, planes, rows, width + 1, 2).is_none());
        assert!(bands(&mut data, planes, rows, width, 0).is_none());
    }

    #[test]
    fn planes_index_from_their_first_plane() {
        let mut data = [0u8; 12];
        let mut p = Planes::new(&mut data[6..], 1, 2, 3);
        assert!(p.row_mut(0, 0).is_none());
        p.row_mut(1, 1).unwrap().fill(9);
        assert!(p.row_mut(1, 2).is_none());
        assert_eq!(data, [0, 0, 0, 0, 0, 0, 0, 0, 0, 9, 9, 9]);
    }
}
