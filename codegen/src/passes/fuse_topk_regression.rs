//! The top-k disparity regression as one step. CGI-Stereo regresses its
//! 1/4-scale disparity from the two best levels of the cost volume:
//! `ReduceSum_axis(Mul(Cast(TopK.indices), Softmax_axis(TopK.values)))`, five
//! steps and four small tensors. The pass matches that structure (the Mul in
//! either operand order, the softmax and the sum on the TopK's axis, each
//! intermediate read only by the next step) and replaces the reduction with
//! [`Op::TopKRegression`] (`rt::topk::regression`), bit-identical to the steps.

use super::sole_producer;
use crate::error::Result;
use crate::ir::{BinaryOp, ElemType, Graph, Op, ReduceOp, TensorId};
use crate::resolve;

/// Run the pass; returns how many regressions were fused.
pub fn run(g: &mut Graph) -> Result<usize> {
    let mut fused = 0;
    for i in 0..g.nodes.len() {
        if let Some((x, op)) = matched(g, i) {
            let node = &mut g.nodes[i];
            node.op = op;
            node.op_type = "TopKRegression".into();
            node.inputs = vec![Some(x)];
            fused += 1;
        }
    }
    Ok(fused)
}

/// `(ranked input, replacement op)` when reduction node `i` ends a regression.
fn matched(g: &Graph, i: usize) -> Option<(TensorId, Op)> {
    let sum = &g.nodes[i];
    let Op::Reduce { op: ReduceOp::Sum, keepdims, .. } = sum.op else { return None };
    let prod = sum.input(0)?;
    let rank = g.shape(prod).len();
    let [axis] = resolve::reduce_axes(g, sum, rank).ok()?[..] else { return None };
    let mul_i = sole_producer(g, prod, i)?;
    let mul = &g.nodes[mul_i];
    if mul.op != Op::Binary(BinaryOp::Mul) {
        return None;
    }
    let is_cast = |t| {
        sole_producer(g, t, mul_i)
            .is_some_and(|n| matches!(g.nodes[n].op, Op::Cast { to: ElemType::Float, to_f16: false }))
    };
    let (a, b) = (mul.input(0)?, mul.input(1)?);
    let (cast_t, soft_t) = if is_cast(a) { (a, b) } else { (b, a) };
    let cast_i = sole_producer(g, cast_t, mul_i)?;
    let soft_i = sole_producer(g, soft_t, mul_i)?;
    let Op::Cast { to: ElemType::Float, to_f16: false } = g.nodes[cast_i].op else { return None };
    let Op::Softmax { axis: s_axis, log: false, coerce_2d: false } = g.nodes[soft_i].op else { return None };
    let (indices, values) = (g.nodes[cast_i].input(0)?, g.nodes[soft_i].input(0)?);
    let topk_i = g.nodes.iter().position(|n| n.outputs.first() == Some(&values))?;
    let topk = &g.nodes[topk_i];
    let Op::TopK { axis: t_axis, largest: true, .. } = topk.op else { return None };
    let consumers = g.consumers();
    let only = |t: TensorId, reader: usize| consumers[t][..] == [reader] && !g.is_output(t);
    if topk.outputs.get(1) != Some(&indices) || !only(values, soft_i) || !only(indices, cast_i) {
        return None;
    }
    let x = topk.input(0)?;
    let t_axis = resolve::axis(topk, t_axis, g.shape(x).len()).ok()?;
    if resolve::axis(&g.nodes[soft_i], s_axis, rank).ok()? != axis || t_axis != axis || g.value(x).is_some() {
        return None;
    }
    let k = resolve::topk_k(g, topk).ok()?;
    Some((x, Op::TopKRegression { axis, k, keepdims }))
}
