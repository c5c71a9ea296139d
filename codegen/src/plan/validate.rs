//! Independent check of a plan: every buffer is aligned and inside the arena,
//! and no two buffers that are live at the same step share a byte. It uses
//! nothing of the planner but the requests and the offsets.

use super::{Plan, Request, ALIGN};

/// `Ok` when the plan is sound, else a description of the first violation.
pub fn validate(reqs: &[Request], plan: &Plan) -> Result<(), String> {
    if plan.offsets.len() != reqs.len() {
        return Err(format!("{} offsets for {} buffers", plan.offsets.len(), reqs.len()));
    }
    for (i, (r, off)) in reqs.iter().zip(&plan.offsets).enumerate() {
        if off % ALIGN != 0 {
            return Err(format!("buffer {i} at offset {off} is not {ALIGN}-byte aligned"));
        }
        if off + r.size > plan.arena_bytes {
            return Err(format!(
                "buffer {i} ({} bytes at {off}) ends past the arena ({} bytes)",
                r.size, plan.arena_bytes
            ));
        }
        if r.first > r.last {
            return Err(format!("buffer {i} has an empty lifetime {}..{}", r.first, r.last));
        }
    }
    // Sweep over steps: at each step, the live buffers sorted by offset must not overlap.
    let steps = reqs.iter().map(|r| r.last + 1).max().unwrap_or(0);
    for s in 0..steps {
        let mut live: Vec<(usize, usize, usize)> = reqs
            .iter()
            .enumerate()
            .filter(|(_, r)| r.first <= s && s <= r.last)
            .map(|(i, r)| (plan.offsets[i], r.size, i))
            .collect();
        live.sort_unstable();
        for w in live.windows(2) {
            let ((o1, n1, i1), (o2, _, i2)) = (w[0], w[1]);
            if o1 + n1 > o2 {
                return Err(format!("buffers {i1} and {i2} overlap at step {s} ({o1}+{n1} > {o2})"));
            }
        }
    }
    Ok(())
}

/// Tensor-level check of a lowered program's offsets, over its own step
/// order: every arena tensor is aligned for its type and lies inside the arena, and two tensors live at
/// the same step share bytes only when one is written inside the other
/// ([`Program::within`](crate::lower::Program::within), transitively) or one is
/// a view of the other. It recomputes lifetimes from the steps.
pub fn validate_tensors(
    p: &crate::lower::Program,
    offsets: &[Option<usize>],
    arena_bytes: usize,
) -> Result<(), String> {
    use crate::lower::Operand;
    let n = p.tensors.len();
    let mut first = vec![usize::MAX; n];
    let mut last = vec![0usize; n];
    for (s, step) in p.steps.iter().enumerate() {
        let ins = step.inputs.iter().filter_map(|o| if let Operand::Tensor(t) = o { Some(*t) } else { None });
        for t in step.outputs.iter().copied().chain(ins) {
            first[t] = first[t].min(s);
            last[t] = last[t].max(s);
        }
    }
    if p.output.is_none() {
        for o in &p.outputs {
            last[*o] = p.steps.len();
        }
    }
    // Inside-of relation, transitively (a chain is short: nested concatenations).
    let inside = |mut a: usize, b: usize| {
        for _ in 0..n {
            match p.within[a] {
                Some((c, _)) if c == b => return true,
                Some((c, _)) => a = c,
                None => return false,
            }
        }
        false
    };
    let mut ext = Vec::new();
    for t in 0..n {
        if first[t] == usize::MAX || Some(t) == p.output || p.roots[t] != t {
            continue;
        }
        let (Some(off), Some(st)) = (offsets[t], p.tensors[t].storage) else { continue };
        let size = p.tensors[t].numel() * st.bytes();
        if off % st.bytes() != 0 || off + size > arena_bytes {
            return Err(format!(
                "tensor '{}' ({size} bytes at {off}) is misaligned or outside the arena",
                p.tensors[t].name
            ));
        }
        ext.push((t, off, size));
    }
    for (i, &(a, oa, na)) in ext.iter().enumerate() {
        for &(b, ob, nb) in &ext[i + 1..] {
            let in_time = first[a] <= last[b] && first[b] <= last[a];
            let in_space = oa < ob + nb && ob < oa + na;
            if in_time && in_space && !inside(a, b) && !inside(b, a) {
                return Err(format!(
                    "tensors '{}' and '{}' share bytes while both are live",
                    p.tensors[a].name, p.tensors[b].name
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catches_overlap_misalignment_and_overflow() {
        let reqs = [Request { size: 100, first: 0, last: 2 }, Request { size: 100, first: 1, last: 3 }];
        assert!(validate(&reqs, &Plan { offsets: vec![0, 64], arena_bytes: 200 }).unwrap_err().contains("overlap"));
        assert!(validate(&reqs, &Plan { offsets: vec![0, 100], arena_bytes: 300 }).unwrap_err().contains("aligned"));
        assert!(validate(&reqs, &Plan { offsets: vec![0, 128], arena_bytes: 200 })
            .unwrap_err()
            .contains("past the arena"));
        assert!(validate(&reqs, &Plan { offsets: vec![0, 128], arena_bytes: 228 }).is_ok());
    }
}
