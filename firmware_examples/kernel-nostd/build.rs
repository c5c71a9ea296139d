//! Generates the kernel this crate embeds: `STEREO_KERNEL_MODEL` (default the
//! trained model; relative to the workspace root) at 64x128, plus the bundled
//! pair fitted to it and the host executor's output for that pair, which the
//! tests compare against bit for bit.

use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default()).join("../..");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_default());
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=STEREO_KERNEL_MODEL");
    let model =
        root.join(std::env::var("STEREO_KERNEL_MODEL").unwrap_or_else(|_| "models/cgi_stereo_synth.onnx".into()));
    if let Err(e) = firmware_support::build::prepare(&root, &model, 64, 128, |b| b, &out) {
        eprintln!("stereo-kernel-nostd build: {e}");
        std::process::exit(1);
    }
}
