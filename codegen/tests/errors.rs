//! The generator reports problems as errors naming the node and op, all at
//! once, and never panics on bad input.

mod common;

use cgi_stereo_codegen::Error;
use common::{compile, images, minimal, Model, A};

fn messages(e: Error) -> Vec<String> {
    match e {
        Error::Model(d) => d.iter().map(|d| d.to_string()).collect(),
        other => vec![other.to_string()],
    }
}

#[test]
fn minimal_model_compiles() {
    let c = compile(&minimal().bytes(), 64, 128).expect("compiles");
    assert_eq!(c.program.steps.len(), 4, "two inputs, add, reduce");
    assert_eq!(c.plan.arena_bytes, 3 * 64 * 128 * 2 * 3);
}

#[test]
fn every_unsupported_op_and_attribute_is_listed_at_once() {
    let mut m = Model::new();
    images(&mut m)
        .node("gru_1", "GRU", &["left"], &["a"], vec![])
        .node("pad_reflect", "Pad", &["left"], &["b"], vec![("mode", A::Str("reflect".into()))])
        .node("resize_linear", "Resize", &["left"], &["c"], vec![("mode", A::Str("linear".into()))])
        .node("conv_odd", "Conv", &["left"], &["d"], vec![("frobnicate", A::Int(1))])
        .output("a");
    let msgs = messages(compile(&m.bytes(), 64, 128).unwrap_err());
    assert_eq!(msgs.len(), 4, "{msgs:#?}");
    assert!(msgs[0].contains("'gru_1' (GRU)") && msgs[0].contains("not supported"));
    assert!(msgs[1].contains("'pad_reflect' (Pad)") && msgs[1].contains("reflect"));
    assert!(msgs[2].contains("'resize_linear' (Resize)") && msgs[2].contains("linear"));
    assert!(msgs[3].contains("'conv_odd' (Conv)") && msgs[3].contains("frobnicate"));
}

#[test]
fn resolution_must_be_a_multiple_of_32() {
    for (h, w) in [(250, 512), (256, 500), (0, 64), (16, 32)] {
        let e = compile(&minimal().bytes(), h, w).unwrap_err();
        assert!(matches!(e, Error::Config(ref m) if m.contains("multiples of 32")), "{h}x{w}: {e}");
    }
}

#[test]
fn threads_must_be_one_to_the_runtimes_most_tasks() {
    let src = cgi_stereo_codegen::parse::decode(&minimal().bytes(), std::path::Path::new("test.onnx")).expect("decode");
    for threads in [0, 17] {
        let options = cgi_stereo_codegen::Options { threads, ..cgi_stereo_codegen::Options::new(64, 128) };
        let e = cgi_stereo_codegen::compile::compile_source(&src, &options).unwrap_err();
        assert!(matches!(e, Error::Config(ref m) if m.contains("threads") && m.contains("1 to 16")), "{threads}: {e}");
    }
    for threads in [1, 16] {
        let options = cgi_stereo_codegen::Options { threads, ..cgi_stereo_codegen::Options::new(64, 128) };
        assert!(cgi_stereo_codegen::compile::compile_source(&src, &options).is_ok(), "{threads} threads refused");
    }
}

#[test]
fn truncated_and_garbage_files_are_errors() {
    let bytes = minimal().bytes();
    for n in [0, 1, 7, bytes.len() / 2, bytes.len() - 1] {
        let r = compile(&bytes[..n], 64, 128);
        assert!(r.is_err(), "prefix of {n} bytes was accepted");
    }
    assert!(compile(b"not an onnx file at all", 64, 128).is_err());
}

#[test]
fn inputs_must_be_two_images_of_the_requested_shape() {
    let mut one = Model::new();
    one.input("left", &[Some(1), Some(3), None, None]).output("left");
    assert!(messages(compile(&one.bytes(), 64, 128).unwrap_err())[0].contains("expected exactly two"));

    let mut rank3 = Model::new();
    rank3.input("left", &[Some(3), None, None]).input("right", &[Some(3), None, None]).output("left");
    assert!(messages(compile(&rank3.bytes(), 64, 128).unwrap_err()).iter().any(|m| m.contains("rank 3")));

    let mut fixed = minimal();
    for i in 0..2 {
        let dims = &mut fixed.graph.input[i]
            .r#type
            .as_mut()
            .unwrap()
            .tensor_type
            .as_mut()
            .unwrap()
            .shape
            .as_mut()
            .unwrap()
            .dim;
        dims[2].dim_value = Some(64);
        dims[3].dim_value = Some(128);
    }
    assert!(compile(&fixed.bytes(), 64, 128).is_ok(), "a fixed-size export compiles at its size");
    let msgs = messages(compile(&fixed.bytes(), 256, 512).unwrap_err());
    assert!(msgs[0].contains("fixed height 64"), "{msgs:?}");
}

#[test]
fn the_first_output_must_be_a_disparity_map() {
    let mut m = Model::new();
    images(&mut m).node("sum", "Add", &["left", "right"], &["s"], vec![]).output("s");
    let msgs = messages(compile(&m.bytes(), 64, 128).unwrap_err());
    assert!(msgs[0].contains("expected 64x128 disparity"), "{msgs:?}");
}

#[test]
fn dangling_inputs_and_bad_shapes_name_the_node() {
    let mut m = minimal();
    m.node("bad", "Add", &["left", "nowhere"], &["x"], vec![]);
    assert!(messages(compile(&m.bytes(), 64, 128).unwrap_err())[0].contains("'bad' (Add): input 'nowhere'"));

    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[4, 5, 3, 3], vec![0.0; 180])
        .node("conv", "Conv", &["left", "w"], &["c"], vec![])
        .output("c");
    let msgs = messages(compile(&m.bytes(), 64, 128).unwrap_err());
    assert!(msgs[0].contains("'conv' (Conv)") && msgs[0].contains("do not fit"), "{msgs:?}");
}

#[test]
fn fp16_overflow_and_underflow_are_reported_by_tensor_name() {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("big_weight", &[1, 3, 1, 1], vec![1.0e6, 1.0e-9, 0.5])
        .init_i64("axes", &[1], vec![1])
        .node("conv", "Conv", &["left", "big_weight"], &["c"], vec![])
        .node("sq", "Squeeze", &["c", "axes"], &["disparity"], vec![])
        .output("disparity");
    let c = compile(&m.bytes(), 64, 128).expect("compiles");
    assert_eq!(c.fp16_issues.len(), 1);
    let i = &c.fp16_issues[0];
    assert_eq!((i.name.as_str(), i.overflow, i.flushed), ("big_weight", 1, 1));
}

#[test]
fn inputs_are_taken_by_position_and_must_be_float() {
    // Names are not part of the contract: the first two inputs are left and right.
    let mut renamed = minimal();
    renamed.graph.input[0].name = "cam0".into();
    renamed.graph.input[1].name = "cam1".into();
    for n in &mut renamed.graph.node {
        for i in &mut n.input {
            *i = i.replace("left", "cam0").replace("right", "cam1");
        }
    }
    assert!(compile(&renamed.bytes(), 64, 128).is_ok());

    let mut ints = minimal();
    ints.graph.input[1].r#type.as_mut().unwrap().tensor_type.as_mut().unwrap().elem_type =
        cgi_stereo_codegen::onnx::data_type::INT64;
    let msgs = messages(compile(&ints.bytes(), 64, 128).unwrap_err());
    assert!(msgs.iter().any(|m| m.contains("'right' must be a float tensor")), "{msgs:?}");
}

#[test]
fn nan_and_infinite_weights_are_errors_naming_the_tensor() {
    let mut m = Model::new();
    images(&mut m)
        .init_f32("poisoned", &[1, 3, 1, 1], vec![f32::NAN, 1.0, f32::INFINITY])
        .init_i64("axes", &[1], vec![1])
        .node("conv", "Conv", &["left", "poisoned"], &["c"], vec![])
        .node("sq", "Squeeze", &["c", "axes"], &["disparity"], vec![])
        .output("disparity");
    let msgs = messages(compile(&m.bytes(), 64, 128).unwrap_err());
    assert_eq!(msgs, ["weight 'poisoned' has 1 NaN and 1 infinite values"]);
}

#[test]
fn maxdisp_must_match_the_cost_volume() {
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/cgi_stereo_random.onnx");
    let builder = cgi_stereo_codegen::Builder::new(&model).resolution(64, 128);
    assert!(builder.clone().maxdisp(192).compile().is_ok());
    let e = builder.maxdisp(96).compile().unwrap_err().to_string();
    assert!(e.contains("48 disparity levels (maxdisp 192), not maxdisp 96"), "{e}");
}

#[test]
fn extra_outputs_are_computed() {
    let mut m = minimal();
    m.output("s");
    let c = compile(&m.bytes(), 64, 128).expect("compiles");
    let s = c.graph.outputs[1];
    assert!(c.program.steps.iter().any(|st| st.outputs.contains(&s)), "the extra output has a step");
}

#[test]
fn external_data_is_read_and_must_stay_in_the_model_directory() {
    use cgi_stereo_codegen::onnx::StringStringEntryProto;
    let dir = std::env::temp_dir().join(format!("cgi-ext-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut m = Model::new();
    images(&mut m)
        .init_f32("w", &[1, 3, 1, 1], vec![])
        .init_i64("axes", &[1], vec![1])
        .node("conv", "Conv", &["left", "w"], &["c"], vec![])
        .node("sq", "Squeeze", &["c", "axes"], &["disparity"], vec![])
        .output("disparity");
    let weights: Vec<u8> = [0.25f32, 0.5, 0.75].iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(dir.join("w.bin"), [vec![9u8; 8], weights].concat()).unwrap();
    let ext = |loc: &str, offset: &str| {
        vec![
            StringStringEntryProto { key: "location".into(), value: loc.into() },
            StringStringEntryProto { key: "offset".into(), value: offset.into() },
            StringStringEntryProto { key: "length".into(), value: "12".into() },
        ]
    };
    let compile_at = |m: &Model| {
        let path = dir.join("model.onnx");
        std::fs::write(&path, m.bytes()).unwrap();
        cgi_stereo_codegen::compile::compile(&path, &cgi_stereo_codegen::Options::new(64, 128))
    };
    m.graph.initializer[0].data_location = 1;
    m.graph.initializer[0].external_data = ext("w.bin", "8");
    let c = compile_at(&m).expect("external data loads");
    let w = c.program.weights.entries.iter().find(|e| e.name == "w").expect("weight");
    assert_eq!(w.values, [0.25, 0.5, 0.75]);
    m.graph.initializer[0].external_data = ext("../w.bin", "0");
    assert!(compile_at(&m).unwrap_err().to_string().contains("must be relative and inside"));
    m.graph.initializer[0].external_data = ext("w.bin", "100");
    assert!(compile_at(&m).unwrap_err().to_string().contains("shorter than offset"));
    std::fs::remove_dir_all(&dir).ok();
}
