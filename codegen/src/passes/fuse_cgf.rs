//! Context-Geometry Fusion as one step. Each CGF block of CGI-Stereo's
//! hourglass is, exported, `agg(sigmoid(gate(att(x + c))) * c + x)` with `x`
//! the cost volume, `c` the 2D context unsqueezed to one level (broadcast over
//! the disparities), `att` and `agg` 3D convolutions of kernel depth 1 and
//! `gate` a 1x1x1 convolution (activations already fused by
//! `fuse_activation`). The pass matches that structure (either operand order
//! of the adds and the product; each intermediate read only by the next step)
//! and replaces the aggregation with [`Op::Cgf`] (`rt::cgf`), which works one
//! disparity level at a time, so neither the broadcast sum nor the attention,
//! the gate, the product or the sum before the aggregation exists as a
//! volume. Bit-identical to the unfused steps.

use super::{conv_bias, sole_producer};
use crate::error::Result;
use crate::ir::{Activation, BinaryOp, CgfAttrs, ConvAttrs, Graph, Op, TensorId};
use crate::resolve;

/// Run the pass; returns how many blocks were fused.
pub fn run(g: &mut Graph) -> Result<usize> {
    let mut fused = 0;
    for j in 0..g.nodes.len() {
        let Some(m) = matched(g, j) else { continue };
        let (Some(ba), Some(bg), Some(by)) = (conv_bias(g, m.convs[0]), conv_bias(g, m.convs[1]), conv_bias(g, j))
        else {
            continue;
        };
        let node = &mut g.nodes[j];
        node.op = Op::Cgf(Box::new(m.attrs));
        node.op_type = "CGF".into();
        node.inputs = [m.x, m.c, m.weights[0], ba, m.weights[1], bg, m.weights[2], by].into_iter().map(Some).collect();
        fused += 1;
    }
    Ok(fused)
}

/// A matched block ending at the aggregation node.
struct Matched {
    x: TensorId,
    c: TensorId,
    /// Nodes of the attention and gate convolutions.
    convs: [usize; 2],
    /// Weights of the attention, gate and aggregation convolutions.
    weights: [TensorId; 3],
    attrs: CgfAttrs,
}

/// A 3D convolution of kernel depth 1 (or 1x1x1 when `pointwise`) that keeps
/// its input's shape, with constant weights: its attributes and weight.
fn level_conv(g: &Graph, i: usize, pointwise: bool) -> Option<(ConvAttrs, TensorId)> {
    let n = &g.nodes[i];
    let Op::Conv(a) = &n.op else { return None };
    let (x, w) = (n.input(0)?, n.input(1)?);
    let geom = resolve::conv(n, a, g.shape(x), g.shape(w), false).ok()?;
    let one_level = geom.input.len() == 3 && geom.kernel[0] == 1 && geom.pad_begin[0] == 0 && geom.groups == 1;
    let same = geom.out_shape == g.shape(x) && geom.strides.iter().all(|s| *s == 1);
    let pointwise_ok = !pointwise || geom.kernel.iter().all(|k| *k == 1);
    (one_level && same && pointwise_ok && g.value(w).is_some()).then(|| (a.clone(), w))
}

/// The two operands of binary node `i` if it is `op`, the one written by a
/// node satisfying `first` first.
fn operands(g: &Graph, i: usize, op: BinaryOp, first: impl Fn(TensorId) -> bool) -> Option<(TensorId, TensorId)> {
    let n = &g.nodes[i];
    if n.op != Op::Binary(op) {
        return None;
    }
    let (a, b) = (n.input(0)?, n.input(1)?);
    if first(a) {
        Some((a, b))
    } else {
        first(b).then_some((b, a))
    }
}

fn matched(g: &Graph, j: usize) -> Option<Matched> {
    let (agg, w_agg) = level_conv(g, j, false)?;
    let y = g.nodes[j].input(0)?;
    let add2 = sole_producer(g, y, j)?;
    let made_by =
        |t: TensorId, op: BinaryOp| sole_producer(g, t, add2).is_some_and(|n| g.nodes[n].op == Op::Binary(op));
    let (m, x) = operands(g, add2, BinaryOp::Add, |t| made_by(t, BinaryOp::Mul))?;
    let mul = sole_producer(g, m, add2)?;
    let is_gate = |t: TensorId| {
        sole_producer(g, t, mul).is_some_and(|n| matches!(&g.nodes[n].op, Op::Conv(a) if a.act == Activation::Sigmoid))
    };
    let (s, c) = operands(g, mul, BinaryOp::Mul, is_gate)?;
    let gate_i = sole_producer(g, s, mul)?;
    let (gate, w_gate) = level_conv(g, gate_i, true)?;
    let att_t = g.nodes[gate_i].input(0)?;
    let att_i = sole_producer(g, att_t, gate_i)?;
    let (att, w_att) = level_conv(g, att_i, false)?;
    let a = g.nodes[att_i].input(0)?;
    let add1 = sole_producer(g, a, att_i)?;
    let (p, q) = operands(g, add1, BinaryOp::Add, |t| t == c)?;
    let [1, ch, _, h, w] = g.shape(x)[..] else { return None };
    if p != c || q != x || g.shape(c) != [1, ch, 1, h, w] || g.value(x).is_some() || g.value(c).is_some() {
        return None;
    }
    Some(Matched { x, c, convs: [att_i, gate_i], weights: [w_att, w_gate, w_agg], attrs: CgfAttrs { att, gate, agg } })
}
