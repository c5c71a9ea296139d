//! Stage 1: bytes to the ONNX protobuf model.

use std::path::{Path, PathBuf};

use prost::Message;

use crate::error::{Error, Result};
use crate::onnx::ModelProto;

/// A decoded model file and the directory its external data is relative to.
#[derive(Debug, Clone)]
pub struct Source {
    /// The decoded protobuf.
    pub model: ModelProto,
    /// Directory of the model file (external tensor data is relative to it).
    pub dir: PathBuf,
    /// The file, for messages.
    pub path: PathBuf,
}

/// Read and decode an ONNX file.
pub fn read(path: &Path) -> Result<Source> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    decode(&bytes, path)
}

/// Decode ONNX bytes; `path` locates external data and names the model in errors.
pub fn decode(bytes: &[u8], path: &Path) -> Result<Source> {
    let model =
        ModelProto::decode(bytes).map_err(|e| Error::Decode { path: path.to_path_buf(), message: e.to_string() })?;
    if model.graph.is_none() {
        return Err(Error::Decode { path: path.to_path_buf(), message: "the model has no graph".into() });
    }
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok(Source { model, dir, path: path.to_path_buf() })
}
