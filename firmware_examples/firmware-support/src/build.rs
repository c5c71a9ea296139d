//! The build-script step of a firmware image.

extern crate std;

use std::format;
use std::path::Path;
use std::string::String;
use std::vec::Vec;

/// Generate module `kernel` for `model` at `h x w` into `out`, fit the bundled
/// Middlebury pair to it (`left.rgb`, `right.rgb`) and run the same program on
/// the host with the in-process executor (`expected.f32`, bit-identical to
/// what the generated code computes). `configure` sets the image's own
/// options on the builder (where the weight blob goes, Winograd).
pub fn prepare(
    root: &Path,
    model: &Path,
    h: usize,
    w: usize,
    configure: impl FnOnce(cgi_stereo_codegen::Builder) -> cgi_stereo_codegen::Builder,
    out: &Path,
) -> Result<(), String> {
    let builder = configure(cgi_stereo_codegen::Builder::new(model).resolution(h, w).module_name("kernel"));
    let generated = builder.generate(out).map_err(|e| format!("{}: {e}", model.display()))?;
    let samples = root.join("samples/motorcycle");
    std::println!("cargo:rerun-if-changed={}", samples.display());
    let load = |f: &str| stereo_io::image::load_png(&samples.join(f)).map_err(|e| format!("{f}: {e:#}"));
    let fitted = stereo_io::fit::fit(&load("left.png")?, &load("right.png")?, h, w).map_err(|e| format!("{e:#}"))?;
    let images = cgi_stereo_runtime::image::Images::Rgb8 { left: &fitted.left, right: &fitted.right };
    let expected = cgi_stereo_codegen::execute::run(&generated.compiled, images, &mut cgi_stereo_runtime::NoProbe)
        .map_err(|e| format!("host execution: {e}"))?;
    let write = |name: &str, bytes: &[u8]| std::fs::write(out.join(name), bytes).map_err(|e| format!("{name}: {e}"));
    write("left.rgb", &fitted.left)?;
    write("right.rgb", &fitted.right)?;
    write("expected.f32", &expected.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())
}
