//! tract running the same ONNX file in fp32: the reference every generated
//! kernel is compared with. Without the `tract` feature (the device build)
//! there is no reference, and [`Reference::new`] says so.

use std::path::Path;

#[cfg(feature = "tract")]
use anyhow::Context;
use anyhow::Result;
#[cfg(feature = "tract")]
use tract_onnx::prelude::*;

/// A tract plan for one resolution with chosen outputs.
#[cfg(feature = "tract")]
pub struct Reference {
    plan: std::sync::Arc<TypedRunnableModel>,
    shape: [usize; 4],
}

#[cfg(feature = "tract")]
impl Reference {
    /// Load `model` for `h x w` inputs; `outputs` are ONNX tensor names (empty = the model's outputs).
    pub fn new(model: &Path, h: usize, w: usize, outputs: &[String]) -> Result<Self> {
        let shape = [1, 3, h, w];
        let mut m = tract_onnx::onnx()
            .with_ignore_value_info(true)
            .model_for_path(model)
            .with_context(|| format!("tract: loading {}", model.display()))?
            .with_input_fact(0, f32::fact(shape).into())?
            .with_input_fact(1, f32::fact(shape).into())?;
        if !outputs.is_empty() {
            m = m.with_outputs_by_name(outputs)?;
        }
        let plan = m.into_optimized()?.into_runnable()?;
        Ok(Reference { plan, shape })
    }

    /// Run on normalised planar f32 images; returns every output flattened.
    pub fn run(&self, left: &[f32], right: &[f32]) -> Result<Vec<Vec<f32>>> {
        let l = Tensor::from_shape(&self.shape, left)?;
        let r = Tensor::from_shape(&self.shape, right)?;
        let outs = self.plan.run(tvec!(l.into(), r.into()))?;
        outs.iter().map(|t| Ok(t.to_plain_array_view::<f32>()?.iter().copied().collect())).collect()
    }
}

/// Without the `tract` feature: a type with no values, as no reference exists.
#[cfg(not(feature = "tract"))]
pub enum Reference {}

#[cfg(not(feature = "tract"))]
impl Reference {
    /// Always an error: this build has no tract.
    pub fn new(_model: &Path, _h: usize, _w: usize, _outputs: &[String]) -> Result<Self> {
        anyhow::bail!("this needs tract, and this build has the `tract` feature off (build with default features)")
    }

    /// Never called: no `Reference` exists without the feature.
    pub fn run(&self, _left: &[f32], _right: &[f32]) -> Result<Vec<Vec<f32>>> {
        match *self {}
    }
}
