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

    /// `(peak, area)` of live bytes when the steps run in `order`.
    fn cost(&self, order: &[usize], scratch: &mut Scratch) -> (usize, u64) {
        let Scratch { first, last, delta, .. } = scratch;
        first.fill(usize::MAX);
        last.fill(0);
        for (pos, &s) in order.iter().enumerate() {
            for &t in &self.writes[s] {
                first[t] = first[t].min(pos);
                last[t] = last[t].max(pos);
            }
            for &t in &self.reads[s] {
                last[t] = last[t].max(pos);
            }
        }
        for &t in &self.kept {
            last[t] = order.len().saturating_sub(1);
        }
        delta.fill(0);
        for t in 0..self.bytes.len() {
            if first[t] != usize::MAX && self.bytes[t] > 0 {
                delta[first[t]] += self.bytes[t] as i64;
                delta[last[t].max(first[t]) + 1] -= self.bytes[t] as i64;
            }
        }
        let (mut live, mut peak, mut area) = (0i64, 0usize, 0u64);
        for d in &delta[..order.len()] {
            live += d;
            peak = peak.max(live as usize);
            area += live as u64;
        }
        (peak, area)
    }
}

/// Buffers [`Uses::cost`] and [`best_move`] reuse between calls.
struct Scratch {
    first: Vec<usize>,
    last: Vec<usize>,
    delta: Vec<i64>,
    trial: Vec<usize>,
}

impl Scratch {
    fn new(tensors: usize, steps: usize) -> Scratch {
        Scratch { first: vec![0; tensors], last: vec![0; tensors], delta: vec![0; steps + 1], trial: Vec::new() }
    }
}

/// The best position to move the `len` steps at `order[at..]` to (an index
/// into the order without them), if one lowers `best`; updates `best`. The
/// block may go anywhere after the steps its members depend on and before the
/// steps that depend on them.
#[allow(clippy::too_many_arguments)]
fn best_move(
    uses: &Uses,
    order: &[usize],
    pos: &[usize],
    preds: &[Vec<usize>],
    succs: &[Vec<usize>],
    at: usize,
    len: usize,
    best: &mut (usize, u64),
    scratch: &mut Scratch,
) -> Option<usize> {
    let inside = |q: usize| (at..at + len).contains(&pos[q]);
    // Positions in the order without the block.
    let without = |q: usize| if pos[q] < at { pos[q] } else { pos[q] - len };
    let block = &order[at..at + len];
    let ext_preds = block.iter().flat_map(|&s| preds[s].iter().copied()).filter(|&q| !inside(q));
    let ext_succs = block.iter().flat_map(|&s| succs[s].iter().copied()).filter(|&q| !inside(q));
    let lo = ext_preds.map(|q| without(q) + 1).max().unwrap_or(0);
    let hi = ext_succs.map(without).min().unwrap_or(order.len() - len);
    let mut pick = None;
    for to in lo..=hi {
        if to == at {
            continue;
        }
        let mut trial = std::mem::take(&mut scratch.trial);
        trial.clear();
        trial.extend(order[..at].iter().chain(&order[at + len..]));
        trial.splice(to..to, block.iter().copied());
        let c = uses.cost(&trial, scratch);
        scratch.trial = trial;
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
    let mut writers: Vec<Vec<usize>> = vec![Vec::new(); p.tensors.len()];
    for (s, w) in uses.writes.iter().enumerate() {
        for &t in w {
            writers[t].push(s);
        }
    }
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
    let mut best = uses.cost(&order, &mut scratch);
    let mut moves = 0;
    for _ in 0..SWEEPS {
        let before = moves;
        for len in 1..=BLOCK {
            for at in 0..n.saturating_sub(len - 1) {
                let Some(to) = best_move(&uses, &order, &pos, &preds, &succs, at, len, &mut best, &mut scratch) else {
                    continue;
                };
                let block: Vec<usize> = order.drain(at..at + len).collect();
                order.splice(to..to, block);
                for (i, &q) in order.iter().enumerate() {
                    pos[q] = i;
                }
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
