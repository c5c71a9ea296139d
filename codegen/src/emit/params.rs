//! Rust literals of the runtime's parameter structs, for generated code.

use cgi_stereo_runtime as rt;
use rt::conv::Activation;
use rt::elementwise::{BinaryOp, UnaryOp};
use rt::reduce::ReduceOp;

use crate::lower::Kernel;

/// An f32 literal (infinities and NaN by name).
pub fn f32_lit(v: f32) -> String {
    if v.is_nan() {
        "f32::NAN".into()
    } else if v == f32::INFINITY {
        "f32::INFINITY".into()
    } else if v == f32::NEG_INFINITY {
        "f32::NEG_INFINITY".into()
    } else {
        format!("{v:?}")
    }
}

fn arr<T: std::fmt::Display>(v: &[T]) -> String {
    let items: Vec<String> = v.iter().map(|x| x.to_string()).collect();
    format!("[{}]", items.join(", "))
}

fn act(a: Activation) -> String {
    match a {
        Activation::None => "rt::conv::Activation::None".into(),
        Activation::Relu => "rt::conv::Activation::Relu".into(),
        Activation::Sigmoid => "rt::conv::Activation::Sigmoid".into(),
        Activation::LeakyRelu(s) => format!("rt::conv::Activation::LeakyRelu({})", f32_lit(s)),
        Activation::Clip(lo, hi) => format!("rt::conv::Activation::Clip({}, {})", f32_lit(lo), f32_lit(hi)),
    }
}

fn unary(op: UnaryOp) -> String {
    let name = match op {
        UnaryOp::Act(a) => return format!("rt::elementwise::UnaryOp::Act({})", act(a)),
        UnaryOp::Cast => "Cast",
        UnaryOp::Neg => "Neg",
        UnaryOp::Abs => "Abs",
        UnaryOp::Exp => "Exp",
        UnaryOp::Log => "Log",
        UnaryOp::Sqrt => "Sqrt",
        UnaryOp::Reciprocal => "Reciprocal",
        UnaryOp::Tanh => "Tanh",
        UnaryOp::Floor => "Floor",
        UnaryOp::Ceil => "Ceil",
        UnaryOp::RoundF16 => "RoundF16",
        UnaryOp::Not => "Not",
    };
    format!("rt::elementwise::UnaryOp::{name}")
}

/// A convolution's parameter literal.
fn conv(p: &rt::conv::Conv) -> String {
    format!(
        "rt::conv::Conv {{ batch: {}, c_in: {}, c_out: {}, groups: {}, input: {}, output: {}, kernel: {}, stride: {}, dilation: {}, pad: {}, act: {}, layout: rt::conv::WeightLayout::{:?} }}",
        p.batch,
        p.c_in,
        p.c_out,
        p.groups,
        arr(&p.input),
        arr(&p.output),
        arr(&p.kernel),
        arr(&p.stride),
        arr(&p.dilation),
        arr(&p.pad),
        act(p.act),
        p.layout
    )
}

/// `(type path, struct literal)` of a kernel's parameters; `None` for the input step.
pub fn literal(k: &Kernel) -> Option<(&'static str, String)> {
    Some(match k {
        Kernel::Input { .. } | Kernel::Tensor { .. } => return None,
        Kernel::Conv(p) | Kernel::ConvTranspose(p) => ("rt::conv::Conv", conv(p)),
        Kernel::Winograd(p) => (
            "rt::conv::winograd::Winograd",
            format!("rt::conv::winograd::Winograd {{ conv: {}, bands: {}, tile: {} }}", conv(&p.conv), p.bands, p.tile),
        ),
        Kernel::ConvPair(p) => {
            let (a, b, t, n, r) = (conv(&p.a), conv(&p.b), p.transposed, p.bands, p.rows);
            ("rt::pair::ConvPair", format!("rt::pair::ConvPair {{ a: {a}, b: {b}, transposed: {t}, bands: {n}, rows: {r} }}"))
        }
        Kernel::Afv(p) => (
            "rt::afv::Afv",
            format!(
                "rt::afv::Afv {{ channels: {}, levels: {}, height: {}, width: {}, eps: {}, stem: {}, agg: {}, next: {} }}",
                p.channels,
                p.levels,
                p.height,
                p.width,
                f32_lit(p.eps),
                conv(&p.stem),
                conv(&p.agg),
                match &p.next {
                    Some(n) => format!(
                        "Some(rt::afv::Next {{ conv: {}, levels: {}, stride: {}, pad: {} }})",
                        conv(&n.conv),
                        n.levels,
                        n.stride,
                        n.pad
                    ),
                    None => "None".into(),
                }
            ),
        ),
        Kernel::Binary(p) => {
            let op = match p.op {
                BinaryOp::Add => "Add",
                BinaryOp::Sub => "Sub",
                BinaryOp::Mul => "Mul",
                BinaryOp::Div => "Div",
                BinaryOp::Max => "Max",
                BinaryOp::Min => "Min",
                BinaryOp::Pow => "Pow",
                BinaryOp::Equal => "Equal",
                BinaryOp::Less => "Less",
                BinaryOp::Greater => "Greater",
                BinaryOp::LessOrEqual => "LessOrEqual",
                BinaryOp::GreaterOrEqual => "GreaterOrEqual",
            };
            (
                "rt::elementwise::Binary",
                format!(
                    "rt::elementwise::Binary {{ op: rt::elementwise::BinaryOp::{op}, out: {}, a: {}, b: {} }}",
                    arr(&p.out),
                    arr(&p.a),
                    arr(&p.b)
                ),
            )
        }
        Kernel::Unary(p) => ("rt::elementwise::Unary", format!("rt::elementwise::Unary {{ op: {}, len: {} }}", unary(p.op), p.len)),
        Kernel::Reduce(p) => {
            let op = match p.op {
                ReduceOp::Sum => "Sum",
                ReduceOp::Mean => "Mean",
                ReduceOp::L2 => "L2",
                ReduceOp::SumSquare => "SumSquare",
                ReduceOp::Max => "Max",
                ReduceOp::Min => "Min",
            };
            (
                "rt::reduce::Reduce",
                format!("rt::reduce::Reduce {{ op: rt::reduce::ReduceOp::{op}, outer: {}, len: {}, inner: {} }}", p.outer, p.len, p.inner),
            )
        }
        Kernel::TopKRegression(p) => (
            "rt::topk::TopKRegression",
            format!(
                "rt::topk::TopKRegression {{ outer: {}, len: {}, inner: {}, k: {} }}",
                p.outer, p.len, p.inner, p.k
            ),
        ),
        Kernel::Cgf(p) => (
            "rt::cgf::Cgf",
            format!(
                "rt::cgf::Cgf {{ channels: {}, levels: {}, height: {}, width: {}, att: {}, gate: {}, agg: {}, bands: {}, winograd: {} }}",
                p.channels,
                p.levels,
                p.height,
                p.width,
                conv(&p.att),
                conv(&p.gate),
                conv(&p.agg),
                p.bands,
                p.winograd
            ),
        ),
        Kernel::ContextUpsample(p) => {
            let offsets: Vec<String> = p.offsets.iter().map(|[y, x]| format!("[{y}, {x}]")).collect();
            (
                "rt::context::ContextUpsample",
                format!(
                    "rt::context::ContextUpsample {{ taps: {}, offsets: [{}], fill: {:?}, height: {}, width: {}, src_height: {}, src_width: {}, factor: [{}, {}] }}",
                    p.taps,
                    offsets.join(", "),
                    p.fill,
                    p.height,
                    p.width,
                    p.src_height,
                    p.src_width,
                    p.factor[0],
                    p.factor[1]
                ),
            )
        }
        Kernel::Softmax(p) => (
            "rt::softmax::Softmax",
            format!("rt::softmax::Softmax {{ outer: {}, len: {}, inner: {}, log: {} }}", p.outer, p.len, p.inner, p.log),
        ),
        Kernel::TopK(p) => (
            "rt::topk::TopK",
            format!("rt::topk::TopK {{ outer: {}, len: {}, inner: {}, k: {}, largest: {} }}", p.outer, p.len, p.inner, p.k, p.largest),
        ),
        Kernel::Resize(p) => ("rt::resize::Resize", format!("rt::resize::Resize {{ inp: {}, out: {} }}", arr(&p.inp), arr(&p.out))),
        Kernel::Place(p) => (
            "rt::layout::Place",
            format!("rt::layout::Place {{ outer: {}, chunk: {}, out_chunk: {}, offset: {} }}", p.outer, p.chunk, p.out_chunk, p.offset),
        ),
        Kernel::Strided(p) => (
            "rt::layout::Strided",
            format!("rt::layout::Strided {{ out: {}, x_len: {}, start: {}, strides: {} }}", arr(&p.out), p.x_len, p.start, arr(&p.strides)),
        ),
        Kernel::Select(p) => (
            "rt::elementwise::Select",
            format!("rt::elementwise::Select {{ out: {}, cond: {}, a: {}, b: {} }}", arr(&p.out), arr(&p.cond), arr(&p.a), arr(&p.b)),
        ),
        Kernel::Gather(p) => (
            "rt::layout::Gather",
            format!("rt::layout::Gather {{ outer: {}, axis: {}, inner: {}, count: {} }}", p.outer, p.axis, p.inner, p.count),
        ),
        Kernel::Pad(p) => (
            "rt::layout::Pad",
            format!("rt::layout::Pad {{ inp: {}, out: {}, begin: {}, value: {} }}", arr(&p.inp), arr(&p.out), arr(&p.begin), f32_lit(p.value)),
        ),
    })
}

/// The kernel function a step calls.
pub fn function(k: &Kernel) -> &'static str {
    match k {
        Kernel::Input { .. } => "rt::image::convert_par",
        Kernel::Tensor { .. } => "rt::elementwise::unary",
        Kernel::Conv(_) => "rt::conv::conv_par",
        Kernel::ConvTranspose(_) => "rt::conv::conv_transpose_par",
        Kernel::Binary(_) => "rt::elementwise::binary_par",
        Kernel::ContextUpsample(_) => "rt::context::context_upsample_par",
        Kernel::Cgf(_) => "rt::cgf::cgf_par",
        Kernel::TopKRegression(_) => "rt::topk::regression_par",
        Kernel::Unary(_) => "rt::elementwise::unary",
        Kernel::Reduce(_) => "rt::reduce::reduce",
        Kernel::Softmax(_) => "rt::softmax::softmax_par",
        Kernel::TopK(_) => "rt::topk::topk",
        Kernel::Resize(_) => "rt::resize::resize_nearest",
        Kernel::Place(_) => "rt::layout::place_par",
        Kernel::Strided(_) => "rt::layout::strided_par",
        Kernel::Pad(_) => "rt::layout::pad",
        Kernel::Gather(_) => "rt::layout::gather",
        Kernel::Select(_) => "rt::elementwise::select",
        Kernel::Afv(_) => "rt::afv::afv_par",
        Kernel::ConvPair(_) => "rt::pair::conv_pair_par",
        Kernel::Winograd(_) => "rt::conv::winograd::winograd_par",
    }
}
