//! Hostile inputs: the generated kernel gives finite disparities inside the
//! network's range for degenerate and malicious images, and never fails.
//!
//! Behaviour (documented in README.md): non-finite float inputs are sanitised
//! (NaN -> 0, the mean colour; ±inf -> ±65504) and every fp16 store saturates
//! at ±65504, so nothing inside the network becomes infinite or NaN; the
//! disparity of any input lies in [0, 4 (D - 1)] for D disparity levels,
//! since it is a convex combination of top-2 indices upsampled by convex weights.

use cgi_stereo_runtime::image::Images;
use cgi_stereo_tests::{inputs, kernel, Kernel};

fn check(k: &Kernel, what: &str, images: Images<'_>) {
    let d = (k.run)(images, &mut cgi_stereo_runtime::NoProbe).unwrap_or_else(|e| panic!("{what}: {e}"));
    let max = 4.0 * (k.levels - 1) as f32 + 1e-3;
    let bad = d.iter().filter(|v| !(v.is_finite() && **v >= -1e-3 && **v <= max)).count();
    assert_eq!(bad, 0, "{what}: {bad} disparities not finite or outside [0, {max}]");
}

#[test]
fn degenerate_and_malicious_images_give_finite_disparity() {
    for name in ["synth_64x128", "random_64x128"] {
        hostile(name);
    }
}

fn hostile(name: &str) {
    let k = kernel(name);
    let n = 3 * k.h * k.w;
    let mut cases = 0;
    for (what, l, r) in [
        ("all black", vec![0u8; n], vec![0u8; n]),
        ("saturated", vec![255u8; n], vec![255u8; n]),
        ("constant grey", vec![128u8; n], vec![128u8; n]),
        ("black left, white right", vec![0u8; n], vec![255u8; n]),
    ] {
        check(&k, what, Images::Rgb8 { left: &l, right: &r });
        cases += 1;
    }
    let p = inputs::motorcycle(k.h, k.w);
    check(&k, "identical left and right", Images::Rgb8 { left: &p.left, right: &p.left });
    check(&k, "swapped left and right", Images::Rgb8 { left: &p.right, right: &p.left });
    cases += 2;
    for (what, v) in
        [("NaN", f32::NAN), ("+inf", f32::INFINITY), ("-inf", f32::NEG_INFINITY), ("1e30", 1e30), ("-1e30", -1e30)]
    {
        // Poison every 7th value of an otherwise real pair, and a whole image.
        let mut l = p.left_f32.clone();
        l.iter_mut().step_by(7).for_each(|x| *x = v);
        check(&k, &format!("{what} in every 7th input value"), Images::F32 { left: &l, right: &p.right_f32 });
        let all = vec![v; n];
        check(&k, &format!("all {what}"), Images::F32 { left: &all, right: &all });
        cases += 2;
    }
    println!("{name}: hostile inputs: {cases} cases, all finite and in range");
}
