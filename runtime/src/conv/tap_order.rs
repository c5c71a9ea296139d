//! The order of a transposed convolution's weights in the weight cache of
//! [`super::run_general`]: by phase.
//!
//! An output of a transposed convolution of stride `s` receives, in each
//! dimension, only the taps `k` with `k * dilation` congruent to its
//! column plus padding modulo `s`: one class of taps. A tile's taps
//! (input channel by input channel, and within one the kernel positions in
//! order) are then every `s`-th kernel position, whose weights in the
//! `(ci, tap)` order lie apart: a flush copied them into a list one tap at
//! a time (`perf`, AVX-512: about a sixth of the samples outside the
//! register kernel of the network's transposed layers, 10 % of all). Cached class by class, `[class][ci][tap of the class]`, the
//! taps of a row away from the image's edges are one contiguous stretch of
//! the cache, which a flush reads in place.

use core::num::NonZeroUsize;

/// Kernels of at most this many positions have a phase order (4x4x4, the
/// hourglass's transposed 3D convolutions).
const MAX_TAPS: usize = 64;

/// Where each kernel position's weights go in the cache, per input channel.
#[derive(Clone, Copy)]
pub(super) struct TapOrder {
    /// Per kernel position: the first position of its class (summed over
    /// the classes before it), its class's size and its index in the class.
    at: [[u8; 3]; MAX_TAPS],
}

impl TapOrder {
    /// The phase order of a transposed convolution's `kernel`, `stride`
    /// and `dilation`; `None` for an empty kernel, one of more than
    /// [`MAX_TAPS`] positions or a zero stride.
    pub(super) fn phases(kernel: [usize; 3], stride: [usize; 3], dilation: [usize; 3]) -> Option<Self> {
        let ksize = kernel[0] * kernel[1] * kernel[2];
        // Divisors as non-zero types: the divisions have no panic path.
        let nz = NonZeroUsize::new;
        let (Some(sz), Some(sy), Some(sx)) = (nz(stride[0]), nz(stride[1]), nz(stride[2])) else { return None };
        let (Some(kh), Some(kw), Some(plane)) = (nz(kernel[1]), nz(kernel[2]), nz(kernel[1] * kernel[2])) else {
            return None;
        };
        if ksize == 0 || ksize > MAX_TAPS {
            return None;
        }
        // Each position's class, numbered by its residues (dimension by
        // dimension, each below its stride).
        let mut class = [0usize; MAX_TAPS];
        for (tap, c) in class.iter_mut().enumerate().take(ksize) {
            let (kz, ky, kx) = (tap / plane, tap / kw % kh, tap % kw);
            let (rz, ry, rx) = ((kz * dilation[0]) % sz, (ky * dilation[1]) % sy, (kx * dilation[2]) % sx);
            *c = (rz * sy.get() + ry) * sx.get() + rx;
        }
        let class = class.get(..ksize).unwrap_or_default();
        let mut order = TapOrder { at: [[0; 3]; MAX_TAPS] };
        let mut next = 0u8;
        let mut placed = [false; MAX_TAPS];
        for (first, &c) in class.iter().enumerate() {
            if placed.get(first).copied().unwrap_or(true) {
                continue;
            }
            // The class of `first`, the smallest position not yet placed:
            // its members in order.
            let members = || (first..ksize).filter(move |&t| class.get(t) == Some(&c));
            let size = members().count() as u8;
            for (j, t) in members().enumerate() {
                if let (Some(at), Some(p)) = (order.at.get_mut(t), placed.get_mut(t)) {
                    *at = [next, size, j as u8];
                    *p = true;
                }
            }
            next += size;
        }
        Some(order)
    }

    /// The cache index of input channel `ci`'s weights for kernel position
    /// `tap`, of `cin_g` input channels.
    #[inline(always)]
    pub(super) fn linear(&self, cin_g: usize, ci: usize, tap: usize) -> usize {
        let [first, size, j] = self.at.get(tap).copied().unwrap_or_default();
        first as usize * cin_g + ci * size as usize + j as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_4x4_kernel_of_stride_2_is_four_classes_of_four() {
        let o = TapOrder::phases([1, 4, 4], [1, 2, 2], [1; 3]).unwrap();
        // Class (0, 0): positions 0, 2, 8, 10; (0, 1): 1, 3, 9, 11; ...
        let at = |ci, tap| o.linear(3, ci, tap);
        assert_eq!([at(0, 0), at(0, 2), at(0, 8), at(0, 10)], [0, 1, 2, 3]);
        assert_eq!([at(1, 0), at(2, 10)], [4, 11]);
        assert_eq!([at(0, 1), at(0, 3), at(0, 9), at(2, 11)], [12, 13, 14, 23]);
        assert_eq!([at(0, 4), at(0, 5), at(2, 15)], [24, 36, 47]);
        // Every cache index once.
        let mut seen = [false; 48];
        for ci in 0..3 {
            for tap in 0..16 {
                assert!(!core::mem::replace(&mut seen[at(ci, tap)], true));
            }
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn stride_one_keeps_the_order_and_large_kernels_have_none() {
        let o = TapOrder::phases([3, 3, 3], [1; 3], [1; 3]).unwrap();
        assert!((0..27).all(|t| o.linear(5, 2, t) == 2 * 27 + t));
        assert!(TapOrder::phases([5, 5, 5], [2; 3], [1; 3]).is_none());
        assert!(TapOrder::phases([1, 4, 4], [1, 0, 2], [1; 3]).is_none());
    }
}
