//! Lowering: the optimised graph to a program of runtime kernel calls.
//!
//! Every node becomes one step (a Concat becomes one placement step per
//! input, a transposed convolution computed by phases two; views become no
//! step at all and share their source's buffer). Each
//! step carries the runtime's own parameter struct, so the lengths the
//! generator plans are checked by the same `const fn check` the kernel uses.

use cgi_stereo_runtime as rt;
use rt::conv::winograd::Winograd;
use rt::shape::MAX_RANK;

use crate::error::{Diagnostic, Diagnostics, Result};
use crate::ir::{BinaryOp, CompareOp, Graph, Node, Op, TensorId, UnaryOp};
use crate::passes::precision::Storage;
use crate::resolve;
use crate::weights::{ConvBlocking, Format, Weights};
use phases::PhaseSplit;

mod phases;

/// A kernel input: a runtime tensor or a blob entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operand {
    /// A runtime tensor (its alias root's buffer).
    Tensor(TensorId),
    /// A weight blob entry.
    Weight(usize),
}

/// The kernel a step calls, with its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum Kernel {
    /// Convert graph input `index` (left = 0, right = 1) from the caller's
    /// image into the arena.
    Input {
        /// Which image.
        index: usize,
        /// Image height.
        h: usize,
        /// Image width.
        w: usize,
    },
    /// Copy graph input `index` (a generic graph's f32 tensor) into the arena.
    Tensor {
        /// Which input.
        index: usize,
        /// Elements.
        len: usize,
    },
    /// Convolution.
    Conv(rt::conv::Conv),
    /// Transposed convolution.
    ConvTranspose(rt::conv::Conv),
    /// Broadcasting binary op.
    Binary(rt::elementwise::Binary),
    /// Top-k disparity regression.
    TopKRegression(rt::topk::TopKRegression),
    /// Context-Geometry Fusion, one disparity level at a time.
    Cgf(Box<rt::cgf::Cgf>),
    /// Context upsampling (weights, source -> weighted sum).
    ContextUpsample(rt::context::ContextUpsample),
    /// Unary op or cast.
    Unary(rt::elementwise::Unary),
    /// Reduction.
    Reduce(rt::reduce::Reduce),
    /// Softmax.
    Softmax(rt::softmax::Softmax),
    /// Top-k (values and indices).
    TopK(rt::topk::TopK),
    /// Nearest resize (index table in the blob).
    Resize(rt::resize::Resize),
    /// One input of a concatenation.
    Place(rt::layout::Place),
    /// Slice / Transpose / Expand.
    Strided(rt::layout::Strided),
    /// Constant pad.
    Pad(rt::layout::Pad),
    /// Gather with constant indices (index table in the blob).
    Gather(rt::layout::Gather),
    /// Broadcasting select (Where).
    Select(rt::elementwise::Select),
    /// The fused Attention Feature Volume (outputs: the volume, then its f32
    /// and activation-typed work buffers).
    Afv(Box<rt::afv::Afv>),
    /// Two 2D convolutions streamed over rows (outputs: the second's output,
    /// then the work buffer).
    ConvPair(Box<rt::pair::ConvPair>),
    /// A 3x3 (or `kd`x3x3) convolution of stride 1 by F(2x2, 3x3) (outputs:
    /// the convolution's, then the f32 work buffer).
    Winograd(Winograd),
}

impl Kernel {
    /// Short name for tables.
    pub fn name(&self) -> &'static str {
        match self {
            Kernel::Input { .. } | Kernel::Tensor { .. } => "input",
            Kernel::Conv(_) => "conv",
            Kernel::ConvTranspose(_) => "conv_transpose",
            Kernel::Binary(_) => "binary",
            Kernel::ContextUpsample(_) => "context_upsample",
            Kernel::Cgf(_) => "cgf",
            Kernel::TopKRegression(_) => "topk_regression",
            Kernel::Unary(_) => "unary",
            Kernel::Reduce(_) => "reduce",
            Kernel::Softmax(_) => "softmax",
            Kernel::TopK(_) => "topk",
            Kernel::Resize(_) => "resize",
            Kernel::Place(_) => "place",
            Kernel::Strided(_) => "strided",
            Kernel::Pad(_) => "pad",
            Kernel::Gather(_) => "gather",
            Kernel::Select(_) => "select",
            Kernel::Afv(_) => "afv",
            Kernel::ConvPair(_) => "conv_pair",
            Kernel::Winograd(_) => "winograd",
        }
    }

    /// Multiply-accumulates (convolutions only, by the `totals:` contract).
    pub fn macs(&self) -> u64 {
        match self {
            Kernel::Conv(p) => p.macs(false) as u64,
            Kernel::ConvTranspose(p) => p.macs(true) as u64,
            Kernel::Afv(p) => p.macs() as u64,
            Kernel::ConvPair(p) => p.macs() as u64,
            Kernel::Winograd(p) => p.macs() as u64,
            Kernel::Cgf(p) => p.macs() as u64,
            _ => 0,
        }
    }
}

/// One kernel call.
#[derive(Debug, Clone)]
pub struct Step {
    /// ONNX node name (or `input:<name>`).
    pub node: String,
    /// ONNX operator.
    pub op_type: String,
    /// Kernel and parameters.
    pub kernel: Kernel,
    /// Inputs in kernel argument order (weights included).
    pub inputs: Vec<Operand>,
    /// Output tensors (alias roots).
    pub outputs: Vec<TensorId>,
    /// The model's multiply-accumulates this step computes (by the `totals:`
    /// contract; the kernel's own count except for a transposed convolution
    /// computed by phases).
    pub macs: u64,
}

/// Facts about a runtime tensor the later stages need.
#[derive(Debug, Clone)]
pub struct TensorInfo {
    /// ONNX name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Storage type (`None` for constants).
    pub storage: Option<Storage>,
    /// A kernel's work buffer (not a graph tensor: never probed).
    pub scratch: bool,
}

impl TensorInfo {
    /// Elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// A lowered model.
#[derive(Debug, Clone)]
pub struct Program {
    /// Steps in execution order.
    pub steps: Vec<Step>,
    /// Every tensor of the graph, by id.
    pub tensors: Vec<TensorInfo>,
    /// The weight blob.
    pub weights: Weights,
    /// Alias root of every tensor.
    pub roots: Vec<TensorId>,
    /// Root of the disparity output (written into the caller's buffer); `None`
    /// for a generic graph, whose outputs all stay in the arena.
    pub output: Option<TensorId>,
    /// Alias roots of the graph outputs, in order.
    pub outputs: Vec<TensorId>,
    /// Blob entry of the RGB8 lookup table.
    pub rgb_lut: usize,
    /// Tensors whose buffer is a slice of another's, by tensor id: `(container,
    /// byte offset)`. Set by [`crate::plan::choose_in_place`]: a concat input
    /// written straight into its place in the concatenation, so nothing copies it.
    pub within: Vec<Option<(TensorId, usize)>>,
    /// Concat inputs that may be written in place (see [`in_place_concat`]):
    /// `input -> (concatenation, byte offset)`. Lowering still emits their copy steps.
    pub in_place_candidates: std::collections::HashMap<TensorId, (TensorId, usize)>,
}

impl Program {
    /// Tensors sharing a step output's buffer (views: Reshape, Squeeze, ...),
    /// by that output; probes report them with the output.
    pub fn views(&self) -> std::collections::HashMap<TensorId, Vec<TensorId>> {
        let written: std::collections::HashSet<TensorId> =
            self.steps.iter().flat_map(|s| s.outputs.iter().copied()).collect();
        let mut views: std::collections::HashMap<TensorId, Vec<TensorId>> = std::collections::HashMap::new();
        for (t, info) in self.tensors.iter().enumerate() {
            if info.storage.is_some() && self.roots[t] != t && !written.contains(&t) {
                views.entry(self.roots[t]).or_default().push(t);
            }
        }
        views
    }
}

/// Input normalisation (per channel, on [0, 1] values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalisation {
    /// Mean.
    pub mean: [f32; 3],
    /// Standard deviation.
    pub std: [f32; 3],
}

impl Default for Normalisation {
    /// ImageNet statistics, as CGI-Stereo is trained with.
    fn default() -> Self {
        Normalisation { mean: [0.485, 0.456, 0.406], std: [0.229, 0.224, 0.225] }
    }
}

/// Lower `g` (after the passes) with the given storage types.
/// `weight_format` is the storage of convolution weights (fp16, or f32 for the reference build).
/// `generic` lowers a generic graph (tensor inputs, every output in the arena).
/// `threads` is the most tasks the kernel is meant to run with: each streamed
/// pair and Winograd convolution gets work memory for that many bands of rows
/// at once; `winograd` computes the convolutions it applies to that way.
pub fn lower(
    g: &Graph,
    storage: &[Option<Storage>],
    norm: Normalisation,
    weight_format: Format,
    generic: bool,
    (threads, winograd): (usize, bool),
) -> Result<Program> {
    let mut diags = Diagnostics::default();
    let roots = g.alias_roots();
    let tensors: Vec<TensorInfo> = g
        .tensors
        .iter()
        .enumerate()
        .map(|(i, t)| TensorInfo {
            name: t.name.clone(),
            shape: t.shape.clone().unwrap_or_default(),
            storage: storage[i],
            scratch: false,
        })
        .collect();
    let mut weights = Weights::default();
    let lut = (0..768).map(|i| (((i % 256) as f32 / 255.0 - norm.mean[i / 256]) / norm.std[i / 256]) as f64).collect();
    let rgb_lut = weights.table("input normalisation lookup (RGB8)".into(), Format::F32, lut);
    let mut steps = Vec::new();
    for input in &g.inputs {
        let s = g.shape(input.tensor);
        let index = steps.len();
        let kernel = if generic {
            Kernel::Tensor { index, len: s.iter().product() }
        } else {
            Kernel::Input { index, h: s[2], w: s[3] }
        };
        steps.push(Step {
            node: format!("input:{}", g.tensor(input.tensor).name),
            op_type: "Input".into(),
            kernel,
            inputs: vec![],
            outputs: vec![input.tensor],
            macs: 0,
        });
    }
    let disparity = (!generic).then(|| g.outputs.first().map(|o| roots[*o])).flatten();
    let in_place = in_place_concat(g, &roots, storage, disparity);
    let mut ctx = Ctx {
        g,
        roots: &roots,
        weights: &mut weights,
        weight_format,
        storage,
        bands: threads,
        winograd,
        scratch: Vec::new(),
    };
    for node in &g.nodes {
        if node.op.is_view() {
            continue;
        }
        if let Some(mut s) = diags.take(ctx.node(node)) {
            steps.append(&mut s);
        }
    }
    let scratch = std::mem::take(&mut ctx.scratch);
    let mut roots = roots;
    let mut tensors = tensors;
    for info in scratch {
        roots.push(tensors.len());
        tensors.push(info);
    }
    let output = if generic {
        // A generic graph's outputs may also be constants (read from the graph).
        None
    } else {
        let output = roots[g.outputs[0]];
        let (h, w) = g.inputs.first().map(|i| (g.shape(i.tensor)[2], g.shape(i.tensor)[3])).unwrap_or((0, 0));
        if tensors[output].numel() != h * w || storage[output] != Some(Storage::F32) {
            diags.push(Diagnostic::model(format!(
                "the first output '{}' has shape {:?}; expected {h}x{w} disparity values",
                g.tensor(g.outputs[0]).name,
                g.shape(g.outputs[0])
            )));
        }
        if g.inputs.iter().any(|i| i.tensor == output) {
            diags.push(Diagnostic::model("the first output is an input"));
        }
        Some(output)
    };
    let outputs = g.outputs.iter().map(|o| roots[*o]).collect();
    let within = vec![None; tensors.len()];
    let in_place_candidates =
        in_place.into_iter().filter_map(|(t, (c, elems))| storage[t].map(|st| (t, (c, elems * st.bytes())))).collect();
    diags.finish(Program { steps, tensors, weights, roots, output, outputs, rgb_lut, within, in_place_candidates })
}

struct Ctx<'a> {
    g: &'a Graph,
    roots: &'a [TensorId],
    weights: &'a mut Weights,
    weight_format: Format,
    storage: &'a [Option<Storage>],
    /// Bands of rows a streamed pair computes at once (see [`lower`]'s `threads`).
    bands: usize,
    /// Compute the convolutions [`Winograd`] applies to and pays off for that way.
    winograd: bool,
    /// Work buffers of kernels, numbered after the graph's tensors.
    scratch: Vec<TensorInfo>,
}

/// Whether a lowering with Winograd on computes the convolution `p` by
/// F(2x2, 3x3): the kernel applies to it and pays off.
fn by_winograd(p: &rt::conv::Conv) -> bool {
    Winograd::applies(p) && Winograd::pays_off(p)
}

/// Whether a lowering with Winograd on computes node `n` of `g` by F(2x2,
/// 3x3) (a convolution of known shapes that [`by_winograd`]).
pub(crate) fn computes_by_winograd(g: &Graph, n: &Node) -> bool {
    let Op::Conv(a) = &n.op else { return false };
    let (Some(x), Some(w)) = (n.input(0), n.input(1)) else { return false };
    Ctx::conv_params(n, a, g.shape(x), g.shape(w), false).is_ok_and(|p| by_winograd(&p))
}

/// Pad a shape with leading 1s to the runtime's fixed rank.
fn full_rank(node: &Node, s: &[usize]) -> std::result::Result<[usize; MAX_RANK], Diagnostic> {
    if s.len() > MAX_RANK {
        return Err(Diagnostic::node(
            &node.name,
            &node.op_type,
            format!("rank {} exceeds the supported {MAX_RANK}", s.len()),
        ));
    }
    let mut out = [1; MAX_RANK];
    out[MAX_RANK - s.len()..].copy_from_slice(s);
    Ok(out)
}

/// Left-pad a per-axis vector to the runtime's fixed rank.
fn pad_rank<T: Copy>(v: &[T], fill: T) -> [T; MAX_RANK] {
    let mut out = [fill; MAX_RANK];
    out[MAX_RANK - v.len()..].copy_from_slice(v);
    out
}

/// Row-major strides.
fn strides(s: &[usize]) -> Vec<usize> {
    let mut st = vec![1; s.len()];
    for i in (0..s.len().saturating_sub(1)).rev() {
        st[i] = st[i + 1] * s[i + 1];
    }
    st
}

impl Ctx<'_> {
    fn err(node: &Node, m: impl Into<String>) -> Diagnostic {
        Diagnostic::node(&node.name, &node.op_type, m)
    }

    /// A runtime tensor operand, or a constant stored as f32.
    fn operand(&mut self, node: &Node, i: usize) -> std::result::Result<Operand, Diagnostic> {
        let t = node.input(i).ok_or_else(|| Self::err(node, format!("input {i} is missing")))?;
        Ok(match self.g.value(t) {
            Some(_) => Operand::Weight(self.weights.tensor(self.g, t, Format::F32)),
            None => Operand::Tensor(self.roots[t]),
        })
    }

    fn runtime(&self, node: &Node, i: usize) -> std::result::Result<Operand, Diagnostic> {
        let t = node.input(i).ok_or_else(|| Self::err(node, format!("input {i} is missing")))?;
        if self.g.value(t).is_some() {
            return Err(Self::err(
                node,
                format!("input {i} ('{}') is a constant; this operator needs a computed input", self.g.tensor(t).name),
            ));
        }
        Ok(Operand::Tensor(self.roots[t]))
    }

    fn weight(&mut self, node: &Node, i: usize, format: Format) -> std::result::Result<Operand, Diagnostic> {
        let t = node.input(i).ok_or_else(|| Self::err(node, format!("input {i} is missing")))?;
        if self.g.value(t).is_none() {
            return Err(Self::err(node, format!("input {i} ('{}') must be a constant weight", self.g.tensor(t).name)));
        }
        Ok(Operand::Weight(self.weights.tensor(self.g, t, format)))
    }

    /// A convolution's weights (input `i`) in the blocked layout `p` names.
    fn conv_weight(
        &mut self,
        node: &Node,
        i: usize,
        p: &rt::conv::Conv,
        transposed: bool,
    ) -> std::result::Result<Operand, Diagnostic> {
        let t = self.constant_weight(node, i)?;
        let b = ConvBlocking {
            groups: p.groups,
            cin_g: p.c_in / p.groups.max(1),
            cout_g: p.c_out / p.groups.max(1),
            ksize: p.kernel.iter().product(),
            transposed,
            winograd: false,
            phases: false,
        };
        Ok(Operand::Weight(self.weights.conv_blocked(self.g, t, self.weight_format, b)))
    }

    /// Input `i` of `node`, which must be a constant (a convolution's weights).
    fn constant_weight(&self, node: &Node, i: usize) -> std::result::Result<TensorId, Diagnostic> {
        let t = node.input(i).ok_or_else(|| Self::err(node, format!("input {i} (weights) is missing")))?;
        if self.g.value(t).is_none() {
            return Err(Self::err(node, format!("input {i} ('{}') must be a constant weight", self.g.tensor(t).name)));
        }
        Ok(t)
    }

    /// The weights `i` of a 3x3 (or `kd`x3x3) convolution transformed for
    /// F(2x2, 3x3), in the layout [`rt::conv::winograd`] reads.
    fn winograd_weight(&mut self, node: &Node, i: usize, k: &Winograd) -> std::result::Result<Operand, Diagnostic> {
        let t = self.constant_weight(node, i)?;
        Ok(Operand::Weight(self.weights.conv_winograd(self.g, t, self.weight_format, k)))
    }

    /// Runtime parameters of a (transposed) convolution with input shape `x`
    /// and weight shape `w`, its weights in the blocked layout (each tap's
    /// weights of a channel block contiguous, none padded).
    fn conv_params(
        node: &Node,
        a: &crate::ir::ConvAttrs,
        x: &[usize],
        w: &[usize],
        transposed: bool,
    ) -> std::result::Result<rt::conv::Conv, Diagnostic> {
        let geom = resolve::conv(node, a, x, w, transposed)?;
        let n = geom.input.len();
        let lead = |v: &[usize], fill: usize| -> [usize; 3] {
            let mut o = [fill; 3];
            o[3 - n..].copy_from_slice(v);
            o
        };
        Ok(rt::conv::Conv {
            batch: geom.batch,
            c_in: geom.c_in,
            c_out: geom.c_out,
            groups: geom.groups,
            input: lead(&geom.input, 1),
            output: lead(&geom.out_shape[2..], 1),
            kernel: lead(&geom.kernel, 1),
            stride: lead(&geom.strides, 1),
            dilation: lead(&geom.dilations, 1),
            pad: lead(&geom.pad_begin, 0),
            act: a.act,
            layout: rt::conv::WeightLayout::Blocked,
        })
    }

    /// Whether every node that reads `node`'s weights is a transposed
    /// convolution, lowered alike: weights that a streamed pair also reads (the
    /// right feature network's twin of a left layer) stay in the transposed
    /// layout for both, stored once.
    fn weights_only_transposed(&self, node: &Node) -> bool {
        let Some(w) = node.input(1) else { return false };
        let readers = self.g.consumers();
        readers.get(w).is_some_and(|r| {
            r.iter().all(|&i| matches!(self.g.nodes.get(i).map(|n| &n.op), Some(Op::ConvTranspose(_))))
        })
    }

    /// The step computing `node` by Winograd kernel `k` into tensor `out`,
    /// with its f32 work buffer.
    fn winograd_step(&mut self, node: &Node, k: Winograd, inputs: Vec<Operand>, out: TensorId) -> Step {
        let work = self.scratch(node, "winograd_work", k.work_len(), Storage::F32);
        let mut s = self.step(node, Kernel::Winograd(k), inputs);
        s.outputs = vec![out, work];
        s
    }

    /// Transposed convolution `node` computed by `split`: the ordinary
    /// convolution to the phase channels (with Winograd on, by F(2x2, 2x2)
    /// where [`by_winograd`]), into a work buffer, then the copy that
    /// interleaves them into the output.
    fn by_phases(&mut self, node: &Node, split: &PhaseSplit) -> std::result::Result<Vec<Step>, Diagnostic> {
        let t = self.constant_weight(node, 1)?;
        let p = &split.conv;
        let wino = (self.winograd && by_winograd(p)).then_some(Winograd { conv: *p, bands: self.bands, tile: 2 });
        let w = match &wino {
            Some(k) => self.weights.phases_winograd(self.g, t, self.weight_format, k, |onnx| split.weights(onnx)),
            None => {
                let b = ConvBlocking {
                    groups: 1,
                    cin_g: p.c_in,
                    cout_g: p.c_out,
                    ksize: p.kernel.iter().product(),
                    transposed: false,
                    winograd: false,
                    phases: true,
                };
                self.weights.conv_relaid(self.g, t, self.weight_format, b, |onnx| split.weights(onnx))
            }
        };
        let mut inputs = vec![self.runtime(node, 0)?, Operand::Weight(w)];
        if node.input(2).is_some() {
            let bias = self.constant_weight(node, 2)?;
            inputs.push(Operand::Weight(self.weights.repeated(self.g, bias, Format::F32, split.phases())));
        }
        let storage = self.fused_storage(node, &[])?;
        let phases = self.scratch(node, "phases", p.y_len(), storage);
        let mut conv = match wino {
            Some(k) => self.winograd_step(node, k, inputs, phases),
            None => {
                let mut s = self.step(node, Kernel::Conv(*p), inputs);
                s.outputs = vec![phases];
                s
            }
        };
        conv.macs = split.transposed.macs(true) as u64;
        let interleave = self.step(node, Kernel::Strided(split.interleave()), vec![Operand::Tensor(phases)]);
        Ok(vec![conv, interleave])
    }

    /// The one storage type of a fused kernel's activations (its output's),
    /// or an error naming the tensor stored otherwise (e.g. kept in f32).
    fn fused_storage(&self, node: &Node, activations: &[usize]) -> std::result::Result<Storage, Diagnostic> {
        let out = node.outputs.first().map(|o| self.roots[*o]).ok_or_else(|| Self::err(node, "no output"))?;
        let st = self.storage[out].ok_or_else(|| Self::err(node, "the output has no storage"))?;
        for i in activations {
            let t = node
                .input(*i)
                .map(|t| self.roots[t])
                .ok_or_else(|| Self::err(node, format!("input {i} is missing")))?;
            if self.storage[t] != Some(st) {
                return Err(Self::err(
                    node,
                    format!(
                        "the fused kernel needs one storage type, but '{}' is {:?} and the output {st:?}; build without this fusion to keep it in another type",
                        self.g.tensor(t).name,
                        self.storage[t]
                    ),
                ));
            }
        }
        Ok(st)
    }

    /// A work buffer for `node`'s step.
    fn scratch(&mut self, node: &Node, what: &str, len: usize, storage: Storage) -> TensorId {
        self.scratch.push(TensorInfo {
            name: format!("{}:{what}", node.name),
            shape: vec![len],
            storage: Some(storage),
            scratch: true,
        });
        self.g.tensors.len() + self.scratch.len() - 1
    }

    fn step(&self, node: &Node, kernel: Kernel, inputs: Vec<Operand>) -> Step {
        let outputs = node.outputs.iter().map(|o| self.roots[*o]).collect();
        let macs = kernel.macs();
        Step { node: node.name.clone(), op_type: node.op_type.clone(), kernel, inputs, outputs, macs }
    }

    fn node(&mut self, node: &Node) -> std::result::Result<Vec<Step>, Diagnostic> {
        let g = self.g;
        let x_shape = |i: usize| node.input(i).map(|t| g.shape(t).to_vec()).unwrap_or_default();
        let out_shape = node.outputs.first().map(|t| g.shape(*t).to_vec()).unwrap_or_default();
        let numel = out_shape.iter().product::<usize>();
        Ok(match &node.op {
            Op::Conv(a) | Op::ConvTranspose(a) => {
                let transposed = matches!(node.op, Op::ConvTranspose(_));
                let p = Self::conv_params(node, a, &x_shape(0), &x_shape(1), transposed)?;
                if let Some(split) = transposed.then(|| PhaseSplit::of(&p, self.winograd)).flatten() {
                    if self.weights_only_transposed(node) {
                        return self.by_phases(node, &split);
                    }
                }
                let wino = (self.winograd && !transposed && by_winograd(&p)).then_some(Winograd {
                    conv: p,
                    bands: self.bands,
                    tile: Winograd::best_tile(&p),
                });
                let w = match wino {
                    Some(k) => self.winograd_weight(node, 1, &k)?,
                    None => self.conv_weight(node, 1, &p, transposed)?,
                };
                let mut inputs = vec![self.runtime(node, 0)?, w];
                if node.input(2).is_some() {
                    inputs.push(self.weight(node, 2, Format::F32)?);
                }
                match wino {
                    Some(k) => {
                        let out =
                            node.outputs.first().map(|o| self.roots[*o]).ok_or_else(|| Self::err(node, "no output"))?;
                        vec![self.winograd_step(node, k, inputs, out)]
                    }
                    None => {
                        let k = if transposed { Kernel::ConvTranspose(p) } else { Kernel::Conv(p) };
                        vec![self.step(node, k, inputs)]
                    }
                }
            }
            Op::Afv(a) => {
                let l = x_shape(0);
                let [_, c, h, w] = l[..] else {
                    return Err(Self::err(node, format!("matching features {l:?} are not [1, C, H, W]")));
                };
                let levels = a.levels;
                let stem = Self::conv_params(node, &a.stem, &[1, 1, levels, h, w], &x_shape(3), false)?;
                let cs = stem.c_out;
                let agg = Self::conv_params(node, &a.agg, &[1, cs, levels, h, w], &x_shape(5), false)?;
                // One level at a time: the stem reads a window of `kd` levels
                // (zero planes stand in for its disparity padding).
                let stem = rt::conv::Conv {
                    input: [stem.kernel[0], h, w],
                    output: [1, h, w],
                    pad: [0, stem.pad[1], stem.pad[2]],
                    ..stem
                };
                let next = match &a.next {
                    Some(n) => {
                        let x = [1, agg.c_out, levels, h, w];
                        let geom = resolve::conv(node, n, &x, &x_shape(7), false)?;
                        let conv = Self::conv_params(node, n, &x, &x_shape(7), false)?;
                        let conv = rt::conv::Conv {
                            input: [conv.kernel[0], h, w],
                            output: [1, conv.output[1], conv.output[2]],
                            stride: [1, conv.stride[1], conv.stride[2]],
                            pad: [0, conv.pad[1], conv.pad[2]],
                            ..conv
                        };
                        Some(rt::afv::Next {
                            conv,
                            levels: geom.out_shape[2],
                            stride: geom.strides[0],
                            pad: geom.pad_begin[0],
                        })
                    }
                    None => None,
                };
                let agg = rt::conv::Conv { input: [1, h, w], output: [1, h, w], ..agg };
                let p = rt::afv::Afv { channels: c, levels, height: h, width: w, eps: a.eps, stem, agg, next };
                let out = node.outputs.first().map(|o| self.roots[*o]).ok_or_else(|| Self::err(node, "no output"))?;
                let act_storage = self.fused_storage(node, &[0, 1, 2])?;
                let mut inputs = vec![
                    self.runtime(node, 0)?,
                    self.runtime(node, 1)?,
                    self.runtime(node, 2)?,
                    self.conv_weight(node, 3, &stem, false)?,
                    self.weight(node, 4, Format::F32)?,
                    self.conv_weight(node, 5, &agg, false)?,
                    self.weight(node, 6, Format::F32)?,
                ];
                if let Some(n) = &next {
                    inputs.push(self.conv_weight(node, 7, &n.conv, false)?);
                    inputs.push(self.weight(node, 8, Format::F32)?);
                }
                let norms = self.scratch(node, "afv_norms", p.norms_len(), Storage::F32);
                let work = self.scratch(node, "afv_work", p.work_len(), act_storage);
                let mut s = self.step(node, Kernel::Afv(Box::new(p)), inputs);
                s.outputs = vec![out, norms, work];
                vec![s]
            }
            Op::ConvPair(c, transposed) => {
                let a = Self::conv_params(node, &c[0], &x_shape(0), &x_shape(1), false)?;
                let mid = [1, a.c_out, a.output[1], a.output[2]];
                let b = Self::conv_params(node, &c[1], &mid, &x_shape(3), *transposed)?;
                let p = rt::pair::ConvPair { a, b, transposed: *transposed, bands: self.bands, rows: 1 };
                let out = node.outputs.first().map(|o| self.roots[*o]).ok_or_else(|| Self::err(node, "no output"))?;
                let act_storage = self.fused_storage(node, &[0])?;
                let inputs = vec![
                    self.runtime(node, 0)?,
                    self.conv_weight(node, 1, &a, false)?,
                    self.weight(node, 2, Format::F32)?,
                    self.conv_weight(node, 3, &b, *transposed)?,
                    self.weight(node, 4, Format::F32)?,
                ];
                let work = self.scratch(node, "rows", p.work_len(), act_storage);
                let mut s = self.step(node, Kernel::ConvPair(Box::new(p)), inputs);
                s.outputs = vec![out, work];
                vec![s]
            }
            Op::Unary(op) => vec![self.step(
                node,
                Kernel::Unary(rt::elementwise::Unary { op: *op, len: numel }),
                vec![self.runtime(node, 0)?],
            )],
            Op::Cast { to_f16, .. } => {
                let op = if *to_f16 { UnaryOp::RoundF16 } else { UnaryOp::Cast };
                vec![self.step(
                    node,
                    Kernel::Unary(rt::elementwise::Unary { op, len: numel }),
                    vec![self.runtime(node, 0)?],
                )]
            }
            Op::Clip { .. } => {
                let (lo, hi) = resolve::clip_bounds(g, node)?;
                let op = UnaryOp::Act(rt::conv::Activation::Clip(lo, hi));
                vec![self.step(
                    node,
                    Kernel::Unary(rt::elementwise::Unary { op, len: numel }),
                    vec![self.runtime(node, 0)?],
                )]
            }
            Op::Binary(op) => {
                let (a, b) = collapse_broadcast(node, &x_shape(0), &x_shape(1), &out_shape)?;
                let p = rt::elementwise::Binary { op: *op, out: a.0, a: a.1, b };
                let inputs = vec![self.operand(node, 0)?, self.operand(node, 1)?];
                vec![self.step(node, Kernel::Binary(p), inputs)]
            }
            Op::TopKRegression { axis, k, .. } => {
                let x = x_shape(0);
                let (Some(&len), Some(after)) = (x.get(*axis), x.get(axis + 1..)) else {
                    return Err(Self::err(node, format!("axis {axis} is outside {x:?}")));
                };
                let (outer, inner) = (x[..*axis].iter().product(), after.iter().product());
                let p = rt::topk::TopKRegression { outer, len, inner, k: *k };
                if !p.check(outer * len * inner, outer * inner) {
                    return Err(Self::err(node, format!("k = {k} of {len} levels is not supported")));
                }
                vec![self.step(node, Kernel::TopKRegression(p), vec![self.runtime(node, 0)?])]
            }
            Op::Cgf(c) => {
                let x = x_shape(0);
                let [1, channels, levels, height, width] = x[..] else {
                    return Err(Self::err(node, format!("volume {x:?} is not [1, C, D, H, W]")));
                };
                // Each convolution for one level: a 2D convolution of the same taps.
                let level = |a: &crate::ir::ConvAttrs, w: usize| -> std::result::Result<rt::conv::Conv, Diagnostic> {
                    let k = Self::conv_params(node, a, &x, &x_shape(w), false)?;
                    Ok(rt::conv::Conv { input: [1, height, width], output: [1, height, width], ..k })
                };
                let (att, gate, agg) = (level(&c.att, 2)?, level(&c.gate, 4)?, level(&c.agg, 6)?);
                // The 5x5 convolutions by F(2x2, 5x5) where it pays off (both or neither).
                let winograd = self.winograd && by_winograd(&att) && by_winograd(&agg);
                let p = rt::cgf::Cgf { channels, levels, height, width, att, gate, agg, bands: self.bands, winograd };
                let five = |this: &mut Self, i: usize, k: &rt::conv::Conv| {
                    if winograd {
                        this.winograd_weight(node, i, &Winograd { conv: *k, bands: 1, tile: 2 })
                    } else {
                        this.conv_weight(node, i, k, false)
                    }
                };
                let out = node.outputs.first().map(|o| self.roots[*o]).ok_or_else(|| Self::err(node, "no output"))?;
                let act_storage = self.fused_storage(node, &[0, 1])?;
                let inputs = vec![
                    self.runtime(node, 0)?,
                    self.runtime(node, 1)?,
                    five(self, 2, &att)?,
                    self.weight(node, 3, Format::F32)?,
                    self.conv_weight(node, 4, &gate, false)?,
                    self.weight(node, 5, Format::F32)?,
                    five(self, 6, &agg)?,
                    self.weight(node, 7, Format::F32)?,
                ];
                let work = self.scratch(node, "cgf_work", p.work_len(), act_storage);
                let mut outputs = vec![out, work];
                if winograd {
                    outputs.push(self.scratch(node, "cgf_winograd_work", p.winograd_work_len(), Storage::F32));
                }
                let mut s = self.step(node, Kernel::Cgf(Box::new(p)), inputs);
                s.outputs = outputs;
                vec![s]
            }
            Op::ContextUpsample(c) => {
                let (w, src) = (x_shape(0), x_shape(1));
                let (&[1, taps, height, width], &[1, 1, src_height, src_width]) = (&w[..], &src[..]) else {
                    return Err(Self::err(
                        node,
                        format!("weights {w:?} and source {src:?} are not [1, K, H, W] and [1, 1, h, w]"),
                    ));
                };
                let mut offsets = [[0i32; 2]; rt::context::MAX_TAPS];
                for (o, [dy, dx]) in offsets.iter_mut().zip(&c.offsets) {
                    let small =
                        |v: i64| i32::try_from(v).map_err(|_| Self::err(node, format!("tap offset {v} is too large")));
                    *o = [small(*dy)?, small(*dx)?];
                }
                let p = rt::context::ContextUpsample {
                    taps,
                    offsets,
                    fill: c.fill,
                    height,
                    width,
                    src_height,
                    src_width,
                    factor: c.factor,
                };
                if !p.check(taps * height * width, src_height * src_width, height * width) || c.offsets.len() != taps {
                    return Err(Self::err(
                        node,
                        format!("{taps} taps with {} offsets do not fit the kernel", c.offsets.len()),
                    ));
                }
                vec![self.step(node, Kernel::ContextUpsample(p), vec![self.runtime(node, 0)?, self.runtime(node, 1)?])]
            }
            Op::Softmax { log, .. } => {
                let (outer, len, inner) = resolve::softmax_split(node, &x_shape(0))?;
                let p = rt::softmax::Softmax { outer, len, inner, log: *log };
                vec![self.step(node, Kernel::Softmax(p), vec![self.runtime(node, 0)?])]
            }
            Op::Reduce { op, .. } => {
                let x = x_shape(0);
                let axes = resolve::reduce_axes(g, node, x.len())?;
                let input = self.runtime(node, 0)?;
                let (Some(first), Some(last)) = (axes.first().copied(), axes.last().copied()) else {
                    let p = rt::elementwise::Unary { op: UnaryOp::Cast, len: numel };
                    return Ok(vec![self.step(node, Kernel::Unary(p), vec![input])]);
                };
                if (first..=last).any(|a| !axes.contains(&a) && x[a] != 1) {
                    return Err(Self::err(
                        node,
                        format!("reduction over non-adjacent axes {axes:?} of {x:?} is not supported"),
                    ));
                }
                let p = rt::reduce::Reduce {
                    op: *op,
                    outer: x[..first].iter().product(),
                    len: x[first..=last].iter().product(),
                    inner: x[last + 1..].iter().product(),
                };
                vec![self.step(node, Kernel::Reduce(p), vec![input])]
            }
            Op::Concat { axis } => {
                let ax = resolve::axis(node, *axis, out_shape.len())?;
                let outer = out_shape[..ax].iter().product();
                let out_chunk = out_shape[ax..].iter().product();
                let mut offset = 0;
                let mut steps = Vec::new();
                for i in 0..node.inputs.len() {
                    let chunk: usize = x_shape(i)[ax..].iter().product();
                    let p = rt::layout::Place { outer, chunk, out_chunk, offset };
                    offset += chunk;
                    let input = self.operand(node, i)?;
                    let mut s = self.step(node, Kernel::Place(p), vec![input]);
                    s.outputs.truncate(1);
                    steps.push(s);
                }
                steps
            }
            Op::Slice { .. } | Op::Transpose { .. } | Op::Expand => {
                let x = x_shape(0);
                let st = strides(&x);
                let (start, per_axis): (isize, Vec<isize>) = match &node.op {
                    Op::Slice { .. } => {
                        let geom = resolve::slice(g, node, &x)?;
                        let start = geom.starts.iter().zip(&st).map(|(s, k)| *s as isize * *k as isize).sum();
                        (start, geom.steps.iter().zip(&st).map(|(s, k)| *s as isize * *k as isize).collect())
                    }
                    Op::Transpose { .. } => {
                        let perm = resolve::transpose_perm(node, x.len())?;
                        (0, perm.iter().map(|p| st[*p] as isize).collect())
                    }
                    _ => {
                        // Expand: right-aligned broadcast, stride 0 on expanded axes.
                        let off = out_shape.len() - x.len();
                        let v = (0..out_shape.len())
                            .map(|i| if i < off || x[i - off] == 1 { 0 } else { st[i - off] as isize })
                            .collect();
                        (0, v)
                    }
                };
                let p = rt::layout::Strided {
                    out: full_rank(node, &out_shape)?,
                    x_len: x.iter().product(),
                    start,
                    strides: pad_rank(&per_axis, 0),
                };
                vec![self.step(node, Kernel::Strided(p), vec![self.runtime(node, 0)?])]
            }
            Op::Pad { .. } => {
                let x = x_shape(0);
                let geom = resolve::pad(g, node, &x)?;
                let begin: Vec<isize> = geom.begin.iter().map(|v| *v as isize).collect();
                let p = rt::layout::Pad {
                    inp: full_rank(node, &x)?,
                    out: full_rank(node, &geom.out_shape)?,
                    begin: pad_rank(&begin, 0),
                    value: geom.value,
                };
                vec![self.step(node, Kernel::Pad(p), vec![self.runtime(node, 0)?])]
            }
            Op::TopK { axis, largest, .. } => {
                let x = x_shape(0);
                let ax = resolve::axis(node, *axis, x.len())?;
                let k = resolve::topk_k(g, node)?;
                if k > rt::topk::MAX_K {
                    return Err(Self::err(node, format!("k = {k} exceeds the supported {}", rt::topk::MAX_K)));
                }
                let p = rt::topk::TopK {
                    outer: x[..ax].iter().product(),
                    len: x[ax],
                    inner: x[ax + 1..].iter().product(),
                    k,
                    largest: *largest,
                };
                vec![self.step(node, Kernel::TopK(p), vec![self.runtime(node, 0)?])]
            }
            Op::Resize { .. } => {
                let x = x_shape(0);
                let geom = resolve::resize(g, node, &x)?;
                let inp = full_rank(node, &x)?;
                let out = full_rank(node, &geom.out_shape)?;
                // Leading padded axes have length 1: source index 0.
                let mut table: Vec<f64> = vec![0.0; MAX_RANK - x.len()];
                for m in &geom.maps {
                    table.extend(m.iter().map(|v| *v as f64));
                }
                let entry = self.weights.table(format!("{} index table", node.name), Format::I32, table);
                vec![self.step(
                    node,
                    Kernel::Resize(rt::resize::Resize { inp, out }),
                    vec![self.runtime(node, 0)?, Operand::Weight(entry)],
                )]
            }
            Op::BatchNorm { .. } => return Err(Self::err(node, "BatchNormalization must have been folded or lowered")),
            Op::Gather { axis } => {
                let x = x_shape(0);
                let ax = resolve::axis(node, *axis, x.len())?;
                let idx = resolve::const_input(g, node, 1, "indices")?.as_i64();
                let n = x[ax] as i64;
                let table: Vec<f64> = idx
                    .iter()
                    .map(|i| {
                        let k = if *i < 0 { i + n } else { *i };
                        if (0..n).contains(&k) {
                            Ok(k as f64)
                        } else {
                            Err(Self::err(node, format!("index {i} is out of range for axis length {n}")))
                        }
                    })
                    .collect::<std::result::Result<_, _>>()?;
                let p = rt::layout::Gather {
                    outer: x[..ax].iter().product(),
                    axis: x[ax],
                    inner: x[ax + 1..].iter().product(),
                    count: table.len(),
                };
                let entry = self.weights.table(format!("{} indices", node.name), Format::I32, table);
                vec![self.step(node, Kernel::Gather(p), vec![self.runtime(node, 0)?, Operand::Weight(entry)])]
            }
            Op::Compare(c) => {
                let op = match c {
                    CompareOp::Equal => BinaryOp::Equal,
                    CompareOp::Less => BinaryOp::Less,
                    CompareOp::Greater => BinaryOp::Greater,
                    CompareOp::LessOrEqual => BinaryOp::LessOrEqual,
                    CompareOp::GreaterOrEqual => BinaryOp::GreaterOrEqual,
                };
                let (a, b) = collapse_broadcast(node, &x_shape(0), &x_shape(1), &out_shape)?;
                let inputs = vec![self.operand(node, 0)?, self.operand(node, 1)?];
                vec![self.step(node, Kernel::Binary(rt::elementwise::Binary { op, out: a.0, a: a.1, b }), inputs)]
            }
            Op::Not => vec![self.step(
                node,
                Kernel::Unary(rt::elementwise::Unary { op: UnaryOp::Not, len: numel }),
                vec![self.runtime(node, 0)?],
            )],
            Op::Where => {
                let p = rt::elementwise::Select {
                    out: full_rank(node, &out_shape)?,
                    cond: full_rank(node, &x_shape(0))?,
                    a: full_rank(node, &x_shape(1))?,
                    b: full_rank(node, &x_shape(2))?,
                };
                let inputs = vec![self.operand(node, 0)?, self.operand(node, 1)?, self.operand(node, 2)?];
                vec![self.step(node, Kernel::Select(p), inputs)]
            }
            Op::Range | Op::ConstantOfShape(_) | Op::Shape { .. } | Op::Constant(_) => {
                return Err(Self::err(
                    node,
                    "is only supported on constant inputs (shape arithmetic); here it depends on the model's inputs",
                ));
            }
            Op::Reshape { .. }
            | Op::Flatten { .. }
            | Op::Squeeze { .. }
            | Op::Unsqueeze { .. }
            | Op::Identity
            | Op::Dropout => {
                vec![]
            }
        })
    }
}

/// Concat inputs that can be written straight into the concatenation: the
/// concatenated axis has only unit axes before it (so each input is one
/// contiguous slice of the output), the input is a computed tensor (its alias
/// root) of the output's storage type, used by no other concatenation (the
/// first one in node order wins) and only once by this one, and neither is the
/// disparity output. Nested concatenations chain (`a` in `b` in `c`).
/// Returns `input root -> (output root, element offset)`.
fn in_place_concat(
    g: &Graph,
    roots: &[TensorId],
    storage: &[Option<Storage>],
    disparity: Option<TensorId>,
) -> std::collections::HashMap<TensorId, (TensorId, usize)> {
    let mut placed = std::collections::HashMap::new();
    for node in &g.nodes {
        let (Op::Concat { axis }, Some(out)) = (&node.op, node.outputs.first()) else { continue };
        let out_shape = g.shape(*out);
        let Ok(ax) = resolve::axis(node, *axis, out_shape.len()) else { continue };
        let o = roots[*out];
        if out_shape[..ax].iter().product::<usize>() != 1 || Some(o) == disparity || storage[o].is_none() {
            continue;
        }
        // An input given twice is copied both times: the copy step writing the
        // output would otherwise read a slice of its own output.
        let mut count = std::collections::HashMap::new();
        for t in node.inputs.iter().flatten() {
            *count.entry(roots[*t]).or_insert(0) += 1;
        }
        let mut offset = 0;
        for t in &node.inputs {
            let Some(t) = *t else { continue };
            let (r, chunk) = (roots[t], g.tensor(t).numel());
            let computed = g.value(t).is_none() && storage[r] == storage[o] && g.tensor(r).numel() == chunk;
            let fresh = count[&r] == 1 && !placed.contains_key(&r) && r != o && Some(r) != disparity;
            if computed && fresh {
                placed.insert(r, (o, offset));
            }
            offset += chunk;
        }
    }
    placed
}

type RankShape = [usize; MAX_RANK];

/// Broadcast shapes of a binary op, right-aligned and with adjacent axes merged
/// where both operands are either full or broadcast alike, padded to the
/// runtime rank: `((out, a), b)`.
fn collapse_broadcast(
    node: &Node,
    a: &[usize],
    b: &[usize],
    out: &[usize],
) -> std::result::Result<((RankShape, RankShape), RankShape), Diagnostic> {
    let r = out.len();
    let align = |s: &[usize]| -> Vec<usize> {
        let mut v = vec![1; r - s.len()];
        v.extend_from_slice(s);
        v
    };
    let (a, b) = (align(a), align(b));
    let mut groups: Vec<(usize, usize, usize)> = Vec::new(); // (out, a, b) extents
    let mut kind_prev: Option<(bool, bool)> = None;
    for i in 0..r {
        if out[i] == 1 {
            continue;
        }
        let kind = (a[i] == out[i], b[i] == out[i]);
        match (kind_prev, groups.last_mut()) {
            (Some(k), Some(gp)) if k == kind => {
                gp.0 *= out[i];
                gp.1 *= a[i];
                gp.2 *= b[i];
            }
            _ => groups.push((out[i], a[i], b[i])),
        }
        kind_prev = Some(kind);
    }
    if groups.len() > MAX_RANK {
        return Err(Diagnostic::node(
            &node.name,
            &node.op_type,
            format!("broadcast of {a:?} and {b:?} needs more than {MAX_RANK} axes"),
        ));
    }
    let pick = |f: fn(&(usize, usize, usize)) -> usize| -> RankShape {
        pad_rank(&groups.iter().map(f).collect::<Vec<_>>(), 1)
    };
    Ok(((pick(|g| g.0), pick(|g| g.1)), pick(|g| g.2)))
}
