//! Stream any other pair of 2D convolutions whose intermediate tensor is the
//! larger part of their memory: a convolution whose only reader is another
//! convolution, or a transposed convolution, becomes one [`Op::ConvPair`] (`rt::pair`, row by row, bit-identical)
//! when the intermediate is larger than the smaller of the pair's input and
//! output (and the second's output is not the graph's, whose storage type
//! differs). Unfused, the pair's peak is `max(x + mid, mid + y)`; streamed it is
//! `x + y` plus a few rows, so the condition is exactly "streaming lowers the
//! pair's peak". In CGI-Stereo this takes the two stems' first convolutions
//! (3 -> 32 channels at half resolution, 2 MiB each at 256x512), whose
//! outputs were whole next to both stems' results, and the superpixel
//! branch's 3x3 64 -> 64 convolution with the 4x4 transposed one reading it
//! (4 MiB between them, the network's largest tensor).
//!
//! With Winograd on (`Options::winograd`), a pair in which either convolution
//! would be computed by F(2x2, 3x3) stays two steps: that saves more time than
//! streaming saves memory, and the option already trades memory for time. At
//! 256x512 this keeps five pairs apart: the three above (their 3x3 32 -> 32
//! and 64 -> 64 convolutions) and two smaller ones whose first convolution
//! qualifies (`Conv_3679`, `Conv_3696`); the arena grows from 7,199,744 to
//! 8,799,232 bytes (4 threads).
//!
//! Inverted-residual pairs (an expansion read by a depthwise convolution) are
//! `fuse_expand_depthwise`'s: this pass leaves them alone, so that turning
//! that pass off computes their expanded tensors whole, as its option says
//! (before, this pass streamed the same pairs under another label, so the
//! option changed nothing). In a chain `a -> b -> c` the first qualifying
//! pair is taken: with the expansions whole, in CGI-Stereo that is each
//! depthwise convolution with its 1x1 projection.

use super::fuse_expand_depthwise::{apply, conv2d, geometry, pair as inverted_residual};
use crate::error::Result;
use crate::ir::{ConvAttrs, Graph, Node, Op};
use crate::lower::computes_by_winograd;

/// Run the pass (`winograd`: the lowering computes convolutions by F(2x2,
/// 3x3) where it pays off); returns how many pairs were streamed.
pub fn run(g: &mut Graph, winograd: bool) -> Result<usize> {
    let mut fused = 0;
    let mut i = 0;
    while i < g.nodes.len() {
        let reader = pair(g, i, winograd).and_then(|j| Some((j, conv2d(g, &g.nodes[i])?.0, reader(g, &g.nodes[j])?)));
        match reader {
            Some((j, aa, (ab, transposed))) => {
                apply(g, i, j, [aa, ab], transposed, "ConvPair");
                fused += 1;
            }
            None => i += 1,
        }
    }
    Ok(fused)
}

/// The reader `j` of convolution `i` when streaming the two lowers their peak
/// (and, with `winograd`, neither is computed by F(2x2, 3x3)), unless the two
/// are an inverted residual.
fn pair(g: &Graph, i: usize, winograd: bool) -> Option<usize> {
    let a = &g.nodes[i];
    conv2d(g, a)?;
    if inverted_residual(g, i).is_some() {
        return None;
    }
    let (x, mid) = (a.input(0)?, *a.outputs.first()?);
    if g.is_output(mid) {
        return None;
    }
    let consumers = g.consumers();
    let [j] = consumers[mid][..] else { return None };
    let b = &g.nodes[j];
    reader(g, b)?;
    let y = *b.outputs.first()?;
    let numel = |t| g.shape(t).iter().product::<usize>();
    let smaller = numel(mid) > numel(x).min(numel(y));
    let by_winograd = winograd && (computes_by_winograd(g, a) || computes_by_winograd(g, b));
    (b.input(0)? == mid && smaller && !by_winograd && !reaches_output(g, &consumers, y)).then_some(j)
}

/// A reader the pair can stream: a 2D convolution, or a transposed one (an
/// upsampling, computed from the few rows each output row reads); the flag
/// tells which.
fn reader(g: &Graph, n: &Node) -> Option<(ConvAttrs, bool)> {
    match &n.op {
        Op::Conv(a) => Some((geometry(g, n, a, false)?.0, false)),
        Op::ConvTranspose(a) => Some((geometry(g, n, a, true)?.0, true)),
        _ => None,
    }
}

/// True when `t`, or a view of it, is a graph output: its storage type is the
/// caller's (f32), which a fused pair cannot write from fp16 inputs.
fn reaches_output(g: &Graph, consumers: &[Vec<usize>], t: crate::ir::TensorId) -> bool {
    let mut at = vec![t];
    while let Some(t) = at.pop() {
        if g.is_output(t) {
            return true;
        }
        for &n in &consumers[t] {
            if g.nodes[n].op.is_view() {
                at.extend(g.nodes[n].outputs.iter().copied());
            }
        }
    }
    false
}
