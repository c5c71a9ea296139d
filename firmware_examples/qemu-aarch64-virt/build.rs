//! Generates the kernel (the trained model at 64x128 unless `FIRMWARE_MODEL`
//! names another ONNX file relative to the workspace root) and the embedded
//! inputs and expected output (see `firmware_support::build::prepare`). The
//! 3x3 convolutions of 32 or more output channels and 3x3x3 ones of 16 or more
//! run by Winograd's F(2x2, 3x3) (when it came in, for 32 or more of either:
//! 629.2 M -> 598.7 M instructions per inference on the Cortex-A76); the image
//! has RAM to spare for the larger weights and arena. The CGF blocks' 5x5
//! convolutions stay direct: at 64x128 their planes (8x16 at 16 channels,
//! 4x8 and 2x4 at 32 and 48) are below what F(2x2, 5x5) pays off for.

use std::path::PathBuf;

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let root = manifest.join("../..");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_default());
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=link.x");
    println!("cargo:rerun-if-env-changed=FIRMWARE_MODEL");
    println!("cargo:rustc-link-search={}", manifest.display());
    let model = root.join(std::env::var("FIRMWARE_MODEL").unwrap_or_else(|_| "models/cgi_stereo_synth.onnx".into()));
    if let Err(e) = firmware_support::build::prepare(&root, &model, 64, 128, |b| b.winograd(true), &out) {
        eprintln!("qemu-aarch64-virt build: {e}");
        std::process::exit(1);
    }
}
