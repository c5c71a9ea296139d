//! Fold inference BatchNormalization into the preceding (transposed)
//! convolution: `w' = w * s`, `b' = (b - mean) * s + beta` with
//! `s = gamma / sqrt(var + eps)`, per output channel. A BatchNorm that does
//! not follow a foldable convolution (or every BatchNorm, when folding is
//! turned off) becomes a per-channel Mul and Add.

use std::collections::HashMap;

use crate::error::{Diagnostic, Diagnostics, Result};
use crate::ir::{BinaryOp, Graph, Node, Op, TensorId, Value};

/// Folded (weight, bias) per (weight, bias, BatchNorm parameters): a network
/// that applies the same layer twice (left and right views) keeps one copy.
type FoldCache = HashMap<(TensorId, Option<TensorId>, Vec<Option<TensorId>>), (TensorId, TensorId)>;

/// Run the pass; with `into_conv` false no BatchNorm is folded into a convolution.
pub fn run(g: &mut Graph, into_conv: bool) -> Result<()> {
    let mut diags = Diagnostics::default();
    let mut cache = FoldCache::new();
    let mut i = 0;
    while i < g.nodes.len() {
        let Op::BatchNorm { epsilon } = g.nodes[i].op else {
            i += 1;
            continue;
        };
        let Some((scale, shift)) = diags.take(affine(g, &g.nodes[i], epsilon)) else {
            i += 1;
            continue;
        };
        let bn = g.nodes[i].clone();
        let (Some(x), Some(&y)) = (bn.input(0), bn.outputs.first()) else {
            i += 1;
            continue;
        };
        let producer = g.producers()[x];
        let single_use = g.consumers()[x].len() == 1 && !g.is_output(x);
        match producer.filter(|_| single_use && into_conv) {
            Some(p) if foldable(g, &g.nodes[p]) => {
                fold_into(g, p, &bn, &scale, &shift, &mut cache);
                g.nodes[p].outputs[0] = y;
                g.nodes.remove(i);
            }
            _ => {
                // y = x * scale + shift with [C, 1, ...] constants.
                let rank = g.shape(x).len();
                let mut cshape = vec![1; rank.saturating_sub(1)];
                if let Some(c) = cshape.first_mut() {
                    *c = scale.len();
                }
                let s = g.add_const(format!("{}.scale", bn.name), Value::f32(cshape.clone(), scale));
                let b = g.add_const(format!("{}.shift", bn.name), Value::f32(cshape, shift));
                let mid = g.add_tensor(g.tensors[y].clone());
                g.tensors[mid].name = format!("{}.scaled", bn.name);
                let mul = Node {
                    name: format!("{}.mul", bn.name),
                    op_type: "Mul".into(),
                    op: Op::Binary(BinaryOp::Mul),
                    inputs: vec![Some(x), Some(s)],
                    outputs: vec![mid],
                };
                let add = Node {
                    name: format!("{}.add", bn.name),
                    op_type: "Add".into(),
                    op: Op::Binary(BinaryOp::Add),
                    inputs: vec![Some(mid), Some(b)],
                    outputs: vec![y],
                };
                g.nodes[i] = mul;
                g.nodes.insert(i + 1, add);
                i += 2;
            }
        }
    }
    diags.finish(())
}

/// Per-channel scale and shift of a BatchNorm with constant parameters.
fn affine(g: &Graph, n: &Node, eps: f32) -> std::result::Result<(Vec<f32>, Vec<f32>), Diagnostic> {
    let get = |i: usize, what: &str| -> std::result::Result<Vec<f32>, Diagnostic> {
        n.input(i)
            .and_then(|t| g.value(t))
            .map(Value::as_f32)
            .ok_or_else(|| Diagnostic::node(&n.name, &n.op_type, format!("{what} must be a constant to fold")))
    };
    let (gamma, beta, mean, var) = (get(1, "scale")?, get(2, "bias")?, get(3, "mean")?, get(4, "var")?);
    let scale: Vec<f32> = gamma.iter().zip(&var).map(|(g, v)| g / (v + eps).sqrt()).collect();
    let shift = beta.iter().zip(&mean).zip(&scale).map(|((b, m), s)| b - m * s).collect();
    Ok((scale, shift))
}

fn foldable(g: &Graph, n: &Node) -> bool {
    let conv = matches!(&n.op, Op::Conv(a) | Op::ConvTranspose(a) if a.act == crate::ir::Activation::None);
    conv && n.input(1).is_some_and(|w| g.value(w).is_some()) && n.input(2).is_none_or(|b| g.value(b).is_some())
}

fn fold_into(g: &mut Graph, p: usize, bn: &Node, scale: &[f32], shift: &[f32], cache: &mut FoldCache) {
    let node = g.nodes[p].clone();
    let Some(wid) = node.input(1) else { return };
    let key = (wid, node.input(2), bn.inputs[1..].to_vec());
    if let Some((w, b)) = cache.get(&key) {
        let n = &mut g.nodes[p];
        n.inputs.resize(3, None);
        n.inputs[1] = Some(*w);
        n.inputs[2] = Some(*b);
        return;
    }
    let transposed = matches!(node.op, Op::ConvTranspose(_));
    let groups = match &node.op {
        Op::Conv(a) | Op::ConvTranspose(a) => a.group,
        _ => 1,
    };
    let c_out = scale.len();
    let Some(w) = g.value(wid).cloned() else { return };
    let mut wv = w.as_f32();
    let per_row: usize = w.shape[1..].iter().product::<usize>();
    if transposed {
        // [c_in, c_out / groups, k...]: output channel = group * (c_out / groups) + j.
        let (c_in, cout_g) = (w.shape[0], w.shape[1]);
        let taps: usize = w.shape[2..].iter().product();
        let cin_g = c_in / groups.max(1);
        for ic in 0..c_in {
            for j in 0..cout_g {
                let oc = (ic / cin_g.max(1)) * cout_g + j;
                for v in &mut wv[(ic * cout_g + j) * taps..(ic * cout_g + j + 1) * taps] {
                    *v *= scale[oc];
                }
            }
        }
    } else {
        for oc in 0..c_out {
            for v in &mut wv[oc * per_row..(oc + 1) * per_row] {
                *v *= scale[oc];
            }
        }
    }
    let old_b = node.input(2).and_then(|b| g.value(b)).map(Value::as_f32).unwrap_or_else(|| vec![0.0; c_out]);
    let bias: Vec<f32> = old_b.iter().zip(scale).zip(shift).map(|((b, s), t)| b * s + t).collect();
    let w_name = format!("{}+bn", g.tensors[wid].name);
    let new_w = g.add_const(w_name, Value::f32(w.shape.clone(), wv));
    let new_b = g.add_const(format!("{}.bias+bn", node.name), Value::f32(vec![c_out], bias));
    cache.insert(key, (new_w, new_b));
    let n = &mut g.nodes[p];
    n.inputs.resize(3, None);
    n.inputs[1] = Some(new_w);
    n.inputs[2] = Some(new_b);
}
