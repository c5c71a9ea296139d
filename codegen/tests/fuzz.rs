//! Bounded fuzzing of the loader and generator (CI-friendly: fixed seeds and
//! iteration counts). Byte-level and structural mutations of small models and
//! of the shipped CGI-Stereo model go through parse + compile; any panic fails
//! the test. Every crash this found is fixed and kept below as a regression case.

mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};

use cgi_stereo_codegen::onnx::{attribute_type, data_type, ModelProto, StringStringEntryProto};
use common::{images, minimal, Model, A};
use prost::Message;

/// `FUZZ_SEED` shifts the seeds and `FUZZ_SCALE` multiplies the iteration
/// counts, for longer local campaigns; CI runs the defaults.
fn knobs() -> (u64, usize) {
    let get = |k: &str, d: u64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    (get("FUZZ_SEED", 0), get("FUZZ_SCALE", 1) as usize)
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// A small conv network under the stereo contract.
fn small_net() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[4, 3, 3, 3], (0..108).map(|i| (i as f32 * 0.37).sin()).collect())
        .init_f32("wd", &[1, 4, 1, 1], vec![0.5; 4])
        .init_f32("g", &[4], vec![1.0; 4])
        .init_f32("b", &[4], vec![0.0; 4])
        .init_f32("mu", &[4], vec![0.1; 4])
        .init_f32("var", &[4], vec![2.0; 4])
        .init_i64("axes", &[1], vec![1])
        .init_f32("scales", &[4], vec![1.0, 1.0, 2.0, 2.0])
        .node(
            "c1",
            "Conv",
            &["left", "w"],
            &["c"],
            vec![("pads", A::Ints(vec![1, 1, 1, 1])), ("strides", A::Ints(vec![2, 2]))],
        )
        .node("bn", "BatchNormalization", &["c", "g", "b", "mu", "var"], &["n"], vec![])
        .node("act", "LeakyRelu", &["n"], &["a"], vec![("alpha", A::Float(0.01))])
        .node("up", "Resize", &["a", "", "scales"], &["u"], vec![("mode", A::Str("nearest".into()))])
        .node("head", "Conv", &["u", "wd"], &["d"], vec![])
        .node("sq", "Squeeze", &["d", "axes"], &["disparity"], vec![])
        .output("disparity");
    m
}

fn compile_no_panic(bytes: &[u8], what: &str) {
    let r = catch_unwind(AssertUnwindSafe(|| common::compile(bytes, 64, 128)));
    assert!(r.is_ok(), "the generator panicked on {what}");
}

fn mutate_structure(r: &mut Rng, m: &mut ModelProto) {
    let Some(g) = m.graph.as_mut() else { return };
    match r.below(12) {
        0 if !g.node.is_empty() => {
            const OPS: [&str; 12] = [
                "Conv",
                "Add",
                "Reshape",
                "Slice",
                "TopK",
                "Resize",
                "Concat",
                "Pad",
                "Softmax",
                "ReduceMean",
                "Gather",
                "Foo",
            ];
            let n = r.below(g.node.len());
            g.node[n].op_type = OPS[r.below(OPS.len())].into();
        }
        1 if !g.node.is_empty() => {
            let n = r.below(g.node.len());
            if let Some(a) = g.node[n].attribute.first_mut() {
                a.i = [i64::MIN, -1, 0, 1, 7, i64::MAX][r.below(6)];
                a.ints = (0..r.below(6)).map(|_| [-5i64, -1, 0, 1, 3, 1 << 40][r.below(6)]).collect();
                a.r#type = [attribute_type::INT, attribute_type::INTS, attribute_type::FLOAT, 99][r.below(4)];
            }
        }
        2 if !g.initializer.is_empty() => {
            let i = r.below(g.initializer.len());
            let d = &mut g.initializer[i].dims;
            match r.below(3) {
                0 => d.push(r.below(5) as i64),
                1 => {
                    d.pop();
                }
                _ => {
                    if let Some(x) = d.first_mut() {
                        *x = [-1i64, 0, 1 << 33, 3][r.below(4)];
                    }
                }
            }
        }
        3 if !g.node.is_empty() => {
            let n = r.below(g.node.len());
            let node = &mut g.node[n];
            match r.below(3) {
                0 => node.input.push("ghost".into()),
                1 => {
                    node.input.pop();
                }
                _ => node.input.insert(0, String::new()),
            }
        }
        4 if !g.input.is_empty() => {
            let i = r.below(g.input.len());
            if let Some(tt) = g.input[i].r#type.as_mut().and_then(|t| t.tensor_type.as_mut()) {
                tt.elem_type = [data_type::INT64, data_type::BOOL, 8, 0, data_type::FLOAT16][r.below(5)];
                if let Some(s) = tt.shape.as_mut() {
                    match r.below(3) {
                        0 => {
                            s.dim.pop();
                        }
                        1 => s.dim.push(Default::default()),
                        _ => {
                            if let Some(d) = s.dim.get_mut(r.below(4)) {
                                d.dim_value = Some([0i64, -3, 7, 1 << 40][r.below(4)]);
                            }
                        }
                    }
                }
            }
        }
        5 => {
            g.input.truncate(r.below(3));
        }
        6 if !g.initializer.is_empty() => {
            let i = r.below(g.initializer.len());
            let t = &mut g.initializer[i];
            t.data_location = 1;
            t.external_data = vec![StringStringEntryProto {
                key: "location".into(),
                value: ["../../etc/passwd", "missing.bin", "/abs"][r.below(3)].into(),
            }];
        }
        7 => m.opset_import.iter_mut().for_each(|o| o.version = [0, 1, 9, 10, 13, 99][r.below(6)]),
        8 if !g.node.is_empty() => {
            let n = r.below(g.node.len());
            let out = g.node[n].output.first().cloned().unwrap_or_default();
            g.output.insert(0, cgi_stereo_codegen::onnx::ValueInfoProto { name: out, r#type: None });
        }
        9 if !g.initializer.is_empty() => {
            let i = r.below(g.initializer.len());
            let t = &mut g.initializer[i];
            t.float_data.iter_mut().for_each(|v| *v = [f32::NAN, f32::INFINITY, 1e30, -0.0][r.below(4)]);
            t.data_type = [data_type::FLOAT, data_type::INT64, data_type::DOUBLE, 1000][r.below(4)];
        }
        10 if g.node.len() > 1 => {
            let a = r.below(g.node.len());
            let b = r.below(g.node.len());
            g.node.swap(a, b);
        }
        _ if !g.node.is_empty() => {
            let n = r.below(g.node.len());
            g.node.remove(n);
        }
        _ => {}
    }
}

#[test]
fn byte_mutations_of_small_models_never_panic() {
    let bases = [minimal().bytes(), small_net().bytes()];
    let (seed, scale) = knobs();
    let mut r = Rng(1 + seed);
    let mut n = 0;
    for base in &bases {
        for _ in 0..10_000 * scale {
            let mut b = base.clone();
            for _ in 0..1 + r.below(4) {
                match r.below(4) {
                    0 if !b.is_empty() => {
                        let i = r.below(b.len());
                        b[i] ^= 1 << r.below(8);
                    }
                    1 if !b.is_empty() => {
                        let i = r.below(b.len());
                        b[i] = r.next() as u8;
                    }
                    2 => b.truncate(r.below(b.len() + 1)),
                    _ => {
                        let i = r.below(b.len() + 1);
                        b.insert(i, r.next() as u8);
                    }
                }
            }
            compile_no_panic(&b, "a byte-mutated small model");
            n += 1;
        }
    }
    println!("fuzz: {n} byte-mutated models, no panic");
}

#[test]
fn structural_mutations_never_panic() {
    let (seed, scale) = knobs();
    let mut r = Rng(2 + seed);
    let mut n = 0;
    for base in [minimal().model(), small_net().model()] {
        for _ in 0..5000 * scale {
            let mut m = base.clone();
            for _ in 0..1 + r.below(3) {
                mutate_structure(&mut r, &mut m);
            }
            compile_no_panic(&m.encode_to_vec(), "a structurally mutated small model");
            n += 1;
        }
    }
    println!("fuzz: {n} structurally mutated small models, no panic");
}

#[test]
fn structural_mutations_of_the_shipped_model_never_panic() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/cgi_stereo_random.onnx");
    let base = ModelProto::decode(std::fs::read(&path).expect("shipped model").as_slice()).expect("decode");
    let (seed, scale) = knobs();
    let mut r = Rng(3 + seed);
    let t = std::time::Instant::now();
    let mut n = 0;
    while n < 200 * scale {
        let mut m = base.clone();
        mutate_structure(&mut r, &mut m);
        compile_no_panic(&m.encode_to_vec(), "a mutated CGI-Stereo model");
        n += 1;
    }
    println!("fuzz: {n} mutated CGI-Stereo models in {:.1} s, no panic", t.elapsed().as_secs_f64());
}

/// Regression: huge Resize scales used to allocate the index tables before any
/// size check (capacity overflow panic); now a clean error.
#[test]
fn regression_huge_resize_scales_are_an_error() {
    let mut m = small_net();
    let scales = m.graph.initializer.iter_mut().find(|t| t.name == "scales").expect("scales");
    scales.float_data = vec![1.0, 1.0, 1e30, 2.0];
    let e = common::compile(&m.bytes(), 64, 128).unwrap_err().to_string();
    assert!(e.contains("'up' (Resize)") && e.contains("too large"), "{e}");
}
