//! Stage 2: the ONNX protobuf to the generator's IR.
//!
//! Decodes initializers (inline or external), graph inputs and outputs, and
//! every node's operator and attributes. Every unsupported operator, domain or
//! attribute value in the whole graph is collected and reported at once.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Diagnostic, Diagnostics, Result};
use crate::ir::{
    Activation, AutoPad, BinaryOp, CompareOp, ConvAttrs, CoordMode, Dim, ElemType, Graph, Input, NearestMode, Node, Op,
    ReduceOp, SliceAttrs, Tensor, UnaryOp, Value,
};
use crate::onnx::{attribute_type as at, data_type as dt, AttributeProto, NodeProto, TensorProto};
use crate::parse::Source;

/// Convert a decoded model to the IR.
pub fn import(src: &Source) -> Result<Graph> {
    let mut diags = Diagnostics::default();
    let Some(graph) = src.model.graph.as_ref() else {
        return Err(Diagnostic::model("the model has no graph").into());
    };
    let opset = src
        .model
        .opset_import
        .iter()
        .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
        .map(|o| o.version)
        .unwrap_or(0);
    if opset == 0 {
        diags.push(Diagnostic::model("the model does not import the default ONNX operator set"));
    }

    let mut g = Graph::default();
    let mut names: HashMap<String, usize> = HashMap::new();
    for init in &graph.initializer {
        if let Some(value) = diags.take(tensor_value(init, &src.dir)) {
            let id = g.add_const(init.name.clone(), value);
            names.insert(init.name.clone(), id);
        }
    }
    for vi in &graph.input {
        if names.contains_key(&vi.name) {
            continue; // an initializer listed as an input (IR < 4): a constant
        }
        let tt = vi.r#type.as_ref().and_then(|t| t.tensor_type.as_ref());
        let Some(tt) = tt else {
            diags.push(Diagnostic::model(format!("input '{}' is not a tensor", vi.name)));
            continue;
        };
        let Some(elem) = elem_type(tt.elem_type) else {
            diags.push(Diagnostic::model(format!("input '{}' has unsupported element type {}", vi.name, tt.elem_type)));
            continue;
        };
        let dims = match &tt.shape {
            Some(s) => s
                .dim
                .iter()
                .enumerate()
                .map(|(i, d)| match (d.dim_value, &d.dim_param) {
                    (Some(v), _) if v > 0 => Dim::Fixed(v as usize),
                    (_, Some(p)) if !p.is_empty() => Dim::Symbol(p.clone()),
                    _ => Dim::Symbol(format!("{}[{i}]", vi.name)),
                })
                .collect(),
            None => {
                diags.push(Diagnostic::model(format!("input '{}' has no declared shape", vi.name)));
                continue;
            }
        };
        let id = g.add_tensor(Tensor { name: vi.name.clone(), elem, shape: None, value: None });
        names.insert(vi.name.clone(), id);
        g.inputs.push(Input { tensor: id, dims });
    }

    for (index, np) in graph.node.iter().enumerate() {
        let name = if np.name.is_empty() { format!("#{index}") } else { np.name.clone() };
        let op = if !(np.domain.is_empty() || np.domain == "ai.onnx") {
            Err(Diagnostic::node(&name, &np.op_type, format!("operator domain '{}' is not supported", np.domain)))
        } else {
            decode_op(np, &name, opset, &src.dir)
        };
        let mut inputs = Vec::new();
        for i in &np.input {
            if i.is_empty() {
                inputs.push(None);
            } else if let Some(id) = names.get(i) {
                inputs.push(Some(*id));
            } else {
                diags.push(Diagnostic::node(
                    &name,
                    &np.op_type,
                    format!("input '{i}' is not produced by any earlier node, input or initializer"),
                ));
                inputs.push(None);
            }
        }
        let mut outputs = Vec::new();
        for o in &np.output {
            let id = g.add_tensor(Tensor { name: o.clone(), elem: ElemType::Float, shape: None, value: None });
            if !o.is_empty() && names.insert(o.clone(), id).is_some() {
                diags.push(Diagnostic::node(&name, &np.op_type, format!("output '{o}' is written twice")));
            }
            outputs.push(id);
        }
        if let Some(op) = diags.take(op) {
            g.nodes.push(Node { name, op_type: np.op_type.clone(), op, inputs, outputs });
        }
    }
    for o in &graph.output {
        match names.get(&o.name) {
            Some(id) => g.outputs.push(*id),
            None => diags.push(Diagnostic::model(format!("output '{}' is not produced by the graph", o.name))),
        }
    }
    if g.outputs.is_empty() {
        diags.push(Diagnostic::model("the graph has no outputs"));
    }
    diags.finish(g)
}

/// Map an ONNX element type to the IR's.
pub fn elem_type(t: i32) -> Option<ElemType> {
    match t {
        dt::FLOAT | dt::FLOAT16 | dt::BFLOAT16 | dt::DOUBLE => Some(ElemType::Float),
        dt::INT64 | dt::INT32 | dt::INT16 | dt::INT8 | dt::UINT8 | dt::UINT16 | dt::UINT32 | dt::UINT64 => {
            Some(ElemType::Int)
        }
        dt::BOOL => Some(ElemType::Bool),
        _ => None,
    }
}

/// Decode a tensor's elements (inline or from its external file).
pub fn tensor_value(t: &TensorProto, dir: &Path) -> std::result::Result<Value, Diagnostic> {
    let what = |m: String| Diagnostic::model(format!("tensor '{}': {m}", t.name));
    let mut shape = Vec::with_capacity(t.dims.len());
    for d in &t.dims {
        if *d < 0 {
            return Err(what(format!("negative dimension {d}")));
        }
        shape.push(*d as usize);
    }
    let n = shape.iter().try_fold(1usize, |a, d| a.checked_mul(*d)).ok_or_else(|| what("too many elements".into()))?;
    let external;
    let raw: &[u8] = if t.data_location == 1 {
        external = read_external(t, dir).map_err(what)?;
        &external
    } else {
        &t.raw_data
    };
    let width = match t.data_type {
        dt::FLOAT | dt::INT32 | dt::UINT32 => 4,
        dt::DOUBLE | dt::INT64 | dt::UINT64 => 8,
        dt::FLOAT16 | dt::BFLOAT16 | dt::INT16 | dt::UINT16 => 2,
        dt::INT8 | dt::UINT8 | dt::BOOL => 1,
        other => return Err(what(format!("unsupported element type {other}"))),
    };
    let from_raw = !raw.is_empty() || (t.data_location == 1);
    if from_raw && raw.len() != n * width {
        return Err(what(format!("{} data bytes for {n} elements of {width} bytes", raw.len())));
    }
    let chunks = raw.chunks_exact(width);
    let mut value = match t.data_type {
        dt::FLOAT => Value::f32(
            shape,
            if from_raw {
                chunks.map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
            } else {
                t.float_data.clone()
            },
        ),
        dt::FLOAT16 => Value::f32(
            shape,
            if from_raw {
                chunks.map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect()
            } else {
                t.int32_data.iter().map(|b| half::f16::from_bits(*b as u16).to_f32()).collect()
            },
        ),
        dt::BFLOAT16 => Value::f32(
            shape,
            if from_raw {
                chunks.map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16)).collect()
            } else {
                t.int32_data.iter().map(|b| f32::from_bits((*b as u32 & 0xffff) << 16)).collect()
            },
        ),
        dt::DOUBLE => Value::f32(
            shape,
            if from_raw {
                chunks.map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32).collect()
            } else {
                t.double_data.iter().map(|v| *v as f32).collect()
            },
        ),
        dt::INT64 => Value::i64(
            shape,
            if from_raw {
                chunks.map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect()
            } else {
                t.int64_data.clone()
            },
        ),
        dt::UINT64 | dt::UINT32 => Value::i64(
            shape,
            if from_raw {
                chunks
                    .map(|c| {
                        let mut b = [0u8; 8];
                        b[..c.len()].copy_from_slice(c);
                        u64::from_le_bytes(b).min(i64::MAX as u64) as i64
                    })
                    .collect()
            } else {
                t.uint64_data.iter().map(|v| (*v).min(i64::MAX as u64) as i64).collect()
            },
        ),
        _ => {
            let signed = matches!(t.data_type, dt::INT32 | dt::INT16 | dt::INT8);
            let v = if from_raw {
                chunks
                    .map(|c| match (width, signed) {
                        (4, _) => i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64,
                        (2, true) => i16::from_le_bytes([c[0], c[1]]) as i64,
                        (2, false) => u16::from_le_bytes([c[0], c[1]]) as i64,
                        (_, true) => c[0] as i8 as i64,
                        _ => c[0] as i64,
                    })
                    .collect()
            } else {
                t.int32_data.iter().map(|v| *v as i64).collect()
            };
            Value::i64(shape, v)
        }
    };
    value.is_bool = t.data_type == dt::BOOL;
    if value.len() != n {
        return Err(what(format!("{} elements stored for shape {:?} ({n} elements)", value.len(), value.shape)));
    }
    Ok(value)
}

fn read_external(t: &TensorProto, dir: &Path) -> std::result::Result<Vec<u8>, String> {
    let get = |k: &str| t.external_data.iter().find(|e| e.key == k).map(|e| e.value.clone());
    let location = get("location").ok_or("external data without a location")?;
    let rel = Path::new(&location);
    if rel.is_absolute() || rel.components().any(|c| matches!(c, std::path::Component::ParentDir)) {
        return Err(format!("external data location '{location}' must be relative and inside the model's directory"));
    }
    let path = dir.join(rel);
    let bytes = std::fs::read(&path).map_err(|e| format!("external data {}: {e}", path.display()))?;
    let parse = |k: &str| -> std::result::Result<Option<usize>, String> {
        get(k).map(|v| v.parse::<usize>().map_err(|_| format!("external data {k} '{v}' is not a number"))).transpose()
    };
    let offset = parse("offset")?.unwrap_or(0);
    let length = parse("length")?.unwrap_or(bytes.len().saturating_sub(offset));
    bytes
        .get(offset..offset.saturating_add(length))
        .map(<[u8]>::to_vec)
        .ok_or_else(|| format!("external data {} is shorter than offset {offset} + length {length}", path.display()))
}

/// Typed attribute access for one node, checking that only understood
/// attributes are present.
struct Attrs<'a> {
    node: &'a str,
    op: &'a str,
    list: &'a [AttributeProto],
}

impl<'a> Attrs<'a> {
    fn err(&self, m: String) -> Diagnostic {
        Diagnostic::node(self.node, self.op, m)
    }

    /// Fail on any attribute not in `known`.
    fn only(&self, known: &[&str]) -> std::result::Result<(), Diagnostic> {
        let unknown: Vec<&str> = self.list.iter().map(|a| a.name.as_str()).filter(|n| !known.contains(n)).collect();
        if unknown.is_empty() {
            Ok(())
        } else {
            Err(self.err(format!("unsupported attribute(s): {}", unknown.join(", "))))
        }
    }

    fn get(&self, name: &str, ty: i32) -> std::result::Result<Option<&'a AttributeProto>, Diagnostic> {
        match self.list.iter().find(|a| a.name == name) {
            None => Ok(None),
            Some(a) if !a.ref_attr_name.is_empty() => {
                Err(self.err(format!("attribute '{name}' refers to a function attribute")))
            }
            Some(a) if a.r#type != ty && a.r#type != 0 => {
                Err(self.err(format!("attribute '{name}' has type {} where {ty} is expected", a.r#type)))
            }
            Some(a) => Ok(Some(a)),
        }
    }

    fn int(&self, name: &str) -> std::result::Result<Option<i64>, Diagnostic> {
        Ok(self.get(name, at::INT)?.map(|a| a.i))
    }

    fn int_or(&self, name: &str, default: i64) -> std::result::Result<i64, Diagnostic> {
        Ok(self.int(name)?.unwrap_or(default))
    }

    fn float(&self, name: &str) -> std::result::Result<Option<f32>, Diagnostic> {
        Ok(self.get(name, at::FLOAT)?.map(|a| a.f))
    }

    fn ints(&self, name: &str) -> std::result::Result<Option<Vec<i64>>, Diagnostic> {
        Ok(self.get(name, at::INTS)?.map(|a| a.ints.clone()))
    }

    fn floats(&self, name: &str) -> std::result::Result<Option<Vec<f32>>, Diagnostic> {
        Ok(self.get(name, at::FLOATS)?.map(|a| a.floats.clone()))
    }

    fn usizes(&self, name: &str) -> std::result::Result<Option<Vec<usize>>, Diagnostic> {
        match self.ints(name)? {
            None => Ok(None),
            Some(v) if v.iter().all(|x| *x >= 0) => Ok(Some(v.iter().map(|x| *x as usize).collect())),
            Some(v) => Err(self.err(format!("attribute '{name}' has negative entries {v:?}"))),
        }
    }

    fn string(&self, name: &str) -> std::result::Result<Option<String>, Diagnostic> {
        Ok(self.get(name, at::STRING)?.map(|a| String::from_utf8_lossy(&a.s).into_owned()))
    }

    fn bool_or(&self, name: &str, default: bool) -> std::result::Result<bool, Diagnostic> {
        Ok(self.int(name)?.map_or(default, |v| v != 0))
    }
}

fn decode_op(np: &NodeProto, name: &str, opset: i64, dir: &Path) -> std::result::Result<Op, Diagnostic> {
    let a = Attrs { node: name, op: &np.op_type, list: &np.attribute };
    let unary = |op: UnaryOp| -> std::result::Result<Op, Diagnostic> {
        a.only(&[])?;
        Ok(Op::Unary(op))
    };
    let binary = |op: BinaryOp| -> std::result::Result<Op, Diagnostic> {
        a.only(&[])?;
        if np.input.len() != 2 {
            return Err(a.err(format!("{} inputs; only the two-input form is supported", np.input.len())));
        }
        Ok(Op::Binary(op))
    };
    let compare = |op: CompareOp| -> std::result::Result<Op, Diagnostic> {
        a.only(&[])?;
        Ok(Op::Compare(op))
    };
    let reduce = |op: ReduceOp| -> std::result::Result<Op, Diagnostic> {
        a.only(&["axes", "keepdims", "noop_with_empty_axes"])?;
        Ok(Op::Reduce {
            op,
            axes: a.ints("axes")?,
            keepdims: a.bool_or("keepdims", true)?,
            noop_with_empty_axes: a.bool_or("noop_with_empty_axes", false)?,
        })
    };
    Ok(match np.op_type.as_str() {
        "Conv" | "ConvTranspose" => {
            let transposed = np.op_type == "ConvTranspose";
            let mut known = vec!["auto_pad", "dilations", "group", "kernel_shape", "pads", "strides"];
            if transposed {
                known.extend(["output_padding", "output_shape"]);
            }
            a.only(&known)?;
            let auto_pad = match a.string("auto_pad")?.as_deref() {
                None | Some("NOTSET") | Some("") => AutoPad::NotSet,
                Some("SAME_UPPER") => AutoPad::SameUpper,
                Some("SAME_LOWER") => AutoPad::SameLower,
                Some("VALID") => AutoPad::Valid,
                Some(other) => return Err(a.err(format!("auto_pad '{other}' is not an ONNX value"))),
            };
            let group = a.int_or("group", 1)?;
            if group < 1 {
                return Err(a.err(format!("group {group} must be at least 1")));
            }
            let attrs = ConvAttrs {
                kernel_shape: a.usizes("kernel_shape")?,
                strides: a.usizes("strides")?,
                dilations: a.usizes("dilations")?,
                pads: a.usizes("pads")?,
                auto_pad,
                group: group as usize,
                output_padding: a.usizes("output_padding")?,
                output_shape: a.usizes("output_shape")?,
                act: Activation::None,
            };
            if transposed {
                Op::ConvTranspose(attrs)
            } else {
                Op::Conv(attrs)
            }
        }
        "BatchNormalization" => {
            a.only(&["epsilon", "momentum", "training_mode", "spatial", "is_test", "consumed_inputs"])?;
            if a.bool_or("training_mode", false)? {
                return Err(a.err("training_mode = 1 is not an inference graph".into()));
            }
            if a.int("spatial")? == Some(0) {
                return Err(a.err("spatial = 0 (per-element statistics) is not supported".into()));
            }
            if np.output.iter().skip(1).any(|o| !o.is_empty()) {
                return Err(a.err("the training outputs (running mean/var) are not supported".into()));
            }
            Op::BatchNorm { epsilon: a.float("epsilon")?.unwrap_or(1e-5) }
        }
        "Relu" => unary(UnaryOp::Act(Activation::Relu))?,
        "Sigmoid" => unary(UnaryOp::Act(Activation::Sigmoid))?,
        "LeakyRelu" => {
            a.only(&["alpha"])?;
            Op::Unary(UnaryOp::Act(Activation::LeakyRelu(a.float("alpha")?.unwrap_or(0.01))))
        }
        "Clip" => {
            a.only(&["min", "max"])?;
            Op::Clip { min: a.float("min")?, max: a.float("max")? }
        }
        "Tanh" => unary(UnaryOp::Tanh)?,
        "Exp" => unary(UnaryOp::Exp)?,
        "Log" => unary(UnaryOp::Log)?,
        "Sqrt" => unary(UnaryOp::Sqrt)?,
        "Neg" => unary(UnaryOp::Neg)?,
        "Abs" => unary(UnaryOp::Abs)?,
        "Reciprocal" => unary(UnaryOp::Reciprocal)?,
        "Floor" => unary(UnaryOp::Floor)?,
        "Ceil" => unary(UnaryOp::Ceil)?,
        "Add" => binary(BinaryOp::Add)?,
        "Sub" => binary(BinaryOp::Sub)?,
        "Mul" => binary(BinaryOp::Mul)?,
        "Div" => binary(BinaryOp::Div)?,
        "Pow" => binary(BinaryOp::Pow)?,
        "Max" | "Min" | "Sum" if np.input.len() == 1 => {
            a.only(&[])?;
            Op::Identity
        }
        "Max" => binary(BinaryOp::Max)?,
        "Min" => binary(BinaryOp::Min)?,
        "Sum" => binary(BinaryOp::Add)?,
        "Equal" => compare(CompareOp::Equal)?,
        "Less" => compare(CompareOp::Less)?,
        "Greater" => compare(CompareOp::Greater)?,
        "LessOrEqual" => compare(CompareOp::LessOrEqual)?,
        "GreaterOrEqual" => compare(CompareOp::GreaterOrEqual)?,
        "Not" => {
            a.only(&[])?;
            Op::Not
        }
        "Where" => {
            a.only(&[])?;
            Op::Where
        }
        "Softmax" | "LogSoftmax" => {
            a.only(&["axis"])?;
            let coerce_2d = opset < 13;
            Op::Softmax {
                axis: a.int_or("axis", if coerce_2d { 1 } else { -1 })?,
                log: np.op_type == "LogSoftmax",
                coerce_2d,
            }
        }
        "ReduceMean" => reduce(ReduceOp::Mean)?,
        "ReduceSum" => reduce(ReduceOp::Sum)?,
        "ReduceL2" => reduce(ReduceOp::L2)?,
        "ReduceSumSquare" => reduce(ReduceOp::SumSquare)?,
        "ReduceMax" => reduce(ReduceOp::Max)?,
        "ReduceMin" => reduce(ReduceOp::Min)?,
        "Concat" => {
            a.only(&["axis"])?;
            Op::Concat { axis: a.int("axis")?.ok_or_else(|| a.err("attribute 'axis' is required".into()))? }
        }
        "Slice" => {
            a.only(&["starts", "ends", "axes"])?;
            let attrs = if opset < 10 {
                let starts = a.ints("starts")?.ok_or_else(|| a.err("attribute 'starts' is required".into()))?;
                let ends = a.ints("ends")?.ok_or_else(|| a.err("attribute 'ends' is required".into()))?;
                Some(SliceAttrs { starts, ends, axes: a.ints("axes")? })
            } else {
                None
            };
            Op::Slice { attrs }
        }
        "Pad" => {
            a.only(&["mode", "pads", "value"])?;
            match a.string("mode")?.as_deref() {
                None | Some("constant") => {}
                Some(m) => return Err(a.err(format!("pad mode '{m}' is not supported (only 'constant')"))),
            }
            Op::Pad { pads: if opset < 11 { a.ints("pads")? } else { None }, value: a.float("value")?.unwrap_or(0.0) }
        }
        "Reshape" => {
            a.only(&["allowzero"])?;
            Op::Reshape { allowzero: a.bool_or("allowzero", false)? }
        }
        "Flatten" => {
            a.only(&["axis"])?;
            Op::Flatten { axis: a.int_or("axis", 1)? }
        }
        "Squeeze" => {
            a.only(&["axes"])?;
            Op::Squeeze { axes: a.ints("axes")? }
        }
        "Unsqueeze" => {
            a.only(&["axes"])?;
            Op::Unsqueeze { axes: a.ints("axes")? }
        }
        "Transpose" => {
            a.only(&["perm"])?;
            Op::Transpose { perm: a.ints("perm")? }
        }
        "Identity" => {
            a.only(&[])?;
            Op::Identity
        }
        "Dropout" => {
            a.only(&["ratio", "seed", "is_test"])?;
            if np.output.iter().skip(1).any(|o| !o.is_empty()) {
                return Err(a.err("the mask output is not supported".into()));
            }
            Op::Dropout
        }
        "Expand" => {
            a.only(&[])?;
            Op::Expand
        }
        "TopK" => {
            a.only(&["axis", "largest", "sorted", "k"])?;
            if !a.bool_or("sorted", true)? {
                return Err(a.err("sorted = 0 is not supported".into()));
            }
            Op::TopK { axis: a.int_or("axis", -1)?, largest: a.bool_or("largest", true)?, k: a.int("k")? }
        }
        "Resize" | "Upsample" => decode_resize(&a, np, opset)?,
        "Cast" => {
            a.only(&["to", "saturate"])?;
            let to = a.int("to")?.ok_or_else(|| a.err("attribute 'to' is required".into()))?;
            let elem =
                elem_type(to as i32).ok_or_else(|| a.err(format!("cast to element type {to} is not supported")))?;
            if to as i32 == dt::BFLOAT16 {
                return Err(a.err("cast to bfloat16 is not supported".into()));
            }
            Op::Cast { to: elem, to_f16: to as i32 == dt::FLOAT16 }
        }
        "Shape" => {
            a.only(&["start", "end"])?;
            Op::Shape { start: a.int_or("start", 0)?, end: a.int("end")? }
        }
        "Gather" => {
            a.only(&["axis"])?;
            Op::Gather { axis: a.int_or("axis", 0)? }
        }
        "Constant" => decode_constant(&a, np, dir)?,
        "ConstantOfShape" => {
            a.only(&["value"])?;
            let value = match a.get("value", at::TENSOR)?.and_then(|v| v.t.as_ref()) {
                Some(t) => tensor_value(t, dir).map_err(|d| a.err(d.message))?,
                None => Value::f32(vec![1], vec![0.0]),
            };
            if value.len() != 1 {
                return Err(a.err("attribute 'value' must have one element".into()));
            }
            Op::ConstantOfShape(value)
        }
        "Range" => {
            a.only(&[])?;
            Op::Range
        }
        other => return Err(a.err(format!("operator '{other}' is not supported"))),
    })
}

fn decode_resize(a: &Attrs<'_>, np: &NodeProto, opset: i64) -> std::result::Result<Op, Diagnostic> {
    a.only(&[
        "mode",
        "coordinate_transformation_mode",
        "nearest_mode",
        "cubic_coeff_a",
        "exclude_outside",
        "extrapolation_value",
        "antialias",
        "keep_aspect_ratio_policy",
        "axes",
        "scales",
    ])?;
    match a.string("mode")?.as_deref() {
        None | Some("nearest") => {}
        Some(m) => return Err(a.err(format!("mode '{m}' is not supported (only 'nearest')"))),
    }
    if a.bool_or("antialias", false)? {
        return Err(a.err("antialias = 1 is not supported".into()));
    }
    match a.string("keep_aspect_ratio_policy")?.as_deref() {
        None | Some("stretch") => {}
        Some(p) => return Err(a.err(format!("keep_aspect_ratio_policy '{p}' is not supported (only 'stretch')"))),
    }
    // Upsample and Resize-10 compute source = floor(dst / scale).
    let legacy = np.op_type == "Upsample" || opset < 11;
    let coord = match a.string("coordinate_transformation_mode")?.as_deref() {
        _ if legacy => CoordMode::Asymmetric,
        None | Some("half_pixel") => CoordMode::HalfPixel,
        Some("pytorch_half_pixel") => CoordMode::PytorchHalfPixel,
        Some("align_corners") => CoordMode::AlignCorners,
        Some("asymmetric") => CoordMode::Asymmetric,
        Some("tf_half_pixel_for_nearest") => CoordMode::TfHalfPixelForNearest,
        Some(m) => return Err(a.err(format!("coordinate_transformation_mode '{m}' is not supported"))),
    };
    let nearest = match a.string("nearest_mode")?.as_deref() {
        _ if legacy => NearestMode::Floor,
        None | Some("round_prefer_floor") => NearestMode::RoundPreferFloor,
        Some("round_prefer_ceil") => NearestMode::RoundPreferCeil,
        Some("floor") => NearestMode::Floor,
        Some("ceil") => NearestMode::Ceil,
        Some(m) => return Err(a.err(format!("nearest_mode '{m}' is not an ONNX value"))),
    };
    Ok(Op::Resize { coord, nearest, axes: a.ints("axes")?, scales: a.floats("scales")? })
}

fn decode_constant(a: &Attrs<'_>, np: &NodeProto, dir: &Path) -> std::result::Result<Op, Diagnostic> {
    a.only(&["value", "value_float", "value_floats", "value_int", "value_ints"])?;
    let _ = np;
    if let Some(t) = a.get("value", at::TENSOR)?.and_then(|v| v.t.as_ref()) {
        return Ok(Op::Constant(tensor_value(t, dir).map_err(|d| a.err(d.message))?));
    }
    if let Some(v) = a.float("value_float")? {
        return Ok(Op::Constant(Value::f32(vec![], vec![v])));
    }
    if let Some(v) = a.floats("value_floats")? {
        return Ok(Op::Constant(Value::f32(vec![v.len()], v)));
    }
    if let Some(v) = a.int("value_int")? {
        return Ok(Op::Constant(Value::i64(vec![], vec![v])));
    }
    if let Some(v) = a.ints("value_ints")? {
        return Ok(Op::Constant(Value::i64(vec![v.len()], v)));
    }
    Err(a.err("no supported value attribute (sparse and string constants are not supported)".into()))
}
