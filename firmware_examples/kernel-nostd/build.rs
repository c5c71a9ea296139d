//! Generates the kernel this crate embeds: `STEREO_KERNEL_MODEL` (default the
//! random model; relative to the workspace root) at
//! `STEREO_KERNEL_RESOLUTION` (default 64x128).

use std::path::PathBuf;

fn fail(msg: String) -> ! {
    eprintln!("stereo-kernel-nostd build: {msg}");
    std::process::exit(1);
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| fail("no manifest dir".into())))
        .join("../..");
    let out = std::env::var("OUT_DIR").unwrap_or_else(|_| fail("no OUT_DIR".into()));
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=STEREO_KERNEL_MODEL");
    println!("cargo:rerun-if-env-changed=STEREO_KERNEL_RESOLUTION");
    let model =
        root.join(std::env::var("STEREO_KERNEL_MODEL").unwrap_or_else(|_| "models/cgi_stereo_random.onnx".into()));
    let res = std::env::var("STEREO_KERNEL_RESOLUTION").unwrap_or_else(|_| "64x128".into());
    let (h, w) = res
        .split_once('x')
        .and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?)))
        .unwrap_or_else(|| fail(format!("STEREO_KERNEL_RESOLUTION '{res}' is not HxW")));
    if let Err(e) = cgi_stereo_codegen::Builder::new(&model).resolution(h, w).module_name("kernel").generate(&out) {
        fail(format!("{}: {e}", model.display()));
    }
}
