//! Graph passes, each in its own file, run in this order by [`run_all`]:
//! specialise (bind the resolution, infer shapes, fold constants), prune,
//! fold_batchnorm, fuse_activation, fuse_afv, fuse_cgf, fuse_expand_depthwise, stream_conv_pairs,
//! fuse_context_upsample, fuse_topk_regression, prune again. Precision assignment runs
//! after them, on the final graph.

pub mod fold_batchnorm;
pub mod fuse_activation;
pub mod fuse_afv;
pub mod fuse_cgf;
pub mod fuse_context_upsample;
pub mod fuse_expand_depthwise;
pub mod fuse_topk_regression;
pub mod precision;
pub mod prune;
pub mod specialise;
pub mod stream_conv_pairs;

use crate::compile::GraphIo;
use crate::error::Result;
use crate::ir::{Graph, TensorId, Value};

/// Suffix of the name of a zero bias [`conv_bias`] adds: not a parameter of
/// the model (`totals:` does not count it).
pub(crate) const ZERO_BIAS: &str = ".zero_bias";

/// Node `conv`'s bias (input 2), or a new constant of zeros (one per output
/// channel) when it has none: fused kernels always take a bias.
pub(crate) fn conv_bias(g: &mut Graph, conv: usize) -> Option<TensorId> {
    let node = &g.nodes[conv];
    if let Some(b) = node.input(2) {
        return Some(b);
    }
    let w = g.shape(node.input(1)?);
    let c_out = match &node.op {
        // A transposed convolution's weight is [c_in, c_out / groups, ...].
        crate::ir::Op::ConvTranspose(a) => *w.get(1)? * a.group.max(1),
        _ => *w.first()?,
    };
    let name = format!("{}{ZERO_BIAS}", node.name);
    Some(g.add_const(name, Value::f32(vec![c_out], vec![0.0; c_out])))
}

/// The node writing `t` (its index) when node `reader` is the only one
/// reading it and it is not a graph output: the test each fusion makes
/// before it removes an intermediate.
pub(crate) fn sole_producer(g: &Graph, t: TensorId, reader: usize) -> Option<usize> {
    let consumers = g.consumers();
    if consumers[t][..] != [reader] || g.is_output(t) {
        return None;
    }
    g.nodes.iter().position(|n| n.outputs.contains(&t))
}

/// Which optional passes run.
#[derive(Debug, Clone, Copy)]
pub struct PassOptions {
    /// Fold BatchNorm into convolutions (else it runs as Mul + Add).
    pub fold_batchnorm: bool,
    /// Fuse activations into convolution epilogues.
    pub fuse_activations: bool,
    /// Fuse the Attention Feature Volume into one streamed kernel (else its
    /// correlation, stem, attention and aggregation run as separate steps).
    pub fuse_afv: bool,
    /// Fuse each Context-Geometry Fusion block into one kernel that works a
    /// disparity level at a time.
    pub fuse_cgf: bool,
    /// Stream each inverted-residual expansion with its depthwise reader, row
    /// by row, so the expanded tensor never exists whole.
    pub fuse_expand_depthwise: bool,
    /// Stream other pairs of 2D convolutions whose intermediate outweighs the
    /// smaller of their input and output (see [`stream_conv_pairs`]).
    pub stream_conv_pairs: bool,
    /// Compute the context upsampling (shifted copies of the 1/4-scale
    /// disparity, upsampled, weighted, summed) as one kernel.
    pub fuse_context_upsample: bool,
    /// Compute the top-k disparity regression (TopK, Softmax, Cast, Mul,
    /// ReduceSum) as one kernel.
    pub fuse_topk_regression: bool,
}

impl Default for PassOptions {
    fn default() -> Self {
        PassOptions {
            fold_batchnorm: true,
            fuse_activations: true,
            fuse_afv: true,
            fuse_cgf: true,
            fuse_expand_depthwise: true,
            stream_conv_pairs: true,
            fuse_context_upsample: true,
            fuse_topk_regression: true,
        }
    }
}

/// Run the graph passes (for the stereo contract at `height x width`).
pub fn run_all(
    g: &mut Graph,
    io: &GraphIo,
    (height, width): (usize, usize),
    opts: PassOptions,
    winograd: bool,
) -> Result<()> {
    match io {
        GraphIo::Stereo => specialise::run(g, height, width)?,
        GraphIo::Generic(shapes) => specialise::run_generic(g, shapes)?,
    }
    prune::run(g);
    fold_batchnorm::run(g, opts.fold_batchnorm)?;
    if opts.fuse_activations {
        fuse_activation::run(g)?;
    }
    if opts.fuse_afv {
        fuse_afv::run(g)?;
    }
    if opts.fuse_cgf {
        fuse_cgf::run(g)?;
    }
    if opts.fuse_expand_depthwise {
        fuse_expand_depthwise::run(g)?;
    }
    if opts.stream_conv_pairs {
        stream_conv_pairs::run(g, winograd)?;
    }
    if opts.fuse_context_upsample {
        fuse_context_upsample::run(g)?;
    }
    if opts.fuse_topk_regression {
        fuse_topk_regression::run(g)?;
    }
    prune::run(g);
    Ok(())
}
