//! Software prefetch on the x86_64 hosts: asking the cache for lines a loop
//! will read soon, where a loop reads a few lines from each of many planes
//! (too many streams for the hardware prefetchers). Only a hint: it changes
//! no value, and the firmware targets have no such calls.

/// Bytes in a cache line.
const LINE_BYTES: usize = 64;

/// Inputs of more bytes than this (twice the 512 KiB L2 of a Zen 3 core)
/// are worth prefetching in the loops that read a few lines of many planes
/// per tile; smaller ones stay in cache, where the calls only cost time (a
/// 0.9 MB pointwise input, 960->160 at 12x39, gained nothing).
const WORTH_FROM_BYTES: usize = 1 << 20;

/// Whether a loop reading tiles of `x`'s planes should prefetch the next
/// tile's lines ([`WORTH_FROM_BYTES`]).
#[inline(always)]
pub(crate) fn worth<E>(x: &[E]) -> bool {
    core::mem::size_of_val(x) > WORTH_FROM_BYTES
}

/// Ask the cache for the lines holding `s[from..from + len]` (those inside
/// `s`; none for an empty stretch, such as a right stretch wholly left of
/// the image).
#[inline(always)]
#[allow(unsafe_code)]
pub(crate) fn lines<E>(s: &[E], from: usize, len: usize) {
    let Some(tail) = len.checked_sub(1) else { return };
    let per_line = (LINE_BYTES / core::mem::size_of::<E>().max(1)).max(1);
    let last = from + tail;
    for at in (from..last).step_by(per_line).chain(core::iter::once(last)) {
        if let Some(v) = s.get(at) {
            // SAFETY: `v` points into `s`; a prefetch reads nothing into
            // the program's state and cannot fault.
            unsafe { core::arch::x86_64::_mm_prefetch::<{ core::arch::x86_64::_MM_HINT_T0 }>((v as *const E).cast()) }
        }
    }
}
