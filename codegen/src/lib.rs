//! Build-time generator: a trained CGI-Stereo ONNX model to fixed-shape,
//! statically allocated, `no_std` Rust with fp16 weights and activations.
//!
//! The pipeline is visible in the module layout:
//! [`parse`] (bytes to protobuf) -> [`import`] (protobuf to [`ir`]) ->
//! [`passes`] (specialise to one resolution and fold shapes, fold BatchNorm,
//! fuse activations, choose precision) -> [`lower`] (kernel calls of
//! `cgi-stereo-runtime`) -> [`plan`] (static arena) -> [`emit`] (a Rust module
//! through a tera template, plus an aligned weight blob).
//!
//! Use [`Builder`] from a `build.rs`, or the `cgi-stereo-codegen` binary to
//! inspect a plan. No input makes the generator panic: problems come back as
//! [`Error`]s naming the ONNX node, its operator and what is wrong, all of them
//! at once.

pub mod builder;
pub mod calibrate;
pub mod compile;
pub mod emit;
pub mod error;
pub mod execute;
pub mod fold;
pub mod import;
pub mod infer;
pub mod ir;
pub mod lower;
pub mod onnx;
pub mod parse;
pub mod passes;
pub mod plan;
pub mod report;
pub mod resolve;
pub mod weights;

pub use builder::{Builder, Generated};
pub use compile::{Compiled, GraphIo, Options, RankedTensor};
pub use error::{Diagnostic, Error, Result};
