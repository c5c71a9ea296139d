//! Stream inverted-residual expansions: a 2D convolution that widens the
//! channels (`c_out > c_in`, the 1x1 "expand" of a MobileNetV2 block) whose
//! only reader is a depthwise 2D convolution becomes one [`Op::ConvPair`],
//! computed row by row (`rt::pair`) so the expanded tensor never exists whole.
//! Matched on structure (operators, groups, channel counts); the result is
//! bit-identical to the two convolutions.

use super::conv_bias;
use crate::error::Result;
use crate::ir::{ConvAttrs, Graph, Node, Op};
use crate::resolve;

/// Run the pass; returns how many pairs were fused.
pub fn run(g: &mut Graph) -> Result<usize> {
    let mut fused = 0;
    let mut i = 0;
    while i < g.nodes.len() {
        match pair(g, i) {
            Some((b, attrs)) => {
                apply(g, i, b, attrs, false, "ExpandDepthwise");
                fused += 1;
            }
            None => i += 1,
        }
    }
    Ok(fused)
}

/// Groups and channels of a 2D convolution of one image with constant weights.
pub(super) fn conv2d(g: &Graph, n: &Node) -> Option<(ConvAttrs, usize, usize, usize)> {
    let Op::Conv(a) = &n.op else { return None };
    geometry(g, n, a, false)
}

/// [`conv2d`] for a convolution (`transposed` false) or a transposed one.
pub(super) fn geometry(
    g: &Graph,
    n: &Node,
    a: &ConvAttrs,
    transposed: bool,
) -> Option<(ConvAttrs, usize, usize, usize)> {
    let (x, w) = (g.shape(n.input(0)?), g.shape(n.input(1)?));
    let geom = resolve::conv(n, a, x, w, transposed).ok()?;
    let ok =
        geom.input.len() == 2 && geom.batch == 1 && g.value(n.input(1)?).is_some() && g.value(n.input(0)?).is_none();
    ok.then(|| (a.clone(), geom.groups, geom.c_in, geom.c_out))
}

/// The depthwise reader of expansion node `i`, if `i` starts a pair.
pub(super) fn pair(g: &Graph, i: usize) -> Option<(usize, [ConvAttrs; 2])> {
    let a = &g.nodes[i];
    let (aa, ga, cin, cout) = conv2d(g, a)?;
    let y = *a.outputs.first()?;
    if ga != 1 || cout <= cin || g.is_output(y) {
        return None;
    }
    let consumers = g.consumers();
    let [j] = consumers[y][..] else { return None };
    let b = &g.nodes[j];
    let (ab, gb, bin, bout) = conv2d(g, b)?;
    (b.input(0)? == y && gb == bin && bin == cout && bout == cout).then_some((j, [aa, ab]))
}

/// Replace convolution `i` and its reader `j` (a transposed convolution when
/// `transposed`) by one [`Op::ConvPair`] node (operator label `op_type`) at `j`'s place.
pub(super) fn apply(g: &mut Graph, i: usize, j: usize, attrs: [ConvAttrs; 2], transposed: bool, op_type: &str) {
    let (Some(x), Some(wa), Some(wb)) = (g.nodes[i].input(0), g.nodes[i].input(1), g.nodes[j].input(1)) else {
        return;
    };
    let (Some(ba), Some(bb)) = (conv_bias(g, i), conv_bias(g, j)) else { return };
    let node = &mut g.nodes[j];
    node.op = Op::ConvPair(Box::new(attrs), transposed);
    node.op_type = op_type.into();
    node.inputs = [x, wa, ba, wb, bb].into_iter().map(Some).collect();
    g.nodes.remove(i);
}
