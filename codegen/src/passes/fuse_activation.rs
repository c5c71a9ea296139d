//! Fuse an activation that alone consumes a convolution's output into that
//! convolution's epilogue (ReLU, LeakyReLU, Sigmoid, Clip / ReLU6).

use crate::error::{Diagnostics, Result};
use crate::ir::{Activation, Graph, Op, UnaryOp};
use crate::resolve;

/// Run the pass.
pub fn run(g: &mut Graph) -> Result<()> {
    let mut diags = Diagnostics::default();
    let mut i = 0;
    while i < g.nodes.len() {
        let act = match &g.nodes[i].op {
            Op::Unary(UnaryOp::Act(a)) => Some(*a),
            Op::Clip { .. } => {
                diags.take(resolve::clip_bounds(g, &g.nodes[i])).map(|(lo, hi)| Activation::Clip(lo, hi))
            }
            _ => None,
        };
        let (Some(act), Some(x)) = (act, g.nodes[i].input(0)) else {
            i += 1;
            continue;
        };
        let producer = g.producers()[x];
        let single_use = g.consumers()[x].len() == 1 && !g.is_output(x);
        let fusable = producer
            .filter(|_| single_use)
            .filter(|p| matches!(&g.nodes[*p].op, Op::Conv(a) | Op::ConvTranspose(a) if a.act == Activation::None));
        match fusable {
            Some(p) => {
                let y = g.nodes[i].outputs[0];
                if let Op::Conv(a) | Op::ConvTranspose(a) = &mut g.nodes[p].op {
                    a.act = act;
                }
                g.nodes[p].outputs[0] = y;
                g.nodes.remove(i);
            }
            None => i += 1,
        }
    }
    diags.finish(())
}
