//! Choose the storage type of every runtime tensor.
//!
//! Activations are fp16; integer tensors (TopK indices) are i64. A tensor is
//! kept in f32 when it is the disparity output (written straight into the
//! caller's f32 buffer, so the last rounding to fp16 never happens) or when
//! the builder names it. Views share their source's buffer and so its type.

use serde::Serialize;

use crate::error::{Diagnostic, Diagnostics, Result};
use crate::ir::{ElemType, Graph};

/// Storage type of a runtime tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Storage {
    /// IEEE binary16.
    F16,
    /// IEEE binary32.
    F32,
    /// i64 (indices).
    I64,
}

impl Storage {
    /// Bytes per element.
    pub fn bytes(self) -> usize {
        match self {
            Storage::F16 => 2,
            Storage::F32 => 4,
            Storage::I64 => 8,
        }
    }

    /// The Rust element type in generated code.
    pub fn rust(self) -> &'static str {
        match self {
            Storage::F16 => "rt::f16",
            Storage::F32 => "f32",
            Storage::I64 => "i64",
        }
    }
}

/// Storage of every tensor (`None` for constants and tensors nothing computes);
/// `all_f32` stores every float tensor in f32 (the reference build).
/// With `all_outputs_f32` (generic graphs) every graph output is f32, not only the first.
pub fn run(g: &Graph, keep_f32: &[String], all_f32: bool, all_outputs_f32: bool) -> Result<Vec<Option<Storage>>> {
    let mut diags = Diagnostics::default();
    for name in keep_f32 {
        if !g.tensors.iter().any(|t| &t.name == name) {
            diags.push(Diagnostic::model(format!("keep_f32: no tensor named '{name}'")));
        }
    }
    let roots = g.alias_roots();
    let mut f32_root = vec![false; g.tensors.len()];
    for (t, tensor) in g.tensors.iter().enumerate() {
        let output = if all_outputs_f32 { g.outputs.contains(&t) } else { g.outputs.first() == Some(&t) };
        if all_f32 || output || keep_f32.contains(&tensor.name) {
            f32_root[roots[t]] = true;
        }
    }
    let mut runtime = vec![false; g.tensors.len()];
    for i in &g.inputs {
        runtime[i.tensor] = true;
    }
    for n in &g.nodes {
        for o in &n.outputs {
            runtime[*o] = true;
        }
    }
    let mut storage = vec![None; g.tensors.len()];
    for (t, tensor) in g.tensors.iter().enumerate() {
        if !runtime[t] || tensor.value.is_some() {
            continue;
        }
        storage[t] = match tensor.elem {
            ElemType::Int => Some(Storage::I64),
            ElemType::Float if f32_root[roots[t]] => Some(Storage::F32),
            ElemType::Float => Some(Storage::F16),
            // Booleans are stored like integers, as 1 / 0.
            ElemType::Bool => Some(Storage::I64),
        };
    }
    diags.finish(storage)
}
