//! Rounding depth of every tensor of an ONNX graph: the number of rounding
//! layers (see [`crate::tolerance`]) on the longest path from the inputs.

use std::collections::HashMap;
use std::path::Path;

use cgi_stereo_codegen::ir::{Graph, Op};
use cgi_stereo_codegen::{import, parse};

/// Depth per ONNX tensor name. With `fused`, BatchNorm and activations that
/// directly follow a convolution are folded into it and add no rounding.
pub fn depths(onnx: &Path, fused: bool) -> HashMap<String, usize> {
    let src = parse::read(onnx).expect("read ONNX");
    let g: Graph = import::import(&src).expect("import ONNX");
    let mut depth = vec![0usize; g.tensors.len()];
    let mut after_conv = vec![false; g.tensors.len()];
    for n in &g.nodes {
        let inputs: Vec<usize> = n.inputs.iter().flatten().copied().collect();
        let d_in = inputs.iter().map(|t| depth[*t]).max().unwrap_or(0);
        let from_conv = inputs.first().is_some_and(|t| after_conv[*t]);
        let (adds, conv_chain) = match &n.op {
            Op::Conv(_) | Op::ConvTranspose(_) => (1, true),
            Op::BatchNorm { .. } | Op::Unary(cgi_stereo_codegen::ir::UnaryOp::Act(_)) | Op::Clip { .. }
                if fused && from_conv =>
            {
                (0, true)
            }
            Op::BatchNorm { .. } => (2, false),
            op if op.is_view() => (0, from_conv),
            Op::Pad { .. }
            | Op::Slice { .. }
            | Op::Concat { .. }
            | Op::Transpose { .. }
            | Op::Expand
            | Op::Cast { .. } => (0, false),
            Op::Shape { .. } | Op::Constant(_) | Op::ConstantOfShape(_) | Op::Gather { .. } | Op::Range => (0, false),
            _ => (1, false),
        };
        for o in &n.outputs {
            depth[*o] = d_in + adds;
            after_conv[*o] = conv_chain;
        }
    }
    g.tensors.iter().enumerate().map(|(i, t)| (t.name.clone(), depth[i])).collect()
}
