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
