//! Shape arithmetic of plain exports folds to constants at the chosen
//! resolution, and BatchNorm / activations fold into convolutions.

mod common;

use cgi_stereo_codegen::lower::Kernel;
use common::{compile, compile_with, images, Model, A};

/// disparity = Reshape(ReduceMean(left), Concat(Shape(left)[0], Shape(left)[2:4]))
/// written the way torch.onnx.export writes size-dependent code.
fn shape_arithmetic_model() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_i64("axes1", &[1], vec![1])
        .init_i64("i0", &[1], vec![0])
        .init_i64("s2", &[1], vec![2])
        .init_i64("e4", &[1], vec![4])
        .node("mean", "ReduceMean", &["left", "axes1"], &["m"], vec![("keepdims", A::Int(1))])
        .node("shape", "Shape", &["left"], &["shp"], vec![])
        .node("batch", "Gather", &["shp", "i0"], &["b"], vec![("axis", A::Int(0))])
        .node("hw", "Slice", &["shp", "s2", "e4"], &["hw"], vec![])
        .node("h_times_1", "Mul", &["hw", "hw"], &["hw2"], vec![])
        .node("cat", "Concat", &["b", "hw"], &["target"], vec![("axis", A::Int(0))])
        .node("reshape", "Reshape", &["m", "target"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn shape_ops_fold_and_leave_only_compute() {
    let c = compile(&shape_arithmetic_model().bytes(), 64, 128).expect("compiles");
    let kinds: Vec<&str> = c.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds, ["input", "input", "reduce"], "Shape/Gather/Slice/Concat/Reshape leave no step");
    let out = c.graph.outputs[0];
    assert_eq!(c.graph.shape(out), [1, 64, 128]);
    // The same file specialises to another resolution.
    let c2 = compile(&shape_arithmetic_model().bytes(), 96, 160).expect("compiles");
    assert_eq!(c2.graph.shape(c2.graph.outputs[0]), [1, 96, 160]);
}

#[test]
fn batchnorm_and_activation_fold_into_the_convolution() {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[2, 3, 3, 3], (0..54).map(|i| i as f32 * 0.01).collect())
        .init_f32("gamma", &[2], vec![1.5, 0.5])
        .init_f32("beta", &[2], vec![0.1, -0.2])
        .init_f32("mean", &[2], vec![0.3, 0.4])
        .init_f32("var", &[2], vec![4.0, 0.25])
        .init_f32("wd", &[1, 2, 1, 1], vec![1.0, 1.0])
        .init_i64("axes", &[1], vec![1])
        .node("conv", "Conv", &["left", "w"], &["c"], vec![("pads", A::Ints(vec![1, 1, 1, 1]))])
        .node(
            "bn",
            "BatchNormalization",
            &["c", "gamma", "beta", "mean", "var"],
            &["n"],
            vec![("epsilon", A::Float(0.0))],
        )
        .node("act", "LeakyRelu", &["n"], &["a"], vec![("alpha", A::Float(0.1))])
        .node("head", "Conv", &["a", "wd"], &["d"], vec![])
        .node("sq", "Squeeze", &["d", "axes"], &["disparity"], vec![])
        .output("disparity");
    let c = compile(&m.bytes(), 64, 128).expect("compiles");
    let convs: Vec<&cgi_stereo_runtime::conv::Conv> =
        c.program.steps.iter().filter_map(|s| if let Kernel::Conv(p) = &s.kernel { Some(p) } else { None }).collect();
    assert_eq!(convs.len(), 2, "BatchNorm and LeakyRelu leave no step of their own");
    assert_eq!(convs[0].act, cgi_stereo_runtime::conv::Activation::LeakyRelu(0.1));
    // Blocked order, one block of 2 channels: (oc, ci, tap) at (ci * 9 + tap) * 2 + oc.
    let at = |oc: usize, ci: usize, tap: usize| (ci * 9 + tap) * 2 + oc;
    // Folded weight of output channel 1: w * gamma / sqrt(var) = w * 0.5 / 0.5.
    let w = c.program.weights.entries.iter().find(|e| e.name.starts_with("w+bn")).expect("folded weight");
    assert!((w.values[at(1, 0, 0)] - 0.27).abs() < 1e-6, "{}", w.values[at(1, 0, 0)]);
    // Of output channel 0: w * 1.5 / 2.
    assert!((w.values[at(0, 0, 0)] - 0.0).abs() < 1e-9 && (w.values[at(0, 0, 1)] - 0.01 * 0.75).abs() < 1e-6);
    let b = c.program.weights.entries.iter().find(|e| e.name.contains("bias+bn")).expect("folded bias");
    // beta - mean * gamma / sqrt(var)
    assert!((b.values[0] - (0.1 - 0.3 * 0.75)).abs() < 1e-6 && (b.values[1] - (-0.2 - 0.4)).abs() < 1e-6);
}

/// A 3x3 convolution to 10 channels (a block of 8 and one of 2) from the 3
/// of the left image, then a 1x1 head: ONNX weight element `(oc, ci, tap)` of
/// the first is `oc * 27 + ci * 9 + tap`.
fn ten_channel_model() -> Model {
    channels_model(10)
}

/// A 3x3 convolution 3 -> `c` (weight element `i` = i) and a 1x1 head to one channel.
fn channels_model(c: i64) -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[c, 3, 3, 3], (0..c * 27).map(|i| i as f32).collect())
        .init_f32("wd", &[1, c, 1, 1], (0..c).map(|i| i as f32).collect())
        .init_i64("axes", &[1], vec![1])
        .node("conv", "Conv", &["left", "w"], &["c"], vec![("pads", A::Ints(vec![1, 1, 1, 1]))])
        .node("head", "Conv", &["c", "wd"], &["d"], vec![])
        .node("sq", "Squeeze", &["d", "axes"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn convolution_weights_are_blocked_without_padding() {
    let c = compile(&ten_channel_model().bytes(), 64, 128).expect("compiles");
    let layouts: Vec<_> = c
        .program
        .steps
        .iter()
        .filter_map(|s| if let Kernel::Conv(p) = &s.kernel { Some(p.layout) } else { None })
        .collect();
    use cgi_stereo_runtime::conv::WeightLayout;
    assert_eq!(layouts, [WeightLayout::Blocked, WeightLayout::Blocked]);
    let w = c.program.weights.entries.iter().find(|e| e.name == "w").expect("weight");
    assert_eq!((w.values.len(), w.params), (270, 270), "no padding");
    // Per block [c_in][tap][channels of the block], the block of 2 after the
    // block of 8: ONNX element (oc, ci, tap) = oc * 27 + ci * 9 + tap.
    for (oc, ci, tap) in [(0, 0, 0), (1, 0, 0), (7, 2, 8), (8, 0, 0), (9, 0, 0), (8, 1, 4), (9, 2, 8)] {
        let (start, nb) = if oc < 8 { (0, 8) } else { (8 * 27, 2) };
        let blocked = start + (ci * 9 + tap) * nb + oc % 8;
        assert_eq!(w.values[blocked], (oc * 27 + ci * 9 + tap) as f64, "({oc}, {ci}, {tap})");
    }
    // The one-channel head: a single block of 1, the ONNX order.
    let wd = c.program.weights.entries.iter().find(|e| e.name == "wd").expect("head weight");
    assert_eq!(wd.values, (0..10).map(f64::from).collect::<Vec<_>>());
}

/// `G` of F(2x2, 3x3).
const G2: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
/// `G` of F(4x4, 3x3) (points 0, 1, -1, 2, -2 and infinity).
const G4: [[f64; 3]; 6] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 2.0 / 24.0, 4.0 / 24.0],
    [1.0 / 24.0, -2.0 / 24.0, 4.0 / 24.0],
    [0.0, 0.0, 1.0],
];

/// That the transformed weights `values` of a 3x3 (or `kd`x3x3) convolution
/// `c_in -> 34` hold `G g G^T` of kernels `(oc, ci, kz)` (the weight at ONNX
/// index `i` being `i`), position `e = a i + j` at the block's
/// `[P][kd][c_in][nb]` place: against the formula written out here.
fn assert_transformed<const A: usize>(
    values: &[f64],
    g: &[[f64; 3]; A],
    c_in: usize,
    kd: usize,
    kernels: &[(usize, usize, usize)],
) {
    let (positions, taps) = (A * A, kd * c_in);
    for &(oc, ci, kz) in kernels {
        let (start, nb) = if oc < 32 { (oc / 8 * 8 * positions * taps, 8) } else { (32 * positions * taps, 2) };
        for e in 0..positions {
            let (i, j) = (e / A, e % A);
            let mut u = 0.0;
            for (k, gi) in g[i].iter().enumerate() {
                for (l, gj) in g[j].iter().enumerate() {
                    u += gi * ((((oc * c_in + ci) * kd + kz) * 9 + k * 3 + l) as f64) * gj;
                }
            }
            let at = start + (e * taps + kz * c_in + ci) * nb + oc % 8;
            assert!((values[at] - u).abs() < 1e-9, "({oc}, {ci}, {kz}, {e}): {} vs {u}", values[at]);
        }
    }
}

/// The Winograd steps' output tile sides.
fn tiles(c: &cgi_stereo_codegen::Compiled) -> Vec<usize> {
    c.program
        .steps
        .iter()
        .filter_map(|s| if let Kernel::Winograd(k) = &s.kernel { Some(k.tile) } else { None })
        .collect()
}

#[test]
fn a_3x3_convolution_of_stride_1_gets_the_winograd_kernel_and_transformed_weights() {
    let on = cgi_stereo_codegen::Options { winograd: true, ..cgi_stereo_codegen::Options::new(64, 128) };
    let c = compile_with(&channels_model(34).bytes(), &on).expect("compiles");
    let kinds: Vec<&str> = c.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds, ["input", "input", "winograd", "conv"], "the 1x1 head stays direct");
    assert_eq!(tiles(&c), [4], "64x128 outputs: F(4x4, 3x3)");
    let w = c.program.weights.entries.iter().find(|e| e.name == "w").expect("weight");
    assert_eq!((w.values.len(), w.params), (36 * 918 / 9, 918), "36 values per kernel, 9 parameters");
    assert_transformed(&w.values, &G4, 3, 1, &[(0, 0, 0), (7, 2, 0), (8, 1, 0), (32, 0, 0), (33, 2, 0)]);
    // With fewer than four channel blocks a 2D convolution stays direct.
    assert_eq!(kinds_with_winograd(&ten_channel_model()), ["input", "input", "conv", "conv"], "10 channels: direct");
    assert_eq!(kinds_with_winograd(&channels_model(16)), ["input", "input", "conv", "conv"], "16 channels: direct");
}

/// Three slices (left, right, left) through a 3x3x3 convolution 3 -> `c_out`
/// and a 1x1x1 head to one channel, averaged over the slices.
fn depth_model(c_out: i64) -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[c_out, 3, 3, 3, 3], (0..c_out * 81).map(|i| i as f32).collect())
        .init_f32("wd", &[1, c_out, 1, 1, 1], (0..c_out).map(|i| i as f32).collect())
        .init_i64("at2", &[1], vec![2])
        .init_i64("at1", &[1], vec![1])
        .node("ul", "Unsqueeze", &["left", "at2"], &["l5"], vec![])
        .node("ur", "Unsqueeze", &["right", "at2"], &["r5"], vec![])
        .node("cat", "Concat", &["l5", "r5", "l5"], &["v"], vec![("axis", A::Int(2))])
        .node("conv", "Conv", &["v", "w"], &["c"], vec![("pads", A::Ints(vec![1, 1, 1, 1, 1, 1]))])
        .node("head", "Conv", &["c", "wd"], &["d"], vec![])
        .node("mean", "ReduceMean", &["d", "at2"], &["e"], vec![("keepdims", A::Int(0))])
        .node("sq", "Squeeze", &["e", "at1"], &["disparity"], vec![])
        .output("disparity");
    m
}

/// Kernel names of `m`'s steps at 64x128 with Winograd on.
fn kinds_with_winograd(m: &Model) -> Vec<&'static str> {
    let on = cgi_stereo_codegen::Options { winograd: true, ..cgi_stereo_codegen::Options::new(64, 128) };
    let c = compile_with(&m.bytes(), &on).expect("compiles");
    c.program.steps.iter().map(|s| s.kernel.name()).collect()
}

#[test]
fn a_3x3_convolution_of_small_output_slices_takes_2x2_tiles() {
    // A 1x1 convolution of stride 8 first: the 3x3 one sees 8x16 pixels,
    // fewer than 32 tiles of 4x4.
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w0", &[3, 3, 1, 1], (0..9).map(|i| i as f32).collect())
        .init_f32("w", &[34, 3, 3, 3], (0..34 * 27).map(|i| i as f32).collect())
        .init_f32("wd", &[1, 34, 1, 1], (0..34).map(|i| i as f32).collect())
        .init_i64("axes", &[1], vec![1])
        .node("down", "Conv", &["left", "w0"], &["l8"], vec![("strides", A::Ints(vec![8, 8]))])
        .node("conv", "Conv", &["l8", "w"], &["c"], vec![("pads", A::Ints(vec![1, 1, 1, 1]))])
        .node("head", "Conv", &["c", "wd"], &["d"], vec![])
        .init_f32("scales", &[4], vec![1.0, 1.0, 8.0, 8.0])
        .node("up", "Resize", &["d", "", "scales"], &["u"], vec![("mode", A::Str("nearest".into()))])
        .node("sq", "Squeeze", &["u", "axes"], &["disparity"], vec![])
        .output("disparity");
    let on = cgi_stereo_codegen::Options { winograd: true, ..cgi_stereo_codegen::Options::new(64, 128) };
    let c = compile_with(&m.bytes(), &on).expect("compiles");
    assert_eq!(tiles(&c), [2], "8x16 outputs: F(2x2, 3x3)");
    let w = c.program.weights.entries.iter().find(|e| e.name == "w").expect("weight");
    assert_eq!((w.values.len(), w.params), (16 * 918 / 9, 918), "16 values per kernel, 9 parameters");
    assert_transformed(&w.values, &G2, 3, 1, &[(0, 0, 0), (7, 2, 0), (8, 1, 0), (32, 0, 0), (33, 2, 0)]);
}

#[test]
fn a_3x3x3_convolution_pays_off_by_winograd_from_two_channel_blocks() {
    let by_winograd = |c_out| kinds_with_winograd(&depth_model(c_out)).contains(&"winograd");
    assert!(by_winograd(16), "16 output channels (the hourglass's 16 -> 16 layers)");
    assert!(!by_winograd(15), "15: one full block and a partial one, direct");
    assert!(!by_winograd(8), "8 (the corr stem's 1 -> 8): direct");
}

#[test]
fn a_3x3x3_convolution_of_stride_1_gets_the_winograd_kernel_with_its_depth_taps() {
    let on = cgi_stereo_codegen::Options { winograd: true, ..cgi_stereo_codegen::Options::new(64, 128) };
    let c = compile_with(&depth_model(34).bytes(), &on).expect("compiles");
    let wino: Vec<_> = c
        .program
        .steps
        .iter()
        .filter_map(|s| if let Kernel::Winograd(k) = &s.kernel { Some(k.conv) } else { None })
        .collect();
    assert_eq!(wino.len(), 1, "the 3x3x3 convolution is the one Winograd step");
    assert_eq!((wino[0].input, wino[0].kernel), ([3, 64, 128], [3, 3, 3]));
    let w = c.program.weights.entries.iter().find(|e| e.name == "w").expect("weight");
    assert_eq!(tiles(&c), [4], "64x128 slices: F(4x4, 3x3)");
    assert_eq!((w.values.len(), w.params), (36 * 2754 / 9, 2754), "36 values per 3x3 kernel, 27 parameters each");
    // Taps kz * c_in + ci, 9 of them.
    assert_transformed(&w.values, &G4, 3, 3, &[(0, 0, 0), (7, 2, 1), (8, 1, 2), (32, 1, 1), (33, 2, 0)]);
}
