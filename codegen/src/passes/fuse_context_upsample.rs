//! Context upsampling as one step. CGI-Stereo turns its 1/4-scale disparity
//! into full resolution by weighting, per output pixel, the 3x3 neighbourhood
//! of the source pixel it is upsampled from; exported, that is
//! `ReduceSum_1(Mul(Resize_nearest(Concat_1(Slice*(Pad(src)), ...)), w))`:
//! nine shifted copies of the source, upsampled to full resolution and
//! multiplied by the weights, three full-resolution tensors of nine channels.
//! The pass matches that structure (any number of taps, any chain of
//! unit-step slices from one constant Pad, a nearest Resize by an integer
//! factor on the two spatial axes, the Mul in either operand order) and
//! replaces the reduction with [`Op::ContextUpsample`] (`rt::context`), which
//! reads the source and the weights and writes only the result. The
//! unmatched parts of the graph are left alone; the replaced nodes become
//! dead and are pruned.

use super::sole_producer;
use crate::error::Result;
use crate::ir::{BinaryOp, ContextAttrs, Graph, Op, ReduceOp, TensorId};
use crate::resolve;

/// Run the pass; returns how many upsamplings were fused.
pub fn run(g: &mut Graph) -> Result<usize> {
    let mut fused = 0;
    for i in 0..g.nodes.len() {
        if let Some((w, src, attrs)) = matched(g, i) {
            let node = &mut g.nodes[i];
            node.op = Op::ContextUpsample(Box::new(attrs));
            node.op_type = "ContextUpsample".into();
            node.inputs = vec![Some(w), Some(src)];
            fused += 1;
        }
    }
    Ok(fused)
}

/// `(weights, source, attributes)` when reduction node `i` ends a context upsampling.
fn matched(g: &Graph, i: usize) -> Option<(TensorId, TensorId, ContextAttrs)> {
    let sum = &g.nodes[i];
    let Op::Reduce { op: ReduceOp::Sum, keepdims, .. } = &sum.op else { return None };
    let prod = sum.input(0)?;
    if resolve::reduce_axes(g, sum, g.shape(prod).len()).ok()? != [1] {
        return None;
    }
    let mul_i = sole_producer(g, prod, i)?;
    let mul = &g.nodes[mul_i];
    let Op::Binary(BinaryOp::Mul) = mul.op else { return None };
    let (a, b) = (mul.input(0)?, mul.input(1)?);
    let is_resize = |t| sole_producer(g, t, mul_i).is_some_and(|n| matches!(g.nodes[n].op, Op::Resize { .. }));
    let (up, w) = if is_resize(a) { (a, b) } else { (b, a) };
    let resize_i = sole_producer(g, up, mul_i)?;
    let resize = &g.nodes[resize_i];
    let [1, taps, h, wd] = g.shape(up)[..] else { return None };
    if g.shape(w) != [1, taps, h, wd] || g.value(w).is_some() {
        return None;
    }
    let cat_t = resize.input(0)?;
    let [1, ct, sh, sw] = g.shape(cat_t)[..] else { return None };
    let factor = [h.checked_div(sh)?, wd.checked_div(sw)?];
    let geom = resolve::resize(g, resize, g.shape(cat_t)).ok()?;
    let nearest = |ax: usize, f: usize| geom.maps[ax].iter().enumerate().all(|(o, s)| *s == o / f);
    let exact = ct == taps && factor[0] * sh == h && factor[1] * sw == wd;
    if !(exact && nearest(0, 1) && nearest(1, 1) && nearest(2, factor[0]) && nearest(3, factor[1])) {
        return None;
    }
    let cat_i = sole_producer(g, cat_t, resize_i)?;
    let cat = &g.nodes[cat_i];
    let Op::Concat { axis } = cat.op else { return None };
    if resolve::axis(cat, axis, 4).ok()? != 1
        || cat.inputs.len() != taps
        || taps > cgi_stereo_runtime::context::MAX_TAPS
    {
        return None;
    }
    let mut source = None;
    let mut offsets = Vec::with_capacity(taps);
    for t in cat.inputs.iter() {
        let (src, fill, offset) = shifted_source(g, (*t)?, cat_i)?;
        if source.is_some_and(|(s, f): (TensorId, f32)| s != src || f != fill) {
            return None;
        }
        source = Some((src, fill));
        offsets.push(offset);
    }
    let (src, fill) = source?;
    if g.shape(src) != [1, 1, sh, sw] || g.value(src).is_some() {
        return None;
    }
    Some((w, src, ContextAttrs { offsets, fill, factor, keepdims: *keepdims }))
}

/// For a concatenation input `t` (read by node `reader`): the source it is a
/// shifted copy of, the padding value, and the shift `[dy, dx]`: `t[i, j] =
/// src[i + dy, j + dx]` (the fill outside). `t` must be a chain of unit-step
/// slices of one constant Pad of `src`, the same shape as `src`.
fn shifted_source(g: &Graph, t: TensorId, reader: usize) -> Option<(TensorId, f32, [i64; 2])> {
    let shape = g.shape(t).to_vec();
    let mut at = t;
    let mut reader = reader;
    let mut start = [0i64; 2];
    loop {
        let consumers = g.consumers();
        if !consumers[at].contains(&reader) {
            return None;
        }
        let (n_i, n) = g.nodes.iter().enumerate().find(|(_, n)| n.outputs.contains(&at))?;
        let x = n.input(0)?;
        match &n.op {
            Op::Slice { .. } => {
                let s = resolve::slice(g, n, g.shape(x)).ok()?;
                if s.steps.iter().any(|v| *v != 1) || s.starts[0] != 0 || s.starts[1] != 0 {
                    return None;
                }
                start[0] += s.starts[2];
                start[1] += s.starts[3];
            }
            Op::Pad { .. } => {
                let p = resolve::pad(g, n, g.shape(x)).ok()?;
                if p.begin[0] != 0 || p.begin[1] != 0 || g.shape(x) != shape {
                    return None;
                }
                return Some((x, p.value, [start[0] - p.begin[2], start[1] - p.begin[3]]));
            }
            _ => return None,
        }
        (at, reader) = (x, n_i);
    }
}
