//! Shape and element-type inference, one operator at a time.

use crate::error::Diagnostic;
use crate::ir::{ElemType, Graph, Node, Op};
use crate::resolve;

type R<T> = std::result::Result<T, Diagnostic>;

/// Element type and shape of every output of `node`, given that all its
/// inputs' shapes (and the constants it needs) are known.
pub fn outputs(g: &Graph, node: &Node) -> R<Vec<(ElemType, Vec<usize>)>> {
    let err = |m: String| Diagnostic::node(&node.name, &node.op_type, m);
    let shape_of = |i: usize| -> R<&[usize]> {
        let id = node.input(i).ok_or_else(|| err(format!("input {i} is missing")))?;
        g.tensor(id)
            .shape
            .as_deref()
            .ok_or_else(|| err(format!("the shape of input '{}' is unknown", g.tensor(id).name)))
    };
    let elem_of = |i: usize| -> R<ElemType> {
        node.input(i).map(|id| g.tensor(id).elem).ok_or_else(|| err(format!("input {i} is missing")))
    };
    let same = |i: usize| -> R<Vec<(ElemType, Vec<usize>)>> { Ok(vec![(elem_of(i)?, shape_of(i)?.to_vec())]) };
    let float = |s: Vec<usize>| vec![(ElemType::Float, s)];
    Ok(match &node.op {
        Op::Conv(a) | Op::ConvTranspose(a) => {
            let t = matches!(node.op, Op::ConvTranspose(_));
            let geom = resolve::conv(node, a, shape_of(0)?, shape_of(1)?, t)?;
            if let Some(b) = node.input(2) {
                if g.shape(b) != [geom.c_out] {
                    return Err(err(format!("bias shape {:?} is not [{}]", g.shape(b), geom.c_out)));
                }
            }
            float(geom.out_shape)
        }
        Op::BatchNorm { .. } => {
            let x = shape_of(0)?;
            let c = *x.get(1).ok_or_else(|| err("input must have a channel axis".into()))?;
            for i in 1..5 {
                if shape_of(i)? != [c] {
                    return Err(err(format!("input {i} has shape {:?}, expected [{c}]", shape_of(i)?)));
                }
            }
            same(0)?
        }
        Op::Unary(_) | Op::Clip { .. } | Op::Identity => same(0)?,
        Op::Dropout => {
            if let Some(training) = resolve::opt_const_input(g, node, 2, "training_mode")? {
                if training.as_f64().iter().any(|v| *v != 0.0) {
                    return Err(err("training_mode = true is not an inference graph".into()));
                }
            }
            same(0)?
        }
        Op::Binary(op) => {
            let s = resolve::broadcast(node, shape_of(0)?, shape_of(1)?)?;
            let e = elem_of(0)?;
            // Pow takes any numeric exponent type; every other op one type.
            if e != elem_of(1)? && *op != crate::ir::BinaryOp::Pow {
                return Err(err(format!("operands have element types {e:?} and {:?}", elem_of(1)?)));
            }
            vec![(e, s)]
        }
        Op::Compare(_) => vec![(ElemType::Bool, resolve::broadcast(node, shape_of(0)?, shape_of(1)?)?)],
        Op::Not => vec![(ElemType::Bool, shape_of(0)?.to_vec())],
        Op::Where => {
            let s = resolve::broadcast(node, shape_of(0)?, shape_of(1)?)?;
            vec![(elem_of(1)?, resolve::broadcast(node, &s, shape_of(2)?)?)]
        }
        Op::Softmax { .. } => {
            resolve::softmax_split(node, shape_of(0)?)?;
            same(0)?
        }
        Op::Reduce { keepdims, .. } => {
            let x = shape_of(0)?;
            let axes = resolve::reduce_axes(g, node, x.len())?;
            let s = x
                .iter()
                .enumerate()
                .filter_map(|(i, d)| match (axes.contains(&i), keepdims) {
                    (true, true) => Some(1),
                    (true, false) => None,
                    (false, _) => Some(*d),
                })
                .collect();
            vec![(elem_of(0)?, s)]
        }
        Op::Concat { axis } => {
            let first = shape_of(0)?.to_vec();
            let ax = resolve::axis(node, *axis, first.len())?;
            let mut out = first.clone();
            out[ax] = 0;
            for i in 0..node.inputs.len() {
                let s = shape_of(i)?;
                if s.len() != first.len() || s.iter().enumerate().any(|(k, d)| k != ax && *d != first[k]) {
                    return Err(err(format!("input {i} has shape {s:?}, incompatible with {first:?} on axis {ax}")));
                }
                out[ax] += s[ax];
            }
            vec![(elem_of(0)?, out)]
        }
        Op::Slice { .. } => vec![(elem_of(0)?, resolve::slice(g, node, shape_of(0)?)?.out_shape)],
        Op::Pad { .. } => vec![(elem_of(0)?, resolve::pad(g, node, shape_of(0)?)?.out_shape)],
        Op::Reshape { allowzero } => {
            let x = shape_of(0)?;
            let target = resolve::const_input(g, node, 1, "shape")?.as_i64();
            let mut out = Vec::with_capacity(target.len());
            let mut infer_at = None;
            for (i, t) in target.iter().enumerate() {
                match *t {
                    -1 if infer_at.is_none() => {
                        infer_at = Some(i);
                        out.push(1);
                    }
                    0 if !allowzero => {
                        out.push(*x.get(i).ok_or_else(|| err(format!("shape entry {i} copies a missing axis")))?)
                    }
                    v if v >= 0 => out.push(v as usize),
                    v => return Err(err(format!("invalid shape entry {v}"))),
                }
            }
            let total: usize = x.iter().product();
            if let Some(i) = infer_at {
                let rest: usize = out.iter().product();
                if rest == 0 || !total.is_multiple_of(rest) {
                    return Err(err(format!("cannot reshape {x:?} to {target:?}")));
                }
                out[i] = total / rest;
            }
            if out.iter().product::<usize>() != total {
                return Err(err(format!("cannot reshape {x:?} ({total} elements) to {out:?}")));
            }
            vec![(elem_of(0)?, out)]
        }
        Op::Flatten { axis } => {
            let x = shape_of(0)?;
            let r = x.len() as i64;
            let a = if *axis < 0 { axis + r } else { *axis };
            if a < 0 || a > r {
                return Err(err(format!("axis {axis} is out of range for rank {r}")));
            }
            let (l, rr) = x.split_at(a as usize);
            vec![(elem_of(0)?, vec![l.iter().product(), rr.iter().product()])]
        }
        Op::Squeeze { .. } => {
            let x = shape_of(0)?;
            let axes = match resolve::squeeze_axes(g, node)? {
                Some(a) => a.iter().map(|v| resolve::axis(node, *v, x.len())).collect::<R<Vec<_>>>()?,
                None => (0..x.len()).filter(|i| x[*i] == 1).collect(),
            };
            if let Some(a) = axes.iter().find(|a| x[**a] != 1) {
                return Err(err(format!("axis {a} of {x:?} is not 1")));
            }
            vec![(elem_of(0)?, x.iter().enumerate().filter(|(i, _)| !axes.contains(i)).map(|(_, d)| *d).collect())]
        }
        Op::Unsqueeze { .. } => {
            let x = shape_of(0)?;
            let axes = resolve::squeeze_axes(g, node)?.ok_or_else(|| err("axes are required".into()))?;
            let r = x.len() + axes.len();
            let mut ax: Vec<usize> = axes.iter().map(|v| resolve::axis(node, *v, r)).collect::<R<_>>()?;
            ax.sort_unstable();
            let mut out = Vec::with_capacity(r);
            let mut src = x.iter();
            for i in 0..r {
                if ax.contains(&i) {
                    out.push(1);
                } else {
                    out.push(*src.next().ok_or_else(|| err(format!("duplicate axes {axes:?}")))?);
                }
            }
            vec![(elem_of(0)?, out)]
        }
        Op::Transpose { .. } => {
            let x = shape_of(0)?;
            let p = resolve::transpose_perm(node, x.len())?;
            vec![(elem_of(0)?, p.iter().map(|i| x[*i]).collect())]
        }
        Op::Expand => {
            let target: Vec<usize> =
                resolve::const_input(g, node, 1, "shape")?.as_i64().iter().map(|v| (*v).max(0) as usize).collect();
            vec![(elem_of(0)?, resolve::broadcast(node, shape_of(0)?, &target)?)]
        }
        Op::TopK { axis, .. } => {
            let x = shape_of(0)?;
            let ax = resolve::axis(node, *axis, x.len())?;
            let k = resolve::topk_k(g, node)?;
            if k > x[ax] {
                return Err(err(format!("k = {k} exceeds the axis length {}", x[ax])));
            }
            let mut s = x.to_vec();
            s[ax] = k;
            vec![(elem_of(0)?, s.clone()), (ElemType::Int, s)]
        }
        Op::Resize { .. } => vec![(elem_of(0)?, resolve::resize(g, node, shape_of(0)?)?.out_shape)],
        Op::Cast { to, .. } => vec![(*to, shape_of(0)?.to_vec())],
        Op::Shape { start, end } => {
            let r = shape_of(0)?.len() as i64;
            let clamp = |v: i64| (if v < 0 { v + r } else { v }).clamp(0, r);
            let (s, e) = (clamp(*start), clamp(end.unwrap_or(r)));
            vec![(ElemType::Int, vec![(e - s).max(0) as usize])]
        }
        Op::Gather { axis } => {
            let x = shape_of(0)?;
            let ax = resolve::axis(node, *axis, x.len())?;
            let idx = shape_of(1)?;
            let mut s = x[..ax].to_vec();
            s.extend(idx);
            s.extend(&x[ax + 1..]);
            vec![(elem_of(0)?, s)]
        }
        Op::Constant(v) => vec![(v.elem(), v.shape.clone())],
        Op::ConstantOfShape(v) => {
            let s = resolve::const_input(g, node, 0, "shape")?.as_i64();
            if s.iter().any(|d| *d < 0) {
                return Err(err(format!("negative shape {s:?}")));
            }
            vec![(v.elem(), s.iter().map(|d| *d as usize).collect())]
        }
        Op::Afv(a) => {
            let (l, aw) = (shape_of(0)?, shape_of(5)?);
            if l.len() != 4 || aw.is_empty() {
                return Err(err(format!("features {l:?} and aggregation weight {aw:?} do not form a volume")));
            }
            let volume = vec![l[0], aw[0], a.levels, l[2], l[3]];
            match &a.next {
                Some(n) => float(resolve::conv(node, n, &volume, shape_of(7)?, false)?.out_shape),
                None => float(volume),
            }
        }
        Op::Cgf(_) => float(shape_of(0)?.to_vec()),
        Op::TopKRegression { axis, keepdims, .. } => {
            let mut s = shape_of(0)?.to_vec();
            if *axis >= s.len() {
                return Err(err(format!("axis {axis} is outside {s:?}")));
            }
            if *keepdims {
                s[*axis] = 1;
            } else {
                s.remove(*axis);
            }
            float(s)
        }
        Op::ContextUpsample(c) => {
            let w = shape_of(0)?;
            let [1, _, h, wd] = w[..] else { return Err(err(format!("weights {w:?} are not [1, K, H, W]"))) };
            float(if c.keepdims { vec![1, 1, h, wd] } else { vec![1, h, wd] })
        }
        Op::ConvPair(c, transposed) => {
            let mid = resolve::conv(node, &c[0], shape_of(0)?, shape_of(1)?, false)?.out_shape;
            float(resolve::conv(node, &c[1], &mid, shape_of(3)?, *transposed)?.out_shape)
        }
        Op::Range => {
            let get = |i: usize, what: &str| -> R<f64> {
                resolve::const_input(g, node, i, what)?
                    .scalar_f64()
                    .ok_or_else(|| err(format!("{what} must be a scalar")))
            };
            let (start, limit, delta) = (get(0, "start")?, get(1, "limit")?, get(2, "delta")?);
            if delta == 0.0 {
                return Err(err("delta must not be 0".into()));
            }
            let n = ((limit - start) / delta).ceil().max(0.0) as usize;
            vec![(elem_of(0)?, vec![n])]
        }
    })
}
