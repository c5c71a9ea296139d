//! End-to-end comparison of every generated kernel with tract on the same
//! ONNX file and input: the cost volume before the top-2 selection, the
//! top-2 agreement, and the disparity where the selection agrees (see
//! `cgi_stereo_tests::tolerance` for how each bound follows from fp16 or
//! f32 precision).

use cgi_stereo_tests::{all, compare, inputs};

fn check(name: &str) {
    let k = all().into_iter().find(|k| k.name == name).expect("kernel");
    let mut failures = Vec::new();
    for pair in [inputs::motorcycle(k.h, k.w), inputs::synthetic(k.h, k.w)] {
        let out = compare::compare(&k, &pair);
        failures.extend(out.failures.into_iter().map(|f| format!("{} / {}: {f}", k.name, pair.name)));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn random_64x128() {
    check("random_64x128");
}

#[test]
fn random_256x512() {
    check("random_256x512");
}

#[test]
fn random_64x128_unfused() {
    check("random_64x128_unfused");
}

#[test]
fn random_64x128_f32_reference() {
    check("random_64x128_f32");
}

#[test]
fn random_64x128_unfused_f32_reference() {
    check("random_64x128_unfused_f32");
}

#[test]
fn synth_64x128() {
    check("synth_64x128");
}

#[test]
fn synth_256x512() {
    check("synth_256x512");
}

#[test]
fn synth_384x1248() {
    check("synth_384x1248");
}

#[test]
fn synth_64x128_blocks_unfused() {
    check("synth_64x128_blocks_unfused");
}

#[test]
fn synth_256x512_blocks_unfused() {
    check("synth_256x512_blocks_unfused");
}

#[test]
fn synth_384x1248_blocks_unfused() {
    check("synth_384x1248_blocks_unfused");
}

#[test]
fn synth_256x512_winograd() {
    check("synth_256x512_winograd");
}

#[test]
fn every_generated_kernel_is_tested() {
    let tested = [
        "random_64x128",
        "random_256x512",
        "random_64x128_unfused",
        "random_64x128_f32",
        "random_64x128_unfused_f32",
        "synth_64x128",
        "synth_256x512",
        "synth_384x1248",
        "synth_64x128_blocks_unfused",
        "synth_256x512_blocks_unfused",
        "synth_384x1248_blocks_unfused",
        "synth_256x512_winograd",
    ];
    for k in all() {
        assert!(tested.contains(&k.name), "kernel {} has no test in against_tract.rs", k.name);
    }
}
