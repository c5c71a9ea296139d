//! Generates the kernel (the trained model at 64x128 unless `FIRMWARE_MODEL`
//! names another ONNX file relative to the workspace root) with its weights in
//! section `.weights` (external RAM, see memory.x), plus the embedded inputs
//! and expected output (see `firmware_support::build::prepare`).

use std::path::PathBuf;

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let root = manifest.join("../..");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_default());
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=FIRMWARE_MODEL");
    // cortex-m-rt's link.x includes memory.x from the link search path.
    std::fs::copy(manifest.join("memory.x"), out.join("memory.x")).unwrap_or_else(|e| {
        eprintln!("cortex-m7 build: memory.x: {e}");
        std::process::exit(1);
    });
    println!("cargo:rustc-link-search={}", out.display());
    let model = root.join(std::env::var("FIRMWARE_MODEL").unwrap_or_else(|_| "models/cgi_stereo_synth.onnx".into()));
    if let Err(e) =
        firmware_support::build::prepare(&root, &model, 64, 128, |b| b.weights_link_section(".weights"), &out)
    {
        eprintln!("cortex-m7 build: {e}");
        std::process::exit(1);
    }
}
