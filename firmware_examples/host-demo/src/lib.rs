//! The demo's library: tract as the fp32 reference (used by `--verify` and by
//! the verification suite); the tract-free helpers live in `stereo-io`.

pub mod reference;

pub use stereo_io::{colormap, fit, image, metrics, pfm};
