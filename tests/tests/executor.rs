//! The in-process executor makes the same kernel calls as the generated
//! module: its disparity and every intermediate tensor are bit-identical.

use cgi_stereo_codegen::Builder;
use cgi_stereo_tests::{inputs, kernel, Recorder};

#[test]
fn executor_is_bit_identical_to_generated_code() {
    let k = kernel("random_64x128");
    let compiled = Builder::new(k.onnx).resolution(k.h, k.w).compile().expect("compile");
    let pair = inputs::motorcycle(k.h, k.w);
    let images = cgi_stereo_runtime::image::Images::Rgb8 { left: &pair.left, right: &pair.right };
    let (mut a, mut b) = (Recorder::default(), Recorder::default());
    let generated = (k.run)(images, &mut a).expect("generated");
    let executed = cgi_stereo_codegen::execute::run(&compiled, images, &mut b).expect("executor");
    assert_eq!(generated.len(), executed.len());
    assert!(generated.iter().zip(&executed).all(|(x, y)| x.to_bits() == y.to_bits()), "disparity differs");
    assert_eq!(a.tensors.len(), b.tensors.iter().filter(|t| a.get(&t.0).is_some()).count());
    for (name, _, values) in &a.tensors {
        let other = b.get(name).unwrap_or_else(|| panic!("executor did not report {name}"));
        assert!(values.iter().zip(other).all(|(x, y)| x.to_bits() == y.to_bits()), "{name} differs");
    }
}
