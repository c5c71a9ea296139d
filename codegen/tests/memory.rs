//! The memory plan: concatenation inputs written in place, and the
//! tensor-level validator that checks every plan.

mod common;

use cgi_stereo_codegen::plan::validate::validate_tensors;
use common::{compile, images, Model, A};

/// disparity = mean_c(Conv1x1(Concat(Conv(left), Conv(right))))
fn concat_model() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("wl", &[8, 3, 3, 3], (0..216).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect())
        .init_f32("wr", &[8, 3, 3, 3], (0..216).map(|i| (i % 5) as f32 * 0.1 - 0.2).collect())
        .init_f32("wh", &[1, 16, 1, 1], vec![0.0625; 16])
        .init_i64("axes", &[1], vec![1])
        .node("cl", "Conv", &["left", "wl"], &["fl"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("cr", "Conv", &["right", "wr"], &["fr"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("cat", "Concat", &["fl", "fr"], &["f"], vec![("axis", A::Int(1))])
        .node("head", "Conv", &["f", "wh"], &["d"], vec![])
        .node("sq", "Squeeze", &["d", "axes"], &["disparity"], vec![])
        .output("disparity");
    m
}

#[test]
fn concatenation_inputs_are_written_in_place() {
    let c = compile(&concat_model().bytes(), 64, 128).expect("compiles");
    let p = &c.program;
    let kinds: Vec<&str> = p.steps.iter().map(|s| s.kernel.name()).collect();
    assert_eq!(kinds, ["input", "input", "conv", "conv", "conv"], "no copy step is left");
    let id = |name: &str| p.tensors.iter().position(|t| t.name == name).expect(name);
    let (fl, fr, f) = (id("fl"), id("fr"), id("f"));
    let plane = 8 * 64 * 128 * 2; // one input: 8 fp16 channels
    assert_eq!(p.within[fl], Some((f, 0)));
    assert_eq!(p.within[fr], Some((f, plane)));
    assert_eq!(c.offsets[fl], c.offsets[f]);
    assert_eq!(c.offsets[fr], c.offsets[f].map(|o| o + plane));
    // The plan reaches the schedule's peak of live bytes.
    assert_eq!(c.plan.arena_bytes, c.lower_bound);
}

#[test]
fn the_tensor_validator_rejects_overlapping_live_tensors() {
    let c = compile(&concat_model().bytes(), 64, 128).expect("compiles");
    let p = &c.program;
    validate_tensors(p, &c.offsets, c.plan.arena_bytes).expect("the compiled plan is valid");
    let id = |name: &str| p.tensors.iter().position(|t| t.name == name).expect(name);
    // Move the right image onto the concatenation while both are live.
    let mut bad = c.offsets.clone();
    bad[id("right")] = c.offsets[id("f")];
    let e = validate_tensors(p, &bad, c.plan.arena_bytes).unwrap_err();
    assert!(e.contains("share bytes"), "{e}");
    // And out of the arena.
    let mut out = c.offsets.clone();
    out[id("f")] = Some(c.plan.arena_bytes);
    assert!(validate_tensors(p, &out, c.plan.arena_bytes).unwrap_err().contains("outside the arena"));
}

/// The disparity of a 64x128 build on fixed images (the interpreter).
fn disparity(c: &cgi_stereo_codegen::Compiled) -> Vec<f32> {
    let n = 3 * 64 * 128;
    let left: Vec<f32> = (0..n).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    let right: Vec<f32> = (0..n).map(|i| ((i * 53 % 97) as f32 / 48.0) - 1.0).collect();
    let images = cgi_stereo_runtime::image::Images::F32 { left: &left, right: &right };
    cgi_stereo_codegen::execute::run(c, images, &mut cgi_stereo_runtime::NoProbe).expect("runs")
}

/// disparity = mean_c(Conv1x1(Conv3x3(left)) + Conv1x1(Conv3x3(right))), with the
/// nodes in an order that keeps both 16-channel tensors live at once.
fn two_branches() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("wl", &[16, 3, 3, 3], (0..432).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect())
        .init_f32("wr", &[16, 3, 3, 3], (0..432).map(|i| (i % 5) as f32 * 0.1 - 0.2).collect())
        .init_f32("sl", &[1, 16, 1, 1], (0..16).map(|i| i as f32 * 0.01).collect())
        .init_f32("sr", &[1, 16, 1, 1], (0..16).map(|i| 0.2 - i as f32 * 0.01).collect())
        .init_i64("axes", &[1], vec![1])
        .node("big_l", "Conv", &["left", "wl"], &["bl"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("big_r", "Conv", &["right", "wr"], &["br"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("small_l", "Conv", &["bl", "sl"], &["l"], vec![])
        .node("small_r", "Conv", &["br", "sr"], &["r"], vec![])
        .node("sum", "Add", &["l", "r"], &["s"], vec![])
        .node("mean", "ReduceMean", &["s", "axes"], &["disparity"], vec![("keepdims", A::Int(0))])
        .output("disparity");
    m
}

#[test]
fn the_schedule_lowers_the_peak_and_computes_the_same_disparity() {
    let src = cgi_stereo_codegen::parse::decode(&two_branches().bytes(), std::path::Path::new("two.onnx")).unwrap();
    let build = |schedule: bool| {
        let mut o = cgi_stereo_codegen::Options { schedule, ..cgi_stereo_codegen::Options::new(64, 128) };
        o.passes.stream_conv_pairs = false; // keep the four convolutions apart

        cgi_stereo_codegen::compile::compile_source(&src, &o).expect("compiles")
    };
    let (on, off) = (build(true), build(false));
    let order = |c: &cgi_stereo_codegen::Compiled| -> Vec<String> {
        c.program.steps.iter().filter(|s| s.kernel.macs() > 0).map(|s| s.node.clone()).collect()
    };
    assert_eq!(order(&off), ["big_l", "big_r", "small_l", "small_r"]);
    // Each large tensor is reduced before the other one is made.
    assert_eq!(order(&on), ["big_l", "small_l", "big_r", "small_r"]);
    let plane = 64 * 128 * 2;
    assert!(on.lower_bound + 12 * plane <= off.lower_bound, "{} vs {}", on.lower_bound, off.lower_bound);
    // Every step reads only what an earlier step wrote.
    let p = &on.program;
    let mut written = vec![false; p.tensors.len()];
    for s in &p.steps {
        for i in &s.inputs {
            if let cgi_stereo_codegen::lower::Operand::Tensor(t) = i {
                assert!(written[*t], "step {} reads {} before it is written", s.node, p.tensors[*t].name);
            }
        }
        s.outputs.iter().for_each(|o| written[*o] = true);
    }
    let (a, b) = (disparity(&on), disparity(&off));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "the order changed the result");
}

/// A 16-channel tensor of the left image read first and again after the right
/// image's own 16-channel work, which needs the first read's result:
/// `e = s1(big(left))`, `r = s2(big_r(right * e))`, `mean_c(e + r + s3(big(left) * r))`.
fn read_early_and_late() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("wl", &[16, 3, 3, 3], (0..432).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect())
        .init_f32("wr", &[16, 3, 3, 3], (0..432).map(|i| (i % 5) as f32 * 0.1 - 0.2).collect())
        .init_f32("s1", &[1, 16, 1, 1], (0..16).map(|i| i as f32 * 0.01).collect())
        .init_f32("s2", &[1, 16, 1, 1], (0..16).map(|i| 0.2 - i as f32 * 0.01).collect())
        .init_f32("s3", &[1, 16, 1, 1], (0..16).map(|i| 0.1 - i as f32 * 0.02).collect())
        .init_i64("axes", &[1], vec![1])
        .node("big_l", "Conv", &["left", "wl"], &["bl"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("early", "Conv", &["bl", "s1"], &["e"], vec![])
        .node("gate", "Mul", &["right", "e"], &["g"], vec![])
        .node("big_r", "Conv", &["g", "wr"], &["br"], vec![("pads", A::Ints(vec![1; 4]))])
        .node("right_1", "Conv", &["br", "s2"], &["r"], vec![])
        .node("sum_1", "Add", &["e", "r"], &["er"], vec![])
        .node("mix", "Mul", &["bl", "r"], &["m"], vec![])
        .node("late", "Conv", &["m", "s3"], &["l"], vec![])
        .node("sum_2", "Add", &["er", "l"], &["s"], vec![])
        .node("mean", "ReduceMean", &["s", "axes"], &["disparity"], vec![("keepdims", A::Int(0))])
        .output("disparity");
    m
}

#[test]
fn a_tensor_of_the_images_is_recomputed_when_keeping_it_raises_the_peak() {
    let src =
        cgi_stereo_codegen::parse::decode(&read_early_and_late().bytes(), std::path::Path::new("r.onnx")).unwrap();
    let build = |recompute: bool| {
        let mut o = cgi_stereo_codegen::Options { recompute, ..cgi_stereo_codegen::Options::new(64, 128) };
        o.passes.stream_conv_pairs = false;
        cgi_stereo_codegen::compile::compile_source(&src, &o).expect("compiles")
    };
    let (on, off) = (build(true), build(false));
    let nodes: Vec<&str> = on.program.steps.iter().map(|s| s.node.as_str()).collect();
    assert_eq!(nodes.iter().filter(|n| n.starts_with("big_l")).count(), 2, "{nodes:?}");
    assert!(nodes.contains(&"big_l (recomputed)"), "{nodes:?}");
    let big = off.program.steps.iter().find(|s| s.node == "big_l").expect("big_l").kernel.macs();
    assert_eq!(on.macs(), off.macs() + big, "the copy's MACs count");
    // Between the two, the 3-channel image is kept instead of 16 channels (the
    // peak moves to the late product, whose input and output are 16 channels).
    assert!(on.lower_bound < off.lower_bound, "{} vs {}", on.lower_bound, off.lower_bound);
    let (a, b) = (disparity(&on), disparity(&off));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "recomputing changed the result");
}
