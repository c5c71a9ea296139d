//! Generates the kernels the suite checks: every shipped model at 64x128 and
//! 256x512, the trained one also at 384x1248, plus variants of the random model at 64x128 with BatchNorm
//! folding, activation fusion and the fused Attention Feature Volume turned off, so each pass is
//! checked too, and the trained one at 256x512 with Winograd on (the host demo's build).

use std::fmt::Write;
use std::path::PathBuf;

fn fail(msg: String) -> ! {
    eprintln!("cgi-stereo-tests build: {msg}");
    std::process::exit(1);
}

/// One generated kernel: (module, model file, h, w, fold BN + fuse
/// activations, fuse the AFV and the expansions, all-f32 reference build,
/// Winograd).
type Variant = (&'static str, &'static str, usize, usize, bool, bool, bool, bool);

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| fail("no manifest dir".into())))
        .join("..");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_else(|_| fail("no OUT_DIR".into())));
    println!("cargo:rerun-if-changed=build.rs");
    let mut index = String::new();
    let mut kernels = Vec::new();
    let mut variants: Vec<Variant> = vec![
        ("random_64x128", "cgi_stereo_random.onnx", 64, 128, true, true, false, false),
        ("random_256x512", "cgi_stereo_random.onnx", 256, 512, true, true, false, false),
        ("random_64x128_unfused", "cgi_stereo_random.onnx", 64, 128, false, false, false, false),
        ("random_64x128_f32", "cgi_stereo_random.onnx", 64, 128, true, true, true, false),
        ("random_64x128_unfused_f32", "cgi_stereo_random.onnx", 64, 128, false, false, true, false),
    ];
    // The trained model, the default of the demo: also at the second benchmark
    // resolution, and with the fused blocks (AFV, expansion + depthwise) off,
    // BatchNorm and activations still folded, to check and time both paths.
    variants.extend([
        ("synth_64x128", "cgi_stereo_synth.onnx", 64, 128, true, true, false, false),
        ("synth_256x512", "cgi_stereo_synth.onnx", 256, 512, true, true, false, false),
        ("synth_384x1248", "cgi_stereo_synth.onnx", 384, 1248, true, true, false, false),
        ("synth_64x128_blocks_unfused", "cgi_stereo_synth.onnx", 64, 128, true, false, false, false),
        ("synth_256x512_blocks_unfused", "cgi_stereo_synth.onnx", 256, 512, true, false, false, false),
        ("synth_384x1248_blocks_unfused", "cgi_stereo_synth.onnx", 384, 1248, true, false, false, false),
        // The host demo's build: 3x3 and 3x3x3 convolutions by F(2x2, 3x3),
        // the 32- and 48-channel CGF blocks' 5x5 ones by F(2x2, 5x5).
        ("synth_256x512_winograd", "cgi_stereo_synth.onnx", 256, 512, true, true, false, true),
    ]);
    // CGI_STEREO_TESTS_RESOLUTIONS=HxW[,HxW..]: only the kernels at these
    // resolutions. `.ci/run` sets it for the emulated aarch64 run, which skips
    // the larger comparisons (many minutes each under emulation) and so need
    // not compile their kernels either; a test asking for a kernel left out
    // fails with "no generated kernel".
    println!("cargo:rerun-if-env-changed=CGI_STEREO_TESTS_RESOLUTIONS");
    if let Ok(list) = std::env::var("CGI_STEREO_TESTS_RESOLUTIONS") {
        let wanted: Vec<(usize, usize)> = list
            .split(',')
            .map(|r| {
                r.trim()
                    .split_once('x')
                    .and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?)))
                    .unwrap_or_else(|| fail(format!("CGI_STEREO_TESTS_RESOLUTIONS: '{r}' is not HxW")))
            })
            .collect();
        variants.retain(|v| wanted.contains(&(v.2, v.3)));
    }
    for (name, file, h, w, fold, blocks, f32_reference, winograd) in variants {
        let model = root.join("models").join(file);
        // Work memory for 4 bands of each streamed pair (the benches' and the
        // thread tests' 2, 3 and 16 threads run 2 to 4 bands at once); one
        // kernel keeps 1, whose pairs split each row's convolutions instead.
        let threads = if name == "random_64x128" { 1 } else { 4 };
        let g = cgi_stereo_codegen::Builder::new(&model)
            .resolution(h, w)
            .module_name(name)
            .fold_batchnorm(fold)
            .fuse_activations(fold)
            .fuse_afv(blocks)
            .fuse_cgf(blocks)
            .fuse_expand_depthwise(blocks)
            .stream_conv_pairs(blocks)
            .fuse_context_upsample(blocks)
            .fuse_topk_regression(blocks)
            .f32_reference(f32_reference)
            .winograd(winograd)
            .threads(threads)
            .generate(&out)
            .unwrap_or_else(|e| fail(format!("{}: {e}", model.display())));
        let cost = g.compiled.topk_input().unwrap_or_else(|| fail(format!("{file} has no TopK")));
        let model = model.canonicalize().unwrap_or(model);
        let _ = writeln!(index, "include!(concat!(env!(\"OUT_DIR\"), \"/{name}.rs\"));");
        kernels.push(format!(
            "crate::kernel!({name}, {:?}, {:?}, {}, {fold}, {f32_reference})",
            model.display().to_string(),
            cost.name,
            cost.levels
        ));
    }
    let _ = writeln!(
        index,
        "/// Every generated kernel.\npub fn all() -> Vec<Kernel> {{\n    vec![\n        {}\n    ]\n}}",
        kernels.join(",\n        ")
    );
    std::fs::write(out.join("models.rs"), index).unwrap_or_else(|e| fail(format!("writing models.rs: {e}")));
}
