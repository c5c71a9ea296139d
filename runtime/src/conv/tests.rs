extern crate std;
use std::vec;
use std::vec::Vec;

use super::*;
use crate::testutil::{assert_close_f16, f16_to_f64, to_f16, values, Backwards};
use half::f16;

/// Naive f64 reference of both convolutions: the definition, loop by loop.
/// Returns the result and, per output, the sum of |terms| (for the error bound).
fn reference(p: &Conv, x: &[f64], w: &[f64], b: Option<&[f64]>, transposed: bool) -> (Vec<f64>, Vec<f64>) {
    let cin_g = p.c_in / p.groups;
    let cout_g = p.c_out / p.groups;
    let [id, ih, iw] = p.input;
    let [od, oh, ow] = p.output;
    let [kd, kh, kw] = p.kernel;
    let mut y = vec![0.0; p.y_len()];
    let mut mag = vec![0.0; p.y_len()];
    let yi = |c: usize, z: usize, yy: usize, xx: usize| ((c * od + z) * oh + yy) * ow + xx;
    for c in 0..p.c_out {
        for z in 0..od {
            for yy in 0..oh {
                for xx in 0..ow {
                    let v = b.map_or(0.0, |b| b[c]);
                    y[yi(c, z, yy, xx)] = v;
                    mag[yi(c, z, yy, xx)] = v.abs();
                }
            }
        }
    }
    if !transposed {
        for c in 0..p.c_out {
            let g = c / cout_g;
            for z in 0..od {
                for yy in 0..oh {
                    for xx in 0..ow {
                        for ic in 0..cin_g {
                            let ci = g * cin_g + ic;
                            for a in 0..kd {
                                for bb in 0..kh {
                                    for cc in 0..kw {
                                        let iz = (z * p.stride[0] + a * p.dilation[0]) as isize - p.pad[0] as isize;
                                        let iy = (yy * p.stride[1] + bb * p.dilation[1]) as isize - p.pad[1] as isize;
                                        let ix = (xx * p.stride[2] + cc * p.dilation[2]) as isize - p.pad[2] as isize;
                                        if iz < 0
                                            || iy < 0
                                            || ix < 0
                                            || iz >= id as isize
                                            || iy >= ih as isize
                                            || ix >= iw as isize
                                        {
                                            continue;
                                        }
                                        let xv = x[((ci * id + iz as usize) * ih + iy as usize) * iw + ix as usize];
                                        let wv = w[(((c * cin_g + ic) * kd + a) * kh + bb) * kw + cc];
                                        y[yi(c, z, yy, xx)] += xv * wv;
                                        mag[yi(c, z, yy, xx)] += (xv * wv).abs();
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    } else {
        // Scatter form: every input element adds w * x to the outputs it reaches.
        for ci in 0..p.c_in {
            let g = ci / cin_g;
            for iz in 0..id {
                for iy in 0..ih {
                    for ix in 0..iw {
                        let xv = x[((ci * id + iz) * ih + iy) * iw + ix];
                        for oc in 0..cout_g {
                            let c = g * cout_g + oc;
                            for a in 0..kd {
                                for bb in 0..kh {
                                    for cc in 0..kw {
                                        let z = (iz * p.stride[0] + a * p.dilation[0]) as isize - p.pad[0] as isize;
                                        let yy = (iy * p.stride[1] + bb * p.dilation[1]) as isize - p.pad[1] as isize;
                                        let xx = (ix * p.stride[2] + cc * p.dilation[2]) as isize - p.pad[2] as isize;
                                        if z < 0
                                            || yy < 0
                                            || xx < 0
                                            || z >= od as isize
                                            || yy >= oh as isize
                                            || xx >= ow as isize
                                        {
                                            continue;
                                        }
                                        let wv = w[(((ci * cout_g + oc) * kd + a) * kh + bb) * kw + cc];
                                        let o = yi(c, z as usize, yy as usize, xx as usize);
                                        y[o] += xv * wv;
                                        mag[o] += (xv * wv).abs();
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    (y, mag)
}

fn out_len(i: usize, k: usize, s: usize, d: usize, pb: usize, pe: usize) -> usize {
    (i + pb + pe - (k - 1) * d - 1) / s + 1
}

fn out_len_t(i: usize, k: usize, s: usize, d: usize, pb: usize, pe: usize) -> usize {
    (i - 1) * s + (k - 1) * d + 1 - pb - pe
}

#[allow(clippy::too_many_arguments)]
fn case(
    seed: u64,
    c_in: usize,
    c_out: usize,
    groups: usize,
    input: [usize; 3],
    kernel: [usize; 3],
    stride: [usize; 3],
    dilation: [usize; 3],
    pad_b: [usize; 3],
    pad_e: [usize; 3],
    transposed: bool,
    bias: bool,
) {
    let mut output = [0; 3];
    for i in 0..3 {
        output[i] = if transposed {
            out_len_t(input[i], kernel[i], stride[i], dilation[i], pad_b[i], pad_e[i])
        } else {
            out_len(input[i], kernel[i], stride[i], dilation[i], pad_b[i], pad_e[i])
        };
    }
    let p = Conv {
        batch: 1,
        c_in,
        c_out,
        groups,
        input,
        output,
        kernel,
        stride,
        dilation,
        pad: pad_b,
        act: Activation::None,
        layout: WeightLayout::Onnx,
    };
    let x = to_f16(&values(seed, p.x_len()));
    let w = to_f16(&values(seed + 1, p.w_len()));
    let b: Vec<f32> = values(seed + 2, c_out);
    let bias_ref: Vec<f64> = b.iter().map(|v| *v as f64).collect();
    let mut y = vec![f16::ZERO; p.y_len()];
    let bb = bias.then_some(&b[..]);
    if transposed {
        conv_transpose(&p, &x, &w, bb, &mut y).unwrap();
    } else {
        conv(&p, &x, &w, bb, &mut y).unwrap();
    }
    // Whatever SIMD path ran, the portable path gives the same bits.
    let mut portable = vec![f16::ZERO; p.y_len()];
    let rows = p.output[0] * p.output[1];
    let mut out = crate::parallel::Planes::new(&mut portable, 0, rows, p.output[2]);
    let all = Part { channels: 0..c_out, rows: 0..rows };
    run_image_body::<f16, f16, f16, _, PORTABLE>(&p, &x, &w, bb, &mut out, transposed, all).unwrap();
    let bits = |v: &[f16]| v.iter().map(|h| h.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&y), bits(&portable), "SIMD path differs from the portable path");
    // The generator's blocked weight layout: the same bits.
    let mut blocked = vec![f16::ZERO; p.y_len()];
    let pb = Conv { layout: WeightLayout::Blocked, ..p };
    let wb = to_blocked(&p, &w, transposed);
    if transposed {
        conv_transpose(&pb, &x, &wb, bb, &mut blocked).unwrap();
    } else {
        conv(&pb, &x, &wb, bb, &mut blocked).unwrap();
    }
    assert_eq!(bits(&blocked), bits(&y), "blocked weight layout");
    // Split over any number of tasks, run in any order: the same bits.
    for tasks in [2, 3, 7, MAX_TASKS] {
        let mut split = vec![f16::ZERO; p.y_len()];
        let par = Backwards(tasks);
        if transposed {
            conv_transpose_par(&par, &p, &x, &w, bb, &mut split).unwrap();
        } else {
            conv_par(&par, &p, &x, &w, bb, &mut split).unwrap();
        }
        assert_eq!(bits(&split), bits(&y), "split over {tasks} tasks");
    }
    let (want, mag) = reference(&p, &f16_to_f64(&x), &f16_to_f64(&w), bias.then_some(&bias_ref[..]), transposed);
    let terms = c_in / groups * kernel.iter().product::<usize>() + 1;
    assert_close_f16(&y, &want, &mag, terms, if transposed { "conv_transpose" } else { "conv" });
}

/// ONNX-layout weights in the [`WeightLayout::Blocked`] order.
fn to_blocked(p: &Conv, w: &[f16], transposed: bool) -> Vec<f16> {
    let (cin_g, cout_g) = (p.c_in / p.groups, p.c_out / p.groups);
    let ksize: usize = p.kernel.iter().product();
    let mut out = vec![f16::ZERO; blocked_len(p.groups, cin_g, cout_g, ksize)];
    assert_eq!(out.len(), w.len(), "the blocked layout pads nothing");
    for g in 0..p.groups {
        for oc in 0..cout_g {
            for ci in 0..cin_g {
                for tap in 0..ksize {
                    let src = if transposed {
                        ((g * cin_g + ci) * cout_g + oc) * ksize + tap
                    } else {
                        ((g * cout_g + oc) * cin_g + ci) * ksize + tap
                    };
                    // Block `oc / OC_BLOCK` of the group follows its full
                    // blocks; the last holds the channels left.
                    let first = oc / OC_BLOCK * OC_BLOCK;
                    let nb = OC_BLOCK.min(cout_g - first);
                    out[(g * cout_g + first) * cin_g * ksize + (ci * ksize + tap) * nb + oc % OC_BLOCK] = w[src];
                }
            }
        }
    }
    out
}

#[cfg(feature = "std")]
#[test]
fn threads_give_the_same_bits() {
    let p = Conv {
        batch: 2,
        c_in: 16,
        c_out: 40,
        groups: 1,
        input: [1, 6, 70],
        output: [1, 6, 70],
        kernel: [1, 3, 3],
        stride: [1, 1, 1],
        dilation: [1, 1, 1],
        pad: [0, 1, 1],
        act: Activation::LeakyRelu(0.01),
        layout: WeightLayout::Onnx,
    };
    let x = to_f16(&values(3, p.x_len()));
    let w = to_f16(&values(4, p.w_len()));
    let mut one = vec![f16::ZERO; p.y_len()];
    conv(&p, &x, &w, None, &mut one).unwrap();
    for n in [2, 4, 5] {
        let mut many = vec![f16::ZERO; p.y_len()];
        conv_par(&crate::parallel::Threads::new(n), &p, &x, &w, None, &mut many).unwrap();
        assert!(one.iter().zip(&many).all(|(a, b)| a.to_bits() == b.to_bits()), "{n} threads");
    }
}

/// With f32 values (whose products are not exact in f32, unlike those of
/// two f16 values) a SIMD path that rounded the product before the sum would
/// differ from the portable path's fused multiply-add: every path must give
/// its bits, full channel blocks and partial ones, one vector or several.
#[test]
fn f32_values_give_the_portable_bits_on_every_path() {
    // Widths 29 and 117 end in tiles of 32 and 56 lanes (AVX2: pairs of
    // vectors after or instead of triples).
    let shapes = [(21, 16, 150), (22, 11, 37), (23, 8, 9), (24, 9, 150), (25, 1, 70), (26, 8, 29), (27, 16, 117)];
    for (seed, c_out, width) in shapes {
        let p = Conv {
            batch: 1,
            c_in: 5,
            c_out,
            groups: 1,
            input: [1, 4, width],
            output: [1, 4, width],
            kernel: [1, 3, 3],
            stride: [1, 1, 1],
            dilation: [1, 1, 1],
            pad: [0, 1, 1],
            act: Activation::None,
            layout: WeightLayout::Onnx,
        };
        let x = values(seed, p.x_len());
        let w = values(seed + 1, p.w_len());
        let mut y = vec![0f32; p.y_len()];
        conv(&p, &x, &w, None, &mut y).unwrap();
        let mut portable = vec![0f32; p.y_len()];
        let rows = p.output[0] * p.output[1];
        let mut out = crate::parallel::Planes::new(&mut portable, 0, rows, p.output[2]);
        let all = Part { channels: 0..c_out, rows: 0..rows };
        run_image_body::<f32, f32, f32, _, PORTABLE>(&p, &x, &w, None, &mut out, false, all).unwrap();
        let differ = y.iter().zip(&portable).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "values differing from the portable path: c_out {c_out}, width {width}");
        // And the portable path is the fused one: each output is the chain of
        // fused multiply-adds over the taps in order (c_in, ky, kx).
        let (c, yy, xx) = (c_out - 1, 2, width / 2);
        let mut want = 0f32;
        for ci in 0..p.c_in {
            for ky in 0..3 {
                for kx in 0..3 {
                    let v = x[(ci * 4 + yy + ky - 1) * width + xx + kx - 1];
                    want = crate::fma::mul_add(w[((c * p.c_in + ci) * 3 + ky) * 3 + kx], v, want);
                }
            }
        }
        assert_eq!(portable[(c * 4 + yy) * width + xx].to_bits(), want.to_bits(), "fused chain");
    }
}

/// The depthwise kernel gives the general loop's bits (f16 and f32 values,
/// stride 1, 2 and 3, rows wider than a tile and than a row segment of the
/// x86_64 hosts (256 outputs), dilation, 5x5, 3D, every activation, which
/// the depthwise kernel applies in its fp16 store). On aarch64 the 3x3
/// layers of column stride 1 and 2 take `depthwise3x3` (rows of several of
/// its segments, row stride 2 alone, no padding among them).
#[test]
fn depthwise_kernel_gives_the_general_loops_bits() {
    let acts = [
        Activation::LeakyRelu(0.1),
        Activation::Clip(-0.25, 0.3),
        Activation::Relu,
        Activation::Sigmoid,
        Activation::None,
    ];
    #[allow(clippy::type_complexity)]
    let cases: [(usize, [usize; 3], [usize; 3], [usize; 3], [usize; 3], [usize; 3]); 15] = [
        (2, [1, 4, 600], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1]),
        // Rows two apart: a row found in the ring is its oldest entry when the
        // next one is widened (the taps listed per output row must keep it).
        (1, [1, 9, 70], [1, 2, 1], [1, 1, 1], [1, 2, 1], [0, 1, 0]),
        (3, [1, 10, 90], [1, 3, 3], [1, 1, 1], [1, 2, 1], [0, 2, 1]),
        (2, [1, 5, 641], [1, 3, 3], [1, 2, 2], [1, 1, 1], [0, 1, 1]),
        (2, [1, 7, 800], [1, 3, 3], [1, 3, 3], [1, 1, 1], [0, 1, 1]),
        (6, [1, 5, 150], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1]),
        (5, [1, 9, 70], [1, 3, 3], [1, 2, 2], [1, 1, 1], [0, 1, 1]),
        (3, [1, 6, 161], [1, 3, 3], [1, 2, 2], [1, 1, 1], [0, 1, 1]),
        (3, [1, 6, 150], [1, 3, 3], [1, 2, 2], [1, 2, 2], [0, 2, 2]),
        (3, [1, 8, 20], [1, 3, 3], [1, 1, 1], [1, 2, 2], [0, 2, 2]),
        (4, [1, 7, 33], [1, 5, 5], [1, 1, 1], [1, 1, 1], [0, 2, 2]),
        (2, [4, 5, 9], [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1]),
        (3, [1, 8, 100], [1, 3, 3], [1, 3, 3], [1, 1, 1], [0, 1, 1]),
        (2, [1, 9, 37], [1, 3, 3], [1, 2, 1], [1, 1, 1], [0, 1, 1]),
        (3, [1, 6, 31], [1, 3, 3], [1, 1, 2], [1, 1, 1], [0, 0, 0]),
    ];
    for (seed, (c, input, kernel, stride, dilation, pad)) in cases.into_iter().enumerate() {
        let out = |i: usize| (input[i] + 2 * pad[i] - dilation[i] * (kernel[i] - 1) - 1) / stride[i] + 1;
        let p = Conv {
            batch: 1,
            c_in: c,
            c_out: c,
            groups: c,
            input,
            output: [out(0), out(1), out(2)],
            kernel,
            stride,
            dilation,
            pad,
            act: acts[seed % acts.len()],
            layout: WeightLayout::Onnx,
        };
        assert!(depthwise::applies(&p, false));
        let rows = p.output[0] * p.output[1];
        let all = Part { channels: 0..c, rows: 0..rows };
        let b = values(seed as u64 + 40, c);
        let (x, w) = (values(seed as u64 + 30, p.x_len()), values(seed as u64 + 35, p.w_len()));
        let (mut dw, mut general) = (vec![0f32; p.y_len()], vec![0f32; p.y_len()]);
        conv(&p, &x, &w, Some(&b), &mut dw).unwrap();
        let mut planes = crate::parallel::Planes::new(&mut general, 0, rows, p.output[2]);
        run_general::<f32, f32, f32, _, PORTABLE>(&p, &x, &w, Some(&b), &mut planes, false, all.clone()).unwrap();
        let differ = dw.iter().zip(&general).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "f32 case {seed}: values differing from the general loop");
        let (x, w) = (to_f16(&x), to_f16(&w));
        let (mut dw, mut general) = (vec![f16::ZERO; p.y_len()], vec![f16::ZERO; p.y_len()]);
        let pb = Conv { layout: WeightLayout::Blocked, ..p };
        conv(&pb, &x, &to_blocked(&p, &w, false), Some(&b), &mut dw).unwrap();
        let mut planes = crate::parallel::Planes::new(&mut general, 0, rows, p.output[2]);
        run_general::<f16, f16, f16, _, PORTABLE>(&p, &x, &w, Some(&b), &mut planes, false, all).unwrap();
        let differ = dw.iter().zip(&general).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "f16 case {seed}: values differing from the general loop");
    }
}

#[test]
fn full_channel_blocks_through_the_register_kernel() {
    // c_out a multiple of OC_BLOCK, rows wider than a tile and not a multiple
    // of any vector width, many taps (several panel flushes per tile).
    case(7, 24, 16, 1, [1, 5, 150], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
    case(8, 40, 8, 1, [3, 4, 37], [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 1, 1], false, false);
    case(9, 16, 8, 1, [3, 5, 21], [4, 4, 4], [2, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, true);
    case(10, 8, 16, 2, [1, 7, 70], [1, 5, 5], [1, 2, 2], [1, 1, 1], [0, 2, 2], [0, 2, 2], false, true);
}

#[test]
fn one_channel_through_the_register_kernel() {
    // A block of one channel over whole tiles, a tile's remainder of half the
    // kernel's vectors and of single vectors, and the phases of a 3D
    // transposed convolution to one channel.
    case(11, 8, 1, 1, [1, 4, 150], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
    case(12, 8, 9, 1, [1, 3, 100], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
    case(13, 4, 1, 1, [2, 3, 70], [4, 4, 4], [2, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, false);
}

#[test]
fn weights_cached_for_fewer_blocks_or_not_at_all() {
    // On the x86_64 hosts: 67 * 9 weights per channel block fit six blocks in
    // the cache (superblocks of 6 and 3 blocks, the last partial); 120 * 9
    // fit only three, fewer than half a superblock, so none are cached.
    case(19, 67, 70, 1, [1, 6, 70], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
    case(20, 120, 40, 1, [1, 4, 70], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, false);
}

#[test]
fn conv2d_3x3_same() {
    case(1, 5, 11, 1, [1, 9, 13], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
}

#[test]
fn conv2d_strided_asymmetric_padding() {
    case(2, 3, 10, 1, [1, 17, 70], [1, 3, 3], [1, 2, 2], [1, 1, 1], [0, 1, 0], [0, 0, 1], false, true);
}

#[test]
fn strided_rows_read_by_phase() {
    // Stride 2: odd and even columns gathered once each for a row's three
    // taps, over two tiles, full channel blocks and several output rows per
    // tile; a 3D one like the volume's first downsampling; stride 3 with a
    // kernel of 4 (three phases, one read by two taps).
    case(14, 6, 16, 1, [1, 9, 150], [1, 3, 3], [1, 2, 2], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
    case(15, 5, 16, 1, [3, 7, 140], [3, 3, 3], [1, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], false, false);
    case(16, 4, 8, 1, [1, 5, 200], [1, 3, 4], [1, 2, 3], [1, 1, 1], [0, 1, 2], [0, 1, 1], false, true);
    // Where phases do not apply, a gather per tap: stride 5, and a dilated
    // kernel reaching past the halo.
    let nz = |s| NonZeroUsize::new(s).unwrap();
    assert!(RowPhases::new(3, 1, 1, nz(5)).is_none() && RowPhases::new(3, 9, 9, nz(1)).is_none());
    case(17, 3, 8, 1, [1, 4, 150], [1, 2, 3], [1, 1, 5], [1, 1, 1], [0, 1, 1], [0, 0, 1], false, true);
    case(18, 3, 8, 1, [1, 4, 90], [1, 1, 3], [1, 1, 1], [1, 1, 9], [0, 0, 9], [0, 0, 9], false, false);
}

#[test]
fn conv2d_wide_row_spans_tiles_and_channel_blocks() {
    case(3, 4, 19, 1, [1, 3, 150], [1, 1, 5], [1, 1, 1], [1, 1, 1], [0, 0, 2], [0, 0, 2], false, false);
}

#[test]
fn conv2d_depthwise_and_grouped() {
    case(4, 12, 12, 12, [1, 11, 9], [1, 3, 3], [1, 2, 2], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
    case(5, 12, 18, 3, [1, 7, 8], [1, 3, 2], [1, 1, 1], [1, 1, 1], [0, 1, 0], [0, 1, 1], false, true);
}

#[test]
fn conv2d_dilated_and_kernel_larger_than_padding() {
    case(6, 3, 4, 1, [1, 12, 12], [1, 3, 3], [1, 1, 2], [1, 2, 3], [0, 2, 1], [0, 0, 3], false, true);
    case(7, 2, 3, 1, [1, 5, 4], [1, 5, 5], [1, 1, 1], [1, 1, 1], [0, 4, 4], [0, 4, 4], false, false);
}

#[test]
fn conv1d() {
    case(8, 3, 5, 1, [1, 1, 40], [1, 1, 4], [1, 1, 3], [1, 1, 1], [0, 0, 2], [0, 0, 1], false, true);
}

#[test]
fn conv3d_like_the_hourglass() {
    case(9, 8, 16, 1, [6, 5, 7], [3, 3, 3], [2, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], false, false);
    case(10, 8, 8, 1, [4, 6, 9], [1, 5, 5], [1, 1, 1], [1, 1, 1], [0, 2, 2], [0, 2, 2], false, true);
}

#[test]
fn conv_transpose2d_4x4_s2_p1() {
    case(11, 6, 5, 1, [1, 5, 7], [1, 4, 4], [1, 2, 2], [1, 1, 1], [0, 1, 1], [0, 1, 1], true, true);
}

#[test]
fn conv_transpose_odd_strides_groups_dilation() {
    case(12, 4, 6, 2, [1, 4, 5], [1, 3, 2], [1, 3, 2], [1, 1, 2], [0, 1, 0], [0, 0, 1], true, false);
    case(13, 3, 2, 1, [1, 1, 70], [1, 1, 3], [1, 1, 1], [1, 1, 1], [0, 0, 0], [0, 0, 0], true, true);
}

#[test]
fn conv_transpose_spans_channel_blocks_and_tiles() {
    case(15, 3, 19, 1, [1, 3, 40], [1, 4, 4], [1, 2, 2], [1, 1, 1], [0, 1, 1], [0, 1, 1], true, true);
}

#[test]
fn a_full_block_and_a_partial_one_through_their_kernels() {
    // The superpixel head (to 9 channels: a block of 8 and one of 1) and the
    // 3D transposed convolution to the cost volume (one channel).
    case(16, 16, 9, 1, [1, 6, 70], [1, 4, 4], [1, 2, 2], [1, 1, 1], [0, 1, 1], [0, 1, 1], true, true);
    case(17, 8, 1, 1, [3, 4, 5], [4, 4, 4], [2, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, false);
    case(18, 12, 9, 1, [1, 9, 75], [1, 3, 3], [1, 1, 1], [1, 1, 1], [0, 1, 1], [0, 1, 1], false, true);
}

#[test]
fn conv_transpose3d_like_the_hourglass() {
    case(14, 8, 4, 1, [3, 4, 5], [4, 4, 4], [2, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, false);
}

#[test]
fn batch_of_three_equals_three_single_images() {
    let single = Conv {
        batch: 1,
        c_in: 2,
        c_out: 3,
        groups: 1,
        input: [1, 4, 5],
        output: [1, 4, 5],
        kernel: [1, 3, 3],
        stride: [1; 3],
        dilation: [1; 3],
        pad: [0, 1, 1],
        act: Activation::None,
        layout: WeightLayout::Onnx,
    };
    let batched = Conv { batch: 3, ..single };
    let x = to_f16(&values(21, batched.x_len()));
    let w = to_f16(&values(22, single.w_len()));
    let mut y = vec![0f32; batched.y_len()];
    conv(&batched, &x, &w, None, &mut y).unwrap();
    for n in 0..3 {
        let mut y1 = vec![0f32; single.y_len()];
        conv(&single, &x[n * single.x_len()..(n + 1) * single.x_len()], &w, None, &mut y1).unwrap();
        assert_eq!(&y[n * single.y_len()..(n + 1) * single.y_len()], &y1[..]);
    }
}

#[test]
fn activations_in_epilogue() {
    let p = Conv {
        batch: 1,
        c_in: 1,
        c_out: 4,
        groups: 1,
        input: [1, 1, 3],
        output: [1, 1, 3],
        kernel: [1, 1, 1],
        stride: [1; 3],
        dilation: [1; 3],
        pad: [0; 3],
        act: Activation::None,
        layout: WeightLayout::Onnx,
    };
    let x = to_f16(&[-2.0, 0.5, 8.0]);
    let w = to_f16(&[1.0, 1.0, 1.0, 1.0]);
    for (act, want) in [
        (Activation::Relu, [0.0, 0.5, 8.0]),
        (Activation::LeakyRelu(0.01), [-0.02, 0.5, 8.0]),
        (Activation::Clip(0.0, 6.0), [0.0, 0.5, 6.0]),
        (Activation::Sigmoid, [0.11920292, 0.62245935, 0.99966466]),
    ] {
        let mut y = vec![0f32; 12];
        conv(&Conv { act, ..p }, &x, &w, None, &mut y).unwrap();
        for c in 0..4 {
            for i in 0..3 {
                assert!((y[c * 3 + i] - want[i]).abs() < 1e-6, "{act:?}: {:?}", &y[..3]);
            }
        }
    }
}

#[test]
fn mismatched_lengths_are_errors() {
    let p = Conv {
        batch: 1,
        c_in: 2,
        c_out: 2,
        groups: 1,
        input: [1, 2, 2],
        output: [1, 2, 2],
        kernel: [1, 1, 1],
        stride: [1; 3],
        dilation: [1; 3],
        pad: [0; 3],
        act: Activation::None,
        layout: WeightLayout::Onnx,
    };
    let x = vec![f16::ZERO; 8];
    let w = vec![f16::ZERO; 4];
    let mut y = vec![f16::ZERO; 7];
    assert_eq!(conv(&p, &x, &w, None, &mut y), Err(Error::Shape { kernel: "conv" }));
    let mut y = vec![f16::ZERO; 8];
    assert!(conv(&p, &x, &w, Some(&[0.0]), &mut y).is_err());
    assert!(conv(&Conv { groups: 0, ..p }, &x, &w, None, &mut y).is_err());
    assert!(conv(&Conv { stride: [1, 0, 1], ..p }, &x, &w, None, &mut y).is_err());
}

/// The pointwise kernel gives the general loop's bits (f16 and f32 values;
/// more input channels than a panel chunk; partial channel blocks, one
/// channel, more channels than a superblock; tiles across row ends and
/// within a row, whose store applies the activation; 3D; every activation; on
/// the x86_64 hosts expansions of wide rows), whole and split over tasks by
/// rows or channels.
#[test]
fn pointwise_kernel_gives_the_general_loops_bits() {
    let acts = [
        Activation::Clip(-0.5, 0.75),
        Activation::LeakyRelu(0.1),
        Activation::Sigmoid,
        Activation::Relu,
        Activation::None,
    ];
    let mut cases = vec![
        (40, 20, [1, 9, 10]),
        (70, 70, [1, 3, 150]),
        (100, 1, [1, 5, 33]),
        (16, 96, [1, 6, 20]),
        (24, 13, [3, 5, 7]),
        (33, 9, [1, 1, 200]),
        (8, 200, [1, 4, 8]),
    ];
    if super::X86_HOST {
        // Expansions of wide rows, whose weights the hosts widen once: several
        // super-blocks and a partial block.
        cases.extend([(24, 144, [1, 3, 130]), (20, 100, [1, 2, 90]), (3, 5, [2, 3, 70])]);
    }
    for (seed, (c_in, c_out, dims)) in cases.into_iter().enumerate() {
        let p = Conv {
            batch: 1,
            c_in,
            c_out,
            groups: 1,
            input: dims,
            output: dims,
            kernel: [1; 3],
            stride: [1; 3],
            dilation: [1; 3],
            pad: [0; 3],
            act: acts[seed % acts.len()],
            layout: WeightLayout::Onnx,
        };
        assert!(pointwise::applies(&p, false), "case {seed}");
        let rows = dims[0] * dims[1];
        let all = Part { channels: 0..c_out, rows: 0..rows };
        let b = values(seed as u64 + 60, c_out);
        let (x, w) = (values(seed as u64 + 50, p.x_len()), values(seed as u64 + 55, p.w_len()));
        let (mut pw, mut general) = (vec![0f32; p.y_len()], vec![0f32; p.y_len()]);
        conv(&p, &x, &w, Some(&b), &mut pw).unwrap();
        let mut planes = crate::parallel::Planes::new(&mut general, 0, rows, dims[2]);
        run_general::<f32, f32, f32, _, PORTABLE>(&p, &x, &w, Some(&b), &mut planes, false, all.clone()).unwrap();
        let differ = pw.iter().zip(&general).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
        assert_eq!(differ, 0, "f32 case {seed}: values differing from the general loop");
        let (x, w) = (to_f16(&x), to_f16(&w));
        let mut general = vec![f16::ZERO; p.y_len()];
        let mut planes = crate::parallel::Planes::new(&mut general, 0, rows, dims[2]);
        run_general::<f16, f16, f16, _, PORTABLE>(&p, &x, &w, Some(&b), &mut planes, false, all).unwrap();
        let pb = Conv { layout: WeightLayout::Blocked, ..p };
        let blocked = to_blocked(&p, &w, false);
        for tasks in [1, 2, 3, 7] {
            let mut pw = vec![f16::ZERO; p.y_len()];
            conv_par(&Backwards(tasks), &pb, &x, &blocked, Some(&b), &mut pw).unwrap();
            let differ = pw.iter().zip(&general).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
            assert_eq!(differ, 0, "f16 case {seed}, {tasks} tasks: values differing from the general loop");
        }
    }
}

#[test]
fn activation_bounds_match_f32_max_and_min() {
    let specials =
        [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 6.0, 6.000001, 5.999999, -1e-30, 1e-30, -3.5, 7.25];
    for (act, lo, hi) in [
        (Activation::Relu, 0.0, f32::INFINITY),
        (Activation::Clip(0.0, 6.0), 0.0, 6.0),
        (Activation::Clip(-1.5, 2.5), -1.5, 2.5),
    ] {
        let mut src = [0f32; TILE];
        for (s, v) in src.iter_mut().zip(specials.iter().cycle()) {
            *s = *v;
        }
        let mut dst = [f32::NAN; TILE];
        act.apply_all(&src, &mut dst, TILE);
        for (v, d) in src.iter().zip(dst) {
            // The reference: IEEE maxNum / minNum, which ignore a NaN operand.
            let want = v.max(lo).min(hi);
            let one = act.apply(*v);
            // Zeros compare equal whatever their sign, so compare them as values.
            assert!(d == want && one == want, "{act:?} of {v}: apply_all {d}, apply {one}, want {want}");
        }
    }
}
