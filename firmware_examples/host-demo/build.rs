//! Generates the demo's kernel at build time from `STEREO_DEMO_MODEL`
//! (default: the trained model if present, else the random one) at
//! `STEREO_DEMO_RESOLUTION=HxW` (default 256x512), with work memory for
//! `STEREO_DEMO_THREADS` threads (default 4). Relative model paths are
//! resolved against the workspace root.

use std::path::PathBuf;

fn fail(msg: String) -> ! {
    eprintln!("stereo-demo build: {msg}");
    std::process::exit(1);
}

fn main() {
    let manifest =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| fail("CARGO_MANIFEST_DIR unset".into())));
    let root = manifest.join("../..");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_else(|_| fail("OUT_DIR unset".into())));
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=STEREO_DEMO_MODEL");
    println!("cargo:rerun-if-env-changed=STEREO_DEMO_RESOLUTION");
    println!("cargo:rerun-if-env-changed=STEREO_DEMO_THREADS");
    println!("cargo:rerun-if-changed={}", root.join("models").display());
    let model = match std::env::var("STEREO_DEMO_MODEL") {
        Ok(p) if PathBuf::from(&p).is_absolute() => PathBuf::from(p),
        Ok(p) => root.join(p),
        Err(_) => {
            let trained = root.join("models/cgi_stereo_synth.onnx");
            if trained.exists() {
                trained
            } else {
                root.join("models/cgi_stereo_random.onnx")
            }
        }
    };
    let res = std::env::var("STEREO_DEMO_RESOLUTION").unwrap_or_else(|_| "256x512".into());
    let (h, w) = res
        .to_lowercase()
        .split_once('x')
        .and_then(|(h, w)| Some((h.trim().parse::<usize>().ok()?, w.trim().parse::<usize>().ok()?)))
        .unwrap_or_else(|| fail(format!("STEREO_DEMO_RESOLUTION '{res}' is not HxW")));
    // Work memory for this many bands of each streamed pair at once (`bench
    // --threads` above it still splits the other kernels that far).
    let threads_env = std::env::var("STEREO_DEMO_THREADS").unwrap_or_else(|_| "4".into());
    let threads = threads_env
        .trim()
        .parse::<usize>()
        .unwrap_or_else(|_| fail(format!("STEREO_DEMO_THREADS '{threads_env}' is not a number of threads")));
    let generated = cgi_stereo_codegen::Builder::new(&model)
        .resolution(h, w)
        .threads(threads)
        // The host has memory to spare: fewer multiply-adds for more weight bytes.
        .winograd(true)
        .module_name("model")
        .generate(&out)
        .unwrap_or_else(|e| fail(format!("generating the kernel from {}: {e}", model.display())));
    let model = model.canonicalize().unwrap_or(model);
    println!("cargo:rustc-env=STEREO_DEMO_MODEL_PATH={}", model.display());
    let cost = generated.compiled.topk_input();
    println!("cargo:rustc-env=STEREO_DEMO_COST_TENSOR={}", cost.as_ref().map_or("", |c| c.name.as_str()));
    println!("cargo:rustc-env=STEREO_DEMO_MAXDISP={}", cost.map_or(192, |c| c.levels * 4));
    println!(
        "cargo:rustc-env=STEREO_DEMO_SAMPLES={}",
        root.join("samples").canonicalize().unwrap_or(root.join("samples")).display()
    );
}
