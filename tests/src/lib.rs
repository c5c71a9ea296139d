//! The verification suite's shared code: the generated kernels (see
//! `build.rs`), test inputs, a probe that records every tensor, and the
//! tolerances, derived from fp16 precision (see [`tolerance`]).

use cgi_stereo_runtime as rt;

pub mod compare;
pub mod depth;
pub mod inputs;
pub mod tolerance;

/// One generated module, callable through a function pointer.
#[derive(Clone, Copy)]
pub struct Kernel {
    /// Module name.
    pub name: &'static str,
    /// The ONNX file it was generated from.
    pub onnx: &'static str,
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// ONNX name of the cost volume (the TopK input).
    pub cost: &'static str,
    /// Disparity levels of the cost volume.
    pub levels: usize,
    /// Built with BatchNorm folding and activation fusion.
    pub fused: bool,
    /// All-f32 reference build.
    pub f32_reference: bool,
    /// Run on an RGB8 pair, reporting every tensor to the probe; returns the disparity.
    pub run: fn(rt::image::Images<'_>, &mut dyn rt::Probe) -> Result<Vec<f32>, rt::Error>,
    /// Run with the convolutions split over this many threads; returns the disparity.
    pub run_threads: fn(rt::image::Images<'_>, usize) -> Result<Vec<f32>, rt::Error>,
}

/// A [`Kernel`] for a generated module (its arena is a `static`).
#[macro_export]
macro_rules! kernel {
    ($m:ident, $onnx:expr, $cost:expr, $levels:expr, $fused:expr, $f32:expr) => {
        $crate::Kernel {
            name: stringify!($m),
            onnx: $onnx,
            h: $m::HEIGHT,
            w: $m::WIDTH,
            cost: $cost,
            levels: $levels,
            fused: $fused,
            f32_reference: $f32,
            run: |images, probe| {
                static ARENA: std::sync::Mutex<$m::Arena> = std::sync::Mutex::new($m::Arena::new());
                let mut arena = ARENA.lock().unwrap_or_else(|e| e.into_inner());
                let mut out: Box<[f32; $m::OUTPUT_LEN]> =
                    vec![0f32; $m::OUTPUT_LEN].into_boxed_slice().try_into().expect("output buffer");
                $m::infer_probed(&mut arena, images, &mut out, probe).map(|()| out.to_vec())
            },
            run_threads: |images, threads| {
                static ARENA: std::sync::Mutex<$m::Arena> = std::sync::Mutex::new($m::Arena::new());
                let mut arena = ARENA.lock().unwrap_or_else(|e| e.into_inner());
                let mut out: Box<[f32; $m::OUTPUT_LEN]> =
                    vec![0f32; $m::OUTPUT_LEN].into_boxed_slice().try_into().expect("output buffer");
                let par = rt::parallel::Threads::new(threads);
                $m::infer_parallel(&mut arena, images, &mut out, &par).map(|()| out.to_vec())
            },
        }
    };
}

include!(concat!(env!("OUT_DIR"), "/models.rs"));

/// The kernel named `name`.
pub fn kernel(name: &str) -> Kernel {
    all().into_iter().find(|k| k.name == name).unwrap_or_else(|| panic!("no generated kernel '{name}'"))
}

/// Every computed tensor of one inference, in schedule order (the last report of a name wins).
#[derive(Debug, Default)]
pub struct Recorder {
    /// `(name, shape, values)`; integer tensors are skipped.
    pub tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
}

impl Recorder {
    /// The recorded tensor `name`.
    pub fn get(&self, name: &str) -> Option<&[f32]> {
        self.tensors.iter().find(|t| t.0 == name).map(|t| t.2.as_slice())
    }
}

impl rt::Probe for Recorder {
    fn tensor(&mut self, name: &str, shape: &[usize], data: rt::TensorData<'_>) {
        if matches!(data, rt::TensorData::I64(_)) {
            return;
        }
        let values = (0..data.len()).map(|i| data.get_f32(i)).collect();
        match self.tensors.iter_mut().find(|t| t.0 == name) {
            Some(t) => t.2 = values,
            None => self.tensors.push((name.to_string(), shape.to_vec(), values)),
        }
    }
}
