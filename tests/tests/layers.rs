//! Per-layer comparison with tract: every intermediate tensor the generated
//! code computes up to the cost volume (after it the top-2 choice is
//! ill-conditioned, see `against_tract.rs`). A failure names the first
//! tensor, in schedule order, that is outside the tolerance for its depth.

use std::path::Path;

use cgi_stereo_tests::compare::precision;
use cgi_stereo_tests::tolerance::within;
use cgi_stereo_tests::{depth, inputs, kernel, tolerance, Recorder};
use stereo_demo::{metrics, reference::Reference};

fn check_layers(name: &str) {
    let k = kernel(name);
    let p = precision(&k);
    let pair = inputs::motorcycle(k.h, k.w);
    let mut rec = Recorder::default();
    (k.run)(cgi_stereo_runtime::image::Images::Rgb8 { left: &pair.left, right: &pair.right }, &mut rec)
        .expect("inference");
    let depths = depth::depths(Path::new(k.onnx), k.fused);
    let upto = rec.tensors.iter().position(|t| t.0 == k.cost).expect("the cost volume is reported");
    // Tensors the generator introduces (e.g. an unfolded BatchNorm's Mul) are not in the ONNX file.
    let checked: Vec<&(String, Vec<usize>, Vec<f32>)> =
        rec.tensors[..=upto].iter().filter(|t| depths.contains_key(&t.0)).collect();
    let names: Vec<String> = checked.iter().map(|t| t.0.clone()).collect();
    let reference = Reference::new(Path::new(k.onnx), k.h, k.w, &names).expect("tract");
    let outs = reference.run(&pair.left_f32, &pair.right_f32).expect("tract run");
    let mut bad = Vec::new();
    let mut worst: f64 = 0.0;
    for ((tname, shape, ours), theirs) in checked.iter().zip(&outs) {
        let d = depths[tname.as_str()];
        let e = metrics::rel_l2(ours, theirs);
        let m = metrics::max_abs(ours, theirs);
        let scale = theirs.iter().fold(0f64, |a, v| a.max(v.abs() as f64));
        let (tr, ta) = (tolerance::rel_l2(p, d), tolerance::max_abs(p, d) * scale);
        worst = worst.max(e / tr);
        if !(within(e, tr) && within(m, ta)) {
            bad.push(format!(
                "{tname} {shape:?} depth {d}: rel L2 {e:.3e} (tol {tr:.3e}), max abs {m:.3e} (tol {ta:.3e})"
            ));
        }
    }
    println!("{name}: {} tensors checked, worst rel L2 / tolerance = {worst:.3}", checked.len());
    assert!(
        bad.is_empty(),
        "{name}: first diverging tensor: {}\n(all {} outside tolerance: {:#?})",
        bad[0],
        bad.len(),
        bad
    );
}

#[test]
fn random_64x128_layers_fp16() {
    check_layers("random_64x128");
}

#[test]
fn random_64x128_layers_f32_reference() {
    check_layers("random_64x128_f32");
}

#[test]
fn random_64x128_unfused_layers_f32_reference() {
    check_layers("random_64x128_unfused_f32");
}

#[test]
fn random_64x128_unfused_layers_fp16() {
    check_layers("random_64x128_unfused");
}

#[test]
fn synth_64x128_layers_fp16() {
    check_layers("synth_64x128");
}
