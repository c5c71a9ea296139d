//! The kernel, built for whatever target runs this test (x86_64, aarch64 with
//! or without FEAT_FP16 conversions), gives bit-for-bit the disparity the host
//! executor computed at build time for the same pair.

use std::sync::Mutex;

use stereo_kernel_nostd as k;

static ARENA: Mutex<k::Arena> = Mutex::new(k::Arena::new());

#[test]
fn bit_identical_to_the_host_executor() {
    let left: &[u8; k::INPUT_LEN] = include_bytes!(concat!(env!("OUT_DIR"), "/left.rgb"));
    let right: &[u8; k::INPUT_LEN] = include_bytes!(concat!(env!("OUT_DIR"), "/right.rgb"));
    let expected = include_bytes!(concat!(env!("OUT_DIR"), "/expected.f32"));
    let mut disparity = vec![0f32; k::OUTPUT_LEN];
    let out: &mut [f32; k::OUTPUT_LEN] = disparity.as_mut_slice().try_into().unwrap();
    k::infer_rgb8(&mut ARENA.lock().unwrap(), left, right, out).expect("inference");
    let check = firmware_support::check(&disparity, expected);
    println!("{check}");
    assert!(check.passed(), "{check}");
}
