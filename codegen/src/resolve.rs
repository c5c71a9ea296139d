//! Attribute resolution against concrete shapes and constant inputs.
//!
//! Shape inference and lowering both need, for example, a convolution's
//! explicit paddings or a slice's start and step per axis. They are computed
//! here, once, as small geometry structs; shape inference uses their output
//! shapes and lowering their parameters.

use crate::error::Diagnostic;
use crate::ir::{AutoPad, ConvAttrs, CoordMode, Graph, NearestMode, Node, Op, Value};

type R<T> = std::result::Result<T, Diagnostic>;

fn err(node: &Node, m: impl Into<String>) -> Diagnostic {
    Diagnostic::node(&node.name, &node.op_type, m)
}

/// Largest tensor the generator accepts (elements).
pub const MAX_ELEMENTS: usize = 1 << 31;

/// Error unless `shape` has at most [`MAX_ELEMENTS`] elements.
pub fn check_size(node: &Node, shape: &[usize]) -> R<()> {
    match shape.iter().try_fold(1usize, |a, d| a.checked_mul(*d)) {
        Some(n) if n <= MAX_ELEMENTS => Ok(()),
        _ => Err(err(node, format!("output shape {shape:?} is too large (more than {MAX_ELEMENTS} elements)"))),
    }
}

/// Normalise a possibly negative axis for a tensor of rank `rank`
/// (`rank + 1` positions for Unsqueeze-like ops is the caller's business).
pub fn axis(node: &Node, a: i64, rank: usize) -> R<usize> {
    let r = rank as i64;
    let v = if a < 0 { a + r } else { a };
    if v < 0 || v >= r.max(1) {
        return Err(err(node, format!("axis {a} is out of range for rank {rank}")));
    }
    Ok(v as usize)
}

/// The constant value of input `i`, or an error saying it must be constant.
pub fn const_input<'g>(g: &'g Graph, node: &Node, i: usize, what: &str) -> R<&'g Value> {
    let id = node.input(i).ok_or_else(|| err(node, format!("{what} (input {i}) is missing")))?;
    g.value(id).ok_or_else(|| err(node, format!("{what} (input {i}, '{}') must be a constant", g.tensor(id).name)))
}

/// Optional constant input `i`: `None` when omitted.
pub fn opt_const_input<'g>(g: &'g Graph, node: &Node, i: usize, what: &str) -> R<Option<&'g Value>> {
    match node.input(i) {
        None => Ok(None),
        Some(_) => const_input(g, node, i, what).map(Some),
    }
}

/// Numpy broadcast of two shapes.
pub fn broadcast(node: &Node, a: &[usize], b: &[usize]) -> R<Vec<usize>> {
    let rank = a.len().max(b.len());
    let mut out = vec![0; rank];
    for i in 0..rank {
        let da = if i + a.len() >= rank { a[i + a.len() - rank] } else { 1 };
        let db = if i + b.len() >= rank { b[i + b.len() - rank] } else { 1 };
        out[i] = match (da, db) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => return Err(err(node, format!("shapes {a:?} and {b:?} do not broadcast"))),
        };
    }
    Ok(out)
}

/// Geometry of a (transposed) convolution.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvGeom {
    /// Images in the batch.
    pub batch: usize,
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Groups.
    pub groups: usize,
    /// Input spatial shape.
    pub input: Vec<usize>,
    /// Kernel spatial shape.
    pub kernel: Vec<usize>,
    /// Strides.
    pub strides: Vec<usize>,
    /// Dilations.
    pub dilations: Vec<usize>,
    /// Begin paddings.
    pub pad_begin: Vec<usize>,
    /// End paddings.
    pub pad_end: Vec<usize>,
    /// Output shape `[N, C_out, spatial...]`.
    pub out_shape: Vec<usize>,
}

/// Resolve a Conv / ConvTranspose against its input and weight shapes.
pub fn conv(node: &Node, a: &ConvAttrs, x: &[usize], w: &[usize], transposed: bool) -> R<ConvGeom> {
    if x.len() < 3 || x.len() > 5 || w.len() != x.len() {
        return Err(err(node, format!("input {x:?} and weight {w:?} must both be rank 3-5 (1-3 spatial axes)")));
    }
    let n = x.len() - 2;
    let spatial = |v: &Option<Vec<usize>>, what: &str, default: usize| -> R<Vec<usize>> {
        match v {
            None => Ok(vec![default; n]),
            Some(v) if v.len() == n => Ok(v.clone()),
            Some(v) => Err(err(node, format!("{what} {v:?} does not have {n} entries"))),
        }
    };
    let kernel = match &a.kernel_shape {
        Some(k) if k.len() == n => k.clone(),
        Some(k) => return Err(err(node, format!("kernel_shape {k:?} does not have {n} entries"))),
        None => w[2..].to_vec(),
    };
    if kernel != w[2..] {
        return Err(err(node, format!("kernel_shape {kernel:?} disagrees with the weight shape {w:?}")));
    }
    let strides = spatial(&a.strides, "strides", 1)?;
    let dilations = spatial(&a.dilations, "dilations", 1)?;
    if strides.iter().chain(&dilations).chain(&kernel).any(|v| *v == 0) {
        return Err(err(node, "strides, dilations and kernel sizes must be positive"));
    }
    let groups = a.group;
    let c_in = x[1];
    let (c_out, w_cin) = if transposed { (w[1] * groups, w[0]) } else { (w[0], w[1] * groups) };
    if w_cin != c_in || !c_in.is_multiple_of(groups) || !c_out.is_multiple_of(groups) {
        return Err(err(node, format!("{c_in} input channels, weight {w:?} and group {groups} do not fit together")));
    }
    let explicit = match &a.pads {
        Some(p) if p.len() == 2 * n => p.clone(),
        Some(p) => return Err(err(node, format!("pads {p:?} does not have {} entries", 2 * n))),
        None => vec![0; 2 * n],
    };
    let input = x[2..].to_vec();
    let (mut pad_begin, mut pad_end) = (explicit[..n].to_vec(), explicit[n..].to_vec());
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let ext = (kernel[i] - 1) * dilations[i] + 1;
        let o = if transposed {
            let opad = a.output_padding.as_ref().map_or(Ok(0), |p| {
                p.get(i).copied().ok_or_else(|| err(node, format!("output_padding {p:?} does not have {n} entries")))
            })?;
            let full = strides[i] * (input[i] - 1) + opad + ext;
            if let Some(shape) = &a.output_shape {
                let want =
                    *shape.get(i).ok_or_else(|| err(node, format!("output_shape {shape:?} has too few entries")))?;
                // A larger output than the full transposed convolution only
                // appends rows that receive no input (as output_padding does).
                let total = full.saturating_sub(want);
                // ONNX: SAME_UPPER puts the smaller half first.
                let (b, e) = if a.auto_pad == AutoPad::SameUpper {
                    (total / 2, total - total / 2)
                } else {
                    (total - total / 2, total / 2)
                };
                pad_begin[i] = b;
                pad_end[i] = e;
                want
            } else {
                if matches!(a.auto_pad, AutoPad::SameUpper | AutoPad::SameLower) {
                    let want = input[i] * strides[i];
                    let total = full.saturating_sub(want);
                    let (b, e) = if a.auto_pad == AutoPad::SameUpper {
                        (total / 2, total - total / 2)
                    } else {
                        (total - total / 2, total / 2)
                    };
                    pad_begin[i] = b;
                    pad_end[i] = e;
                } else if a.auto_pad == AutoPad::Valid {
                    pad_begin[i] = 0;
                    pad_end[i] = 0;
                }
                full.checked_sub(pad_begin[i] + pad_end[i])
                    .filter(|v| *v > 0)
                    .ok_or_else(|| err(node, format!("paddings {explicit:?} leave no output")))?
            }
        } else {
            match a.auto_pad {
                AutoPad::SameUpper | AutoPad::SameLower => {
                    let o = input[i].div_ceil(strides[i]);
                    let total = ((o - 1) * strides[i] + ext).saturating_sub(input[i]);
                    let (b, e) = if a.auto_pad == AutoPad::SameUpper {
                        (total / 2, total - total / 2)
                    } else {
                        (total - total / 2, total / 2)
                    };
                    pad_begin[i] = b;
                    pad_end[i] = e;
                    o
                }
                AutoPad::Valid | AutoPad::NotSet => {
                    if a.auto_pad == AutoPad::Valid {
                        pad_begin[i] = 0;
                        pad_end[i] = 0;
                    }
                    let padded = input[i] + pad_begin[i] + pad_end[i];
                    if padded < ext {
                        return Err(err(
                            node,
                            format!("kernel extent {ext} exceeds padded input {padded} on spatial axis {i}"),
                        ));
                    }
                    (padded - ext) / strides[i] + 1
                }
            }
        };
        out.push(o);
    }
    let mut out_shape = vec![x[0], c_out];
    out_shape.extend(&out);
    Ok(ConvGeom { batch: x[0], c_in, c_out, groups, input, kernel, strides, dilations, pad_begin, pad_end, out_shape })
}

/// A slice per axis of the input: element `i` of the output axis reads input
/// index `start + i * step`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SliceGeom {
    /// Start per axis.
    pub starts: Vec<i64>,
    /// Step per axis.
    pub steps: Vec<i64>,
    /// Output shape.
    pub out_shape: Vec<usize>,
}

/// Resolve Slice (attribute or input form) with ONNX clamping rules.
pub fn slice(g: &Graph, node: &Node, x: &[usize]) -> R<SliceGeom> {
    let (starts, ends, axes, steps) = match &node.op {
        Op::Slice { attrs: Some(a) } => (a.starts.clone(), a.ends.clone(), a.axes.clone(), None),
        _ => (
            const_input(g, node, 1, "starts")?.as_i64(),
            const_input(g, node, 2, "ends")?.as_i64(),
            opt_const_input(g, node, 3, "axes")?.map(Value::as_i64),
            opt_const_input(g, node, 4, "steps")?.map(Value::as_i64),
        ),
    };
    let rank = x.len();
    let axes = axes.unwrap_or_else(|| (0..starts.len() as i64).collect());
    let steps = steps.unwrap_or_else(|| vec![1; starts.len()]);
    if ends.len() != starts.len() || axes.len() != starts.len() || steps.len() != starts.len() {
        return Err(err(node, "starts, ends, axes and steps have different lengths"));
    }
    let mut geom = SliceGeom { starts: vec![0; rank], steps: vec![1; rank], out_shape: x.to_vec() };
    for i in 0..starts.len() {
        let ax = axis(node, axes[i], rank)?;
        let dim = x[ax] as i64;
        let step = steps[i];
        if step == 0 {
            return Err(err(node, "a slice step of 0 is invalid"));
        }
        let clampv = |v: i64, lo: i64, hi: i64| v.clamp(lo, hi);
        let norm = |v: i64| if v < 0 { v.saturating_add(dim) } else { v };
        let (start, end) = if step > 0 {
            (clampv(norm(starts[i]), 0, dim), clampv(norm(ends[i]), 0, dim))
        } else {
            (clampv(norm(starts[i]), 0, dim - 1), clampv(norm(ends[i]), -1, dim - 1))
        };
        let span = if step > 0 { (end - start).max(0) } else { (start - end).max(0) };
        let len = (span + step.abs() - 1) / step.abs();
        geom.starts[ax] = start;
        geom.steps[ax] = step;
        geom.out_shape[ax] = len as usize;
    }
    Ok(geom)
}

/// Constant padding per axis (negative values crop).
#[derive(Debug, Clone, PartialEq)]
pub struct PadGeom {
    /// Before each axis.
    pub begin: Vec<i64>,
    /// Output shape.
    pub out_shape: Vec<usize>,
    /// Fill value.
    pub value: f32,
}

/// Resolve Pad (attribute or input form, optional axes).
pub fn pad(g: &Graph, node: &Node, x: &[usize]) -> R<PadGeom> {
    let rank = x.len();
    let (pads, value, axes) = match &node.op {
        Op::Pad { pads: Some(p), value } => (p.clone(), *value, None),
        _ => {
            let pads = const_input(g, node, 1, "pads")?.as_i64();
            let value = match opt_const_input(g, node, 2, "constant_value")? {
                Some(v) => v.scalar_f64().ok_or_else(|| err(node, "constant_value must be a scalar"))? as f32,
                None => 0.0,
            };
            (pads, value, opt_const_input(g, node, 3, "axes")?.map(Value::as_i64))
        }
    };
    let axes: Vec<usize> = match axes {
        Some(a) => a.iter().map(|v| axis(node, *v, rank)).collect::<R<_>>()?,
        None => (0..rank).collect(),
    };
    if pads.len() != 2 * axes.len() {
        return Err(err(node, format!("pads {pads:?} does not have {} entries", 2 * axes.len())));
    }
    let mut begin = vec![0i64; rank];
    let mut end = vec![0i64; rank];
    for (i, ax) in axes.iter().enumerate() {
        begin[*ax] = pads[i];
        end[*ax] = pads[i + axes.len()];
    }
    let mut out_shape = Vec::with_capacity(rank);
    for i in 0..rank {
        let o = x[i] as i64 + begin[i] + end[i];
        if o < 0 {
            return Err(err(node, format!("pads {pads:?} crop axis {i} below zero")));
        }
        out_shape.push(o as usize);
    }
    Ok(PadGeom { begin, out_shape, value })
}

/// Sorted, unique reduced axes of a Reduce node (empty = identity).
pub fn reduce_axes(g: &Graph, node: &Node, rank: usize) -> R<Vec<usize>> {
    let Op::Reduce { axes, noop_with_empty_axes, .. } = &node.op else {
        return Err(err(node, "not a reduction"));
    };
    let given = match axes {
        Some(a) => Some(a.clone()),
        None => opt_const_input(g, node, 1, "axes")?.map(Value::as_i64),
    };
    let mut v: Vec<usize> = match given {
        Some(a) if !a.is_empty() => a.iter().map(|x| axis(node, *x, rank)).collect::<R<_>>()?,
        _ if *noop_with_empty_axes => Vec::new(),
        _ => (0..rank).collect(),
    };
    v.sort_unstable();
    v.dedup();
    Ok(v)
}

/// Axes of Squeeze / Unsqueeze (attribute or input), unnormalised.
pub fn squeeze_axes(g: &Graph, node: &Node) -> R<Option<Vec<i64>>> {
    match &node.op {
        Op::Squeeze { axes: Some(a) } | Op::Unsqueeze { axes: Some(a) } => Ok(Some(a.clone())),
        _ => Ok(opt_const_input(g, node, 1, "axes")?.map(Value::as_i64)),
    }
}

/// The `k` of TopK.
pub fn topk_k(g: &Graph, node: &Node) -> R<usize> {
    let k = match &node.op {
        Op::TopK { k: Some(k), .. } => *k,
        _ => const_input(g, node, 1, "k")?.scalar_f64().ok_or_else(|| err(node, "k must have one element"))? as i64,
    };
    usize::try_from(k).ok().filter(|k| *k > 0).ok_or_else(|| err(node, format!("k = {k} must be positive")))
}

/// Clip bounds (inputs for opset >= 11, attributes before).
pub fn clip_bounds(g: &Graph, node: &Node) -> R<(f32, f32)> {
    let Op::Clip { min, max } = &node.op else { return Err(err(node, "not a Clip")) };
    let bound = |i: usize, attr: Option<f32>, default: f32| -> R<f32> {
        Ok(match opt_const_input(g, node, i, if i == 1 { "min" } else { "max" })? {
            Some(v) => v.scalar_f64().ok_or_else(|| err(node, "Clip bounds must be scalars"))? as f32,
            None => attr.unwrap_or(default),
        })
    };
    Ok((bound(1, *min, f32::NEG_INFINITY)?, bound(2, *max, f32::INFINITY)?))
}

/// Nearest Resize: output shape and, per axis, the source index of every
/// output coordinate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResizeGeom {
    /// Output shape.
    pub out_shape: Vec<usize>,
    /// Source index per output coordinate, per axis.
    pub maps: Vec<Vec<usize>>,
}

/// Resolve Resize / Upsample with the ONNX coordinate and rounding rules.
pub fn resize(g: &Graph, node: &Node, x: &[usize]) -> R<ResizeGeom> {
    let Op::Resize { coord, nearest, axes, scales: attr_scales } = &node.op else {
        return Err(err(node, "not a Resize"));
    };
    let rank = x.len();
    let (scales_in, sizes_in) = if let Some(s) = attr_scales {
        (Some(s.clone()), None)
    } else if node.op_type == "Upsample" || node.inputs.len() == 2 {
        (Some(const_input(g, node, 1, "scales")?.as_f32()), None)
    } else {
        let s = opt_const_input(g, node, 2, "scales")?.map(Value::as_f32).filter(|v| !v.is_empty());
        let z = opt_const_input(g, node, 3, "sizes")?.map(Value::as_i64).filter(|v| !v.is_empty());
        (s, z)
    };
    let axes: Vec<usize> = match axes {
        Some(a) => a.iter().map(|v| axis(node, *v, rank)).collect::<R<_>>()?,
        None => (0..rank).collect(),
    };
    let mut scale = vec![1f32; rank];
    let mut out_shape = x.to_vec();
    match (scales_in, sizes_in) {
        (Some(s), None) if s.len() == axes.len() => {
            for (i, ax) in axes.iter().enumerate() {
                if s[i].is_nan() || s[i] <= 0.0 {
                    return Err(err(node, format!("scale {} must be positive", s[i])));
                }
                scale[*ax] = s[i];
                out_shape[*ax] = (x[*ax] as f32 * s[i]).floor() as usize;
            }
        }
        (None, Some(z)) if z.len() == axes.len() => {
            for (i, ax) in axes.iter().enumerate() {
                if z[i] <= 0 {
                    return Err(err(node, format!("size {} must be positive", z[i])));
                }
                out_shape[*ax] = z[i] as usize;
                scale[*ax] = z[i] as f32 / x[*ax] as f32;
            }
        }
        _ => return Err(err(node, "exactly one of scales and sizes must be given, one entry per axis")),
    }
    check_size(node, &out_shape)?;
    let maps = (0..rank)
        .map(|ax| {
            let (len_in, len_out, s) = (x[ax], out_shape[ax], scale[ax]);
            (0..len_out)
                .map(|o| {
                    let of = o as f32;
                    let src = match coord {
                        CoordMode::HalfPixel => (of + 0.5) / s - 0.5,
                        CoordMode::PytorchHalfPixel => {
                            if len_out > 1 {
                                (of + 0.5) / s - 0.5
                            } else {
                                0.0
                            }
                        }
                        CoordMode::AlignCorners => {
                            if len_out > 1 {
                                of * (len_in as f32 - 1.0) / (len_out as f32 - 1.0)
                            } else {
                                0.0
                            }
                        }
                        CoordMode::Asymmetric => of / s,
                        CoordMode::TfHalfPixelForNearest => (of + 0.5) / s,
                    };
                    let r = match nearest {
                        NearestMode::Floor => src.floor(),
                        NearestMode::Ceil => src.ceil(),
                        NearestMode::RoundPreferFloor => {
                            if src.fract() == 0.5 {
                                src.floor()
                            } else {
                                src.round()
                            }
                        }
                        NearestMode::RoundPreferCeil => {
                            if src.fract() == 0.5 {
                                src.ceil()
                            } else {
                                src.round()
                            }
                        }
                    };
                    r.clamp(0.0, len_in as f32 - 1.0) as usize
                })
                .collect()
        })
        .collect();
    Ok(ResizeGeom { out_shape, maps })
}

/// `(outer, len, inner)` of a softmax.
pub fn softmax_split(node: &Node, x: &[usize]) -> R<(usize, usize, usize)> {
    let Op::Softmax { axis: a, coerce_2d, .. } = &node.op else { return Err(err(node, "not a Softmax")) };
    let ax = axis(node, *a, x.len())?;
    let outer = x[..ax].iter().product();
    if *coerce_2d {
        Ok((outer, x[ax..].iter().product(), 1))
    } else {
        Ok((outer, x[ax], x[ax + 1..].iter().product()))
    }
}

/// Permutation of a Transpose.
pub fn transpose_perm(node: &Node, rank: usize) -> R<Vec<usize>> {
    let Op::Transpose { perm } = &node.op else { return Err(err(node, "not a Transpose")) };
    let p: Vec<usize> = match perm {
        None => (0..rank).rev().collect(),
        Some(p) => p.iter().map(|v| axis(node, *v, rank)).collect::<R<_>>()?,
    };
    let mut seen = vec![false; rank];
    for v in &p {
        if seen[*v] {
            return Err(err(node, format!("perm {p:?} is not a permutation")));
        }
        seen[*v] = true;
    }
    if p.len() != rank {
        return Err(err(node, format!("perm {p:?} does not have {rank} entries")));
    }
    Ok(p)
}
