//! Shared by the generator's tests: compile ONNX bytes and a minimal valid model.

#![allow(dead_code)]

pub use cgi_stereo_codegen::onnx::build::{Attr as A, ModelBuilder as Model};

/// Compile ONNX bytes at `h x w`.
pub fn compile(bytes: &[u8], h: usize, w: usize) -> cgi_stereo_codegen::Result<cgi_stereo_codegen::Compiled> {
    compile_with(bytes, &cgi_stereo_codegen::Options::new(h, w))
}

/// Compile `bytes` with `options`.
#[allow(dead_code)] // not every test file uses it
pub fn compile_with(
    bytes: &[u8],
    options: &cgi_stereo_codegen::Options,
) -> cgi_stereo_codegen::Result<cgi_stereo_codegen::Compiled> {
    let src = cgi_stereo_codegen::parse::decode(bytes, std::path::Path::new("test.onnx"))?;
    cgi_stereo_codegen::compile::compile_source(&src, options)
}

/// The two images, `[1, 3, H, W]` with symbolic H and W.
pub fn images(m: &mut Model) -> &mut Model {
    m.input("left", &[Some(1), Some(3), None, None]).input("right", &[Some(1), Some(3), None, None])
}

/// A valid minimal model: disparity = ReduceMean(left + right over channels).
pub fn minimal() -> Model {
    let mut m = Model::new();
    images(&mut m)
        .init_i64("axes", &[1], vec![1])
        .node("sum", "Add", &["left", "right"], &["s"], vec![])
        .node("mean", "ReduceMean", &["s", "axes"], &["disparity"], vec![("keepdims", A::Int(0))])
        .output("disparity");
    m
}
