//! Tolerances derived from floating-point precision, stated once and used by
//! every test.
//!
//! **Error model.** Let `u` be the unit roundoff of the storage format (fp16:
//! `2^-11`; f32: `2^-24`). Every *rounding layer* (a convolution, or an
//! element-wise op, reduction or softmax that writes a new tensor) adds two
//! errors relative to an exact computation: its weights were rounded once
//! (relative rms `e1 = u / sqrt(3)` for values spread over a binade) and its
//! output is rounded once (again `e1`). For f32 the reference and the kernel
//! also sum in different orders, adding up to `sqrt(K) u` for `K` terms
//! ([`MAX_TERMS`] bounds `K` for CGI-Stereo). Measured on the random model,
//! these errors add *coherently* through the network (the weight-rounding part
//! alone reaches 1.6e-2 at the cost volume at 64x128, about `L e1`, not
//! `sqrt(L) e1`), so the model is linear accumulation over the `L` rounding
//! layers of the longest path to a tensor:
//!
//! * relative L2 error `<= SAFETY * L * 2 e1` ([`rel_l2`]),
//! * per-element absolute error `<= SAFETY * L * 2 u * max|reference|`
//!   ([`max_abs`]; worst case `u` per rounding instead of the rms `e1`).
//!
//! `SAFETY = 2` covers gains above one in some layers. A kernel bug, by
//! contrast, gives errors of order 1: a wrong border, stride or weight index
//! changes whole rows, columns or channels.
//!
//! **Top-2 selection.** If every cost differs from the reference by at most
//! `m`, a pixel whose reference gap between the 2nd and 3rd best cost exceeds
//! `2 m` must select the same pair; the tests use the measured `m`. On the
//! pixels whose 3x3 quarter-scale neighbourhood selects the same pairs (the
//! context upsampling reads all nine), the disparity is held to [`rel_l2`]
//! at its own depth.

/// fp16 unit roundoff.
pub const U16: f64 = 1.0 / 2048.0;

/// f32 unit roundoff.
pub const U32: f64 = 1.0 / 16_777_216.0;

/// Most terms summed into one output by any CGI-Stereo layer (bounds the
/// reordering error of f32 sums); 2048 > 1296 of the 48-channel 3x3x3 convs.
pub const MAX_TERMS: f64 = 2048.0;

/// Allowed factor over the error model.
pub const SAFETY: f64 = 2.0;

/// Storage precision of a build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// fp16 weights and activations.
    F16,
    /// The all-f32 reference build.
    F32,
}

impl Precision {
    /// Relative rms error per rounding layer (both roundings, plus reordering for f32).
    fn per_layer_rms(self) -> f64 {
        match self {
            Precision::F16 => 2.0 * U16 / 3f64.sqrt(),
            Precision::F32 => 2.0 * U32 / 3f64.sqrt() + MAX_TERMS.sqrt() * U32,
        }
    }

    fn per_layer_worst(self) -> f64 {
        match self {
            Precision::F16 => 2.0 * U16,
            Precision::F32 => 2.0 * U32 + MAX_TERMS.sqrt() * U32,
        }
    }
}

/// Allowed relative L2 error of a tensor `layers` rounding layers deep.
pub fn rel_l2(p: Precision, layers: usize) -> f64 {
    SAFETY * layers.max(1) as f64 * p.per_layer_rms()
}

/// Allowed per-element absolute error, as a fraction of `max|reference|`.
pub fn max_abs(p: Precision, layers: usize) -> f64 {
    SAFETY * layers.max(1) as f64 * p.per_layer_worst()
}

/// `value <= tolerance`, false for NaN.
pub fn within(value: f64, tolerance: f64) -> bool {
    value <= tolerance
}
