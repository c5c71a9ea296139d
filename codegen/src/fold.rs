//! Constant evaluation: nodes whose inputs are all constants become constants.
//!
//! This is what turns the shape arithmetic of a plain `torch.onnx.export`
//! (Shape, Gather, Concat, Unsqueeze, Cast, Range, Where, ...) into constants
//! once the resolution is fixed. Integers are computed exactly in i64, floats
//! in f32 as the model would.

use crate::ir::{BinaryOp, CompareOp, Data, ElemType, Graph, Node, Op, ReduceOp, Value};
use crate::resolve;

/// True for ops worth folding when their inputs are constant. Convolutions and
/// other heavy ops on constants are left to the runtime.
pub fn foldable(op: &Op) -> bool {
    !matches!(
        op,
        Op::Conv(_)
            | Op::ConvTranspose(_)
            | Op::BatchNorm { .. }
            | Op::Softmax { .. }
            | Op::TopK { .. }
            | Op::Resize { .. }
    )
}

/// Strides of a row-major shape.
fn strides(s: &[usize]) -> Vec<usize> {
    let mut st = vec![1; s.len()];
    for i in (0..s.len().saturating_sub(1)).rev() {
        st[i] = st[i + 1] * s[i + 1];
    }
    st
}

/// Index of `x` (shape `xs`, right-aligned, broadcast) for output index `idx` of shape `out`.
fn bcast_index(idx: &[usize], out: &[usize], xs: &[usize]) -> usize {
    let off = out.len() - xs.len();
    let st = strides(xs);
    xs.iter().enumerate().map(|(i, d)| if *d == 1 { 0 } else { idx[i + off] * st[i] }).sum()
}

fn each_index(shape: &[usize], mut f: impl FnMut(&[usize])) {
    let n: usize = shape.iter().product();
    let mut idx = vec![0; shape.len()];
    for _ in 0..n {
        f(&idx);
        for ax in (0..shape.len()).rev() {
            idx[ax] += 1;
            if idx[ax] < shape[ax] {
                break;
            }
            idx[ax] = 0;
        }
    }
}

/// Gather elements of `v` at the given flat indices, keeping the type.
fn pick(v: &Value, shape: Vec<usize>, at: &[usize]) -> Value {
    let data = match &v.data {
        Data::F32(d) => Data::F32(at.iter().map(|i| d[*i]).collect()),
        Data::I64(d) => Data::I64(at.iter().map(|i| d[*i]).collect()),
    };
    Value { shape, data, is_bool: v.is_bool }
}

/// Evaluate `node` whose inputs are all constants; `None` when the op is not
/// foldable. Output shapes have been inferred already.
pub fn eval(g: &Graph, node: &Node) -> Option<Vec<Value>> {
    if !foldable(&node.op) {
        return None;
    }
    let inp: Vec<Option<&Value>> = node.inputs.iter().map(|i| i.and_then(|i| g.value(i))).collect();
    if node.inputs.iter().zip(&inp).any(|(i, v)| i.is_some() && v.is_none()) {
        // Shape, and a reduction over an empty set, need only the input's shape.
        if !matches!(node.op, Op::Shape { .. } | Op::Reduce { .. }) {
            return None;
        }
    }
    let out_shape = g.shape(*node.outputs.first()?).to_vec();
    let x = || inp.first().copied().flatten();
    let reshaped = |v: &Value| Value { shape: out_shape.clone(), data: v.data.clone(), is_bool: v.is_bool };
    let v = match &node.op {
        Op::Constant(v) => v.clone(),
        Op::ConstantOfShape(v) => {
            let n = out_shape.iter().product();
            let data = match &v.data {
                Data::F32(d) => Data::F32(vec![d[0]; n]),
                Data::I64(d) => Data::I64(vec![d[0]; n]),
            };
            Value { shape: out_shape, data, is_bool: v.is_bool }
        }
        Op::Shape { start, .. } => {
            let s = g.shape(node.input(0)?);
            let r = s.len() as i64;
            let st = (if *start < 0 { start + r } else { *start }).clamp(0, r) as usize;
            let n = out_shape[0];
            Value::i64(out_shape, s[st..st + n].iter().map(|d| *d as i64).collect())
        }
        Op::Identity
        | Op::Dropout
        | Op::Reshape { .. }
        | Op::Flatten { .. }
        | Op::Squeeze { .. }
        | Op::Unsqueeze { .. } => reshaped(x()?),
        Op::Cast { to, to_f16 } => {
            let v = x()?;
            match to {
                ElemType::Float if *to_f16 => {
                    Value::f32(out_shape, v.as_f32().iter().map(|f| half::f16::from_f32(*f).to_f32()).collect())
                }
                ElemType::Float => Value::f32(out_shape, v.as_f32()),
                ElemType::Int => Value::i64(out_shape, v.as_i64()),
                ElemType::Bool => {
                    let mut b = Value::i64(out_shape, v.as_f64().iter().map(|f| (*f != 0.0) as i64).collect());
                    b.is_bool = true;
                    b
                }
            }
        }
        Op::Gather { axis } => {
            let v = x()?;
            let xs = &v.shape;
            let ax = resolve::axis(node, *axis, xs.len()).ok()?;
            let idx = inp.get(1).copied().flatten()?.as_i64();
            let outer: usize = xs[..ax].iter().product();
            let inner: usize = xs[ax + 1..].iter().product();
            let mut at = Vec::with_capacity(outer * idx.len() * inner);
            for o in 0..outer {
                for i in &idx {
                    let i = if *i < 0 { *i + xs[ax] as i64 } else { *i };
                    if i < 0 || i as usize >= xs[ax] {
                        return None;
                    }
                    for k in 0..inner {
                        at.push((o * xs[ax] + i as usize) * inner + k);
                    }
                }
            }
            pick(v, out_shape, &at)
        }
        Op::Concat { axis } => {
            let vals: Vec<&Value> = inp.iter().copied().collect::<Option<_>>()?;
            let ax = resolve::axis(node, *axis, out_shape.len()).ok()?;
            let outer: usize = out_shape[..ax].iter().product();
            let mut f = Vec::new();
            let mut i = Vec::new();
            for o in 0..outer {
                for v in &vals {
                    let chunk: usize = v.shape[ax..].iter().product();
                    match &v.data {
                        Data::F32(d) => f.extend_from_slice(&d[o * chunk..(o + 1) * chunk]),
                        Data::I64(d) => i.extend_from_slice(&d[o * chunk..(o + 1) * chunk]),
                    }
                }
            }
            match (f.is_empty(), i.is_empty()) {
                (_, true) => Value::f32(out_shape, f),
                (true, false) => Value { shape: out_shape, data: Data::I64(i), is_bool: vals[0].is_bool },
                _ => return None,
            }
        }
        Op::Slice { .. } | Op::Transpose { .. } | Op::Expand => {
            let v = x()?;
            let xs = v.shape.clone();
            let st = strides(&xs);
            let mut at = Vec::new();
            match &node.op {
                Op::Slice { .. } => {
                    let geom = resolve::slice(g, node, &xs).ok()?;
                    each_index(&out_shape, |idx| {
                        at.push(
                            idx.iter()
                                .enumerate()
                                .map(|(a, i)| (geom.starts[a] + *i as i64 * geom.steps[a]) as usize * st[a])
                                .sum(),
                        )
                    });
                }
                Op::Transpose { .. } => {
                    let p = resolve::transpose_perm(node, xs.len()).ok()?;
                    each_index(&out_shape, |idx| at.push(idx.iter().enumerate().map(|(a, i)| i * st[p[a]]).sum()));
                }
                _ => each_index(&out_shape, |idx| at.push(bcast_index(idx, &out_shape, &xs))),
            }
            pick(v, out_shape, &at)
        }
        Op::Unary(op) => match &x()?.data {
            Data::F32(d) => Value::f32(out_shape, d.iter().map(|v| op.apply(*v)).collect()),
            Data::I64(d) => Value::i64(out_shape, d.iter().map(|v| op.apply(*v as f32) as i64).collect()),
        },
        Op::Binary(op) => {
            let (a, b) = (inp.first().copied().flatten()?, inp.get(1).copied().flatten()?);
            binary(*op, a, b, &out_shape)?
        }
        Op::Compare(op) => {
            let (a, b) = (inp.first().copied().flatten()?, inp.get(1).copied().flatten()?);
            let (fa, fb) = (a.as_f64(), b.as_f64());
            let mut out = Vec::new();
            each_index(&out_shape, |idx| {
                let (p, q) = (fa[bcast_index(idx, &out_shape, &a.shape)], fb[bcast_index(idx, &out_shape, &b.shape)]);
                out.push(match op {
                    CompareOp::Equal => p == q,
                    CompareOp::Less => p < q,
                    CompareOp::Greater => p > q,
                    CompareOp::LessOrEqual => p <= q,
                    CompareOp::GreaterOrEqual => p >= q,
                } as i64);
            });
            Value { shape: out_shape, data: Data::I64(out), is_bool: true }
        }
        Op::Not => {
            let mut v = Value::i64(out_shape, x()?.as_i64().iter().map(|b| (*b == 0) as i64).collect());
            v.is_bool = true;
            v
        }
        Op::Where => {
            let (c, a, b) = (x()?, inp.get(1).copied().flatten()?, inp.get(2).copied().flatten()?);
            let cv = c.as_i64();
            let mut at_a = Vec::new();
            let mut pick_a = Vec::new();
            each_index(&out_shape, |idx| {
                pick_a.push(cv[bcast_index(idx, &out_shape, &c.shape)] != 0);
                at_a.push((bcast_index(idx, &out_shape, &a.shape), bcast_index(idx, &out_shape, &b.shape)));
            });
            let data = match (&a.data, &b.data) {
                (Data::F32(p), Data::F32(q)) => {
                    Data::F32(at_a.iter().zip(&pick_a).map(|((i, j), s)| if *s { p[*i] } else { q[*j] }).collect())
                }
                (Data::I64(p), Data::I64(q)) => {
                    Data::I64(at_a.iter().zip(&pick_a).map(|((i, j), s)| if *s { p[*i] } else { q[*j] }).collect())
                }
                _ => return None,
            };
            Value { shape: out_shape, data, is_bool: a.is_bool }
        }
        Op::Range => {
            let s = inp.first().copied().flatten()?;
            let delta = inp.get(2).copied().flatten()?;
            let n = out_shape[0];
            match (&s.data, &delta.data) {
                (Data::I64(a), Data::I64(d)) => Value::i64(out_shape, (0..n as i64).map(|k| a[0] + k * d[0]).collect()),
                _ => {
                    let (a, d) = (s.as_f32()[0], delta.as_f32()[0]);
                    Value::f32(out_shape, (0..n).map(|k| a + k as f32 * d).collect())
                }
            }
        }
        Op::Clip { .. } => {
            let (lo, hi) = resolve::clip_bounds(g, node).ok()?;
            match &x()?.data {
                Data::F32(d) => Value::f32(out_shape, d.iter().map(|v| v.max(lo).min(hi)).collect()),
                Data::I64(d) => Value::i64(out_shape, d.iter().map(|v| (*v as f32).max(lo).min(hi) as i64).collect()),
            }
        }
        Op::Reduce { op, .. } => {
            // Reducing an empty set does not depend on the data: the identity.
            let x = node.input(0).map(|t| g.shape(t).to_vec())?;
            let axes = resolve::reduce_axes(g, node, x.len()).ok()?;
            if axes.is_empty() || axes.iter().map(|a| x[*a]).product::<usize>() != 0 {
                return None;
            }
            let n: usize = out_shape.iter().product();
            let elem = g.tensor(node.input(0)?).elem;
            let v = match (op, elem) {
                (ReduceOp::Max, ElemType::Float) => f64::NEG_INFINITY,
                (ReduceOp::Min, ElemType::Float) => f64::INFINITY,
                (ReduceOp::Max, ElemType::Int) => i64::MIN as f64,
                (ReduceOp::Min, ElemType::Int) => i64::MAX as f64,
                (ReduceOp::Min, ElemType::Bool) => 1.0,
                (ReduceOp::Mean, _) => f64::NAN,
                _ => 0.0,
            };
            match elem {
                ElemType::Float => Value::f32(out_shape, vec![v as f32; n]),
                ElemType::Int => Value::i64(
                    out_shape,
                    vec![
                        if v.is_finite() {
                            v as i64
                        } else if v > 0.0 {
                            i64::MAX
                        } else {
                            i64::MIN
                        };
                        n
                    ],
                ),
                ElemType::Bool => {
                    let mut b = Value::i64(out_shape, vec![v as i64; n]);
                    b.is_bool = true;
                    b
                }
            }
        }
        Op::Pad { .. } => return None,
        Op::Conv(_)
        | Op::ConvTranspose(_)
        | Op::BatchNorm { .. }
        | Op::Softmax { .. }
        | Op::TopK { .. }
        | Op::Resize { .. }
        | Op::Afv(_)
        | Op::ConvPair(..)
        | Op::ContextUpsample(_)
        | Op::Cgf(_)
        | Op::TopKRegression { .. } => return None,
    };
    Some(vec![v])
}

fn binary(op: BinaryOp, a: &Value, b: &Value, out_shape: &[usize]) -> Option<Value> {
    let mut pairs = Vec::new();
    each_index(out_shape, |idx| {
        pairs.push((bcast_index(idx, out_shape, &a.shape), bcast_index(idx, out_shape, &b.shape)))
    });
    Some(match (&a.data, &b.data) {
        (Data::I64(p), Data::I64(q)) => {
            let f = |x: i64, y: i64| -> Option<i64> {
                Some(match op {
                    BinaryOp::Add => x.wrapping_add(y),
                    BinaryOp::Sub => x.wrapping_sub(y),
                    BinaryOp::Mul => x.wrapping_mul(y),
                    BinaryOp::Div => x.checked_div(y)?,
                    BinaryOp::Max => x.max(y),
                    BinaryOp::Min => x.min(y),
                    BinaryOp::Pow => x.checked_pow(u32::try_from(y).ok()?)?,
                    // Comparisons are folded as Op::Compare (with boolean results).
                    BinaryOp::Equal
                    | BinaryOp::Less
                    | BinaryOp::Greater
                    | BinaryOp::LessOrEqual
                    | BinaryOp::GreaterOrEqual => op.apply(x as f32, y as f32) as i64,
                })
            };
            Value::i64(out_shape.to_vec(), pairs.iter().map(|(i, j)| f(p[*i], q[*j])).collect::<Option<_>>()?)
        }
        (Data::F32(p), Data::F32(q)) => {
            Value::f32(out_shape.to_vec(), pairs.iter().map(|(i, j)| op.apply(p[*i], q[*j])).collect())
        }
        _ => return None,
    })
}
