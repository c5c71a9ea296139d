//! Operators with decoded, validated attributes.
//!
//! Attributes that ONNX allows as inputs (Clip bounds, Slice starts, Pad pads,
//! Reduce axes, TopK k, Resize scales, Reshape shape, ...) stay inputs here and
//! are read as constants during specialisation.

pub use cgi_stereo_runtime::conv::Activation;
pub use cgi_stereo_runtime::elementwise::{BinaryOp, UnaryOp};
pub use cgi_stereo_runtime::reduce::ReduceOp;

use super::{ElemType, Value};

/// `auto_pad` of Conv / ConvTranspose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoPad {
    /// Explicit `pads`.
    NotSet,
    /// Output = ceil(input / stride); extra padding at the end.
    SameUpper,
    /// Output = ceil(input / stride); extra padding at the beginning.
    SameLower,
    /// No padding.
    Valid,
}

/// Attributes of Conv and ConvTranspose. Spatial vectors have one entry per
/// spatial axis once specialised; `pads` is `[begin..., end...]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvAttrs {
    /// Kernel shape (from the weight when absent).
    pub kernel_shape: Option<Vec<usize>>,
    /// Strides (default 1).
    pub strides: Option<Vec<usize>>,
    /// Dilations (default 1).
    pub dilations: Option<Vec<usize>>,
    /// Explicit pads (default 0).
    pub pads: Option<Vec<usize>>,
    /// Automatic padding.
    pub auto_pad: AutoPad,
    /// Channel groups.
    pub group: usize,
    /// ConvTranspose: extra output size at the end.
    pub output_padding: Option<Vec<usize>>,
    /// ConvTranspose: requested output spatial shape.
    pub output_shape: Option<Vec<usize>>,
    /// Activation fused into the epilogue (by `passes::fuse_activation`).
    pub act: Activation,
}

/// Coordinate transformation of Resize.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordMode {
    /// `(x + 0.5) / scale - 0.5`
    HalfPixel,
    /// Like half_pixel, but 0 when the output length is 1.
    PytorchHalfPixel,
    /// `x * (in - 1) / (out - 1)`
    AlignCorners,
    /// `x / scale`
    Asymmetric,
    /// `(x + 0.5) / scale` (nearest only)
    TfHalfPixelForNearest,
}

/// Rounding of the source coordinate in nearest mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NearestMode {
    /// Round half down.
    RoundPreferFloor,
    /// Round half up.
    RoundPreferCeil,
    /// Floor.
    Floor,
    /// Ceil.
    Ceil,
}

/// Comparison operators (constant folding only).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompareOp {
    /// `==`
    Equal,
    /// `<`
    Less,
    /// `>`
    Greater,
    /// `<=`
    LessOrEqual,
    /// `>=`
    GreaterOrEqual,
}

/// Slice attributes of opset < 10 (later opsets take them as inputs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SliceAttrs {
    /// Start per axis.
    pub starts: Vec<i64>,
    /// End per axis.
    pub ends: Vec<i64>,
    /// Axes (default: the first `starts.len()`).
    pub axes: Option<Vec<i64>>,
}

/// Attributes of the fused Attention Feature Volume (see `passes::fuse_afv`).
#[derive(Debug, Clone, PartialEq)]
pub struct AfvAttrs {
    /// Disparity levels of the correlation.
    pub levels: usize,
    /// Added to each L2 norm before the division.
    pub eps: f32,
    /// The corr stem (a 3D convolution from 1 channel), activation fused.
    pub stem: ConvAttrs,
    /// The per-level aggregation (a 3D convolution with kernel depth 1), activation fused.
    pub agg: ConvAttrs,
    /// The aggregated volume's only consumer, a 3D convolution, when it is
    /// streamed with the block (inputs 7 and 8: its weight and bias).
    pub next: Option<ConvAttrs>,
}

/// Attributes of the fused Context-Geometry Fusion (see `passes::fuse_cgf`):
/// its three convolutions, activations fused.
#[derive(Debug, Clone, PartialEq)]
pub struct CgfAttrs {
    /// The attention convolution (kernel depth 1).
    pub att: ConvAttrs,
    /// The 1x1x1 gate (sigmoid).
    pub gate: ConvAttrs,
    /// The aggregation (kernel depth 1).
    pub agg: ConvAttrs,
}

/// Attributes of the fused context upsampling (see `passes::fuse_context_upsample`).
#[derive(Debug, Clone, PartialEq)]
pub struct ContextAttrs {
    /// Source offset `[dy, dx]` of each weight channel.
    pub offsets: Vec<[i64; 2]>,
    /// Value outside the source (the padding value).
    pub fill: f32,
    /// Integer upsampling factor `[rows, columns]`.
    pub factor: [usize; 2],
    /// The replaced reduction kept its reduced axis (`[1, 1, H, W]`, else `[1, H, W]`).
    pub keepdims: bool,
}

/// A decoded operator.
#[derive(Debug, Clone, PartialEq)]
pub enum Op {
    /// Convolution (1-3 spatial dims).
    Conv(ConvAttrs),
    /// Transposed convolution (1-3 spatial dims).
    ConvTranspose(ConvAttrs),
    /// Inference BatchNormalization (folded away or lowered to Mul + Add).
    BatchNorm {
        /// Variance epsilon.
        epsilon: f32,
    },
    /// Element-wise unary op (activations included).
    Unary(UnaryOp),
    /// Clip whose bounds are given as inputs 1 and 2 (opset >= 11) or, for
    /// old opsets, as these attributes.
    Clip {
        /// Attribute `min` (opset < 11).
        min: Option<f32>,
        /// Attribute `max` (opset < 11).
        max: Option<f32>,
    },
    /// Broadcasting binary op.
    Binary(BinaryOp),
    /// Broadcasting comparison (constant folding only).
    Compare(CompareOp),
    /// Logical not (constant folding only).
    Not,
    /// Select (constant folding only).
    Where,
    /// Softmax / LogSoftmax.
    Softmax {
        /// Axis (may be negative).
        axis: i64,
        /// LogSoftmax.
        log: bool,
        /// Opset < 13: the input is coerced to 2D at `axis`.
        coerce_2d: bool,
    },
    /// Reductions. Axes come from this attribute (opset < 18 / < 13 for
    /// ReduceSum) or from input 1.
    Reduce {
        /// The reduction.
        op: ReduceOp,
        /// Attribute axes.
        axes: Option<Vec<i64>>,
        /// Keep reduced axes as 1.
        keepdims: bool,
        /// Empty axes mean identity instead of "all axes".
        noop_with_empty_axes: bool,
    },
    /// Concatenation.
    Concat {
        /// Axis (may be negative).
        axis: i64,
    },
    /// Slice; opset 1 attribute form or inputs 1-4.
    Slice {
        /// Attribute form (opset < 10).
        attrs: Option<SliceAttrs>,
    },
    /// Constant-mode pad; pads from this attribute (opset < 11) or input 1.
    Pad {
        /// Attribute pads.
        pads: Option<Vec<i64>>,
        /// Attribute fill value (opset < 11).
        value: f32,
    },
    /// Reshape (shape from input 1).
    Reshape {
        /// A 0 in the shape is a literal 0 instead of "copy".
        allowzero: bool,
    },
    /// Flatten to 2D at `axis`.
    Flatten {
        /// Axis.
        axis: i64,
    },
    /// Remove size-1 axes (attribute axes for opset < 13, else input 1).
    Squeeze {
        /// Attribute axes.
        axes: Option<Vec<i64>>,
    },
    /// Insert size-1 axes (attribute axes for opset < 13, else input 1).
    Unsqueeze {
        /// Attribute axes.
        axes: Option<Vec<i64>>,
    },
    /// Axis permutation.
    Transpose {
        /// Permutation (default: reverse).
        perm: Option<Vec<i64>>,
    },
    /// Identity.
    Identity,
    /// Inference Dropout: an identity, provided `training_mode` (input 2) is
    /// absent or a constant false.
    Dropout,
    /// Broadcast to a shape (input 1).
    Expand,
    /// Top-k along an axis; `k` from input 1 (opset >= 10) or this attribute.
    TopK {
        /// Axis.
        axis: i64,
        /// Largest (else smallest).
        largest: bool,
        /// Attribute k (opset 1).
        k: Option<i64>,
    },
    /// Nearest-neighbour Resize / Upsample.
    Resize {
        /// Coordinate transformation.
        coord: CoordMode,
        /// Rounding.
        nearest: NearestMode,
        /// Axes the scales/sizes refer to (opset 18).
        axes: Option<Vec<i64>>,
        /// Upsample (opset < 10) attribute scales.
        scales: Option<Vec<f32>>,
    },
    /// Element type conversion.
    Cast {
        /// Target type.
        to: ElemType,
        /// The target is FLOAT16: values round to fp16 precision.
        to_f16: bool,
    },
    /// Shape of the input (folded to a constant).
    Shape {
        /// First axis.
        start: i64,
        /// One past the last axis.
        end: Option<i64>,
    },
    /// Gather along an axis (constant folding only).
    Gather {
        /// Axis.
        axis: i64,
    },
    /// A constant.
    Constant(Value),
    /// A tensor of the shape given by input 0, filled with this value.
    ConstantOfShape(Value),
    /// `start, start + delta, ...` below `limit` (constant folding only).
    Range,
    /// The Attention Feature Volume as one kernel (made by `passes::fuse_afv`,
    /// never imported): inputs left and right matching features `[1, C, H, W]`,
    /// the semantic attention `[1, cs, 1, H, W]`, the stem's weight and bias,
    /// the aggregation's weight and bias (and the consumer's); output the
    /// aggregated volume (or the consumer's output).
    Afv(Box<AfvAttrs>),
    /// Two 2D convolutions streamed over output rows (made by
    /// `passes::fuse_expand_depthwise` and `passes::stream_conv_pairs`, never imported): inputs x, the first's
    /// weight and bias, the second's weight and bias; output the second's.
    /// The flag: the second is a transposed convolution.
    ConvPair(Box<[ConvAttrs; 2]>, bool),
    /// Context upsampling as one kernel (made by `passes::fuse_context_upsample`,
    /// never imported): inputs the weights `[1, K, H, W]` and the source
    /// `[1, 1, h, w]`; output the weighted sum `[1, H, W]` (or `[1, 1, H, W]`).
    ContextUpsample(Box<ContextAttrs>),
    /// Context-Geometry Fusion as one kernel (made by `passes::fuse_cgf`, never
    /// imported): inputs the volume `[1, C, D, H, W]`, the context `[1, C, 1, H,
    /// W]`, then weight and bias of the attention, gate and aggregation; output
    /// the aggregated volume.
    Cgf(Box<CgfAttrs>),
    /// The top-k disparity regression as one kernel (made by
    /// `passes::fuse_topk_regression`, never imported): input the ranked
    /// tensor; output, along `axis`, the sum of the `k` best indices weighted
    /// by the softmax of their values (`axis` kept as 1 when `keepdims`).
    TopKRegression {
        /// The ranked axis (non-negative).
        axis: usize,
        /// How many best values.
        k: usize,
        /// Keep the axis as 1.
        keepdims: bool,
    },
}

impl Op {
    /// True for ops that only relabel their input's buffer (no data movement).
    pub fn is_view(&self) -> bool {
        matches!(
            self,
            Op::Reshape { .. }
                | Op::Flatten { .. }
                | Op::Squeeze { .. }
                | Op::Unsqueeze { .. }
                | Op::Identity
                | Op::Dropout
        )
    }
}
