//! Choose the order of the steps to lower the peak of live arena bytes.
//!
//! The lowering emits steps in the graph's order, which for CGI-Stereo keeps
//! some tensors alive far longer than needed (the left view's 1/4-scale
//! features wait through the whole cost volume for the superpixel branch that
//! reads them last). [`lower_peak`] moves single steps and short runs of
//! consecutive steps, each to the position within its dependencies that
//! lowers `(peak, area)` most — the largest sum
//! of live bytes at any step, then the sum over all steps as a tie-break that
//! lets a move pay off later — until no move helps. A step may move anywhere
//! after the steps writing what it reads and before the steps reading what
//! it writes, so every order tried computes the same values.

use crate::lower::{Operand, Program};

/// At most this many sweeps (each tries every run of up to [`BLOCK`]
/// consecutive steps at every position its dependencies allow; the search
/// usually settles in 3-5).
const SWEEPS: usize = 12;

/// Longest run of consecutive steps moved as one: a chain whose single moves
/// each only trade one tensor's lifetime for another's (a stem's three
/// convolutions) pays off only when moved whole.
const BLOCK: usize = 4;

/// What the search needs of the program: per step the tensors it reads and
/// writes, per tensor its aligned arena bytes.
struct Uses {
    reads: Vec<Vec<usize>>,
    writes: Vec<Vec<usize>>,
    bytes: Vec<usize>,
    /// Tensors read after the last step (a generic graph's outputs).
    kept: Vec<usize>,
}

impl Uses {
    fn of(p: &Program) -> Uses {
        let reads = p
            .steps
            .iter()
            .map(|s| {
                s.inputs
                    .iter()
                    .filter_map(|o| match o {
                        Operand::Tensor(t) => Some(*t),
                        Operand::Weight(_) => None,
                    })
                    .collect()
            })
            .collect();
        let writes = p.steps.iter().map(|s| s.outputs.clone()).collect();
        let bytes = (0..p.tensors.len())
            .map(|t| match p.tensors[t].storage {
                Some(s) if Some(t) != p.output => (p.tensors[t].numel() * s.bytes()).next_multiple_of(super::ALIGN),
                _ => 0,
            })
            .collect();
        let kept = if p.output.is_none() { p.outputs.clone() } else { Vec::new() };
        Uses { reads, writes, bytes, kept }
    }

    /// Steps writing and steps reading each tensor.
    fn users(&self) -> (Vec<Vec<usize>>, Vec<Vec<usize>>) {
        let mut writers = vec![Vec::new(); self.bytes.len()];
        let mut readers = vec![Vec::new(); self.bytes.len()];
        for (s, (w, r)) in self.writes.iter().zip(&self.reads).enumerate() {
            w.iter().for_each(|&t| writers[t].push(s));
            r.iter().for_each(|&t| readers[t].push(s));
        }
        (writers, readers)
    }
}

/// Live bytes of one order of the steps, kept so that a trial move is costed
/// from the positions it changes ([`Current::cost_of_move`]), not the whole
/// order: the search tries every position of every run of steps.
struct Current {
    /// Per tensor, the first position writing it (`usize::MAX`: never
    /// written) and the last position reading or writing it.
    first: Vec<usize>,
    last: Vec<usize>,
    /// Live bytes at each position.
    live: Vec<i64>,
    /// `prefix_max[i]`: the largest of `live[..i]` (0 if none); `suffix_max[i]`
    /// of `live[i..]`; `prefix_sum[i]` the sum of `live[..i]`.
    prefix_max: Vec<i64>,
    suffix_max: Vec<i64>,
    prefix_sum: Vec<i64>,
}

impl Current {
    /// Lifetimes and live bytes when the steps run in `order`.
    fn of(uses: &Uses, order: &[usize]) -> Current {
        let n = order.len();
        let mut first = vec![usize::MAX; uses.bytes.len()];
        let mut last = vec![0; uses.bytes.len()];
        for (pos, &s) in order.iter().enumerate() {
            for &t in &uses.writes[s] {
                first[t] = first[t].min(pos);
                last[t] = last[t].max(pos);
            }
            for &t in &uses.reads[s] {
                last[t] = last[t].max(pos);
            }
        }
        for &t in &uses.kept {
            last[t] = n.saturating_sub(1);
        }
        let mut delta = vec![0i64; n + 1];
        for t in 0..uses.bytes.len() {
            if first[t] != usize::MAX && uses.bytes[t] > 0 {
                delta[first[t]] += uses.bytes[t] as i64;
                delta[last[t].max(first[t]) + 1] -= uses.bytes[t] as i64;
            }
        }
        let mut live = Vec::with_capacity(n);
        let mut running = 0i64;
        for d in &delta[..n] {
            running += d;
            live.push(running);
        }
        let (mut prefix_max, mut prefix_sum) = (vec![0i64; n + 1], vec![0i64; n + 1]);
        for (i, &l) in live.iter().enumerate() {
            prefix_max[i + 1] = prefix_max[i].max(l);
            prefix_sum[i + 1] = prefix_sum[i] + l;
        }
        let mut suffix_max = vec![0i64; n + 1];
        for i in (0..n).rev() {
            suffix_max[i] = suffix_max[i + 1].max(live[i]);
        }
        Current { first, last, live, prefix_max, suffix_max, prefix_sum }
    }

    /// `(peak, area)` of live bytes: the largest sum of live bytes at any
    /// position, and the sum over all positions.
    fn cost(&self) -> (usize, u64) {
        let n = self.live.len();
        (self.prefix_max[n] as usize, self.prefix_sum[n] as u64)
    }

    /// [`Self::cost`] of the order with the `len` steps at `order[at..]`
    /// moved to `to` (an index into the order without them).
    ///
    /// Only the positions `lo..hi` between the old and the new place change,
    /// and only the tensors those steps read or write change lifetime; each of
    /// the others either covers all of `lo..hi` or none of it, so its share
    /// of the live bytes there is the same before and after. Outside `lo..hi`
    /// nothing changes: a lifetime that ends inside it ends inside it in both
    /// orders.
    fn cost_of_move(
        &self,
        uses: &Uses,
        (writers, readers): (&[Vec<usize>], &[Vec<usize>]),
        order: &[usize],
        pos: &[usize],
        (at, len, to): (usize, usize, usize),
        scratch: &mut Scratch,
    ) -> (usize, u64) {
        let n = order.len();
        let (lo, hi) = (at.min(to), at.max(to) + len);
        scratch.epoch += 1;
        let epoch = scratch.epoch;
        // New positions of the steps in `lo..hi`.
        let block = order.get(at..at + len).unwrap_or_default();
        let shifted = if to < at { order.get(to..at) } else { order.get(at + len..to + len) }.unwrap_or_default();
        let (block_at, shifted_at) = if to < at { (to, to + len) } else { (to, at) };
        for (i, &s) in block.iter().enumerate() {
            (scratch.new_pos[s], scratch.moved[s]) = (block_at + i, epoch);
        }
        for (i, &s) in shifted.iter().enumerate() {
            (scratch.new_pos[s], scratch.moved[s]) = (shifted_at + i, epoch);
        }
        let place = |s: usize, scratch: &Scratch| if scratch.moved[s] == epoch { scratch.new_pos[s] } else { pos[s] };
        // The live bytes at `lo` of the tensors whose lifetimes do not change,
        // and the new lifetimes of the others, clipped to `lo..hi`.
        let mut base = self.live.get(lo).copied().unwrap_or(0);
        let width = hi - lo;
        scratch.window[..=width].fill(0);
        for &s in block.iter().chain(shifted) {
            for &t in uses.writes[s].iter().chain(&uses.reads[s]) {
                if scratch.seen[t] == epoch {
                    continue;
                }
                scratch.seen[t] = epoch;
                let bytes = uses.bytes[t] as i64;
                if bytes == 0 || self.first[t] == usize::MAX {
                    continue;
                }
                if (self.first[t]..=self.last[t].max(self.first[t])).contains(&lo) {
                    base -= bytes;
                }
                let first = writers[t].iter().map(|&w| place(w, scratch)).min().unwrap_or(usize::MAX);
                let mut last = writers[t].iter().chain(&readers[t]).map(|&u| place(u, scratch)).max().unwrap_or(0);
                if uses.kept.contains(&t) {
                    last = n.saturating_sub(1);
                }
                let (a, b) = (first.max(lo), last.max(first).min(hi - 1));
                if a <= b {
                    scratch.window[a - lo] += bytes;
                    scratch.window[b - lo + 1] -= bytes;
                }
            }
        }
        let (mut live, mut peak, mut area) = (base, 0i64, 0i64);
        for d in &scratch.window[..width] {
            live += d;
            peak = peak.max(live);
            area += live;
        }
        let peak = peak.max(self.prefix_max[lo]).max(self.suffix_max[hi]);
        let area = self.prefix_sum[n] - (self.prefix_sum[hi] - self.prefix_sum[lo]) + area;
        (peak as usize, area as u64)
    }
}

/// Buffers [`Current::cost_of_move`] reuses between calls.
struct Scratch {
    /// Per step: its position in the trial order, valid where `moved` holds
    /// the current epoch.
    new_pos: Vec<usize>,
    moved: Vec<u64>,
    /// Per tensor: the epoch of the trial that last looked at it.
    seen: Vec<u64>,
    /// Changes of live bytes over the trial's window of positions.
    window: Vec<i64>,
    epoch: u64,
}

impl Scratch {
    fn new(tensors: usize, steps: usize) -> Scratch {
        Scratch {
            new_pos: vec![0; steps],
            moved: vec![0; steps],
            seen: vec![0; tensors],
            window: vec![0; steps + 1],
            epoch: 0,
        }
    }
}

/// What [`best_move`] reads of the search's state.
struct Search<'a> {
    uses: &'a Uses,
    users: (&'a [Vec<usize>], &'a [Vec<usize>]),
    current: &'a Current,
    preds: &'a [Vec<usize>],
    succs: &'a [Vec<usize>],
}

/// The best position to move the `len` steps at `order[at..]` to (an index
/// into the order without them), if one lowers `best`; updates `best`. The
/// block may go anywhere after the steps its members depend on and before the
/// steps that depend on them.
fn best_move(
    search: &Search,
    order: &[usize],
    pos: &[usize],
    (at, len): (usize, usize),
    best: &mut (usize, u64),
    scratch: &mut Scratch,
) -> Option<usize> {
    let inside = |q: usize| (at..at + len).contains(&pos[q]);
    // Positions in the order without the block.
    let without = |q: usize| if pos[q] < at { pos[q] } else { pos[q] - len };
    let block = &order[at..at + len];
    let ext_preds = block.iter().flat_map(|&s| search.preds[s].iter().copied()).filter(|&q| !inside(q));
    let ext_succs = block.iter().flat_map(|&s| search.succs[s].iter().copied()).filter(|&q| !inside(q));
    let lo = ext_preds.map(|q| without(q) + 1).max().unwrap_or(0);
    let hi = ext_succs.map(without).min().unwrap_or(order.len() - len);
    let mut pick = None;
    for to in lo..=hi {
        if to == at {
            continue;
        }
        let c = search.current.cost_of_move(search.uses, search.users, order, pos, (at, len, to), scratch);
        if c < *best {
            *best = c;
            pick = Some(to);
        }
    }
    pick
}

/// Reorder `p.steps` to lower the schedule's peak of live bytes (never raising
/// it). Returns how many single-step moves were made. A program in which some
/// step reads a tensor before another step writes it keeps its order.
pub fn lower_peak(p: &mut Program) -> usize {
    let n = p.steps.len();
    let uses = Uses::of(p);
    let (writers, readers) = uses.users();
    // Predecessors: the writers of what a step reads.
    let mut preds: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (s, r) in uses.reads.iter().enumerate() {
        for &t in r {
            for &w in &writers[t] {
                if w > s {
                    return 0; // read before written: not a dataflow order we can permute
                }
                if w != s {
                    preds[s].push(w);
                }
            }
        }
    }
    let mut succs: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (s, ps) in preds.iter().enumerate() {
        for &q in ps {
            succs[q].push(s);
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    let mut pos: Vec<usize> = (0..n).collect();
    let mut scratch = Scratch::new(p.tensors.len(), n);
    let mut current = Current::of(&uses, &order);
    let mut best = current.cost();
    let mut moves = 0;
    for _ in 0..SWEEPS {
        let before = moves;
        for len in 1..=BLOCK {
            for at in 0..n.saturating_sub(len - 1) {
                let search = Search {
                    uses: &uses,
                    users: (&writers, &readers),
                    current: &current,
                    preds: &preds,
                    succs: &succs,
                };
                let Some(to) = best_move(&search, &order, &pos, (at, len), &mut best, &mut scratch) else {
                    continue;
                };
                let block: Vec<usize> = order.drain(at..at + len).collect();
                order.splice(to..to, block);
                for (i, &q) in order.iter().enumerate() {
                    pos[q] = i;
                }
                current = Current::of(&uses, &order);
                moves += 1;
            }
        }
        if moves == before {
            break;
        }
    }
    let mut steps: Vec<Option<crate::lower::Step>> = std::mem::take(&mut p.steps).into_iter().map(Some).collect();
    p.steps = order.iter().filter_map(|&s| steps[s].take()).collect();
    moves
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A made-up program: each step reads up to three earlier tensors and
    /// writes one or two new ones of varied sizes; some tensors are kept.
    fn uses(steps: usize, seed: u64) -> Uses {
        let mut state = seed;
        let mut next = |m: usize| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as usize % m.max(1)
        };
        let (mut reads, mut writes, mut bytes) = (Vec::new(), Vec::new(), Vec::new());
        for s in 0..steps {
            let r: Vec<usize> = if s == 0 { Vec::new() } else { (0..1 + next(3)).map(|_| next(bytes.len())).collect() };
            let w: Vec<usize> = (0..1 + next(2)).map(|k| bytes.len() + k).collect();
            for _ in &w {
                bytes.push([0, 64, 640, 6400][next(4)]);
            }
            reads.push(r);
            writes.push(w);
        }
        let kept = vec![next(bytes.len()), next(bytes.len())];
        Uses { reads, writes, bytes, kept }
    }

    #[test]
    fn every_trial_move_costs_what_the_whole_order_does() {
        for seed in 1..6 {
            let u = uses(24, seed);
            let n = u.reads.len();
            let (writers, readers) = u.users();
            // Some order other than the identity, to start from.
            let mut order: Vec<usize> = (0..n).collect();
            order.swap(3, 5);
            order.swap(10, 17);
            let mut pos = vec![0; n];
            for (i, &s) in order.iter().enumerate() {
                pos[s] = i;
            }
            let current = Current::of(&u, &order);
            let mut scratch = Scratch::new(u.bytes.len(), n);
            for len in 1..=BLOCK {
                for at in 0..=n - len {
                    for to in 0..=n - len {
                        let mut trial: Vec<usize> = order[..at].iter().chain(&order[at + len..]).copied().collect();
                        trial.splice(to..to, order[at..at + len].iter().copied());
                        let want = Current::of(&u, &trial).cost();
                        let got =
                            current.cost_of_move(&u, (&writers, &readers), &order, &pos, (at, len, to), &mut scratch);
                        assert_eq!(got, want, "seed {seed}: {len} steps from {at} to {to}");
                    }
                }
            }
        }
    }
}
