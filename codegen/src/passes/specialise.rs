//! Specialise the graph to one resolution: bind the input dimensions, infer
//! every tensor's shape and element type, and fold every node whose inputs
//! are constants (all shape arithmetic) into a constant.

use crate::error::{Diagnostic, Diagnostics, Result};
use crate::ir::{Dim, ElemType, Graph};
use crate::{fold, infer};

/// Bind `left` and `right` (the first two inputs, `[1, 3, H, W]`) to
/// `height x width`; every other symbolic dimension is an error.
pub fn run(g: &mut Graph, height: usize, width: usize) -> Result<()> {
    let mut diags = Diagnostics::default();
    if g.inputs.len() != 2 {
        let names: Vec<&str> = g.inputs.iter().map(|i| g.tensors[i.tensor].name.as_str()).collect();
        diags.push(Diagnostic::model(format!(
            "the model has {} runtime input(s) {names:?}; expected exactly two (left, right images)",
            g.inputs.len()
        )));
    }
    let want = [1, 3, height, width];
    for input in g.inputs.clone() {
        let t = &g.tensors[input.tensor];
        let name = t.name.clone();
        if t.elem != ElemType::Float {
            diags.push(Diagnostic::model(format!("input '{name}' must be a float tensor, not {:?}", t.elem)));
        }
        if input.dims.len() != 4 {
            diags.push(Diagnostic::model(format!(
                "input '{name}' has rank {}; expected [1, 3, H, W]",
                input.dims.len()
            )));
            continue;
        }
        let mut shape = Vec::with_capacity(4);
        for (i, (d, w)) in input.dims.iter().zip(want).enumerate() {
            match d {
                Dim::Fixed(v) if *v == w => shape.push(w),
                Dim::Fixed(v) => {
                    let what = ["batch", "channels", "height", "width"][i];
                    diags.push(Diagnostic::model(format!(
                        "input '{name}' has fixed {what} {v}, but the requested shape is {want:?} (export the model with symbolic H/W or at this resolution)"
                    )));
                }
                Dim::Symbol(_) => shape.push(w),
            }
        }
        g.tensors[input.tensor].shape = Some(shape);
    }
    diags.finish(())?;
    infer_and_fold(g)
}

/// Bind every input to the given shape (an empty shape keeps the file's
/// fixed dims) for a generic graph.
pub fn run_generic(g: &mut Graph, shapes: &[Vec<usize>]) -> Result<()> {
    let mut diags = Diagnostics::default();
    if shapes.len() != g.inputs.len() {
        diags.push(Diagnostic::model(format!(
            "{} input shapes given for {} runtime inputs",
            shapes.len(),
            g.inputs.len()
        )));
    }
    for (input, given) in g.inputs.clone().iter().zip(shapes) {
        let name = g.tensors[input.tensor].name.clone();
        let fixed: Option<Vec<usize>> =
            input.dims.iter().map(|d| if let Dim::Fixed(v) = d { Some(*v) } else { None }).collect();
        let shape = match (given.is_empty(), fixed) {
            (true, Some(f)) => f,
            (true, None) => {
                diags.push(Diagnostic::model(format!("input '{name}' has symbolic dims and no shape was given")));
                continue;
            }
            (false, _) if given.len() != input.dims.len() => {
                diags.push(Diagnostic::model(format!(
                    "input '{name}' has rank {}, given shape {given:?}",
                    input.dims.len()
                )));
                continue;
            }
            (false, _) => given.clone(),
        };
        g.tensors[input.tensor].shape = Some(shape);
    }
    diags.finish(())?;
    infer_and_fold(g)
}

/// Infer every node's outputs in order and fold constant nodes away.
fn infer_and_fold(g: &mut Graph) -> Result<()> {
    let mut diags = Diagnostics::default();
    let mut folded = vec![false; g.nodes.len()];
    for (i, done) in folded.iter_mut().enumerate() {
        let node = &g.nodes[i];
        if node.inputs.iter().flatten().any(|t| g.tensors[*t].shape.is_none()) {
            continue; // an earlier failure; already reported
        }
        let Some(outs) = diags
            .take(infer::outputs(g, node).and_then(|outs| {
                outs.iter().try_for_each(|(_, s)| crate::resolve::check_size(node, s)).map(|()| outs)
            }))
        else {
            continue;
        };
        if outs.len() < node.outputs.len() && node.outputs[outs.len()..].iter().any(|o| !g.tensors[*o].name.is_empty())
        {
            diags.push(Diagnostic::node(
                &node.name,
                &node.op_type,
                format!("has {} outputs; only {} are supported", node.outputs.len(), outs.len()),
            ));
            continue;
        }
        for (o, (elem, shape)) in node.outputs.clone().into_iter().zip(outs) {
            g.tensors[o].elem = elem;
            g.tensors[o].shape = Some(shape);
        }
        let node = &g.nodes[i];
        if let Some(values) = fold::eval(g, node) {
            for (o, v) in node.outputs.clone().into_iter().zip(values) {
                g.tensors[o].value = Some(v);
            }
            *done = true;
        }
    }
    let mut k = 0;
    g.nodes.retain(|_| {
        k += 1;
        !folded[k - 1]
    });
    diags.finish(())
}
