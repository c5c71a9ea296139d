//! The whole pipeline for one model and resolution:
//! parse -> import -> passes -> precision -> lower -> plan (+ validate).

use std::path::PathBuf;

use crate::calibrate::{self, Calibration};
use crate::error::{Error, Result};
use crate::lower::{self, Normalisation, Program};
use crate::parse::{self, Source};
use crate::passes::{self, precision, PassOptions};
use crate::plan::{self, Buffers, Plan};
use crate::weights::{Format, Fp16Issue};
use crate::{import, ir};

/// What the graph's inputs and outputs are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GraphIo {
    /// The stereo contract: `left` and `right` images `[1, 3, H, W]`, first
    /// output the `H x W` disparity (written into the caller's buffer).
    Stereo,
    /// Any float inputs with these shapes (an empty shape takes the file's
    /// fixed dims), every graph output kept in f32. Executed in-process only
    /// (conformance and differential tests).
    Generic(Vec<Vec<usize>>),
}

/// What to build.
#[derive(Debug, Clone)]
pub struct Options {
    /// Inputs and outputs.
    pub io: GraphIo,
    /// Image height (a multiple of 32).
    pub height: usize,
    /// Image width (a multiple of 32).
    pub width: usize,
    /// Optional passes.
    pub passes: PassOptions,
    /// Tensors (ONNX names) to keep in f32.
    pub keep_f32: Vec<String>,
    /// Input normalisation folded into the RGB8 lookup table.
    pub normalisation: Normalisation,
    /// Reference build: every weight and activation in f32 (same kernels),
    /// to separate logic errors from fp16 precision when verifying.
    pub f32_reference: bool,
    /// Linker section for the weight blob (firmware places it in a memory region).
    pub weights_section: Option<String>,
    /// The maxdisp the caller expects (checked against the cost volume's levels x 4).
    pub maxdisp: Option<usize>,
    /// Synthetic pairs to calibrate precision on (0: no calibration; see
    /// [`crate::calibrate`]): tensors unsafe in fp16 are then kept in f32.
    pub calibrate: usize,
    /// Reorder the steps to lower the peak of live bytes ([`plan::schedule`]);
    /// off keeps the graph's order.
    pub schedule: bool,
    /// Compute a tensor made from the input images alone a second time for
    /// its last reader where that lowers the peak ([`plan::recompute`]).
    pub recompute: bool,
    /// Let each streamed convolution pair compute as many output rows per
    /// step as keeps the peak of live bytes ([`plan::pair_rows`]); off streams
    /// every pair one row at a time.
    pub pair_rows: bool,
    /// The most threads (tasks) the kernel is meant to run with (default 1):
    /// each streamed convolution pair, Winograd convolution and CGF block
    /// gets work memory for that many bands (of rows, tile rows or levels)
    /// computed at once, which costs arena bytes and saves hand-overs to the
    /// threads. Any thread count gives the same output.
    pub threads: usize,
    /// Compute 3x3 (2D) and `kd`x3x3 (3D) convolutions of stride 1 with at
    /// least 32 (2D) or 16 (3D) output channels by Winograd's minimal
    /// filtering ([`cgi_stereo_runtime::conv::winograd`]): by F(4x4, 3x3)
    /// where an output slice has at least 512 pixels (1/4 of the
    /// multiply-adds, weights 4 times the size), else by F(2x2, 3x3) (4/9,
    /// weights 16/9 the size), with an f32 work buffer per band; a pair of
    /// convolutions one of which is so computed is not streamed. Also the
    /// 5x5 convolutions of 32 or more output channels and 64 or more output
    /// pixels, those of the CGF blocks included, by F(2x2, 5x5): 36/100 of
    /// the multiply-adds, weights 36/25 the size. Transposed convolutions
    /// split into phases more widely (see `PhaseSplit` in the lowering), the
    /// phases by F(2x2, 2x2) where it pays off (9/16 of the multiply-adds,
    /// weights 9/4 the size). Default off: at 256x512 the weights grow from
    /// 5,844,864 to 11,400,832 bytes and the arena (4 threads) from
    /// 6,727,424 to 9,585,664, 21.0 MB together (stop 45).
    pub winograd: bool,
}

impl Options {
    /// Defaults for `height x width`.
    pub fn new(height: usize, width: usize) -> Self {
        Options {
            io: GraphIo::Stereo,
            height,
            width,
            passes: PassOptions::default(),
            keep_f32: Vec::new(),
            normalisation: Normalisation::default(),
            f32_reference: false,
            weights_section: None,
            maxdisp: None,
            calibrate: 0,
            schedule: true,
            recompute: true,
            pair_rows: true,
            threads: 1,
            winograd: false,
        }
    }
}

/// Largest supported side (pixels).
pub const MAX_SIDE: usize = 8192;

/// A model compiled for one resolution, ready to emit or inspect.
#[derive(Debug, Clone)]
pub struct Compiled {
    /// The options it was built with.
    pub options: Options,
    /// The model file.
    pub source: PathBuf,
    /// The optimised graph.
    pub graph: ir::Graph,
    /// Kernel calls and weights.
    pub program: Program,
    /// Arena buffers.
    pub buffers: Buffers,
    /// Their placement.
    pub plan: Plan,
    /// Arena offset of every tensor's buffer (alias roots and views alike).
    pub offsets: Vec<Option<usize>>,
    /// The schedule's peak of live bytes.
    pub lower_bound: usize,
    /// Arena bytes without reuse.
    pub naive: usize,
    /// Weights that do not survive fp16 intact.
    pub fp16_issues: Vec<Fp16Issue>,
    /// The precision calibration, when one ran.
    pub calibration: Option<Calibration>,
}

/// Check the resolution: positive multiples of 32, at most [`MAX_SIDE`].
pub fn check_resolution(height: usize, width: usize) -> Result<()> {
    for (what, v) in [("height", height), ("width", width)] {
        if v == 0 || v % 32 != 0 || v > MAX_SIDE {
            return Err(Error::Config(format!(
                "{what} {v} is not supported: CGI-Stereo needs H and W to be positive multiples of 32 (up to {MAX_SIDE}); pad or crop the images"
            )));
        }
    }
    Ok(())
}

impl Options {
    /// A generic graph with the given input shapes (see [`GraphIo::Generic`]).
    pub fn generic(input_shapes: Vec<Vec<usize>>) -> Self {
        Options { io: GraphIo::Generic(input_shapes), ..Options::new(0, 0) }
    }
}

/// Compile the model at `path`.
pub fn compile(path: &std::path::Path, options: &Options) -> Result<Compiled> {
    if options.io == GraphIo::Stereo {
        check_resolution(options.height, options.width)?;
    }
    compile_source(&parse::read(path)?, options)
}

/// Compile an already decoded model.
pub fn compile_source(src: &Source, options: &Options) -> Result<Compiled> {
    if options.io == GraphIo::Stereo {
        check_resolution(options.height, options.width)?;
    }
    if options.threads == 0 || options.threads > cgi_stereo_runtime::parallel::MAX_TASKS {
        return Err(Error::Config(format!(
            "threads {} is not supported: give 1 to {} (the runtime's most tasks per kernel)",
            options.threads,
            cgi_stereo_runtime::parallel::MAX_TASKS
        )));
    }
    if options.calibrate > 0 && options.io == GraphIo::Stereo && !options.f32_reference {
        // Calibrate on the all-f32 build, then build again keeping unsafe tensors in f32.
        let once = Options { calibrate: 0, ..options.clone() };
        let reference = compile_source(src, &Options { f32_reference: true, ..once.clone() })?;
        let pairs = calibrate::synthetic_pairs(options.height, options.width, options.calibrate);
        let calibration = calibrate::run(&reference, &pairs)?;
        let mut keep = once.clone();
        keep.keep_f32.extend(calibration.keep_f32().into_iter().filter(|n| !once.keep_f32.contains(n)));
        let mut c = compile_source(src, &keep)?;
        c.options = options.clone();
        c.calibration = Some(calibration);
        return Ok(c);
    }
    let mut graph = import::import(src)?;
    let size = (options.height, options.width);
    passes::run_all(&mut graph, &options.io, size, options.passes, options.winograd)?;
    let generic = options.io != GraphIo::Stereo;
    let storage = precision::run(&graph, &options.keep_f32, options.f32_reference, generic)?;
    let weight_format = if options.f32_reference { Format::F32 } else { Format::F16 };
    let program = lower::lower(
        &graph,
        &storage,
        options.normalisation,
        weight_format,
        generic,
        (options.threads, options.winograd),
    )?;
    let broken = program.weights.non_finite();
    if !broken.is_empty() {
        return Err(Error::Model(
            broken
                .into_iter()
                .map(|(name, nan, inf)| {
                    crate::error::Diagnostic::model(format!("weight '{name}' has {nan} NaN and {inf} infinite values"))
                })
                .collect(),
        ));
    }
    if let (Some(want), Some(ranked)) = (options.maxdisp, topk_levels(&graph)) {
        if ranked * 4 != want {
            return Err(Error::Config(format!(
                "the model's cost volume has {ranked} disparity levels (maxdisp {}), not maxdisp {want}",
                ranked * 4
            )));
        }
    }
    let mut program = program;
    if options.schedule {
        plan::schedule::lower_peak(&mut program);
        if options.recompute {
            plan::recompute::lower_peak(&mut program);
        }
    }
    plan::choose_in_place(&mut program);
    if options.pair_rows {
        plan::pair_rows::widen(&mut program);
    }
    let buffers = plan::lifetimes(&program);
    let placed = plan::searched_greedy(&buffers.requests);
    plan::validate::validate(&buffers.requests, &placed)
        .map_err(|m| Error::Config(format!("internal error: the memory plan is invalid: {m}")))?;
    let mut offsets = vec![None; program.tensors.len()];
    for (i, t) in buffers.tensor.iter().enumerate() {
        offsets[*t] = Some(placed.offsets[i]);
    }
    for t in 0..program.tensors.len() {
        if let Some((top, off)) = plan::container(&program.within, t) {
            offsets[t] = offsets[top].map(|o| o + off);
        }
    }
    for (t, r) in program.roots.iter().enumerate() {
        offsets[t] = offsets[*r];
    }
    plan::validate::validate_tensors(&program, &offsets, placed.arena_bytes)
        .map_err(|m| Error::Config(format!("internal error: the memory plan is invalid: {m}")))?;
    Ok(Compiled {
        options: options.clone(),
        source: src.path.clone(),
        lower_bound: plan::lower_bound(&buffers.requests),
        naive: plan::naive(&buffers.requests),
        fp16_issues: program.weights.fp16_issues(),
        calibration: None,
        graph,
        program,
        buffers,
        plan: placed,
        offsets,
    })
}

/// The tensor a top-k selection ranks (for CGI-Stereo: the cost volume
/// before the top-2 disparity regression).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RankedTensor {
    /// ONNX name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Length of the ranked axis (disparity levels).
    pub levels: usize,
}

/// Length of the ranked axis of the first TopK node.
fn topk_levels(g: &ir::Graph) -> Option<usize> {
    let node = ranking_node(g)?;
    let shape = g.shape(node.input(0)?);
    match node.op {
        ir::Op::TopK { axis, .. } => shape.get(crate::resolve::axis(node, axis, shape.len()).ok()?).copied(),
        ir::Op::TopKRegression { axis, .. } => shape.get(axis).copied(),
        _ => None,
    }
}

/// The first TopK node, or the fused regression that contains one.
fn ranking_node(g: &ir::Graph) -> Option<&ir::Node> {
    g.nodes.iter().find(|n| matches!(n.op, ir::Op::TopK { .. } | ir::Op::TopKRegression { .. }))
}

impl Compiled {
    /// Total multiply-accumulates.
    pub fn macs(&self) -> u64 {
        self.program.steps.iter().map(|s| s.macs).sum()
    }

    /// Input of the first TopK node (or fused top-k regression), if the graph has one.
    pub fn topk_input(&self) -> Option<RankedTensor> {
        let node = ranking_node(&self.graph)?;
        let t = node.input(0)?;
        Some(RankedTensor {
            name: self.graph.tensor(t).name.clone(),
            levels: topk_levels(&self.graph)?,
            shape: self.graph.shape(t).to_vec(),
        })
    }
}
