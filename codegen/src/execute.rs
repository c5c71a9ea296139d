//! Run a compiled program in-process with the runtime's kernels.
//!
//! The executor makes exactly the calls the generated module makes (same
//! kernels, parameters, element types and arena offsets), so its output is
//! bit-identical to the generated code's on any target where the kernels
//! compute the same f32 arithmetic. Build scripts use it to embed the host's
//! expected output into firmware images; tests use it to check the passes
//! without compiling generated code.

use cgi_stereo_runtime as rt;
use rt::f16;

use crate::compile::Compiled;
use crate::error::{Error, Result};
use crate::lower::{Kernel, Operand};
use crate::passes::precision::Storage;
use crate::weights::Format;

/// A read-only typed view.
#[derive(Clone, Copy)]
enum View<'a> {
    F16(&'a [f16]),
    F32(&'a [f32]),
    I64(&'a [i64]),
    I32(&'a [i32]),
}

/// A mutable typed view.
enum ViewMut<'a> {
    F16(&'a mut [f16]),
    F32(&'a mut [f32]),
    I64(&'a mut [i64]),
}

impl ViewMut<'_> {
    fn probe_data(&self) -> rt::TensorData<'_> {
        match self {
            ViewMut::F16(v) => rt::TensorData::F16(v),
            ViewMut::F32(v) => rt::TensorData::F32(v),
            ViewMut::I64(v) => rt::TensorData::I64(v),
        }
    }
}

fn runtime(e: rt::Error) -> Error {
    Error::Config(format!("execution failed: {e}"))
}

/// What a program is fed with.
#[derive(Clone, Copy)]
enum Feed<'a> {
    /// The stereo contract's two images.
    Images(rt::image::Images<'a>),
    /// A generic graph's input tensors.
    Tensors(&'a [&'a [f32]]),
}

/// Execute `c` on `images`, reporting every tensor to `probe` as the
/// generated `infer_probed` does; returns the disparity (`H * W`).
pub fn run(c: &Compiled, images: rt::image::Images<'_>, probe: &mut dyn rt::Probe) -> Result<Vec<f32>> {
    exec(c, Feed::Images(images), probe).map(|(_, disparity)| disparity)
}

/// Execute a generic graph (see [`crate::GraphIo::Generic`]) on f32 input
/// tensors; returns every graph output as f32, in order.
pub fn run_generic(c: &Compiled, inputs: &[&[f32]], probe: &mut dyn rt::Probe) -> Result<Vec<Vec<f32>>> {
    let p = &c.program;
    let (arena_words, _) = exec(c, Feed::Tensors(inputs), probe)?;
    let arena: &[u8] = bytemuck::cast_slice(&arena_words);
    let shared = rt::arena::Shared::whole(arena);
    p.outputs
        .iter()
        .map(|o| {
            if let Some(v) = c.graph.value(*o) {
                return Ok(v.as_f32());
            }
            let (info, off) = (&p.tensors[*o], c.offsets[*o].unwrap_or(0));
            let n = info.numel();
            let values: Vec<f32> = match info.storage {
                Some(Storage::F32) => shared.get::<f32>(off, n).map_err(runtime)?.to_vec(),
                Some(Storage::F16) => shared.get::<f16>(off, n).map_err(runtime)?.iter().map(|v| v.to_f32()).collect(),
                Some(Storage::I64) => shared.get::<i64>(off, n).map_err(runtime)?.iter().map(|v| *v as f32).collect(),
                None => return Err(Error::Config(format!("output '{}' has no storage", info.name))),
            };
            Ok(values)
        })
        .collect()
}

/// Run every step; returns the arena (as words) and the caller's disparity buffer.
fn exec(c: &Compiled, feed: Feed<'_>, probe: &mut dyn rt::Probe) -> Result<(Vec<u64>, Vec<f32>)> {
    let p = &c.program;
    let mut arena_words = vec![0u64; c.plan.arena_bytes.div_ceil(8)];
    let arena: &mut [u8] = bytemuck::cast_slice_mut(&mut arena_words);
    let blob_bytes = p.weights.pack();
    let mut blob_words = vec![0u64; blob_bytes.len().div_ceil(8)];
    let blob: &mut [u8] = bytemuck::cast_slice_mut(&mut blob_words);
    blob[..blob_bytes.len()].copy_from_slice(&blob_bytes);
    let blob: &[u8] = blob;
    let mut disparity = vec![0f32; c.options.height * c.options.width];
    let views = p.views();

    for step in &p.steps {
        let mut carve_idx = Vec::new();
        let mut ranges = Vec::new();
        for (k, o) in step.outputs.iter().enumerate() {
            if let (Some(off), Some(st), false) = (c.offsets[*o], p.tensors[*o].storage, Some(*o) == p.output) {
                carve_idx.push(k);
                ranges.push((off, p.tensors[*o].numel() * st.bytes()));
            }
        }
        let (shared, carved): (rt::arena::Shared<'_>, Vec<&mut [u8]>) = match ranges.len() {
            0 => (rt::arena::Shared::whole(arena), Vec::new()),
            1 => {
                let (s, [a]) = rt::arena::carve(arena, [ranges[0]]).map_err(runtime)?;
                (s, vec![a])
            }
            2 => {
                let (s, [a, b]) = rt::arena::carve(arena, [ranges[0], ranges[1]]).map_err(runtime)?;
                (s, vec![a, b])
            }
            3 => {
                let (s, [a, b, d]) = rt::arena::carve(arena, [ranges[0], ranges[1], ranges[2]]).map_err(runtime)?;
                (s, vec![a, b, d])
            }
            n => return Err(Error::Config(format!("a step with {n} arena outputs is not supported"))),
        };
        let mut carved = carved.into_iter();
        let disparity_ro: Vec<f32> = if p.output.is_some_and(|o| step.inputs.contains(&Operand::Tensor(o))) {
            disparity.clone()
        } else {
            Vec::new()
        };
        let mut outs: Vec<ViewMut<'_>> = Vec::new();
        let mut disp_slot = Some(&mut disparity[..]);
        for o in &step.outputs {
            let info = &p.tensors[*o];
            if Some(*o) == p.output {
                outs.push(ViewMut::F32(disp_slot.take().ok_or_else(|| Error::Config("output written twice".into()))?));
                continue;
            }
            let bytes = carved.next().ok_or_else(|| Error::Config("missing carved view".into()))?;
            let n = info.numel();
            outs.push(match info.storage {
                Some(Storage::F16) => ViewMut::F16(rt::arena::typed(bytes, n).map_err(runtime)?),
                Some(Storage::F32) => ViewMut::F32(rt::arena::typed(bytes, n).map_err(runtime)?),
                Some(Storage::I64) => ViewMut::I64(rt::arena::typed(bytes, n).map_err(runtime)?),
                None => return Err(Error::Config(format!("tensor '{}' has no storage", info.name))),
            });
        }
        let mut ins: Vec<View<'_>> = Vec::new();
        for op in &step.inputs {
            ins.push(match op {
                Operand::Tensor(t) if Some(*t) == p.output => View::F32(&disparity_ro),
                Operand::Tensor(t) => {
                    let (info, off) = (&p.tensors[*t], c.offsets[*t].unwrap_or(0));
                    let n = info.numel();
                    match info.storage {
                        Some(Storage::F16) => View::F16(shared.get(off, n).map_err(runtime)?),
                        Some(Storage::F32) => View::F32(shared.get(off, n).map_err(runtime)?),
                        Some(Storage::I64) => View::I64(shared.get(off, n).map_err(runtime)?),
                        None => return Err(Error::Config(format!("tensor '{}' has no storage", info.name))),
                    }
                }
                Operand::Weight(w) => {
                    let e = &p.weights.entries[*w];
                    match e.format {
                        Format::F16 => View::F16(rt::arena::blob(blob, e.offset, e.len()).map_err(runtime)?),
                        Format::F32 => View::F32(rt::arena::blob(blob, e.offset, e.len()).map_err(runtime)?),
                        Format::I32 => View::I32(rt::arena::blob(blob, e.offset, e.len()).map_err(runtime)?),
                    }
                }
            });
        }
        let lut: &[f32] = rt::arena::blob(blob, p.weights.entries[p.rgb_lut].offset, 768).map_err(runtime)?;
        dispatch(&step.kernel, &ins, &mut outs, feed, lut)
            .map_err(|e| Error::Config(format!("step {}: {e}", step.node)))?;
        for (o, view) in step.outputs.iter().zip(&outs).filter(|(o, _)| !p.tensors[**o].scratch) {
            for t in std::iter::once(o).chain(views.get(o).into_iter().flatten()) {
                probe.tensor(&p.tensors[*t].name, &p.tensors[*t].shape, view.probe_data());
            }
        }
    }
    Ok((arena_words, disparity))
}

/// Call a float-to-float kernel `$f(&$p, x, y)` for every storage combination.
macro_rules! float_xy {
    ($f:path, $p:expr, $x:expr, $y:expr) => {
        match ($x, $y) {
            (View::F16(x), ViewMut::F16(y)) => $f($p, x, y),
            (View::F16(x), ViewMut::F32(y)) => $f($p, x, y),
            (View::F32(x), ViewMut::F16(y)) => $f($p, x, y),
            (View::F32(x), ViewMut::F32(y)) => $f($p, x, y),
            (View::I64(x), ViewMut::F16(y)) => $f($p, x, y),
            (View::I64(x), ViewMut::F32(y)) => $f($p, x, y),
            (View::F16(x), ViewMut::I64(y)) => $f($p, x, y),
            (View::F32(x), ViewMut::I64(y)) => $f($p, x, y),
            (View::I64(x), ViewMut::I64(y)) => $f($p, x, y),
            _ => Err(rt::Error::Shape { kernel: "executor: element types" }),
        }
    };
}

fn dispatch(
    k: &Kernel,
    ins: &[View<'_>],
    outs: &mut [ViewMut<'_>],
    feed: Feed<'_>,
    lut: &[f32],
) -> std::result::Result<(), rt::Error> {
    let bad = rt::Error::Shape { kernel: "executor: operands" };
    let x = ins.first().copied();
    let (y, rest) = outs.split_first_mut().ok_or(bad)?;
    match k {
        Kernel::Input { index, h, w } => match (feed, y) {
            (Feed::Images(images), ViewMut::F16(y)) => rt::image::convert(&images, *index, *h, *w, lut, y),
            (Feed::Images(images), ViewMut::F32(y)) => rt::image::convert(&images, *index, *h, *w, lut, y),
            _ => Err(bad),
        },
        Kernel::Tensor { index, len } => {
            let Feed::Tensors(inputs) = feed else { return Err(bad) };
            let x = inputs.get(*index).ok_or(bad)?;
            let p = rt::elementwise::Unary { op: rt::elementwise::UnaryOp::Cast, len: *len };
            float_xy!(rt::elementwise::unary, &p, View::F32(x), y)
        }
        Kernel::Conv(_) | Kernel::ConvTranspose(_) | Kernel::Winograd(_) => {
            let b = match ins.get(2) {
                Some(View::F32(b)) => Some(*b),
                None => None,
                _ => return Err(bad),
            };
            let mut work = match rest.first_mut() {
                Some(ViewMut::F32(w)) => Some(w),
                _ => None,
            };
            macro_rules! go {
                ($x:expr, $w:expr, $y:expr) => {
                    match (k, work.as_deref_mut()) {
                        (Kernel::ConvTranspose(p), _) => rt::conv::conv_transpose(p, $x, $w, b, $y),
                        (Kernel::Conv(p), _) => rt::conv::conv(p, $x, $w, b, $y),
                        (Kernel::Winograd(p), Some(work)) => {
                            rt::conv::winograd::winograd_par(&rt::Sequential, p, $x, $w, b, $y, work)
                        }
                        _ => Err(bad),
                    }
                };
            }
            // The combinations lowering produces: fp16 weights with either
            // storage on each side (mixed precision), and f32 weights only in
            // the all-f32 reference build. Each arm is a full copy of the
            // convolution kernels, so the three that never occur are left out.
            match (x.ok_or(bad)?, ins.get(1).copied().ok_or(bad)?, y) {
                (View::F16(x), View::F16(w), ViewMut::F16(y)) => go!(x, w, y),
                (View::F16(x), View::F16(w), ViewMut::F32(y)) => go!(x, w, y),
                (View::F32(x), View::F16(w), ViewMut::F16(y)) => go!(x, w, y),
                (View::F32(x), View::F16(w), ViewMut::F32(y)) => go!(x, w, y),
                (View::F32(x), View::F32(w), ViewMut::F32(y)) => go!(x, w, y),
                _ => Err(rt::Error::Shape { kernel: "executor: f32 weights outside the all-f32 build" }),
            }
        }
        Kernel::Binary(p) => {
            macro_rules! go {
                ($a:expr, $y:expr) => {
                    match ins.get(1).copied().ok_or(bad)? {
                        View::F16(b) => rt::elementwise::binary(p, $a, b, $y),
                        View::F32(b) => rt::elementwise::binary(p, $a, b, $y),
                        View::I64(b) => rt::elementwise::binary(p, $a, b, $y),
                        View::I32(_) => Err(bad),
                    }
                };
            }
            match (x.ok_or(bad)?, y) {
                (View::F16(a), ViewMut::F16(y)) => go!(a, y),
                (View::F16(a), ViewMut::F32(y)) => go!(a, y),
                (View::F32(a), ViewMut::F16(y)) => go!(a, y),
                (View::F32(a), ViewMut::F32(y)) => go!(a, y),
                (View::I64(a), ViewMut::F16(y)) => go!(a, y),
                (View::I64(a), ViewMut::F32(y)) => go!(a, y),
                (View::I64(a), ViewMut::I64(y)) => go!(a, y),
                (View::F16(a), ViewMut::I64(y)) => go!(a, y),
                (View::F32(a), ViewMut::I64(y)) => go!(a, y),
                _ => Err(bad),
            }
        }
        Kernel::ContextUpsample(p) => {
            macro_rules! go {
                ($w:expr, $y:expr) => {
                    match ins.get(1).copied().ok_or(bad)? {
                        View::F16(s) => rt::context::context_upsample(p, $w, s, $y),
                        View::F32(s) => rt::context::context_upsample(p, $w, s, $y),
                        _ => Err(bad),
                    }
                };
            }
            match (x.ok_or(bad)?, y) {
                (View::F16(w), ViewMut::F16(y)) => go!(w, y),
                (View::F16(w), ViewMut::F32(y)) => go!(w, y),
                (View::F32(w), ViewMut::F16(y)) => go!(w, y),
                (View::F32(w), ViewMut::F32(y)) => go!(w, y),
                _ => Err(bad),
            }
        }
        Kernel::Unary(p) => float_xy!(rt::elementwise::unary, p, x.ok_or(bad)?, y),
        Kernel::TopKRegression(p) => float_xy!(rt::topk::regression, p, x.ok_or(bad)?, y),
        Kernel::Reduce(p) => float_xy!(rt::reduce::reduce, p, x.ok_or(bad)?, y),
        Kernel::Softmax(p) => float_xy!(rt::softmax::softmax, p, x.ok_or(bad)?, y),
        Kernel::Place(p) => float_xy!(rt::layout::place, p, x.ok_or(bad)?, y),
        Kernel::Strided(p) => float_xy!(rt::layout::strided, p, x.ok_or(bad)?, y),
        Kernel::Pad(p) => float_xy!(rt::layout::pad, p, x.ok_or(bad)?, y),
        Kernel::TopK(p) => {
            let Some(ViewMut::I64(idx)) = rest.first_mut() else { return Err(bad) };
            match (x.ok_or(bad)?, y) {
                (View::F16(x), ViewMut::F16(v)) => rt::topk::topk(p, x, v, idx),
                (View::F16(x), ViewMut::F32(v)) => rt::topk::topk(p, x, v, idx),
                (View::F32(x), ViewMut::F16(v)) => rt::topk::topk(p, x, v, idx),
                (View::F32(x), ViewMut::F32(v)) => rt::topk::topk(p, x, v, idx),
                (View::I64(x), ViewMut::I64(v)) => rt::topk::topk(p, x, v, idx),
                _ => Err(bad),
            }
        }
        Kernel::Select(p) => {
            let (c, a, b) = (x.ok_or(bad)?, ins.get(1).copied().ok_or(bad)?, ins.get(2).copied().ok_or(bad)?);
            let as32 = |v: View<'_>| -> Option<Vec<f32>> {
                Some(match v {
                    View::F16(s) => s.iter().map(|v| v.to_f32()).collect(),
                    View::F32(s) => s.to_vec(),
                    View::I64(s) => s.iter().map(|v| *v as f32).collect(),
                    View::I32(_) => return None,
                })
            };
            // Widening to f32 is exact for fp16, f32 and the integers a select
            // meets (flags, indices below 2^24), so this equals the direct call.
            let (c, a, b) = (as32(c).ok_or(bad)?, as32(a).ok_or(bad)?, as32(b).ok_or(bad)?);
            match y {
                ViewMut::F16(y) => rt::elementwise::select(p, &c, &a, &b, y),
                ViewMut::F32(y) => rt::elementwise::select(p, &c, &a, &b, y),
                ViewMut::I64(y) => rt::elementwise::select(p, &c, &a, &b, y),
            }
        }
        Kernel::Gather(p) => {
            let Some(View::I32(table)) = ins.get(1).copied() else { return Err(bad) };
            match (x.ok_or(bad)?, y) {
                (View::F16(x), ViewMut::F16(y)) => rt::layout::gather(p, x, table, y),
                (View::F16(x), ViewMut::F32(y)) => rt::layout::gather(p, x, table, y),
                (View::F32(x), ViewMut::F16(y)) => rt::layout::gather(p, x, table, y),
                (View::F32(x), ViewMut::F32(y)) => rt::layout::gather(p, x, table, y),
                (View::I64(x), ViewMut::I64(y)) => rt::layout::gather(p, x, table, y),
                _ => Err(bad),
            }
        }
        Kernel::ConvPair(p) => {
            let [x, wa, View::F32(ba), wb, View::F32(bb)] = ins[..] else { return Err(bad) };
            let [work] = rest else { return Err(bad) };
            let seq = &rt::Sequential;
            match (x, wa, wb, y, work) {
                (View::F16(x), View::F16(wa), View::F16(wb), ViewMut::F16(y), ViewMut::F16(work)) => {
                    rt::pair::conv_pair_par(seq, p, x, (wa, ba), (wb, bb), y, work)
                }
                (View::F32(x), View::F32(wa), View::F32(wb), ViewMut::F32(y), ViewMut::F32(work)) => {
                    rt::pair::conv_pair_par(seq, p, x, (wa, ba), (wb, bb), y, work)
                }
                _ => Err(bad),
            }
        }
        Kernel::Cgf(p) => {
            let [x, c, wa, View::F32(ba), wg, View::F32(bg), wy, View::F32(by)] = ins[..] else { return Err(bad) };
            let (work, wwork) = match rest {
                [work] => (work, &mut [][..]),
                [work, ViewMut::F32(wwork)] => (work, &mut wwork[..]),
                _ => return Err(bad),
            };
            let seq = &rt::Sequential;
            match (x, c, wa, wg, wy, y, work) {
                (
                    View::F16(x),
                    View::F16(c),
                    View::F16(wa),
                    View::F16(wg),
                    View::F16(wy),
                    ViewMut::F16(y),
                    ViewMut::F16(work),
                ) => rt::cgf::cgf_par(seq, p, x, c, (wa, ba), (wg, bg), (wy, by), y, work, wwork),
                (
                    View::F32(x),
                    View::F32(c),
                    View::F32(wa),
                    View::F32(wg),
                    View::F32(wy),
                    ViewMut::F32(y),
                    ViewMut::F32(work),
                ) => rt::cgf::cgf_par(seq, p, x, c, (wa, ba), (wg, bg), (wy, by), y, work, wwork),
                _ => Err(bad),
            }
        }
        Kernel::Afv(p) => {
            let [l, r, a, sw, View::F32(sb), aw, View::F32(ab), ref next @ ..] = ins[..] else { return Err(bad) };
            let next_b = match next {
                [_, View::F32(b)] => Some(*b),
                [] => None,
                _ => return Err(bad),
            };
            let [ViewMut::F32(norms), work] = rest else { return Err(bad) };
            macro_rules! go {
                ($e:ident, $y:expr, $work:expr) => {{
                    let (View::$e(l), View::$e(r), View::$e(a)) = (l, r, a) else { return Err(bad) };
                    match (sw, aw, next.first()) {
                        (View::F16(sw), View::F16(aw), nw) => {
                            let nw = match (nw, next_b) {
                                (Some(View::F16(w)), Some(b)) => Some((*w, b)),
                                (None, None) => None,
                                _ => return Err(bad),
                            };
                            rt::afv::afv_par(&rt::Sequential, p, l, r, a, (sw, sb), (aw, ab), nw, $y, norms, $work)
                        }
                        (View::F32(sw), View::F32(aw), nw) => {
                            let nw = match (nw, next_b) {
                                (Some(View::F32(w)), Some(b)) => Some((*w, b)),
                                (None, None) => None,
                                _ => return Err(bad),
                            };
                            rt::afv::afv_par(&rt::Sequential, p, l, r, a, (sw, sb), (aw, ab), nw, $y, norms, $work)
                        }
                        _ => Err(bad),
                    }
                }};
            }
            match (y, work) {
                (ViewMut::F16(y), ViewMut::F16(work)) => go!(F16, y, work),
                (ViewMut::F32(y), ViewMut::F32(work)) => go!(F32, y, work),
                _ => Err(bad),
            }
        }
        Kernel::Resize(p) => {
            let Some(View::I32(table)) = ins.get(1).copied() else { return Err(bad) };
            match (x.ok_or(bad)?, y) {
                (View::F16(x), ViewMut::F16(y)) => rt::resize::resize_nearest(p, x, table, y),
                (View::F16(x), ViewMut::F32(y)) => rt::resize::resize_nearest(p, x, table, y),
                (View::F32(x), ViewMut::F16(y)) => rt::resize::resize_nearest(p, x, table, y),
                (View::F32(x), ViewMut::F32(y)) => rt::resize::resize_nearest(p, x, table, y),
                _ => Err(bad),
            }
        }
    }
}
