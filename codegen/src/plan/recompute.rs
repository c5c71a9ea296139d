//! Compute a tensor twice rather than keep it: a tensor made from the input
//! images alone, read early and again much later, can be made a second time
//! just before its last reader, so that between the two only the images stay
//! live (they are smaller: in CGI-Stereo the left view's half-resolution stem
//! is 32 channels of a quarter of the pixels, 2.7x the 3-channel image, and the
//! superpixel branch reads it after the whole cost volume).
//!
//! Each candidate is tried on its own (copy the producing step with a fresh
//! output for the last reader, reschedule, measure) and kept only when it
//! lowers the schedule's peak of live bytes; its MACs then count twice in
//! `totals:`. The copy's output is a work tensor (never probed): the tensor
//! the graph names is the first one.

use super::{lifetimes, lower_bound, schedule};
use crate::lower::{Kernel, Operand, Program, TensorInfo};

/// Recompute what lowers the peak; returns how many tensors are computed twice.
pub fn lower_peak(p: &mut Program) -> usize {
    let mut peak = lower_bound(&lifetimes(p).requests);
    let mut taken = 0;
    for t in candidates(p) {
        let mut trial = p.clone();
        if !recompute(&mut trial, t) {
            continue;
        }
        schedule::lower_peak(&mut trial);
        let trial_peak = lower_bound(&lifetimes(&trial).requests);
        if trial_peak < peak {
            *p = trial;
            peak = trial_peak;
            taken += 1;
        }
    }
    taken
}

/// Tensors written by one step that reads only input images, and read by at
/// least two steps.
fn candidates(p: &Program) -> Vec<usize> {
    let images: Vec<usize> = p
        .steps
        .iter()
        .filter(|s| matches!(s.kernel, Kernel::Input { .. }))
        .flat_map(|s| s.outputs.iter().copied())
        .collect();
    p.steps
        .iter()
        .filter(|s| !matches!(s.kernel, Kernel::Input { .. }))
        .filter(|s| s.inputs.iter().all(|o| matches!(o, Operand::Weight(_)) || tensor_in(o, &images)))
        .filter_map(|s| s.outputs.first().copied())
        .filter(|t| readers(p, *t).len() >= 2 && Some(*t) != p.output && !p.outputs.contains(t))
        .collect()
}

fn tensor_in(o: &Operand, set: &[usize]) -> bool {
    matches!(o, Operand::Tensor(t) if set.contains(t))
}

/// Steps reading tensor `t`, in order.
fn readers(p: &Program, t: usize) -> Vec<usize> {
    (0..p.steps.len()).filter(|s| p.steps[*s].inputs.contains(&Operand::Tensor(t))).collect()
}

/// Copy `t`'s producing step (with fresh outputs, work buffers included)
/// right before `t`'s last reader and let that reader read the copy.
fn recompute(p: &mut Program, t: usize) -> bool {
    let Some(producer) = p.steps.iter().position(|s| s.outputs.first() == Some(&t)) else { return false };
    let Some(&last) = readers(p, t).last() else { return false };
    let mut copy = p.steps[producer].clone();
    copy.node = format!("{} (recomputed)", copy.node);
    for o in copy.outputs.iter_mut() {
        let old = *o;
        let info = TensorInfo { scratch: true, ..p.tensors[old].clone() };
        p.tensors.push(TensorInfo { name: format!("{}:again", info.name), ..info });
        let new = p.tensors.len() - 1;
        p.roots.push(new);
        p.within.push(None);
        if let Some(&place) = p.in_place_candidates.get(&old) {
            p.in_place_candidates.insert(new, place);
        }
        *o = new;
    }
    let fresh = copy.outputs[0];
    for i in p.steps[last].inputs.iter_mut() {
        if *i == Operand::Tensor(t) {
            *i = Operand::Tensor(fresh);
        }
    }
    p.steps.insert(last, copy);
    true
}
