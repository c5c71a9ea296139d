//! Constant tensor values: floats kept as f32, integers and booleans as i64.

use super::ElemType;

/// Element storage of a constant.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    /// Floating point (f16/f32/f64 in the file).
    F32(Vec<f32>),
    /// Integers (any width) and booleans.
    I64(Vec<i64>),
}

/// A constant tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Value {
    /// Shape.
    pub shape: Vec<usize>,
    /// Elements, row-major.
    pub data: Data,
    /// True when the integers are booleans.
    pub is_bool: bool,
}

impl Value {
    /// A float tensor.
    pub fn f32(shape: Vec<usize>, data: Vec<f32>) -> Self {
        Value { shape, data: Data::F32(data), is_bool: false }
    }

    /// An integer tensor.
    pub fn i64(shape: Vec<usize>, data: Vec<i64>) -> Self {
        Value { shape, data: Data::I64(data), is_bool: false }
    }

    /// Element type.
    pub fn elem(&self) -> ElemType {
        match (&self.data, self.is_bool) {
            (Data::F32(_), _) => ElemType::Float,
            (Data::I64(_), true) => ElemType::Bool,
            (Data::I64(_), false) => ElemType::Int,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match &self.data {
            Data::F32(v) => v.len(),
            Data::I64(v) => v.len(),
        }
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Elements as f64 (exact for f32 and for integers below 2^53).
    pub fn as_f64(&self) -> Vec<f64> {
        match &self.data {
            Data::F32(v) => v.iter().map(|x| *x as f64).collect(),
            Data::I64(v) => v.iter().map(|x| *x as f64).collect(),
        }
    }

    /// Elements as i64 (floats truncated toward zero).
    pub fn as_i64(&self) -> Vec<i64> {
        match &self.data {
            Data::F32(v) => v.iter().map(|x| *x as i64).collect(),
            Data::I64(v) => v.clone(),
        }
    }

    /// Elements as f32.
    pub fn as_f32(&self) -> Vec<f32> {
        match &self.data {
            Data::F32(v) => v.clone(),
            Data::I64(v) => v.iter().map(|x| *x as f32).collect(),
        }
    }

    /// The single element of a scalar or 1-element tensor.
    pub fn scalar_f64(&self) -> Option<f64> {
        (self.len() == 1).then(|| self.as_f64()[0])
    }
}
