//! The horizontal taps of a convolution row grouped by the phase of the
//! input columns they read, so that one converted stretch per phase serves
//! all of a row's taps.
//!
//! Lane `t` of a tile from output column `t0` reads, for tap `kx`, input
//! column `s * (t0 + t) + kx * dx - pad` (stride `s`, dilation `dx`). Writing
//! `kx * dx - pad = s * o + phi` with `0 <= phi < s`, the tap reads column
//! `s * (t0 + t + o) + phi`: every tap of phase `phi` reads the same
//! every-`s`-th stretch of the row, at lane offset `o - o_min` (the phase's
//! smallest `o`). At stride 1 there is one phase and the offsets are
//! `kx * dx`; at stride 2 with three taps and padding 1, the odd columns
//! serve taps 0 and 2 and the even ones tap 1.

use core::num::NonZeroUsize;

use super::HALO;

/// The most phases (the largest stride) handled this way.
pub(super) const MAX_PHASES: usize = 4;
/// The widest kernel handled this way.
pub(super) const MAX_KW: usize = 16;

/// Phases of one row's horizontal taps.
#[derive(Clone, Copy)]
pub(super) struct RowPhases {
    /// Phases in use, in the order they are gathered (see [`RowPhases::new`]).
    n: usize,
    /// Per phase: its `phi`, its smallest `o` and the lanes its taps read
    /// past a tile (`o_max - o_min`).
    phase: [(usize, isize, usize); MAX_PHASES],
    /// Per tap `kx`: its phase (index into `phase`) and lane offset.
    tap: [(usize, usize); MAX_KW],
    /// Kernel width.
    kw: usize,
    /// Stride.
    stride: NonZeroUsize,
}

impl RowPhases {
    /// The phases of `kw` taps of dilation `dx`, begin padding `pad` and
    /// stride `stride`, or `None` where a phase's taps read more than
    /// [`HALO`] lanes past a tile or the kernel or stride is too large.
    /// Phases are ordered by the first column they read, so that a strided
    /// gather's widened stretch of the row serves the next phase.
    pub(super) fn new(kw: usize, dx: usize, pad: usize, stride: NonZeroUsize) -> Option<Self> {
        let s = stride.get();
        if kw == 0 || kw > MAX_KW || s > MAX_PHASES {
            return None;
        }
        // Floor division and remainder of `kx * dx - pad` by `s`, in
        // unsigned arithmetic (shifted by a multiple of `s` at least `pad`)
        // by the non-zero stride, so without a panic path.
        let shift = pad.div_ceil(s) * s;
        let split = |kx: usize| {
            let u = kx * dx + shift - pad;
            ((u / stride) as isize - (shift / stride) as isize, u % stride)
        };
        let mut phase = [(0usize, 0isize, 0usize); MAX_PHASES];
        let mut n = 0;
        let mut tap = [(0usize, 0usize); MAX_KW];
        for kx in 0..kw {
            let (o, phi) = split(kx);
            let i = match phase.get(..n).unwrap_or_default().iter().position(|p| p.0 == phi) {
                Some(i) => i,
                None => {
                    *phase.get_mut(n)? = (phi, o, 0);
                    n += 1;
                    n - 1
                }
            };
            // `o` grows with `kx` within a phase: the first tap has its smallest.
            let p = phase.get_mut(i)?;
            p.2 = (o - p.1) as usize;
            *tap.get_mut(kx)? = (i, p.2);
        }
        if phase.iter().take(n).any(|p| p.2 > HALO) {
            return None;
        }
        // Gather order: by first column read, `s * o_min + phi`, the
        // smallest of the phases not yet placed each time (at most
        // MAX_PHASES; the library sorts have a panic path, which the
        // firmware images must not contain).
        let first = |p: &(usize, isize, usize)| p.1 * s as isize + p.0 as isize;
        let mut sorted = phase;
        let mut rank = [0usize; MAX_PHASES];
        let mut placed = [false; MAX_PHASES];
        for (r, slot) in sorted.iter_mut().enumerate().take(n) {
            let mut best: Option<(usize, isize)> = None;
            for (i, (p, done)) in phase.iter().zip(&placed).enumerate().take(n) {
                if !done && best.is_none_or(|(_, f)| first(p) < f) {
                    best = Some((i, first(p)));
                }
            }
            let (i, _) = best?;
            *slot = *phase.get(i)?;
            *placed.get_mut(i)? = true;
            *rank.get_mut(i)? = r;
        }
        for t in tap.iter_mut().take(kw) {
            t.0 = *rank.get(t.0)?;
        }
        Some(RowPhases { n, phase: sorted, tap, kw, stride })
    }

    /// Phases in use.
    #[inline(always)]
    pub(super) fn len(&self) -> usize {
        self.n
    }

    /// Where phase `i`'s gather starts for a tile from output column `t0`
    /// (an input column, negative in the padding) and its lanes past the
    /// tile; it steps by the stride.
    #[inline(always)]
    pub(super) fn gather(&self, i: usize, t0: usize) -> (isize, usize) {
        let (phi, o, extra) = self.phase.get(i).copied().unwrap_or_default();
        let s = self.stride.get() as isize;
        ((t0 as isize + o) * s + phi as isize, extra)
    }

    /// Per tap `kx`, its phase and lane offset into that phase's stretch.
    #[inline(always)]
    pub(super) fn taps(&self) -> &[(usize, usize)] {
        self.tap.get(..self.kw).unwrap_or_default()
    }

    /// With one phase, the offset between consecutive taps (`kx * spacing`
    /// is tap `kx`'s; 0 for one tap); `None` with several phases.
    #[inline(always)]
    pub(super) fn spacing(&self) -> Option<usize> {
        match (self.n, self.taps()) {
            (1, [(_, a), (_, b), ..]) => Some(b - a),
            (1, _) => Some(0),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nz(s: usize) -> NonZeroUsize {
        NonZeroUsize::new(s).unwrap()
    }

    #[test]
    fn stride_one_is_one_phase_at_the_tap_offsets() {
        let p = RowPhases::new(5, 2, 4, nz(1)).unwrap();
        assert_eq!(p.len(), 1);
        assert_eq!(p.gather(0, 64), (60, 8));
        assert_eq!(p.taps(), &[(0, 0), (0, 2), (0, 4), (0, 6), (0, 8)]);
        assert_eq!(p.spacing(), Some(2));
        assert_eq!(RowPhases::new(1, 1, 0, nz(2)).unwrap().spacing(), Some(0));
    }

    #[test]
    fn stride_two_splits_odd_and_even_columns() {
        // Taps read columns 2t - 1, 2t, 2t + 1: odd (from 2 * (t0 - 1) + 1) first.
        let p = RowPhases::new(3, 1, 1, nz(2)).unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p.gather(0, 10), (19, 1));
        assert_eq!(p.gather(1, 10), (20, 0));
        assert_eq!(p.taps(), &[(0, 0), (1, 0), (0, 1)]);
        assert_eq!(p.spacing(), None);
        // Without padding the even columns come first and serve taps 0 and 2.
        let p = RowPhases::new(3, 1, 0, nz(2)).unwrap();
        assert_eq!(p.gather(0, 0), (0, 1));
        assert_eq!(p.gather(1, 0), (1, 0));
        assert_eq!(p.taps(), &[(0, 0), (1, 0), (0, 1)]);
    }

    #[test]
    fn too_wide_or_too_strided_is_none() {
        assert!(RowPhases::new(9, 3, 0, nz(1)).is_none());
        assert!(RowPhases::new(3, 1, 1, nz(5)).is_none());
        assert!(RowPhases::new(17, 1, 0, nz(1)).is_none());
    }
}
