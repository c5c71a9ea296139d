//! Host-side helpers of the demo (also used by the verification suite):
//! PNG and PFM I/O, fitting a pair to the compiled resolution, the colour
//! map, disparity metrics, and tract as the fp32 reference.

pub mod colormap;
pub mod fit;
pub mod image;
pub mod metrics;
pub mod pfm;
pub mod reference;
