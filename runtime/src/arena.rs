//! Typed, non-overlapping views of the static activation arena and the weight blob.
//!
//! The generator places every tensor at a fixed byte offset. A step needs its
//! output(s) mutably and its inputs shared, all from the same `[u8]` arena;
//! [`carve`] splits the arena around the output ranges with `split_at_mut`, so
//! the borrow checker, not a comment, guarantees that no input aliases an
//! output. Views are cast with `bytemuck`, which checks alignment; the
//! generator aligns every offset to [`ALIGN`] bytes.

use crate::Error;

/// Alignment of every tensor in the arena and the weight blob (bytes).
pub const ALIGN: usize = 64;

/// Most output views a single step takes.
pub const MAX_OUTPUTS: usize = 3;

/// A 64-byte aligned wrapper; generated code stores the arena and the weight
/// blob in it so `bytemuck` casts of 64-byte aligned offsets always succeed.
#[derive(Debug)]
#[repr(C, align(64))]
pub struct Aligned<T: ?Sized>(pub T);

/// The read-only part of the arena left after carving out the outputs.
#[derive(Debug)]
pub struct Shared<'a> {
    pieces: heapless::Vec<(usize, &'a [u8]), { MAX_OUTPUTS + 1 }>,
}

impl<'a> Shared<'a> {
    /// The whole of `bytes`, shared (for steps whose output is not in the arena).
    pub fn whole(bytes: &'a [u8]) -> Self {
        let mut pieces = heapless::Vec::new();
        // Capacity is MAX_OUTPUTS + 1 >= 1: the push cannot fail.
        let _ = pieces.push((0, bytes));
        Shared { pieces }
    }

    /// `len` elements of type `T` starting at byte `offset`.
    pub fn get<T: bytemuck::Pod>(&self, offset: usize, len: usize) -> Result<&'a [T], Error> {
        let bytes = len.checked_mul(core::mem::size_of::<T>());
        for (start, piece) in self.pieces.iter() {
            if let (Some(rel), Some(nbytes)) = (offset.checked_sub(*start), bytes) {
                if let Some(view) = rel.checked_add(nbytes).and_then(|end| piece.get(rel..end)) {
                    return bytemuck::try_cast_slice(view).map_err(|_| Error::View { offset, len: nbytes });
                }
            }
        }
        Err(Error::View { offset, len: bytes.unwrap_or(usize::MAX) })
    }
}

/// Split `arena` into `M` mutable byte ranges `(offset, len)` and the shared rest.
///
/// Ranges must be in bounds and must not overlap each other; they may be given
/// in any order. The returned views are in the order of `outs`.
pub fn carve<const M: usize>(
    arena: &mut [u8],
    outs: [(usize, usize); M],
) -> Result<(Shared<'_>, [&mut [u8]; M]), Error> {
    if M > MAX_OUTPUTS {
        return Err(Error::View { offset: 0, len: 0 });
    }
    // Order of the ranges by offset (insertion sort of at most MAX_OUTPUTS).
    let mut order = [0usize; MAX_OUTPUTS];
    for (i, o) in order.iter_mut().enumerate() {
        *o = i;
    }
    let order = order.get_mut(..M).ok_or(Error::View { offset: 0, len: 0 })?;
    for i in 1..M {
        let mut j = i;
        while j > 0 && outs[order[j - 1]].0 > outs[order[j]].0 {
            order.swap(j - 1, j);
            j -= 1;
        }
    }
    let mut pieces = heapless::Vec::new();
    let mut views: heapless::Vec<(usize, &mut [u8]), MAX_OUTPUTS> = heapless::Vec::new();
    let mut rest = arena;
    let mut base = 0usize;
    for &k in order.iter() {
        let (off, len) = outs[k];
        let bad = Error::View { offset: off, len };
        let rel = off.checked_sub(base).ok_or(bad)?;
        if rel.checked_add(len).is_none_or(|end| end > rest.len()) {
            return Err(bad);
        }
        let (gap, tail) = rest.split_at_mut_checked(rel).ok_or(bad)?;
        let (view, tail) = tail.split_at_mut_checked(len).ok_or(bad)?;
        pieces.push((base, &*gap)).map_err(|_| bad)?;
        views.push((k, view)).map_err(|_| bad)?;
        base = off + len;
        rest = tail;
    }
    pieces.push((base, &*rest)).map_err(|_| Error::View { offset: base, len: 0 })?;
    // Back into the caller's order.
    views.sort_unstable_by_key(|(k, _)| *k);
    let views = views.into_iter().map(|(_, v)| v);
    let mut out = heapless::Vec::<&mut [u8], M>::new();
    for v in views {
        out.push(v).map_err(|_| Error::View { offset: 0, len: 0 })?;
    }
    let out = out.into_array().map_err(|_| Error::View { offset: 0, len: 0 })?;
    Ok((Shared { pieces }, out))
}

/// Cast a carved byte view to `len` elements of `T`.
pub fn typed<T: bytemuck::Pod>(bytes: &mut [u8], len: usize) -> Result<&mut [T], Error> {
    let nbytes = len.saturating_mul(core::mem::size_of::<T>());
    let n = bytes.len();
    let view = bytes.get_mut(..nbytes).ok_or(Error::View { offset: 0, len: n })?;
    bytemuck::try_cast_slice_mut(view).map_err(|_| Error::View { offset: 0, len: nbytes })
}

/// `len` elements of `T` at byte `offset` of a read-only blob (the weights).
pub fn blob<T: bytemuck::Pod>(bytes: &[u8], offset: usize, len: usize) -> Result<&[T], Error> {
    Shared::whole(bytes).get(offset, len)
}

#[cfg(test)]
mod tests {
    use super::*;
    use half::f16;

    #[test]
    fn carve_gives_disjoint_views_in_caller_order() {
        let mut arena = Aligned([0u8; 1024]);
        let (shared, [a, b]) = carve(&mut arena.0, [(512, 128), (64, 64)]).unwrap();
        assert_eq!(a.len(), 128);
        assert_eq!(b.len(), 64);
        let a: &mut [f16] = typed(a, 64).unwrap();
        a[0] = f16::ONE;
        assert!(shared.get::<f16>(0, 32).is_ok());
        assert!(shared.get::<f16>(128, 192).is_ok());
        // Inputs that overlap an output are refused.
        assert!(shared.get::<f16>(500, 16).is_err());
        assert!(shared.get::<f16>(64, 1).is_err());
        assert!(shared.get::<f32>(640, 96).is_ok());
        assert!(shared.get::<f32>(640, 97).is_err());
    }

    #[test]
    fn carve_rejects_overlap_and_out_of_bounds() {
        let mut arena = Aligned([0u8; 256]);
        assert!(carve(&mut arena.0, [(0, 128), (64, 64)]).is_err());
        assert!(carve(&mut arena.0, [(192, 128)]).is_err());
        assert!(carve(&mut arena.0, [(usize::MAX, 2)]).is_err());
    }

    #[test]
    fn misaligned_views_are_errors_not_ub() {
        let mut arena = Aligned([0u8; 256]);
        {
            let (shared, _) = carve(&mut arena.0, [(128, 64)]).unwrap();
            assert!(shared.get::<f32>(2, 4).is_err());
        }
        assert!(blob::<f16>(&arena.0, 1, 4).is_err());
    }
}
