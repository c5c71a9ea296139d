//! Static memory planning. [`schedule`] first orders the steps to lower the
//! peak of live bytes, [`recompute`] makes some tensors twice where keeping
//! them would raise it, [`pair_rows`] then lets the streamed convolution
//! pairs compute several rows per step where the peak allows; the placement then sees only buffer sizes and lifetimes
//! (step intervals), never the IR: [`lifetimes`] derives the requests from a
//! lowered program, [`searched_greedy`] places them, and
//! [`validate`](validate::validate) checks the result independently.

pub mod pair_rows;
pub mod recompute;
pub mod schedule;
pub mod validate;

use crate::lower::{Operand, Program};

/// Alignment of every arena buffer (bytes): SIMD-friendly and a multiple of
/// every element type.
pub const ALIGN: usize = 64;

/// One buffer to place: live from step `first` through step `last` inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Request {
    /// Bytes (before alignment).
    pub size: usize,
    /// First step that writes it.
    pub first: usize,
    /// Last step that reads it.
    pub last: usize,
}

/// A placed plan: byte offset of each request and the arena size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// Offset of request `i`.
    pub offsets: Vec<usize>,
    /// Arena bytes.
    pub arena_bytes: usize,
}

/// Greedy by size (as TFLite Micro's planner): largest buffer first, each at
/// the lowest aligned offset that does not collide with an already placed
/// buffer whose lifetime overlaps.
pub fn greedy_by_size(reqs: &[Request]) -> Plan {
    by_size(reqs, &overlaps(reqs))
}

/// [`greedy_by_size`] given the [`overlaps`].
fn by_size(reqs: &[Request], overlaps: &[Vec<usize>]) -> Plan {
    let mut order: Vec<usize> = (0..reqs.len()).collect();
    order.sort_by(|a, b| reqs[*b].size.cmp(&reqs[*a].size).then(reqs[*a].first.cmp(&reqs[*b].first)));
    greedy(reqs, overlaps, &order, Fit::Lowest)
}

/// For each request, the others live at a common step with it: computed once
/// for all the orders a search places.
fn overlaps(reqs: &[Request]) -> Vec<Vec<usize>> {
    let mut by_first: Vec<usize> = (0..reqs.len()).collect();
    by_first.sort_by_key(|&i| reqs[i].first);
    let mut out = vec![Vec::new(); reqs.len()];
    for (k, &i) in by_first.iter().enumerate() {
        // Later-starting requests overlap `i` while they start by its end.
        for &j in by_first.get(k + 1..).unwrap_or_default() {
            if reqs[j].first > reqs[i].last {
                break;
            }
            if reqs[i].first <= reqs[j].last {
                out[i].push(j);
                out[j].push(i);
            }
        }
    }
    out
}

/// Where a buffer goes among the free gaps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fit {
    /// The lowest offset that fits.
    Lowest,
    /// The smallest gap that fits (the end of the arena counts as unbounded).
    Best,
}

/// Place the requests in `order`, each into a gap left by the already placed
/// buffers whose lifetimes overlap it.
fn greedy(reqs: &[Request], overlaps: &[Vec<usize>], order: &[usize], fit: Fit) -> Plan {
    let mut offsets = vec![0usize; reqs.len()];
    let mut placed = vec![false; reqs.len()];
    // Busy ranges (start, end) and free gaps (start, length), reused per request.
    let mut busy: Vec<(usize, usize)> = Vec::new();
    let mut gaps: Vec<(usize, usize)> = Vec::new();
    let mut arena_bytes = 0;
    for &i in order {
        let r = reqs[i];
        busy.clear();
        let others = overlaps.get(i).map_or(&[][..], |v| &v[..]);
        busy.extend(
            others
                .iter()
                .filter(|&&j| placed[j])
                .map(|&j| (offsets[j], offsets[j] + reqs[j].size.next_multiple_of(ALIGN))),
        );
        busy.sort_unstable();
        let size = r.size.next_multiple_of(ALIGN);
        // Gaps (start, length) between busy ranges; the last one is unbounded.
        gaps.clear();
        let mut at = 0;
        for &(lo, hi) in &busy {
            if lo > at {
                gaps.push((at, lo - at));
            }
            at = at.max(hi);
        }
        gaps.push((at, usize::MAX));
        let fits = gaps.iter().filter(|(_, len)| *len >= size);
        let chosen = match fit {
            Fit::Lowest => fits.min_by_key(|(start, _)| *start),
            Fit::Best => fits.min_by_key(|(start, len)| (*len, *start)),
        };
        offsets[i] = chosen.map_or(at, |(start, _)| *start);
        arena_bytes = arena_bytes.max(offsets[i] + size);
        placed[i] = true;
    }
    Plan { offsets, arena_bytes }
}

/// Perturbed orders [`searched_greedy`] tries after the fixed heuristics.
const RANDOM_TRIES: usize = 400;

/// The smallest of several greedy plans: greedy by size (TFLite Micro's
/// heuristic), by lifetime length, by size x lifetime and in order of first
/// use, each placed at the lowest and at the best-fitting gap. Every one is a
/// valid plan, so the minimum is too; ties keep the earlier heuristic.
pub fn smallest_greedy(reqs: &[Request]) -> Plan {
    smallest(reqs, &overlaps(reqs))
}

/// [`smallest_greedy`] given the [`overlaps`].
fn smallest(reqs: &[Request], overlaps: &[Vec<usize>]) -> Plan {
    fn span(r: &Request) -> usize {
        r.last - r.first + 1
    }
    type OrderKey = fn(&Request) -> (usize, usize);
    let keys: [OrderKey; 4] = [
        |r| (usize::MAX - r.size, r.first),
        |r| (usize::MAX - span(r), usize::MAX - r.size),
        |r| (usize::MAX - r.size.saturating_mul(span(r)), r.first),
        |r| (r.first, usize::MAX - r.size),
    ];
    let mut best = by_size(reqs, overlaps);
    for (k, key) in keys.into_iter().enumerate() {
        let mut order: Vec<usize> = (0..reqs.len()).collect();
        order.sort_by_key(|i| key(&reqs[*i]));
        for fit in [Fit::Lowest, Fit::Best] {
            if k == 0 && fit == Fit::Lowest {
                continue; // greedy by size itself
            }
            let plan = greedy(reqs, overlaps, &order, fit);
            if plan.arena_bytes < best.arena_bytes {
                best = plan;
            }
        }
    }
    best
}

/// [`smallest_greedy`], then, until a plan reaches the lower bound, greedy
/// plans of randomly perturbed size orders ([`RANDOM_TRIES`] of them, from a
/// fixed seed so builds are reproducible): each size is scaled by a factor in
/// [0.5, 1.5) before sorting. This is the plan the generator uses.
pub fn searched_greedy(reqs: &[Request]) -> Plan {
    let overlaps = overlaps(reqs);
    let mut best = smallest(reqs, &overlaps);
    let lb = lower_bound(reqs);
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for _ in 0..RANDOM_TRIES {
        if best.arena_bytes <= lb {
            break;
        }
        let mut keyed: Vec<(u64, usize)> = (0..reqs.len())
            .map(|i| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let f = 512 + (state >> 54); // 512..1535, i.e. 0.5..1.5 in 1/1024
                (reqs[i].size as u64 * f, i)
            })
            .collect();
        keyed.sort_by(|a, b| b.cmp(a));
        let order: Vec<usize> = keyed.into_iter().map(|(_, i)| i).collect();
        let plan = greedy(reqs, &overlaps, &order, Fit::Lowest);
        if plan.arena_bytes < best.arena_bytes {
            best = plan;
        }
    }
    best
}

/// Largest sum of (aligned) live bytes at any step: no plan can be smaller.
pub fn lower_bound(reqs: &[Request]) -> usize {
    let steps = reqs.iter().map(|r| r.last + 1).max().unwrap_or(0);
    (0..steps)
        .map(|s| reqs.iter().filter(|r| r.first <= s && s <= r.last).map(|r| r.size.next_multiple_of(ALIGN)).sum())
        .max()
        .unwrap_or(0)
}

/// Arena size without any reuse.
pub fn naive(reqs: &[Request]) -> usize {
    reqs.iter().map(|r| r.size.next_multiple_of(ALIGN)).sum()
}

/// Arena buffers of a program: for each, the tensor (alias root) it holds.
#[derive(Debug, Clone)]
pub struct Buffers {
    /// Requests, one per arena tensor.
    pub requests: Vec<Request>,
    /// Tensor held by each request.
    pub tensor: Vec<usize>,
}

/// Lifetimes of every arena tensor of `p` (every computed alias root except
/// the disparity output, which lives in the caller's buffer; a generic graph's
/// outputs live to the end; a tensor written inside another's buffer extends
/// that buffer's lifetime instead of having its own).
pub fn lifetimes(p: &Program) -> Buffers {
    lifetimes_of(p, &p.within, &vec![false; p.steps.len()])
}

/// [`lifetimes`] as if `within` were the program's and the steps marked in
/// `skip` were gone (steps keep their indices: a skipped step is an empty one).
fn lifetimes_of(p: &Program, within: &[Option<(usize, usize)>], skip: &[bool]) -> Buffers {
    let n = p.tensors.len();
    let mut first = vec![usize::MAX; n];
    let mut last = vec![0usize; n];
    for (s, step) in p.steps.iter().enumerate().filter(|(s, _)| !skip[*s]) {
        for o in &step.outputs {
            first[*o] = first[*o].min(s);
            last[*o] = last[*o].max(s);
        }
        for i in &step.inputs {
            if let Operand::Tensor(t) = i {
                last[*t] = last[*t].max(s);
            }
        }
    }
    // Outputs that stay in the arena are read after the last step.
    let end = p.steps.len().saturating_sub(1);
    if p.output.is_none() {
        for o in &p.outputs {
            last[*o] = end;
        }
    }
    // A tensor written inside another's buffer keeps that buffer live.
    for t in 0..n {
        if first[t] == usize::MAX {
            continue;
        }
        if let Some((top, _)) = container(within, t) {
            first[top] = first[top].min(first[t]);
            last[top] = last[top].max(last[t]);
        }
    }
    let mut buffers = Buffers { requests: Vec::new(), tensor: Vec::new() };
    for t in 0..n {
        if first[t] == usize::MAX || Some(t) == p.output || within[t].is_some() {
            continue;
        }
        let Some(storage) = p.tensors[t].storage else { continue };
        buffers.requests.push(Request {
            size: p.tensors[t].numel() * storage.bytes(),
            first: first[t],
            last: last[t].max(first[t]),
        });
        buffers.tensor.push(t);
    }
    buffers
}

/// The outermost buffer `t` is written inside and its byte offset there
/// (`None` for a tensor with its own buffer).
pub fn container(within: &[Option<(usize, usize)>], mut t: usize) -> Option<(usize, usize)> {
    let mut offset = 0;
    let mut hops = 0;
    while let Some((c, off)) = within.get(t).copied().flatten() {
        offset += off;
        t = c;
        hops += 1;
        if hops > within.len() {
            return None; // a cycle cannot be planned; the lowering never makes one
        }
    }
    (hops > 0).then_some((t, offset))
}

/// Decide which of the lowering's in-place candidates (a concatenation input
/// its producer could write straight into the concatenation) to take: those of
/// one concatenation together first, then one at a time, largest first, each
/// kept when it makes neither the planned arena
/// ([`searched_greedy`]) nor the schedule's peak of live bytes larger (writing
/// early into a long-lived concatenation can). A taken candidate's copy step
/// is removed. Returns how many were taken.
pub fn choose_in_place(p: &mut Program) -> usize {
    let mut cands: Vec<(usize, usize, usize, usize)> = Vec::new(); // (step, tensor, container, byte offset)
    for (s, step) in p.steps.iter().enumerate() {
        let (crate::lower::Kernel::Place(_), [Operand::Tensor(t)], [o]) =
            (&step.kernel, &step.inputs[..], &step.outputs[..])
        else {
            continue;
        };
        if let Some(&(c, off)) = p.in_place_candidates.get(t) {
            if c == *o {
                cands.push((s, *t, c, off));
            }
        }
    }
    cands.sort_by_key(|(_, t, ..)| std::cmp::Reverse(p.tensors[*t].numel()));
    let mut within = p.within.clone();
    let mut skip = vec![false; p.steps.len()];
    let cost = |within: &[Option<(usize, usize)>], skip: &[bool]| {
        let reqs = lifetimes_of(p, within, skip).requests;
        (searched_greedy(&reqs).arena_bytes, lower_bound(&reqs))
    };
    let mut peak = cost(&within, &skip);
    let mut taken = 0;
    // First all candidates of one concatenation together: each alone can
    // raise the peak where together they do not (a producer with work of its
    // own, such as a transposed convolution by phases, live beside the
    // concatenation and its other input).
    let mut containers: Vec<usize> = cands.iter().map(|(_, _, c, _)| *c).collect();
    containers.sort_unstable();
    containers.dedup();
    for container in containers {
        let group: Vec<_> = cands.iter().filter(|(_, _, c, _)| *c == container).copied().collect();
        if group.len() < 2 {
            continue;
        }
        for &(s, t, c, off) in &group {
            within[t] = Some((c, off));
            skip[s] = true;
        }
        let trial = cost(&within, &skip);
        if trial.0 <= peak.0 && trial.1 <= peak.1 {
            peak = trial;
            taken += group.len();
        } else {
            for &(s, t, ..) in &group {
                within[t] = None;
                skip[s] = false;
            }
        }
    }
    for (s, t, c, off) in cands {
        if skip[s] {
            continue;
        }
        within[t] = Some((c, off));
        skip[s] = true;
        let trial = cost(&within, &skip);
        if trial.0 <= peak.0 && trial.1 <= peak.1 {
            peak = trial;
            taken += 1;
        } else {
            within[t] = None;
            skip[s] = false;
        }
    }
    p.within = within;
    let mut k = 0;
    p.steps.retain(|_| {
        k += 1;
        !skip[k - 1]
    });
    taken
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(size: usize, first: usize, last: usize) -> Request {
        Request { size, first, last }
    }

    #[test]
    fn reuses_memory_of_dead_buffers() {
        // a (0-1), b (1-2), c (2-3): a and c can share.
        let reqs = [r(1000, 0, 1), r(500, 1, 2), r(1000, 2, 3)];
        let plan = greedy_by_size(&reqs);
        validate::validate(&reqs, &plan).unwrap();
        assert_eq!(plan.arena_bytes, 1024 + 512);
        assert_eq!(lower_bound(&reqs), 1024 + 512);
        assert_eq!(naive(&reqs), 1024 + 512 + 1024);
    }

    #[test]
    fn fills_gaps_between_live_buffers() {
        let reqs = [r(128, 0, 5), r(64, 0, 1), r(128, 0, 5), r(64, 2, 3)];
        let plan = greedy_by_size(&reqs);
        validate::validate(&reqs, &plan).unwrap();
        assert_eq!(plan.arena_bytes, 128 * 2 + 64);
    }

    #[test]
    fn random_plans_validate_and_respect_the_bound() {
        let mut s = 12345u64;
        let mut next = |m: u64| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 33) % m
        };
        for _ in 0..200 {
            let reqs: Vec<Request> = (0..30)
                .map(|_| {
                    let first = next(40) as usize;
                    r(1 + next(5000) as usize, first, first + next(10) as usize)
                })
                .collect();
            let plan = greedy_by_size(&reqs);
            validate::validate(&reqs, &plan).unwrap();
            assert!(plan.arena_bytes >= lower_bound(&reqs));
            assert!(plan.arena_bytes <= naive(&reqs));
            let best = smallest_greedy(&reqs);
            validate::validate(&reqs, &best).unwrap();
            assert!(best.arena_bytes >= lower_bound(&reqs) && best.arena_bytes <= plan.arena_bytes);
            let searched = searched_greedy(&reqs);
            validate::validate(&reqs, &searched).unwrap();
            assert!(searched.arena_bytes >= lower_bound(&reqs) && searched.arena_bytes <= best.arena_bytes);
        }
    }
}
