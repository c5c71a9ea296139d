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
