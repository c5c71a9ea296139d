//! Rows per step of the streamed convolution pairs ([`rt::pair::ConvPair::rows`]).
//!
//! A pair streamed one output row at a time keeps its work memory small, but
//! it calls both kernels once per row and moves the window's shared rows each
//! time; on the narrow feature maps of the later levels (16 or 32 columns at
//! 256x512) those calls cost more than the row's arithmetic. Most pairs do not
//! run at the arena's peak, so their work memory can grow for free:
//! [`widen`] gives each pair the most rows per step (all of them, which
//! computes the first convolution whole; else all of a band's rows, half of
//! them, a quarter, ... down to 2) whose work memory keeps the placed arena
//! (and the peak of live bytes, its lower bound) where they were, and leaves
//! it at one row where none does. Whole is tried first because it is the
//! fastest (fewest kernel calls, no window moves; in a scratch timing of the
//! feature network's pairs, one core, 3-20 % faster than one row per step)
//! and, in a build for several bands, smaller than giving each band all its
//! rows (every band would hold its window of the first convolution's output
//! and a copy of its new rows). The output is the same for any choice (the
//! kernel's loop order does not depend on it).

use super::{lifetimes, lower_bound, searched_greedy};
use crate::lower::{Kernel, Program};
use cgi_stereo_runtime as rt;

/// Widen the pairs; returns how many compute more than one row per step.
pub fn widen(p: &mut Program) -> usize {
    let fits = |p: &Program, (peak, arena): (usize, usize)| {
        let reqs = lifetimes(p).requests;
        lower_bound(&reqs) <= peak && searched_greedy(&reqs).arena_bytes <= arena
    };
    let reqs = lifetimes(p).requests;
    let before = (lower_bound(&reqs), searched_greedy(&reqs).arena_bytes);
    let mut widened = 0;
    for s in 0..p.steps.len() {
        let Kernel::ConvPair(pair) = &p.steps[s].kernel else { continue };
        let pair = **pair;
        let Some(&work) = p.steps[s].outputs.get(1) else { continue };
        if pair.transposed {
            continue;
        }
        let all = pair.b.output[1];
        let band_rows = all.div_ceil(pair.bands.max(1)).min(all / 2);
        let tries = core::iter::once(all).chain(core::iter::successors(Some(band_rows), |r| Some(r / 2)));
        let chosen = tries.take_while(|r| *r > 1).find(|&rows| {
            set_rows(p, s, work, rt::pair::ConvPair { rows, ..pair });
            fits(p, before)
        });
        match chosen {
            Some(_) => widened += 1,
            None => set_rows(p, s, work, pair),
        }
    }
    widened
}

/// Give step `s` the pair `pair` and its work tensor `work` the pair's size.
fn set_rows(p: &mut Program, s: usize, work: usize, pair: rt::pair::ConvPair) {
    p.tensors[work].shape = vec![pair.work_len()];
    p.steps[s].kernel = Kernel::ConvPair(Box::new(pair));
}
