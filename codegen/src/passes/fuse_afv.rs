//! Fuse the Attention Feature Volume into one [`Op::Afv`] node.
//!
//! The pattern is matched on graph structure (operators, shapes and
//! constants), never on names. Anchored at the aggregation, a 3D convolution
//! with kernel depth 1 and "same" padding, it is:
//!
//! ```text
//! agg( stem( Concat_d( ReduceMean_c( Ln * Slice_d(Pad(Rn)) ) ) ) * attention )
//! Ln = L / (ReduceL2_c(L) + eps),  Rn = R / (ReduceL2_c(R) + eps)
//! ```
//!
//! where `stem` is a 3D convolution from 1 channel with "same" padding, the
//! Concat stacks `D` planes along disparity (through Unsqueeze / Reshape
//! views), `Pad` only pads the width at its start with zeros, and `Slice_d`
//! reads the padded right features shifted by exactly `d` for level `d`; the
//! attention is `[1, cs, 1, H, W]`. Multiplications and additions match in
//! either operand order. This is the form `tools/` exports (the authors'
//! `build_norm_correlation_volume`, written with pad and slices instead of
//! in-place writes). Every intermediate must be read only inside the block;
//! otherwise the graph is left as it is (and runs unfused).
//!
//! When the aggregated volume's only reader is another 3D convolution (the
//! hourglass's first, strided one) with unit dilation along disparity, that
//! convolution joins the node and is streamed with it, so the volume itself
//! never exists.

use std::collections::HashSet;

use super::conv_bias;
use crate::error::Result;
use crate::ir::{AfvAttrs, BinaryOp, ConvAttrs, Graph, Node, Op, ReduceOp, TensorId};
use crate::resolve;

/// Run the pass; returns how many blocks were fused.
pub fn run(g: &mut Graph) -> Result<usize> {
    let mut fused = 0;
    let mut i = 0;
    while i < g.nodes.len() {
        match Matcher::new(g).block(i) {
            Some(m) => {
                apply(g, i, m);
                fused += 1;
                i = 0;
            }
            None => i += 1,
        }
    }
    Ok(fused)
}

/// A matched block.
struct Block {
    /// Nodes replaced by the fused node (the anchor excluded).
    region: HashSet<usize>,
    left: TensorId,
    right: TensorId,
    attention: TensorId,
    stem: usize,
    /// The consumer convolution streamed with the block.
    next: Option<usize>,
    levels: usize,
    eps: f32,
}

struct Matcher<'a> {
    g: &'a Graph,
    producers: Vec<Option<usize>>,
    region: HashSet<usize>,
}

/// Shape `[1, c, ..]` of a runtime tensor, or `None` for a constant.
fn runtime_shape(g: &Graph, t: TensorId) -> Option<&[usize]> {
    g.value(t).is_none().then(|| g.shape(t))
}

impl<'a> Matcher<'a> {
    fn new(g: &'a Graph) -> Self {
        Matcher { g, producers: g.producers(), region: HashSet::new() }
    }

    /// The node producing `t` (added to the region).
    fn take(&mut self, t: TensorId) -> Option<&'a Node> {
        let p = self.producers[t]?;
        self.region.insert(p);
        Some(&self.g.nodes[p])
    }

    /// The node producing `t`, looking through views (all added to the region).
    fn take_through_views(&mut self, mut t: TensorId) -> Option<&'a Node> {
        loop {
            let n = self.take(t)?;
            if !n.op.is_view() {
                return Some(n);
            }
            t = n.input(0)?;
        }
    }

    /// Convolution attributes with unit strides and dilations, one group and
    /// "same" padding on every axis (kernel depth 1 for `depth_one`).
    fn same_conv(&self, node: &Node, depth_one: bool) -> Option<ConvAttrs> {
        let Op::Conv(a) = &node.op else { return None };
        let (x, w) = (self.g.shape(node.input(0)?), self.g.shape(node.input(1)?));
        let geom = resolve::conv(node, a, x, w, false).ok()?;
        let odd = geom.kernel.iter().all(|k| k % 2 == 1);
        let same =
            geom.kernel.iter().zip(&geom.pad_begin).zip(&geom.pad_end).all(|((k, b), e)| *b == k / 2 && *e == k / 2);
        let unit = geom.strides.iter().chain(&geom.dilations).all(|v| *v == 1);
        let ok = geom.input.len() == 3 && geom.batch == 1 && geom.groups == 1 && odd && same && unit;
        (ok && (!depth_one || geom.kernel[0] == 1) && self.g.value(node.input(1)?).is_some()).then(|| a.clone())
    }

    /// The aggregation's only reader, when it is a 3D convolution of its
    /// output with unit dilation along disparity and constant weights.
    fn consumer(&self, anchor: usize, consumers: &[Vec<usize>]) -> Option<usize> {
        let out = *self.g.nodes[anchor].outputs.first()?;
        let [c] = consumers[out][..] else { return None };
        let n = &self.g.nodes[c];
        let Op::Conv(a) = &n.op else { return None };
        let (x, w) = (self.g.shape(n.input(0)?), self.g.shape(n.input(1)?));
        let geom = resolve::conv(n, a, x, w, false).ok()?;
        let ok = n.input(0)? == out
            && !self.g.is_output(out)
            && geom.input.len() == 3
            && geom.batch == 1
            && geom.dilations[0] == 1
            && self.g.value(n.input(1)?).is_some();
        ok.then_some(c)
    }

    /// `x / (ReduceL2_c(x) + eps)`: returns `(x, eps)`.
    fn normalised(&mut self, t: TensorId) -> Option<(TensorId, f32)> {
        let div = self.take(t)?;
        if div.op != Op::Binary(BinaryOp::Div) {
            return None;
        }
        let (x, den) = (div.input(0)?, div.input(1)?);
        let add = self.take(den)?;
        if add.op != Op::Binary(BinaryOp::Add) {
            return None;
        }
        let (a, b) = (add.input(0)?, add.input(1)?);
        let (norm, eps) = if self.g.value(b).is_some() { (a, b) } else { (b, a) };
        let eps = match self.g.value(eps) {
            Some(v) if v.shape.iter().product::<usize>() == 1 => *v.as_f32().first()?,
            _ => return None,
        };
        let l2 = self.take(norm)?;
        let shape = runtime_shape(self.g, x)?;
        let over_channels = resolve::reduce_axes(self.g, l2, shape.len()).ok()? == [1];
        let is_l2 = matches!(l2.op, Op::Reduce { op: ReduceOp::L2, keepdims: true, .. });
        (is_l2 && over_channels && l2.input(0)? == x && shape.len() == 4 && shape[0] == 1).then_some((x, eps))
    }

    /// Level `d` of the correlation: `ReduceMean_c(Ln * Slice(Pad(Rn)))`
    /// with the slice shifted by exactly `d`; returns `(Ln, Rn)`.
    fn level(&mut self, t: TensorId, d: usize) -> Option<(TensorId, TensorId)> {
        let mean = self.take_through_views(t)?;
        let Op::Reduce { op: ReduceOp::Mean, .. } = mean.op else { return None };
        let prod = mean.input(0)?;
        let x = runtime_shape(self.g, prod)?.to_vec();
        if x.len() != 4 || resolve::reduce_axes(self.g, mean, 4).ok()? != [1] {
            return None;
        }
        let mul = self.take(prod)?;
        if mul.op != Op::Binary(BinaryOp::Mul) {
            return None;
        }
        let (a, b) = (mul.input(0)?, mul.input(1)?);
        let is_slice = |t: TensorId| self.producers[t].is_some_and(|p| matches!(self.g.nodes[p].op, Op::Slice { .. }));
        let (ln, sliced) = if is_slice(b) { (a, b) } else { (b, a) };
        if self.g.shape(ln) != x || self.g.shape(sliced) != x {
            return None;
        }
        let slice = self.take(sliced)?;
        let padded = slice.input(0)?;
        let ps = self.g.shape(padded).to_vec();
        let pad = self.take(padded)?;
        let rn = pad.input(0)?;
        // Everything below indexes four axes.
        if ps.len() != 4 || self.g.shape(rn) != x {
            return None;
        }
        let sg = resolve::slice(self.g, slice, &ps).ok()?;
        let pg = resolve::pad(self.g, pad, self.g.shape(rn)).ok()?;
        if sg.starts.len() != 4 || sg.steps.len() != 4 || pg.begin.len() != 4 || pg.out_shape.len() != 4 {
            return None;
        }
        let only_width = sg.steps.iter().all(|s| *s == 1) && sg.starts[..3].iter().all(|s| *s == 0);
        let width_start_only = pg.begin[..3].iter().all(|b| *b == 0) && pg.value == 0.0 && pg.out_shape[..3] == x[..3];
        let shift = pg.begin[3] - sg.starts[3];
        (only_width && width_start_only && shift == d as i64).then_some((ln, rn))
    }

    /// Match the block anchored at node `anchor` (the aggregation).
    fn block(mut self, anchor: usize) -> Option<Block> {
        let g = self.g;
        let agg = &g.nodes[anchor];
        self.same_conv(agg, true)?;
        let attended = agg.input(0)?;
        let [1, cs, levels, h, w] = *runtime_shape(g, attended)? else { return None };
        let mul = self.take(attended)?;
        if mul.op != Op::Binary(BinaryOp::Mul) {
            return None;
        }
        let is_conv = |t: TensorId| self.producers[t].is_some_and(|p| matches!(g.nodes[p].op, Op::Conv(_)));
        let (a, b) = (mul.input(0)?, mul.input(1)?);
        let (volume, attention) = if is_conv(a) && g.shape(a) == [1, cs, levels, h, w] { (a, b) } else { (b, a) };
        if runtime_shape(g, attention)? != [1, cs, 1, h, w] || g.shape(volume) != [1, cs, levels, h, w] {
            return None;
        }
        let stem_node = self.take(volume)?;
        let stem = self.producers[volume]?;
        self.same_conv(stem_node, false)?;
        let corr = stem_node.input(0)?;
        if g.shape(corr) != [1, 1, levels, h, w] {
            return None;
        }
        let concat = self.take_through_views(corr)?;
        let Op::Concat { axis } = concat.op else { return None };
        let cs_shape = g.shape(*concat.outputs.first()?);
        let ax = resolve::axis(concat, axis, cs_shape.len()).ok()?;
        let planes_in_order = cs_shape[..ax].iter().product::<usize>() == 1
            && concat.inputs.len() == levels
            && concat.inputs.iter().all(|t| t.is_some_and(|t| g.tensor(t).numel() == h * w));
        if !planes_in_order {
            return None;
        }
        let mut pair = None;
        for (d, t) in concat.inputs.iter().enumerate() {
            let lr = self.level((*t)?, d)?;
            if *pair.get_or_insert(lr) != lr {
                return None;
            }
        }
        let (ln, rn) = pair?;
        let (left, eps_l) = self.normalised(ln)?;
        let (right, eps_r) = self.normalised(rn)?;
        if eps_l != eps_r || g.shape(left) != g.shape(right) || g.shape(left)[2..] != [h, w] {
            return None;
        }
        // Every intermediate is read only inside the block.
        let consumers = g.consumers();
        let mut inside = self.region.clone();
        inside.insert(anchor);
        for n in &self.region {
            for o in &g.nodes[*n].outputs {
                if g.is_output(*o) || consumers[*o].iter().any(|c| !inside.contains(c)) {
                    return None;
                }
            }
        }
        let next = self.consumer(anchor, &consumers);
        Some(Block { region: self.region, left, right, attention, stem, next, levels, eps: eps_l })
    }
}

/// Replace the matched block by one node at the place of its last node (the
/// aggregation, or the consumer streamed with it).
fn apply(g: &mut Graph, anchor: usize, mut m: Block) {
    let (Op::Conv(stem), Op::Conv(agg)) = (g.nodes[m.stem].op.clone(), g.nodes[anchor].op.clone()) else { return };
    let (Some(sw), Some(aw)) = (g.nodes[m.stem].input(1), g.nodes[anchor].input(1)) else { return };
    let (Some(sb), Some(ab)) = (conv_bias(g, m.stem), conv_bias(g, anchor)) else { return };
    let mut inputs = vec![m.left, m.right, m.attention, sw, sb, aw, ab];
    let mut next = None;
    let mut at = anchor;
    if let Some(c) = m.next {
        let (Op::Conv(a), Some(nw), Some(nb)) = (g.nodes[c].op.clone(), g.nodes[c].input(1), conv_bias(g, c)) else {
            return;
        };
        inputs.extend([nw, nb]);
        next = Some(a);
        m.region.insert(anchor);
        at = c;
    }
    let node = &mut g.nodes[at];
    node.op = Op::Afv(Box::new(AfvAttrs { levels: m.levels, eps: m.eps, stem, agg, next }));
    node.op_type = "AttentionFeatureVolume".into();
    node.inputs = inputs.into_iter().map(Some).collect();
    let mut k = 0;
    g.nodes.retain(|_| {
        k += 1;
        !m.region.contains(&(k - 1))
    });
}
