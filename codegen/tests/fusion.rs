//! The Attention Feature Volume fusion: it matches the block by structure,
//! computes what the unfused steps compute, shrinks the arena, and leaves the
//! graph alone when an intermediate is read elsewhere.

mod common;

use cgi_stereo_codegen::compile::compile_source;
use cgi_stereo_codegen::{execute, parse, Compiled, Options};
use common::{images, Model, A};

const LEVELS: i64 = 12;
const H: usize = 64;
const W: usize = 128;

/// A small AFV in the form `tools/` exports: the images themselves are the
/// matching features (C = 3), four stem channels, a 1x1 attention from the left
/// image, a 1x3x3 aggregation; the disparity is the mean of the volume over
/// channels and levels. With `leak`, the stacked correlation is also a graph
/// output, so the block must stay unfused. With `consumer`, a 3x3x3 stride-2
/// convolution (as the hourglass's first) reads the volume before the head.
fn afv_model(leak: bool, swap_operands: bool, consumer: bool) -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_i64("ax1", &[1], vec![1])
        .init_i64("ax2", &[1], vec![2])
        .init_i64("ax12", &[2], vec![1, 2])
        .init_i64("ax3", &[1], vec![3])
        .init_f32("eps", &[], vec![1e-5])
        .init_i64("pads", &[8], vec![0, 0, 0, LEVELS - 1, 0, 0, 0, 0])
        .init_f32("stem_w", &[4, 1, 3, 3, 3], (0..108).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.05).collect())
        .init_f32("stem_b", &[4], vec![0.1, -0.1, 0.0, 0.2])
        .init_f32("att_w", &[4, 3, 1, 1], (0..12).map(|i| ((i * 3 % 7) as f32 - 3.0) * 0.2).collect())
        .init_f32("agg_w", &[4, 4, 1, 3, 3], (0..144).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.04).collect())
        .init_f32("agg_b", &[4], vec![0.05, 0.0, -0.05, 0.1])
        .init_f32("down_w", &[6, 4, 3, 3, 3], (0..648).map(|i| ((i * 11 % 17) as f32 - 8.0) * 0.02).collect())
        .init_f32("down_b", &[6], vec![0.0, 0.1, -0.1, 0.2, 0.0, 0.05]);
    for (side, x) in [("l", "left"), ("r", "right")] {
        m.node(
            &format!("{side}_norm"),
            "ReduceL2",
            &[x, "ax1"],
            &[&format!("{side}_n")],
            vec![("keepdims", A::Int(1))],
        );
        let add_in =
            if swap_operands { ["eps".to_string(), format!("{side}_n")] } else { [format!("{side}_n"), "eps".into()] };
        m.node(&format!("{side}_add"), "Add", &[&add_in[0], &add_in[1]], &[&format!("{side}_d")], vec![]);
        m.node(&format!("{side}_div"), "Div", &[x, &format!("{side}_d")], &[&format!("{side}_u")], vec![]);
    }
    m.node("pad", "Pad", &["r_u", "pads"], &["rp"], vec![]);
    let mut planes = Vec::new();
    for d in 0..LEVELS {
        let (s, e) = (format!("s{d}"), format!("e{d}"));
        m.init_i64(&s, &[1], vec![LEVELS - 1 - d]).init_i64(&e, &[1], vec![LEVELS - 1 - d + W as i64]);
        m.node(&format!("slice{d}"), "Slice", &["rp", &s, &e, "ax3"], &[&format!("sl{d}")], vec![]);
        let mul_in =
            if swap_operands { [format!("sl{d}"), "l_u".into()] } else { ["l_u".to_string(), format!("sl{d}")] };
        m.node(&format!("mul{d}"), "Mul", &[&mul_in[0], &mul_in[1]], &[&format!("p{d}")], vec![]);
        m.node(
            &format!("mean{d}"),
            "ReduceMean",
            &[&format!("p{d}"), "ax1"],
            &[&format!("c{d}")],
            vec![("keepdims", A::Int(1))],
        );
        m.node(&format!("unsq{d}"), "Unsqueeze", &[&format!("c{d}"), "ax2"], &[&format!("u{d}")], vec![]);
        planes.push(format!("u{d}"));
    }
    let planes: Vec<&str> = planes.iter().map(String::as_str).collect();
    m.node("stack", "Concat", &planes, &["corr"], vec![("axis", A::Int(2))])
        .node("stem", "Conv", &["corr", "stem_w", "stem_b"], &["stem_c"], vec![("pads", A::Ints(vec![1; 6]))])
        .node("stem_act", "LeakyRelu", &["stem_c"], &["stem_a"], vec![("alpha", A::Float(0.01))])
        .node("att", "Conv", &["left", "att_w"], &["att2"], vec![])
        .node("att_unsq", "Unsqueeze", &["att2", "ax2"], &["att"], vec![])
        .node("weigh", "Mul", &["stem_a", "att"], &["afv"], vec![])
        .node("agg", "Conv", &["afv", "agg_w", "agg_b"], &["agg_c"], vec![("pads", A::Ints(vec![0, 1, 1, 0, 1, 1]))])
        .node("agg_act", "LeakyRelu", &["agg_c"], &["vol"], vec![("alpha", A::Float(0.01))]);
    let head_in = if consumer {
        let attrs = vec![("pads", A::Ints(vec![1; 6])), ("strides", A::Ints(vec![2, 2, 2]))];
        m.node("down", "Conv", &["vol", "down_w", "down_b"], &["down_c"], attrs)
            .node("down_act", "LeakyRelu", &["down_c"], &["down"], vec![("alpha", A::Float(0.01))])
            .node("up", "Resize", &["down", "", "up_scales"], &["vol_up"], vec![("mode", A::Str("nearest".into()))])
            .init_f32("up_scales", &[5], vec![1.0, 1.0, 2.0, 2.0, 2.0]);
        "vol_up"
    } else {
        "vol"
    };
    m.node("head", "ReduceMean", &[head_in, "ax12"], &["disparity"], vec![("keepdims", A::Int(0))]).output("disparity");
    if leak {
        m.output("corr");
    }
    m
}

fn build(m: &Model, fuse: bool) -> Compiled {
    let src = parse::decode(&m.bytes(), std::path::Path::new("afv.onnx")).expect("decodes");
    let mut o = Options::new(H, W);
    o.passes.fuse_afv = fuse;
    compile_source(&src, &o).expect("compiles")
}

fn afv_steps(c: &Compiled) -> usize {
    c.program.steps.iter().filter(|s| s.kernel.name() == "afv").count()
}

fn run(c: &Compiled) -> Vec<f32> {
    let n = 3 * H * W;
    let left: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    let right: Vec<f32> = (0..n).map(|i| ((i * 53 % 97) as f32 / 48.0) - 1.0).collect();
    let images = cgi_stereo_runtime::image::Images::F32 { left: &left, right: &right };
    execute::run(c, images, &mut cgi_stereo_runtime::NoProbe).expect("runs")
}

#[test]
fn the_block_fuses_into_one_step_that_computes_the_same_volume() {
    for (swap, consumer) in [(false, false), (true, false), (false, true)] {
        let m = afv_model(false, swap, consumer);
        let (fused, unfused) = (build(&m, true), build(&m, false));
        assert_eq!(afv_steps(&fused), 1, "operand order swapped: {swap}");
        assert_eq!(afv_steps(&unfused), 0);
        // Nothing of the block is left: only inputs, the attention, the fused step and the head.
        let kinds: Vec<&str> = fused.program.steps.iter().map(|s| s.kernel.name()).collect();
        let want: &[&str] = if consumer {
            &["input", "input", "conv", "afv", "resize", "reduce"]
        } else {
            &["input", "input", "conv", "afv", "reduce"]
        };
        assert_eq!(kinds, want, "the consumer convolution is streamed with the block: {consumer}");
        assert_eq!(fused.macs(), unfused.macs(), "the stem and aggregation MACs are all still counted");
        assert!(
            fused.plan.arena_bytes < unfused.plan.arena_bytes,
            "{} vs {}",
            fused.plan.arena_bytes,
            unfused.plan.arena_bytes
        );
        let (a, b) = (run(&fused), run(&unfused));
        // fp16 activations: both paths round every stored value to fp16 (2^-11
        // relative); the fused correlation skips the fp16 rounding of the
        // normalised features and products, so they differ by a few such roundings.
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() <= 8.0 * 2f32.powi(-11) * scale, "pixel {i}: fused {x} vs unfused {y}");
        }
    }
}

#[test]
fn a_block_whose_correlation_is_read_elsewhere_stays_unfused() {
    let c = build(&afv_model(true, false, false), true);
    assert_eq!(afv_steps(&c), 0);
}

/// left -> 1x1 expansion 3 -> 18 (ReLU6) -> depthwise 3x3 (ReLU6) -> 1x1 to one channel.
fn inverted_residual() -> Model {
    let mut m = inverted_residual_to("p");
    m.node("sq", "Squeeze", &["p", "axes"], &["disparity"], vec![]).output("disparity");
    m
}

/// [`inverted_residual`] up to its one-channel projection, named `out`.
fn inverted_residual_to(out: &str) -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("we", &[18, 3, 1, 1], (0..54).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.1).collect())
        .init_f32("wd", &[18, 1, 3, 3], (0..162).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.05).collect())
        .init_f32("wp", &[1, 18, 1, 1], (0..18).map(|i| (i as f32 - 9.0) * 0.02).collect())
        .init_f32("lo", &[], vec![0.0])
        .init_f32("hi", &[], vec![6.0])
        .init_i64("axes", &[1], vec![1])
        .node("expand", "Conv", &["left", "we"], &["e"], vec![])
        .node("e6", "Clip", &["e", "lo", "hi"], &["e_a"], vec![])
        .node("dw", "Conv", &["e_a", "wd"], &["d"], vec![("group", A::Int(18)), ("pads", A::Ints(vec![1; 4]))])
        .node("d6", "Clip", &["d", "lo", "hi"], &["d_a"], vec![])
        .node("project", "Conv", &["d_a", "wp"], &[out], vec![]);
    m
}

#[test]
fn an_expansion_and_its_depthwise_reader_stream_bit_identically() {
    let m = inverted_residual();
    let src = parse::decode(&m.bytes(), std::path::Path::new("ir.onnx")).expect("decodes");
    let build = |expand: bool, pairs: bool| {
        let mut o = Options::new(H, W);
        o.passes.fuse_expand_depthwise = expand;
        o.passes.stream_conv_pairs = pairs;
        compile_source(&src, &o).expect("compiles")
    };
    let (fused, unfused) = (build(true, true), build(false, false));
    let kinds = |c: &Compiled| c.program.steps.iter().map(|s| s.kernel.name()).collect::<Vec<_>>();
    assert_eq!(kinds(&fused), ["input", "input", "conv_pair", "conv"]);
    // The other pairs' pass leaves an inverted residual to this one: with
    // it off, the expanded tensor is whole.
    assert_eq!(kinds(&build(false, true)), ["input", "input", "conv", "conv", "conv"]);
    assert_eq!(fused.macs(), unfused.macs());
    // The 18-channel expanded tensor is gone: only a few rows of it are kept.
    let expanded = 18 * H * W * 2;
    assert!(
        fused.plan.arena_bytes + expanded / 2 < unfused.plan.arena_bytes,
        "{} vs {}",
        fused.plan.arena_bytes,
        unfused.plan.arena_bytes
    );
    let (a, b) = (run(&fused), run(&unfused));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "fused and unfused differ");
}

/// The rows per step of the pair in `c` (the one `conv_pair` step).
fn pair_rows(c: &Compiled) -> usize {
    let pairs: Vec<usize> = c
        .program
        .steps
        .iter()
        .filter_map(|s| match &s.kernel {
            cgi_stereo_codegen::lower::Kernel::ConvPair(p) => Some(p.rows),
            _ => None,
        })
        .collect();
    assert_eq!(pairs.len(), 1, "one streamed pair");
    pairs[0]
}

#[test]
fn a_pair_below_the_peak_computes_its_rows_at_once_and_one_at_the_peak_streams_them() {
    // The inverted residual alone: its step is the arena's peak, so any
    // more work memory would raise it.
    let build = |m: &Model, rows: bool| {
        let src = parse::decode(&m.bytes(), std::path::Path::new("ir.onnx")).expect("decodes");
        let mut o = Options::new(H, W);
        o.pair_rows = rows;
        compile_source(&src, &o).expect("compiles")
    };
    assert_eq!(pair_rows(&build(&inverted_residual(), true)), 1);
    // With a 48-channel layer after it the peak is there, and the pair has
    // room for all its rows: the arena stays, the output's bits too.
    let mut tail = inverted_residual_to("p");
    tail.init_f32("ww", &[48, 1, 3, 3], (0..432).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.05).collect())
        .init_f32("wn", &[1, 48, 1, 1], (0..48).map(|i| (i as f32 - 24.0) * 0.01).collect())
        .node("wide", "Conv", &["p", "ww"], &["w48"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("narrow", "Conv", &["w48", "wn"], &["n"], vec![])
        .node("sq", "Squeeze", &["n", "axes"], &["disparity"], vec![])
        .output("disparity");
    let (wide, narrow) = (build(&tail, true), build(&tail, false));
    assert_eq!(pair_rows(&narrow), 1);
    assert!(pair_rows(&wide) >= H, "{} rows per step", pair_rows(&wide));
    assert_eq!(wide.plan.arena_bytes, narrow.plan.arena_bytes);
    let (a, b) = (run(&wide), run(&narrow));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "whole and streamed differ");
}

/// left -> 3x3 convolution 3 -> `mid` (LeakyReLU) -> 3x3 convolution `mid` -> 16
/// -> 1x1 to one channel (shaped like CGI-Stereo's stems, at full resolution).
fn stem(mid: usize) -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w1", &[mid as i64, 3, 3, 3], (0..mid * 27).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.05).collect())
        .init_f32("w2", &[16, mid as i64, 3, 3], (0..mid * 144).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.02).collect())
        .init_f32("wp", &[1, 16, 1, 1], (0..16).map(|i| (i as f32 - 8.0) * 0.03).collect())
        .init_i64("axes", &[1], vec![1])
        .node("c1", "Conv", &["left", "w1"], &["a"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("l1", "LeakyRelu", &["a"], &["a_l"], vec![("alpha", A::Float(0.01))])
        .node("c2", "Conv", &["a_l", "w2"], &["b"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("project", "Conv", &["b", "wp"], &["p"], vec![])
        .node("sq", "Squeeze", &["p", "axes"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn a_convolution_pair_with_the_larger_tensor_between_them_streams_bit_identically() {
    let build = |mid: usize, on: bool| {
        let src = parse::decode(&stem(mid).bytes(), std::path::Path::new("stem.onnx")).expect("decodes");
        let mut o = Options::new(H, W);
        o.passes.stream_conv_pairs = on;
        compile_source(&src, &o).expect("compiles")
    };
    let (fused, unfused) = (build(16, true), build(16, false));
    let kinds: Vec<&str> = fused.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds, ["input", "input", "conv_pair", "conv"]);
    assert_eq!(fused.program.steps[2].op_type, "ConvPair");
    assert_eq!(fused.macs(), unfused.macs());
    // The 16-channel tensor between the two is gone.
    let between = 16 * H * W * 2;
    assert!(fused.plan.arena_bytes + between / 2 < unfused.plan.arena_bytes);
    let (a, b) = (run(&fused), run(&unfused));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "fused and unfused differ");
    // The zero biases the pair takes for its two convolutions are no parameters.
    assert_eq!(fused.program.weights.params(), 16 * 27 + 16 * 144 + 16);
    assert_eq!(fused.program.weights.params(), unfused.program.weights.params());
    // With 2 channels between them the pair's peak would not drop: left alone.
    let narrow: Vec<&str> = build(2, true).program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(narrow, ["input", "input", "conv", "conv", "conv"]);
    // With Winograd on, a pair whose first convolution (3 -> 32) F(2x2, 3x3)
    // computes stays two steps; one whose convolutions it leaves direct streams.
    let winograd = |mid: usize| {
        let src = parse::decode(&stem(mid).bytes(), std::path::Path::new("stem.onnx")).expect("decodes");
        let c = compile_source(&src, &Options { winograd: true, ..Options::new(H, W) }).expect("compiles");
        c.program.steps.iter().map(|s| s.kernel.name()).collect::<Vec<_>>()
    };
    assert_eq!(winograd(32), ["input", "input", "winograd", "conv", "conv"]);
    assert_eq!(winograd(16), ["input", "input", "conv_pair", "conv"]);
}

/// left -> 3x3 stride-2 convolution 3 -> 16 -> 4x4 stride-2 transposed
/// convolution 16 -> 4 -> 1x1 to one channel (CGI-Stereo's superpixel head shape).
fn upsampling_head() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w1", &[16, 3, 3, 3], (0..432).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.05).collect())
        .init_f32("wt", &[16, 4, 4, 4], (0..1024).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.02).collect())
        .init_f32("bt", &[4], vec![0.1, -0.2, 0.05, 0.0])
        .init_f32("wp", &[1, 4, 1, 1], vec![0.3, -0.1, 0.2, 0.4])
        .init_i64("axes", &[1], vec![1])
        .node(
            "c1",
            "Conv",
            &["left", "w1"],
            &["a"],
            vec![("pads", A::Ints(vec![1; 4])), ("strides", A::Ints(vec![2; 2]))],
        )
        .node(
            "up",
            "ConvTranspose",
            &["a", "wt", "bt"],
            &["b"],
            vec![("pads", A::Ints(vec![1; 4])), ("strides", A::Ints(vec![2; 2]))],
        )
        .node("project", "Conv", &["b", "wp"], &["p"], vec![])
        .node("sq", "Squeeze", &["p", "axes"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn a_convolution_and_its_transposed_reader_stream_bit_identically() {
    let src = parse::decode(&upsampling_head().bytes(), std::path::Path::new("up.onnx")).expect("decodes");
    let build = |on: bool| {
        let mut o = Options::new(H, W);
        o.passes.stream_conv_pairs = on;
        compile_source(&src, &o).expect("compiles")
    };
    let (fused, unfused) = (build(true), build(false));
    let kinds: Vec<&str> = fused.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds, ["input", "input", "conv_pair", "conv"]);
    assert_eq!(fused.macs(), unfused.macs(), "the transposed convolution's MACs are counted per input element");
    // Streamed, the pair needs its input, its output and a few rows (the
    // toy's rows are large next to its tensors); whole, the 16-channel tensor too.
    assert!(fused.plan.arena_bytes < unfused.plan.arena_bytes);
    let (a, b) = (run(&fused), run(&unfused));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "fused and unfused differ");
}

/// CGI-Stereo's context upsampling at toy size: a 1/4-scale source (a 4x4
/// stride-4 convolution of the left image to one channel), its zero-padded 3x3
/// neighbourhood as nine slices, concatenated, upsampled x4 (nearest), times
/// nine softmax weights from the left image, summed over the nine, times 4.
fn context_upsampling() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("ws", &[1, 3, 4, 4], (0..48).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.05).collect())
        .init_f32("ww", &[9, 3, 3, 3], (0..243).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.1).collect())
        .init_i64("pads", &[8], vec![0, 0, 1, 1, 0, 0, 1, 1])
        .init_i64("axes23", &[2], vec![2, 3])
        .init_i64("ax1", &[1], vec![1])
        .init_f32("scales", &[4], vec![1.0, 1.0, 4.0, 4.0])
        .init_f32("four", &[], vec![4.0])
        .node("src", "Conv", &["left", "ws"], &["s"], vec![("strides", A::Ints(vec![4, 4]))])
        .node("pad", "Pad", &["s", "pads"], &["p"], vec![]);
    let (h, w) = ((H / 4) as i64, (W / 4) as i64);
    let mut taps = Vec::new();
    for k in 0..9i64 {
        let (dy, dx) = (k / 3, k % 3);
        let (st, en) = (format!("st{k}"), format!("en{k}"));
        m.init_i64(&st, &[2], vec![dy, dx]).init_i64(&en, &[2], vec![dy + h, dx + w]).node(
            &format!("slice{k}"),
            "Slice",
            &["p", &st, &en, "axes23"],
            &[&format!("t{k}")],
            vec![],
        );
        taps.push(format!("t{k}"));
    }
    let taps: Vec<&str> = taps.iter().map(String::as_str).collect();
    let nearest = vec![
        ("mode", A::Str("nearest".into())),
        ("coordinate_transformation_mode", A::Str("asymmetric".into())),
        ("nearest_mode", A::Str("floor".into())),
    ];
    m.node("cat", "Concat", &taps, &["c"], vec![("axis", A::Int(1))])
        .node("up", "Resize", &["c", "", "scales"], &["u"], nearest)
        .node("wconv", "Conv", &["left", "ww"], &["wl"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("softmax", "Softmax", &["wl"], &["wt"], vec![("axis", A::Int(1))])
        .node("mul", "Mul", &["u", "wt"], &["m"], vec![])
        .node("sum", "ReduceSum", &["m", "ax1"], &["r"], vec![("keepdims", A::Int(0))])
        .node("scale", "Mul", &["r", "four"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn the_context_upsampling_becomes_one_step_that_computes_the_same_sum() {
    let src = parse::decode(&context_upsampling().bytes(), std::path::Path::new("cu.onnx")).expect("decodes");
    let build = |on: bool, f32_reference: bool| {
        let mut o = Options { f32_reference, ..Options::new(H, W) };
        o.passes.fuse_context_upsample = on;
        compile_source(&src, &o).expect("compiles")
    };
    let (fused, unfused) = (build(true, false), build(false, false));
    let kinds: Vec<&str> = fused.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert!(kinds.contains(&"context_upsample"), "{kinds:?}");
    assert!(!kinds.iter().any(|k| ["pad", "strided", "resize", "place"].contains(k)), "{kinds:?}");
    // The unfused peak is three 9-channel full-resolution tensors (upsampled,
    // weights, product); fused, it is the softmax's input and output, with the
    // 1/4-scale source live.
    let (full, source) = (9 * H * W * 2, (H / 4) * (W / 4) * 2);
    assert_eq!(unfused.plan.arena_bytes, 3 * full);
    assert_eq!(fused.plan.arena_bytes, 2 * full + source);
    // In f32 both compute the same products and sum them in the same order.
    let (a, b) = (run(&build(true, true)), run(&build(false, true)));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "f32: fused and unfused differ");
    // In fp16 the unfused products are rounded before the sum: within a few fp16 steps.
    let (a, b) = (run(&fused), run(&unfused));
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(scale > 0.1 && worst <= 8.0 * scale / 2048.0, "max difference {worst} at scale {scale}");
}

/// A CGF block at toy size: the volume is three 4-channel levels made from the
/// left image, the context 4 channels from the right one, unsqueezed to one
/// level; `agg(sigmoid(gate(att(x + c))) * c + x)`, then the mean over
/// channels and levels.
fn cgf_block() -> Model {
    let mut m = Model::new();
    let w = |n: usize, seed: usize| (0..n).map(|i| (((i * 7 + seed) % 13) as f32 - 6.0) * 0.04).collect::<Vec<f32>>();
    images(&mut m)
        .init_f32("wv0", &[4, 3, 3, 3], w(108, 1))
        .init_f32("wv1", &[4, 3, 3, 3], w(108, 2))
        .init_f32("wv2", &[4, 3, 3, 3], w(108, 3))
        .init_f32("wc", &[4, 3, 1, 1], w(12, 4))
        .init_f32("watt", &[4, 4, 1, 3, 3], w(144, 5))
        .init_f32("batt", &[4], vec![0.1, -0.1, 0.05, 0.0])
        .init_f32("wgate", &[4, 4, 1, 1, 1], w(16, 6))
        .init_f32("wagg", &[4, 4, 1, 3, 3], w(144, 7))
        .init_f32("bagg", &[4], vec![0.0, 0.2, -0.05, 0.1])
        .init_i64("ax2", &[1], vec![2])
        .init_i64("ax12", &[2], vec![1, 2]);
    let pad2 = || vec![("pads", A::Ints(vec![1; 4]))];
    let pad3 = || vec![("pads", A::Ints(vec![0, 1, 1, 0, 1, 1]))];
    for k in 0..3 {
        m.node(&format!("v{k}"), "Conv", &["left", &format!("wv{k}")], &[&format!("f{k}")], pad2()).node(
            &format!("u{k}"),
            "Unsqueeze",
            &[&format!("f{k}"), "ax2"],
            &[&format!("l{k}")],
            vec![],
        );
    }
    m.node("vol", "Concat", &["l0", "l1", "l2"], &["x"], vec![("axis", A::Int(2))])
        .node("ctx", "Conv", &["right", "wc"], &["c2"], vec![])
        .node("uc", "Unsqueeze", &["c2", "ax2"], &["c"], vec![])
        .node("add1", "Add", &["c", "x"], &["a"], vec![])
        .node("att", "Conv", &["a", "watt", "batt"], &["t"], pad3())
        .node("att_act", "LeakyRelu", &["t"], &["ta"], vec![("alpha", A::Float(0.01))])
        .node("gate", "Conv", &["ta", "wgate"], &["g"], vec![])
        .node("sig", "Sigmoid", &["g"], &["s"], vec![])
        .node("mul", "Mul", &["s", "c"], &["sc"], vec![])
        .node("add2", "Add", &["sc", "x"], &["y"], vec![])
        .node("agg", "Conv", &["y", "wagg", "bagg"], &["o"], pad3())
        .node("agg_act", "LeakyRelu", &["o"], &["oa"], vec![("alpha", A::Float(0.01))])
        .node("mean", "ReduceMean", &["oa", "ax12"], &["disparity"], vec![("keepdims", A::Int(0))])
        .output("disparity");
    m
}

#[test]
fn a_cgf_block_becomes_one_step_that_is_bit_identical() {
    let src = parse::decode(&cgf_block().bytes(), std::path::Path::new("cgf.onnx")).expect("decodes");
    let build = |on: bool| {
        let mut o = Options::new(H, W);
        o.passes.fuse_cgf = on;
        compile_source(&src, &o).expect("compiles")
    };
    let (fused, unfused) = (build(true), build(false));
    let kinds: Vec<&str> = fused.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds.iter().filter(|k| **k == "cgf").count(), 1, "{kinds:?}");
    assert!(!kinds.contains(&"binary"), "the sum and the product are inside the step: {kinds:?}");
    assert_eq!(fused.macs(), unfused.macs());
    assert!(fused.plan.arena_bytes < unfused.plan.arena_bytes);
    let (a, b) = (run(&fused), run(&unfused));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "fused and unfused differ");
}

/// The top-2 regression at toy size: six "levels" from a convolution of the
/// left image, the two best per pixel, their softmax, each index times its
/// weight, summed: `ReduceSum(Mul(Cast(TopK.indices), Softmax(TopK.values)))`.
fn topk_regression() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("wv", &[6, 3, 3, 3], (0..162).map(|i| (((i * 7) % 13) as f32 - 6.0) * 0.1).collect())
        .init_i64("k", &[1], vec![2])
        .init_i64("ax1", &[1], vec![1])
        .init_f32("two", &[], vec![2.0])
        .node("levels", "Conv", &["left", "wv"], &["v"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("top", "TopK", &["v", "k"], &["tv", "ti"], vec![("axis", A::Int(1))])
        .node("soft", "Softmax", &["tv"], &["w"], vec![("axis", A::Int(1))])
        .node("cast", "Cast", &["ti"], &["ci"], vec![("to", A::Int(1))])
        .node("mul", "Mul", &["ci", "w"], &["m"], vec![])
        .node("sum", "ReduceSum", &["m", "ax1"], &["d"], vec![("keepdims", A::Int(0))])
        .node("scale", "Mul", &["d", "two"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn the_topk_regression_becomes_one_step_that_is_bit_identical() {
    let src = parse::decode(&topk_regression().bytes(), std::path::Path::new("tk.onnx")).expect("decodes");
    let build = |on: bool| {
        let mut o = Options::new(H, W);
        o.passes.fuse_topk_regression = on;
        compile_source(&src, &o).expect("compiles")
    };
    let (fused, unfused) = (build(true), build(false));
    let kinds: Vec<&str> = fused.program.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds, ["input", "input", "conv", "topk_regression", "binary"]);
    assert_eq!(fused.topk_input().map(|t| (t.name, t.levels)), Some(("v".to_string(), 6)));
    let (a, b) = (run(&fused), run(&unfused));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "fused and unfused differ");
}
