//! Splitting the convolutions over threads changes nothing: the disparity is
//! bit-identical to the sequential run for every thread count.

use cgi_stereo_tests::{inputs, kernel, Recorder};

fn same_bits_for_any_thread_count(name: &str) {
    let k = kernel(name);
    let pair = inputs::motorcycle(k.h, k.w);
    let images = cgi_stereo_runtime::image::Images::Rgb8 { left: &pair.left, right: &pair.right };
    let sequential = (k.run)(images, &mut Recorder::default()).expect("sequential");
    for threads in [2, 3, 16] {
        let split = (k.run_threads)(images, threads).expect("threads");
        assert_eq!(split.len(), sequential.len());
        let differ = split.iter().zip(&sequential).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "{name}: {differ} pixels differ with {threads} threads");
    }
}

#[test]
fn random_64x128() {
    same_bits_for_any_thread_count("random_64x128");
}

#[test]
fn random_64x128_unfused() {
    same_bits_for_any_thread_count("random_64x128_unfused");
}

#[test]
fn synth_256x512() {
    same_bits_for_any_thread_count("synth_256x512");
}
