//! Storage element types: fp16 activations, f32 where precision demands, i64 indices.

use half::f16;

/// The element type of the [`TensorData`](crate::TensorData) a probe receives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// IEEE binary16.
    F16,
    /// IEEE binary32.
    F32,
    /// Signed 64-bit integer (TopK indices).
    I64,
}

/// A type a tensor can be stored as. Kernels compute in f32 and convert on
/// load and store.
pub trait Element: bytemuck::Pod + Default + 'static {
    /// Widen to f32 (exact for f16 and f32).
    fn to_f32(self) -> f32;
    /// Narrow from f32: f16 rounds to nearest even and saturates at ±65504
    /// (so activations never become infinite); i64 truncates toward zero,
    /// saturating (NaN becomes 0).
    fn from_f32(v: f32) -> Self;
    /// Wrap a slice for a [`Probe`](crate::Probe).
    fn probe_data(data: &[Self]) -> crate::TensorData<'_>;

    /// Convert `src` into `dst` element by element (stops at the shorter).
    #[inline]
    fn load(src: &[Self], dst: &mut [f32]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = s.to_f32();
        }
    }

    /// Convert `src` into `dst` element by element (stops at the shorter).
    #[inline]
    fn store(src: &[f32], dst: &mut [Self]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = Self::from_f32(*s);
        }
    }
}

impl Element for f16 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        f16::to_f32(self)
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        // `clamp` keeps NaN as NaN; its bounds are constants, so it cannot panic.
        f16::from_f32(v.clamp(-65504.0, 65504.0))
    }
    fn probe_data(data: &[Self]) -> crate::TensorData<'_> {
        crate::TensorData::F16(data)
    }
}

impl Element for f32 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
    fn probe_data(data: &[Self]) -> crate::TensorData<'_> {
        crate::TensorData::F32(data)
    }
}

impl Element for i64 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        // `as` saturates and maps NaN to 0: no UB, no panic.
        v as i64
    }
    fn probe_data(data: &[Self]) -> crate::TensorData<'_> {
        crate::TensorData::I64(data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fp16_stores_saturate_and_keep_nan() {
        assert_eq!(<f16 as Element>::from_f32(1e9).to_f32(), 65504.0);
        assert_eq!(<f16 as Element>::from_f32(-70000.0).to_f32(), -65504.0);
        assert!(<f16 as Element>::from_f32(f32::NAN).is_nan());
        assert_eq!(<f16 as Element>::from_f32(0.1).to_bits(), f16::from_f32(0.1).to_bits());
        assert_eq!(<i64 as Element>::from_f32(f32::NAN), 0);
        assert_eq!(<i64 as Element>::from_f32(-2.7), -2);
    }
}
