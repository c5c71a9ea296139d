//! Conformance with the ONNX project's backend node tests
//! (`tests/fixtures/onnx-node`, refreshed by `tools/refresh_onnx_node_tests.py`).
//!
//! Each case is compiled as a generic graph in the all-f32 reference build
//! and run with the in-process executor (the same kernel calls as generated
//! code). Data inputs are fed at run time; parameter inputs the generator needs
//! at build time (weights, BatchNorm statistics, Clip bounds, pads, scales, axes,
//! shapes, indices, `k`, Range bounds, and whatever only feeds them) are baked
//! in as constants, which is how the generator meets them in real models. Outputs
//! are compared with the expected ones within f32 precision
//! (`|got - want| <= 1e-4 |want| + 1e-5`; integers exactly).
//!
//! A case either passes, or is rejected with a clean error that is listed,
//! with its reason, in `tests/fixtures/onnx-node-unsupported.txt`; a wrong
//! result, a panic, or a change in that list fails the test.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cgi_stereo_codegen::onnx::{data_type, ModelProto, TensorProto};
use cgi_stereo_codegen::{compile, execute, import, parse, Options};
use prost::Message;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn read_tensor(p: &Path) -> TensorProto {
    TensorProto::decode(std::fs::read(p).expect("read .pb").as_slice()).expect("decode .pb")
}

enum Outcome {
    Pass,
    Mismatch(String),
    Unsupported(String),
}

fn is_float(t: i32) -> bool {
    matches!(t, data_type::FLOAT | data_type::FLOAT16 | data_type::BFLOAT16 | data_type::DOUBLE)
}

/// True when input `k` of `op` is a build-time parameter (weights, bounds, shapes, ...).
fn parameter_position(op: &str, k: usize) -> bool {
    match op {
        "Range" | "ConstantOfShape" => true,
        "Conv" | "ConvTranspose" | "BatchNormalization" | "Clip" | "Pad" | "Resize" | "Upsample" | "TopK" | "Slice"
        | "Reshape" | "Expand" | "Squeeze" | "Unsqueeze" | "Gather" | "Dropout" => k >= 1,
        op if op.starts_with("Reduce") => k >= 1,
        _ => false,
    }
}

/// True when `name` only ever reaches parameter positions, directly or through
/// nodes whose outputs do (shape arithmetic on an input, a weight passed through).
fn is_parameter(graph: &cgi_stereo_codegen::onnx::GraphProto, name: &str, depth: usize) -> bool {
    let outputs: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
    let uses: Vec<(&cgi_stereo_codegen::onnx::NodeProto, usize)> = graph
        .node
        .iter()
        .flat_map(|n| n.input.iter().enumerate().filter(|(_, i)| *i == name).map(move |(k, _)| (n, k)))
        .collect();
    depth < 16
        && !uses.is_empty()
        && !outputs.contains(&name)
        && uses.iter().all(|(n, k)| {
            parameter_position(&n.op_type, *k) || n.output.iter().all(|o| is_parameter(graph, o, depth + 1))
        })
}

fn run_case(dir: &Path) -> Outcome {
    let bytes = std::fs::read(dir.join("model.onnx")).expect("model.onnx");
    let mut model = match ModelProto::decode(bytes.as_slice()) {
        Ok(m) => m,
        Err(e) => return Outcome::Unsupported(format!("decode: {e}")),
    };
    let data = dir.join("test_data_set_0");
    let Some(graph) = model.graph.as_mut() else { return Outcome::Unsupported("no graph".into()) };
    let inits: Vec<String> = graph.initializer.iter().map(|i| i.name.clone()).collect();
    let runtime_inputs: Vec<String> =
        graph.input.iter().map(|i| i.name.clone()).filter(|n| !inits.contains(n)).collect();
    let mut feeds: Vec<(Vec<usize>, Vec<f32>)> = Vec::new();
    let mut keep = Vec::new();
    for (j, name) in runtime_inputs.iter().enumerate() {
        let mut t = read_tensor(&data.join(format!("input_{j}.pb")));
        t.name = name.clone();
        if !is_parameter(graph, name, 0) {
            let v = match import::tensor_value(&t, dir) {
                Ok(v) => v,
                Err(e) => return Outcome::Unsupported(e.message),
            };
            feeds.push((v.shape.clone(), v.as_f32()));
            keep.push(name.clone());
        } else {
            graph.initializer.push(t);
        }
    }
    graph.input.retain(|i| keep.contains(&i.name) || inits.contains(&i.name));
    let src = match parse::decode(&model.encode_to_vec(), &dir.join("model.onnx")) {
        Ok(s) => s,
        Err(e) => return Outcome::Unsupported(e.to_string()),
    };
    let mut options = Options::generic(feeds.iter().map(|f| f.0.clone()).collect());
    options.f32_reference = true;
    let compiled = match compile::compile_source(&src, &options) {
        Ok(c) => c,
        Err(e) => return Outcome::Unsupported(e.to_string()),
    };
    let inputs: Vec<&[f32]> = feeds.iter().map(|f| f.1.as_slice()).collect();
    let outs = match execute::run_generic(&compiled, &inputs, &mut cgi_stereo_runtime::NoProbe) {
        Ok(o) => o,
        Err(e) => return Outcome::Mismatch(format!("execution failed: {e}")),
    };
    for (j, got) in outs.iter().enumerate() {
        let want_t = read_tensor(&data.join(format!("output_{j}.pb")));
        let want = match import::tensor_value(&want_t, dir) {
            Ok(v) => v,
            Err(e) => return Outcome::Unsupported(format!("expected output: {}", e.message)),
        };
        let want_f = want.as_f64();
        if want_f.len() != got.len() {
            return Outcome::Mismatch(format!("output {j}: {} values, expected {}", got.len(), want_f.len()));
        }
        let exact = !is_float(want_t.data_type);
        for (i, (g, w)) in got.iter().zip(&want_f).enumerate() {
            let g = *g as f64;
            let ok = if w.is_nan() {
                g.is_nan()
            } else if w.is_infinite() || exact {
                g == *w
            } else {
                (g - w).abs() <= 1e-4 * w.abs() + 1e-5
            };
            if !ok {
                return Outcome::Mismatch(format!("output {j}[{i}] = {g}, expected {w}"));
            }
        }
    }
    Outcome::Pass
}

/// The operator a case tests (its single op type, or `composite`).
fn op_of(dir: &Path) -> String {
    let src = parse::read(&dir.join("model.onnx")).expect("parse");
    let ops: std::collections::BTreeSet<String> =
        src.model.graph.iter().flat_map(|g| g.node.iter().map(|n| n.op_type.clone())).collect();
    if ops.len() == 1 {
        ops.into_iter().next().unwrap_or_default()
    } else {
        "composite".into()
    }
}

#[test]
fn onnx_backend_node_tests() {
    let root = fixtures().join("onnx-node");
    let mut cases: Vec<PathBuf> =
        std::fs::read_dir(&root).expect("fixtures").map(|e| e.expect("entry").path()).collect();
    cases.sort();
    assert!(cases.len() > 500, "fixtures missing: run tools/refresh_onnx_node_tests.py");
    let mut per_op: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let mut unsupported = Vec::new();
    let mut failures = Vec::new();
    for dir in &cases {
        let name = dir.file_name().unwrap_or_default().to_string_lossy().into_owned();
        let outcome = std::panic::catch_unwind(|| run_case(dir)).unwrap_or_else(|_| Outcome::Mismatch("PANIC".into()));
        let entry = per_op.entry(op_of(dir)).or_default();
        entry.1 += 1;
        match outcome {
            Outcome::Pass => entry.0 += 1,
            Outcome::Unsupported(why) => unsupported.push(format!("{name}: {}", why.replace('\n', " "))),
            Outcome::Mismatch(why) => failures.push(format!("{name}: {why}")),
        }
    }
    let (pass, total): (usize, usize) = per_op.values().fold((0, 0), |a, v| (a.0 + v.0, a.1 + v.1));
    println!("conformance: {pass}/{total} ONNX backend node tests pass");
    for (op, (p, t)) in &per_op {
        println!("  {op:<20} {p}/{t}");
    }
    let listed = std::fs::read_to_string(fixtures().join("onnx-node-unsupported.txt")).unwrap_or_default();
    let listed: Vec<&str> = listed.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()).collect();
    let got: Vec<&str> = unsupported.iter().map(String::as_str).collect();
    if std::env::var_os("UPDATE_UNSUPPORTED").is_some() {
        let mut text = String::from("# ONNX backend node tests the generator rejects, with the error it gives.\n# Regenerate: UPDATE_UNSUPPORTED=1 cargo test --release -p cgi-stereo-tests --test onnx_conformance\n");
        for u in &got {
            text.push_str(u);
            text.push('\n');
        }
        std::fs::write(fixtures().join("onnx-node-unsupported.txt"), text).expect("write list");
        return;
    }
    assert!(failures.is_empty(), "wrong results (fix them):\n{}", failures.join("\n"));
    assert_eq!(got, listed, "the set of rejected cases changed; review and regenerate the list (UPDATE_UNSUPPORTED=1)");
}
