//! Stereo pair I/O shared by the host demo, the verification suite and the
//! firmware images' build scripts: PNG and PFM files, fitting a pair to the
//! compiled resolution, the disparity colour map, and disparity metrics.

pub mod colormap;
pub mod fit;
pub mod image;
pub mod metrics;
pub mod pfm;
