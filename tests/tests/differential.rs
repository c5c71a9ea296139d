//! Differential testing: random small graphs of supported operators, built as
//! ONNX protobufs in Rust, run by the generator (all-f32 reference build, in
//! the in-process executor: the same kernels as generated code) and by tract;
//! outputs must agree within f32 precision (`1e-4 |ref| + 1e-5`).

use cgi_stereo_codegen::onnx::build::{Attr, ModelBuilder};
use cgi_stereo_codegen::{compile, execute, parse, Options};
use tract_onnx::prelude::*;

/// Deterministic generator (64-bit LCG).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
    fn uni(&mut self) -> f32 {
        (self.next() % 20001) as f32 / 10000.0 - 1.0
    }
    fn vec(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.uni()).collect()
    }
}

/// One random graph: input `[1, c, h, w]`, 1-4 random operators.
fn random_graph(seed: u64) -> (ModelBuilder, Vec<usize>, String) {
    let mut r = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let mut shape = vec![1usize, r.int(1, 5) as usize, r.int(2, 9) as usize, r.int(2, 9) as usize];
    let input_shape = shape.clone();
    let mut m = ModelBuilder::new();
    m.input("x", &input_shape.iter().map(|d| Some(*d as i64)).collect::<Vec<_>>());
    let mut cur = "x".to_string();
    let mut desc = Vec::new();
    for k in 0..r.int(1, 4) {
        let out = format!("t{k}");
        let (c, h, w) = (shape[1] as i64, shape[2] as i64, shape[3] as i64);
        let choice = r.int(0, 13);
        let wname = format!("w{k}");
        let bname = format!("b{k}");
        match choice {
            0 | 1 => {
                let groups = if c % 2 == 0 && r.int(0, 1) == 1 { 2 } else { 1 };
                let cout = groups * r.int(1, 3);
                let kh = r.int(1, 3).min(h + 2);
                let kw = r.int(1, 3).min(w + 2);
                // Stride 2 only for kernels at least 2 wide in both axes, and then
                // no dilation: tract 0.23 mis-computes strided convolutions with a
                // 1-wide kernel axis (seeds 438: 2x1 stride 2 dilation 2, and 640:
                // 1x1 stride 2, before this rule; ONNX Runtime agrees with the
                // generator). The ONNX node tests cover those convolutions instead.
                let s = if kh >= 2 && kw >= 2 { r.int(1, 2) } else { 1 };
                let d = if s == 1 { r.int(1, 2) } else { 1 };
                let p = r.int(0, 1);
                if (h + 2 * p - d * (kh - 1) - 1) < 0 || (w + 2 * p - d * (kw - 1) - 1) < 0 {
                    continue;
                }
                m.init_f32(&wname, &[cout, c / groups, kh, kw], r.vec((cout * c / groups * kh * kw) as usize));
                m.init_f32(&bname, &[cout], r.vec(cout as usize));
                m.node(
                    &format!("n{k}"),
                    "Conv",
                    &[&cur, &wname, &bname],
                    &[&out],
                    vec![
                        ("strides", Attr::Ints(vec![s, s])),
                        ("dilations", Attr::Ints(vec![d, d])),
                        ("pads", Attr::Ints(vec![p, p, p, p])),
                        ("group", Attr::Int(groups)),
                    ],
                );
                shape = vec![
                    1,
                    cout as usize,
                    ((h + 2 * p - d * (kh - 1) - 1) / s + 1) as usize,
                    ((w + 2 * p - d * (kw - 1) - 1) / s + 1) as usize,
                ];
                desc.push(format!("Conv k{kh}x{kw} s{s} d{d} p{p} g{groups}"));
            }
            2 => {
                let (kk, s) = (r.int(1, 4), r.int(1, 2));
                let p = r.int(0, (kk - 1).min(1));
                let cout = r.int(1, 3);
                if s * (h - 1) + kk - 2 * p < 1 || s * (w - 1) + kk - 2 * p < 1 {
                    continue;
                }
                m.init_f32(&wname, &[c, cout, kk, kk], r.vec((c * cout * kk * kk) as usize));
                m.node(
                    &format!("n{k}"),
                    "ConvTranspose",
                    &[&cur, &wname],
                    &[&out],
                    vec![("strides", Attr::Ints(vec![s, s])), ("pads", Attr::Ints(vec![p, p, p, p]))],
                );
                shape =
                    vec![1, cout as usize, (s * (h - 1) + kk - 2 * p) as usize, (s * (w - 1) + kk - 2 * p) as usize];
                desc.push(format!("ConvTranspose k{kk} s{s} p{p}"));
            }
            3 => {
                let op = ["Relu", "Sigmoid", "Tanh", "Abs", "Neg", "Exp"][r.int(0, 5) as usize];
                m.node(&format!("n{k}"), op, &[&cur], &[&out], vec![]);
                desc.push(op.into());
            }
            4 => {
                m.node(
                    &format!("n{k}"),
                    "LeakyRelu",
                    &[&cur],
                    &[&out],
                    vec![("alpha", Attr::Float(0.1 + r.uni().abs() * 0.2))],
                );
                desc.push("LeakyRelu".into());
            }
            5 => {
                let op = ["Add", "Sub", "Mul", "Div"][r.int(0, 3) as usize];
                let cshape: Vec<i64> = match r.int(0, 2) {
                    0 => vec![c, 1, 1],
                    1 => vec![1],
                    _ => vec![1, c, h, w],
                };
                let n: i64 = cshape.iter().product();
                let vals: Vec<f32> = (0..n).map(|_| if op == "Div" { 0.5 + r.uni().abs() } else { r.uni() }).collect();
                m.init_f32(&wname, &cshape, vals);
                m.node(&format!("n{k}"), op, &[&cur, &wname], &[&out], vec![]);
                desc.push(format!("{op} const {cshape:?}"));
            }
            6 => {
                let axis = r.int(1, 3);
                m.node(&format!("n{k}"), "Softmax", &[&cur], &[&out], vec![("axis", Attr::Int(axis))]);
                desc.push(format!("Softmax {axis}"));
            }
            7 => {
                let op = ["ReduceMean", "ReduceSum", "ReduceMax", "ReduceMin", "ReduceL2"][r.int(0, 4) as usize];
                let a0 = r.int(1, 3);
                let a1 = r.int(a0, 3);
                let axes: Vec<i64> = (a0..=a1).collect();
                m.init_i64(&wname, &[axes.len() as i64], axes.clone());
                m.node(&format!("n{k}"), op, &[&cur, &wname], &[&out], vec![("keepdims", Attr::Int(1))]);
                for a in &axes {
                    shape[*a as usize] = 1;
                }
                desc.push(format!("{op} {axes:?}"));
            }
            8 => {
                let perm = [[0i64, 1, 3, 2], [0, 2, 1, 3], [0, 3, 2, 1]][r.int(0, 2) as usize];
                m.node(&format!("n{k}"), "Transpose", &[&cur], &[&out], vec![("perm", Attr::Ints(perm.to_vec()))]);
                shape = perm.iter().map(|p| shape[*p as usize]).collect();
                desc.push(format!("Transpose {perm:?}"));
            }
            9 => {
                let axis = r.int(2, 3) as usize;
                let len = shape[axis] as i64;
                // No step of 2: tract 0.23 takes columns 0, 2, 4 for Slice(start 1,
                // end 6, step 2) of a length-6 axis (seed 237 before this rule;
                // ONNX Runtime and the generator take 1, 3, 5, as the spec says).
                // Strided slices are covered by the ONNX node tests instead.
                let step = [1i64, -1][r.int(0, 1) as usize];
                let (start, end) = if step > 0 { (r.int(0, len - 1), len) } else { (len - 1, -len - 1) };
                m.init_i64(&format!("{wname}s"), &[1], vec![start]);
                m.init_i64(&format!("{wname}e"), &[1], vec![end]);
                m.init_i64(&format!("{wname}a"), &[1], vec![axis as i64]);
                m.init_i64(&format!("{wname}p"), &[1], vec![step]);
                let names =
                    [cur.clone(), format!("{wname}s"), format!("{wname}e"), format!("{wname}a"), format!("{wname}p")];
                let refs: Vec<&str> = names.iter().map(String::as_str).collect();
                m.node(&format!("n{k}"), "Slice", &refs, &[&out], vec![]);
                let span = if step > 0 { len - start } else { start + 1 };
                shape[axis] = ((span + step.abs() - 1) / step.abs()) as usize;
                desc.push(format!("Slice axis {axis} {start}..{end} step {step}"));
            }
            10 => {
                let p: Vec<i64> = vec![0, 0, r.int(0, 2), r.int(0, 2), 0, 0, r.int(0, 2), r.int(0, 2)];
                m.init_i64(&wname, &[8], p.clone());
                m.init_f32(&bname, &[], vec![r.uni()]);
                m.node(
                    &format!("n{k}"),
                    "Pad",
                    &[&cur, &wname, &bname],
                    &[&out],
                    vec![("mode", Attr::Str("constant".into()))],
                );
                shape[2] += (p[2] + p[6]) as usize;
                shape[3] += (p[3] + p[7]) as usize;
                desc.push(format!("Pad {p:?}"));
            }
            11 => {
                m.node(&format!("n{k}"), "Concat", &[&cur, &cur], &[&out], vec![("axis", Attr::Int(1))]);
                shape[1] *= 2;
                desc.push("Concat self".into());
            }
            12 => {
                let (coord, nearest) = [
                    ("asymmetric", "floor"),
                    ("half_pixel", "round_prefer_floor"),
                    ("align_corners", "round_prefer_ceil"),
                ][r.int(0, 2) as usize];
                m.init_f32(&wname, &[4], vec![1.0, 1.0, 2.0, 2.0]);
                m.node(
                    &format!("n{k}"),
                    "Resize",
                    &[&cur, "", &wname],
                    &[&out],
                    vec![
                        ("mode", Attr::Str("nearest".into())),
                        ("coordinate_transformation_mode", Attr::Str(coord.into())),
                        ("nearest_mode", Attr::Str(nearest.into())),
                    ],
                );
                shape[2] *= 2;
                shape[3] *= 2;
                desc.push(format!("Resize x2 {coord} {nearest}"));
            }
            _ => {
                let n = r.int(1, 3);
                let idx: Vec<i64> = (0..n).map(|_| r.int(-c, c - 1)).collect();
                m.init_i64(&wname, &[n], idx.clone());
                m.node(&format!("n{k}"), "Gather", &[&cur, &wname], &[&out], vec![("axis", Attr::Int(1))]);
                shape[1] = n as usize;
                desc.push(format!("Gather axis 1 {idx:?}"));
            }
        }
        cur = out;
    }
    m.node("out", "Identity", &[&cur], &["y"], vec![]);
    m.output("y");
    (m, input_shape, desc.join(" -> "))
}

#[test]
fn random_graphs_agree_with_tract() {
    let (mut compared, mut tract_refused) = (0, 0);
    for seed in 0..1000u64 {
        let (m, in_shape, desc) = random_graph(seed);
        let bytes = m.bytes();
        let x = Rng(seed + 7).vec(in_shape.iter().product());
        let reference = tract_onnx::onnx()
            .model_for_read(&mut bytes.as_slice())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .and_then(|plan| plan.run(tvec!(Tensor::from_shape(&in_shape, &x)?.into())));
        let Ok(reference) = reference else {
            tract_refused += 1;
            continue;
        };
        let want: Vec<f32> = reference[0].to_plain_array_view::<f32>().expect("f32 output").iter().copied().collect();
        let src = parse::decode(&bytes, std::path::Path::new("random.onnx")).expect("decode");
        let mut options = Options::generic(vec![in_shape.clone()]);
        options.f32_reference = true;
        let compiled = compile::compile_source(&src, &options).unwrap_or_else(|e| panic!("seed {seed} ({desc}): {e}"));
        let got = execute::run_generic(&compiled, &[&x], &mut cgi_stereo_runtime::NoProbe)
            .unwrap_or_else(|e| panic!("seed {seed} ({desc}): {e}"));
        assert_eq!(got[0].len(), want.len(), "seed {seed} ({desc}): output size");
        for (i, (g, w)) in got[0].iter().zip(&want).enumerate() {
            assert!((g - w).abs() <= 1e-4 * w.abs() + 1e-5, "seed {seed} ({desc}): y[{i}] = {g}, tract {w}");
        }
        compared += 1;
    }
    println!(
        "differential: {compared} random graphs agree with tract ({tract_refused} that tract refused were skipped)"
    );
    assert!(compared >= 950, "only {compared} graphs compared");
}

/// Transposed convolutions of stride 2, kernel 4 and padding 1 where the
/// phases pay off in the speed build (3D to 1 and to 3 channels, 2D to 2 and
/// from 128 channels to 9 and 16, 1D to 4, with and without bias and
/// activation) are computed by the phase convolution and its interleaving
/// copy, and agree with tract like every other graph. The phases of the 3D
/// ones and of the 2D one to 64 phase channels run by F(2x2, 2x2).
#[test]
fn transposed_convolutions_by_phases_agree_with_tract() {
    let cases: [(&[usize], usize, bool, bool); 7] = [
        (&[1, 3, 3, 4, 5], 1, true, true),
        (&[1, 3, 5, 6], 2, false, false),
        (&[1, 2, 7], 4, true, false),
        (&[1, 4, 2, 3, 2], 1, false, true),
        (&[1, 5, 3, 4, 6], 3, true, true),
        (&[1, 128, 5, 7], 9, true, false),
        (&[1, 128, 5, 7], 16, false, true),
    ];
    for (seed, (x_shape, c_out, bias, by_winograd)) in cases.into_iter().enumerate() {
        let n = x_shape.len() - 2;
        let c_in = x_shape[1] as i64;
        let mut r = Rng(seed as u64 + 11);
        let mut m = ModelBuilder::new();
        m.input("x", &x_shape.iter().map(|d| Some(*d as i64)).collect::<Vec<_>>());
        let w_dims: Vec<i64> = [c_in, c_out as i64].into_iter().chain(std::iter::repeat_n(4, n)).collect();
        m.init_f32("w", &w_dims, r.vec(w_dims.iter().product::<i64>() as usize));
        let mut inputs = vec!["x", "w"];
        if bias {
            m.init_f32("b", &[c_out as i64], r.vec(c_out));
            inputs.push("b");
        }
        let attrs = vec![("strides", Attr::Ints(vec![2; n])), ("pads", Attr::Ints(vec![1; 2 * n]))];
        m.node("up", "ConvTranspose", &inputs, &["t"], attrs);
        m.node("act", "LeakyRelu", &["t"], &["y"], vec![("alpha", Attr::Float(0.1))]);
        m.output("y");
        let bytes = m.bytes();
        let x = r.vec(x_shape.iter().product());
        let plan = tract_onnx::onnx()
            .model_for_read(&mut bytes.as_slice())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .expect("tract loads the graph");
        let reference = plan.run(tvec!(Tensor::from_shape(x_shape, &x).expect("input").into())).expect("tract runs");
        let want: Vec<f32> = reference[0].to_plain_array_view::<f32>().expect("f32 output").iter().copied().collect();
        let src = parse::decode(&bytes, std::path::Path::new("phases.onnx")).expect("decode");
        let mut options = Options::generic(vec![x_shape.to_vec()]);
        options.f32_reference = true;
        // The speed build (Winograd on), which also splits 3D layers to more
        // channels and 2D ones from 128 input channels.
        options.winograd = true;
        let compiled = compile::compile_source(&src, &options).expect("compile");
        let kernels: Vec<&str> = compiled.program.steps.iter().map(|s| s.kernel.name()).collect();
        assert!(
            kernels.contains(&"strided") && !kernels.contains(&"conv_transpose"),
            "{x_shape:?} to {c_out}: not computed by phases ({kernels:?})"
        );
        assert_eq!(kernels.contains(&"winograd"), by_winograd, "{x_shape:?} to {c_out}: {kernels:?}");
        // The blob holds the weights and the bias once each (re-laid out, repeated per phase).
        let stored = |name: &str| compiled.program.weights.entries.iter().filter(|e| e.name == name).count();
        assert_eq!((stored("w"), stored("b")), (1, usize::from(bias)), "{x_shape:?}: blob entries");
        let params = w_dims.iter().product::<i64>() as usize + if bias { c_out } else { 0 };
        assert_eq!(compiled.program.weights.params(), params, "{x_shape:?}: parameters");
        let got = execute::run_generic(&compiled, &[&x], &mut cgi_stereo_runtime::NoProbe).expect("run");
        assert_eq!(got[0].len(), want.len(), "{x_shape:?}: output size");
        for (i, (g, w)) in got[0].iter().zip(&want).enumerate() {
            assert!((g - w).abs() <= 1e-4 * w.abs() + 1e-5, "{x_shape:?} to {c_out}: y[{i}] = {g}, tract {w}");
        }
    }
}
