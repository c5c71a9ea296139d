//! Precision calibration keeps in f32 exactly the tensors fp16 cannot hold.

mod common;

use cgi_stereo_codegen::compile::compile_source;
use cgi_stereo_codegen::passes::precision::Storage;
use cgi_stereo_codegen::{execute, parse, Compiled, Options};
use common::{images, Model, A};

/// disparity = mean_c(Conv1x1(left) * 1e-4) + mean_c((right * 1e-7) * 1e7): the
/// convolution's output (`big`) reaches ~1e5, past fp16's 65504; `tiny` lies
/// wholly below fp16's smallest normal value.
fn model() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[2, 3, 1, 1], vec![3e4, 3e4, 3e4, -3e4, 2e4, 1e4])
        .init_f32("down", &[], vec![1e-4])
        .init_f32("small", &[], vec![1e-7])
        .init_f32("large", &[], vec![1e7])
        .init_i64("axes", &[1], vec![1])
        .node("conv", "Conv", &["left", "w"], &["big"], vec![])
        .node("scale", "Mul", &["big", "down"], &["scaled"], vec![])
        .node("mean", "ReduceMean", &["scaled", "axes"], &["a"], vec![("keepdims", A::Int(0))])
        .node("shrink", "Mul", &["right", "small"], &["tiny"], vec![])
        .node("grow", "Mul", &["tiny", "large"], &["back"], vec![])
        .node("mean2", "ReduceMean", &["back", "axes"], &["b"], vec![("keepdims", A::Int(0))])
        .node("sum", "Add", &["a", "b"], &["disparity"], vec![])
        .output("disparity");
    m
}

fn build(calibrate: usize, f32_reference: bool) -> Compiled {
    let src = parse::decode(&model().bytes(), std::path::Path::new("cal.onnx")).expect("decodes");
    let mut o = Options::new(64, 128);
    o.calibrate = calibrate;
    o.f32_reference = f32_reference;
    compile_source(&src, &o).expect("compiles")
}

fn storage(c: &Compiled, name: &str) -> Option<Storage> {
    c.program.tensors.iter().find(|t| t.name == name).and_then(|t| t.storage)
}

fn run(c: &Compiled) -> Vec<f32> {
    let n = 3 * 64 * 128;
    let left: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 / 25.0) - 2.0).collect();
    let right: Vec<f32> = (0..n).map(|i| ((i * 53 % 97) as f32 / 24.0) - 2.0).collect();
    let images = cgi_stereo_runtime::image::Images::F32 { left: &left, right: &right };
    execute::run(c, images, &mut cgi_stereo_runtime::NoProbe).expect("runs")
}

#[test]
fn overflowing_and_underflowing_tensors_are_kept_in_f32() {
    let plain = build(0, false);
    let calibrated = build(2, false);
    let cal = calibrated.calibration.as_ref().expect("calibration ran");
    assert_eq!(cal.pairs, 2);
    let mut kept = cal.keep_f32();
    kept.sort();
    assert_eq!(kept, ["big", "tiny"]);
    let reason = |n: &str| cal.tensors.iter().find(|t| t.name == n).and_then(|t| t.keep_f32);
    assert_eq!((reason("big"), reason("tiny"), reason("scaled")), (Some("range"), Some("underflow"), None));
    assert_eq!(storage(&plain, "big"), Some(Storage::F16));
    assert_eq!(storage(&calibrated, "big"), Some(Storage::F32));
    assert_eq!(storage(&calibrated, "tiny"), Some(Storage::F32));
    assert_eq!(storage(&calibrated, "scaled"), Some(Storage::F16));
    // Against the all-f32 build: the calibrated one is within fp16 rounding of
    // the outputs (|disparity| < 16, so 2^-11 * 16 plus the rounding of `scaled`),
    // the plain one is not (its `big` saturates at 65504).
    let (want, good, bad) = (run(&build(0, true)), run(&calibrated), run(&plain));
    let err = |v: &[f32]| v.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(err(&good) < 2e-2, "calibrated error {}", err(&good));
    assert!(err(&bad) > 1.0, "plain error {}", err(&bad));
}
