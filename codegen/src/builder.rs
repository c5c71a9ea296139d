//! The build-script API, in the manner of prost-build and bindgen.
//!
//! ```no_run
//! // In build.rs:
//! let out = std::env::var("OUT_DIR").expect("run from a build script");
//! if let Err(e) = cgi_stereo_codegen::Builder::new("models/cgi_stereo_synth.onnx").resolution(256, 512).generate(&out) {
//!     eprintln!("{e}");
//!     std::process::exit(1);
//! }
//! // In src/main.rs: include!(concat!(env!("OUT_DIR"), "/cgi_stereo.rs"));
//! ```

use std::path::{Path, PathBuf};

use crate::compile::{self, Compiled, Options};
use crate::emit;
use crate::error::Result;
use crate::lower::Normalisation;

/// Configures and runs the generator for one model and resolution.
#[derive(Debug, Clone)]
pub struct Builder {
    model: PathBuf,
    options: Options,
    name: String,
}

/// What [`Builder::generate`] wrote, plus the compiled plan for reports.
#[derive(Debug, Clone)]
pub struct Generated {
    /// The Rust module source (`<name>.rs`).
    pub source: PathBuf,
    /// Its weight blob (`<name>.weights.bin`).
    pub weights: PathBuf,
    /// The compiled model (plan, program, totals).
    pub compiled: Compiled,
}

impl Builder {
    /// Start from an ONNX file (default resolution 256x512, module `cgi_stereo`).
    pub fn new(model: impl AsRef<Path>) -> Self {
        Builder { model: model.as_ref().to_path_buf(), options: Options::new(256, 512), name: "cgi_stereo".into() }
    }

    /// Image size to specialise to (multiples of 32).
    pub fn resolution(mut self, height: usize, width: usize) -> Self {
        self.options.height = height;
        self.options.width = width;
        self
    }

    /// Name of the generated module (and of its files).
    pub fn module_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// The most threads the kernel is meant to run with (default 1; at most
    /// `rt::parallel::MAX_TASKS`): each streamed convolution pair, Winograd
    /// convolution and CGF block then gets work memory for that many bands
    /// (of output rows, tile rows or levels) computed at once, so that it
    /// hands its work to the threads once instead of once or twice per row.
    /// The arena grows by the extra bands' work rows (see `inspect
    /// --threads`); the output is the same for any thread count.
    pub fn threads(mut self, n: usize) -> Self {
        self.options.threads = n;
        self
    }

    /// Compute 3x3 and 3x3x3 convolutions of stride 1 by Winograd's F(4x4,
    /// 3x3) or F(2x2, 3x3), and 5x5 ones (the CGF blocks' among them) by
    /// F(2x2, 5x5), where it pays off, and split more transposed
    /// convolutions into phases (default off: on, fewer multiply-adds, but
    /// up to 4 times those layers' weight bytes and a work buffer; see
    /// [`crate::Options::winograd`]).
    pub fn winograd(mut self, on: bool) -> Self {
        self.options.winograd = on;
        self
    }

    /// Fold BatchNorm into convolutions (default on; off runs them as Mul + Add).
    pub fn fold_batchnorm(mut self, on: bool) -> Self {
        self.options.passes.fold_batchnorm = on;
        self
    }

    /// Fuse activations into convolution epilogues (default on).
    pub fn fuse_activations(mut self, on: bool) -> Self {
        self.options.passes.fuse_activations = on;
        self
    }

    /// Fuse the Attention Feature Volume into one streamed kernel (default on;
    /// off runs its correlation, stem, attention and aggregation as separate
    /// steps, with the whole volumes in the arena).
    pub fn fuse_afv(mut self, on: bool) -> Self {
        self.options.passes.fuse_afv = on;
        self
    }

    /// Stream each inverted-residual expansion with its depthwise reader row by
    /// row (default on; off computes the expanded tensor whole).
    pub fn fuse_expand_depthwise(mut self, on: bool) -> Self {
        self.options.passes.fuse_expand_depthwise = on;
        self
    }

    /// Stream other pairs of 2D convolutions row by row where the tensor
    /// between them is larger than the smaller of their input and output
    /// (default on; off computes it whole).
    pub fn stream_conv_pairs(mut self, on: bool) -> Self {
        self.options.passes.stream_conv_pairs = on;
        self
    }

    /// Fuse each Context-Geometry Fusion block into one kernel, one disparity
    /// level at a time (default on; off runs its sum, convolutions, gate and
    /// product as separate steps on whole volumes).
    pub fn fuse_cgf(mut self, on: bool) -> Self {
        self.options.passes.fuse_cgf = on;
        self
    }

    /// Compute the context upsampling as one kernel that reads the 1/4-scale
    /// disparity and the superpixel weights (default on; off runs the shifted
    /// copies, the upsampling, the product and the sum as separate steps).
    pub fn fuse_context_upsample(mut self, on: bool) -> Self {
        self.options.passes.fuse_context_upsample = on;
        self
    }

    /// Compute the top-k disparity regression as one kernel (default on; off
    /// runs TopK, Softmax, Cast, Mul and ReduceSum as separate steps).
    pub fn fuse_topk_regression(mut self, on: bool) -> Self {
        self.options.passes.fuse_topk_regression = on;
        self
    }

    /// Reorder the steps to lower the peak of live activation bytes (default
    /// on; off runs them in the graph's order).
    pub fn schedule_for_memory(mut self, on: bool) -> Self {
        self.options.schedule = on;
        self
    }

    /// Compute a tensor made from the input images alone a second time, just
    /// before its last reader, where keeping it would raise the peak of live
    /// bytes (default on; with the schedule only). Costs its MACs again.
    pub fn recompute_for_memory(mut self, on: bool) -> Self {
        self.options.recompute = on;
        self
    }

    /// Let each streamed convolution pair compute several output rows per
    /// step where its larger work memory keeps the peak of live bytes
    /// (default on; off streams every pair one row at a time). Same output.
    pub fn pair_rows(mut self, on: bool) -> Self {
        self.options.pair_rows = on;
        self
    }

    /// Calibrate precision on `pairs` synthetic stereo pairs (default 0: off):
    /// every tensor that would overflow fp16 or fall mostly in its subnormal
    /// range in the all-f32 build is kept in f32 (see [`crate::calibrate`]).
    pub fn calibrate(mut self, pairs: usize) -> Self {
        self.options.calibrate = pairs;
        self
    }

    /// Keep these tensors (ONNX names) in f32 instead of fp16.
    pub fn keep_f32<I: IntoIterator<Item = S>, S: Into<String>>(mut self, names: I) -> Self {
        self.options.keep_f32.extend(names.into_iter().map(Into::into));
        self
    }

    /// Per-channel mean and std the model expects (default: ImageNet), used
    /// for the RGB8 entry point.
    pub fn normalisation(mut self, mean: [f32; 3], std: [f32; 3]) -> Self {
        self.options.normalisation = Normalisation { mean, std };
        self
    }

    /// Reference build: all weights and activations in f32 (default off).
    /// Verification builds this next to the fp16 build: the f32 build must
    /// match an fp32 runtime to f32 precision, which isolates kernel logic
    /// from fp16 rounding.
    pub fn f32_reference(mut self, on: bool) -> Self {
        self.options.f32_reference = on;
        self
    }

    /// Put the weight blob in this linker section (e.g. `.weights`, placed by
    /// the firmware's linker script in external RAM or flash). Default: `.rodata`.
    pub fn weights_link_section(mut self, section: impl Into<String>) -> Self {
        self.options.weights_section = Some(section.into());
        self
    }

    /// Fail unless the model's disparity range (its cost volume's levels x 4)
    /// is `maxdisp`: a guard against building firmware for the wrong export.
    pub fn maxdisp(mut self, maxdisp: usize) -> Self {
        self.options.maxdisp = Some(maxdisp);
        self
    }

    /// Compile without writing anything (for inspection and tests).
    pub fn compile(&self) -> Result<Compiled> {
        compile::compile(&self.model, &self.options)
    }

    /// Compile and write `<name>.rs` and `<name>.weights.bin` into `out_dir`.
    /// Inside a build script it also prints `cargo:rerun-if-changed` for the model.
    pub fn generate(&self, out_dir: impl AsRef<Path>) -> Result<Generated> {
        if std::env::var_os("OUT_DIR").is_some() && std::env::var_os("CARGO_MANIFEST_DIR").is_some() {
            println!("cargo:rerun-if-changed={}", self.model.display());
        }
        let compiled = self.compile()?;
        let emitted = emit::write(&compiled, &self.name, out_dir.as_ref())?;
        Ok(Generated { source: emitted.source, weights: emitted.weights, compiled })
    }
}
