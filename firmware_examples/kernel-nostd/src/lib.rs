//! A `no_std`, allocation-free CGI-Stereo kernel for firmware.
//!
//! The module is generated at build time (see `build.rs`); everything it
//! needs is the `cgi-stereo-runtime` crate. Put the [`Arena`] in a `static`
//! (it is zero-initialised, so it lands in `.bss`), for example with
//! `cortex_m::singleton!(: Arena = Arena::new())`, and call one of the
//! `infer_*` functions:
//!
//! ```ignore
//! let arena: &'static mut Arena = cortex_m::singleton!(: Arena = Arena::new()).unwrap();
//! infer_rgb8(arena, &left, &right, &mut disparity)?;
//! ```

#![no_std]
#![forbid(unsafe_code)]

include!(concat!(env!("OUT_DIR"), "/kernel.rs"));

pub use kernel::*;
