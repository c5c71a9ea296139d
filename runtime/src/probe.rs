//! Debug taps: generated code can report every intermediate tensor it computes.

use half::f16;

/// A borrowed view of one intermediate tensor, by element type.
#[derive(Debug, Clone, Copy)]
pub enum TensorData<'a> {
    /// fp16 storage.
    F16(&'a [f16]),
    /// f32 storage.
    F32(&'a [f32]),
    /// i64 storage.
    I64(&'a [i64]),
}

impl TensorData<'_> {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            TensorData::F16(d) => d.len(),
            TensorData::F32(d) => d.len(),
            TensorData::I64(d) => d.len(),
        }
    }

    /// True when the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` widened to f32 (0 when out of range).
    pub fn get_f32(&self, i: usize) -> f32 {
        match self {
            TensorData::F16(d) => d.get(i).map_or(0.0, |v| v.to_f32()),
            TensorData::F32(d) => d.get(i).copied().unwrap_or(0.0),
            TensorData::I64(d) => d.get(i).map_or(0.0, |v| *v as f32),
        }
    }
}

/// Receives intermediate tensors from a generated `*_probed` inference function,
/// right after the step that computes each one. `name` is the ONNX tensor name.
pub trait Probe {
    /// Called once per computed tensor, in schedule order.
    fn tensor(&mut self, name: &str, shape: &[usize], data: TensorData<'_>);
}

/// A probe that ignores everything; compiles away.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProbe;

impl Probe for NoProbe {
    #[inline(always)]
    fn tensor(&mut self, _name: &str, _shape: &[usize], _data: TensorData<'_>) {}
}
