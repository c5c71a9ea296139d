extern crate std;
use std::vec;
use std::vec::Vec;

use super::super::{Activation, PORTABLE};
use super::*;
use crate::testutil::{f16_to_f64, to_f16, values, Backwards};
use half::f16;

/// `G` of F(2x2, 3x3).
const G: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
/// `B^T` of F(2x2, 3x3).
const BT: [[f64; 4]; 4] = [[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 1.0, 0.0], [0.0, -1.0, 1.0, 0.0], [0.0, 1.0, 0.0, -1.0]];
/// `A` of F(2x2, 3x3).
const A: [[f64; 2]; 4] = [[1.0, 0.0], [1.0, 1.0], [1.0, -1.0], [0.0, -1.0]];
/// `G` of F(2x2, 5x5) (points 0, 1, -1, 2, -2 and infinity).
const G5: [[f64; 5]; 6] = [
    [0.25, 0.0, 0.0, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 2.0 / 24.0, 4.0 / 24.0, 8.0 / 24.0, 16.0 / 24.0],
    [1.0 / 24.0, -2.0 / 24.0, 4.0 / 24.0, -8.0 / 24.0, 16.0 / 24.0],
    [0.0, 0.0, 0.0, 0.0, 1.0],
];
/// `B^T` of F(2x2, 5x5).
const BT5: [[f64; 6]; 6] = [
    [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
    [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
    [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
    [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
    [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
    [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
];
/// `A` of F(2x2, 5x5).
const A5: [[f64; 2]; 6] = [[1.0, 0.0], [1.0, 1.0], [1.0, -1.0], [1.0, 2.0], [1.0, -2.0], [0.0, 1.0]];

/// `G` of F(4x4, 3x3) (the points of F(2x2, 5x5)).
const G4: [[f64; 3]; 6] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 2.0 / 24.0, 4.0 / 24.0],
    [1.0 / 24.0, -2.0 / 24.0, 4.0 / 24.0],
    [0.0, 0.0, 1.0],
];
/// `A` of F(4x4, 3x3) (its `B^T` is [`BT5`]).
const A4: [[f64; 4]; 6] = [
    [1.0, 0.0, 0.0, 0.0],
    [1.0, 1.0, 1.0, 1.0],
    [1.0, -1.0, 1.0, -1.0],
    [1.0, 2.0, 4.0, 8.0],
    [1.0, -2.0, 4.0, -8.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// `G` of F(2x2, 2x2) (points 0, 1 and infinity).
const G2: [[f64; 2]; 3] = [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
/// `B^T` of F(2x2, 2x2).
const BT2: [[f64; 3]; 3] = [[1.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 1.0]];
/// `A` of F(2x2, 2x2).
const A2: [[f64; 2]; 3] = [[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];

/// A matrix as its rows.
type Matrix = Vec<Vec<f64>>;

fn rows<const N: usize>(m: &[[f64; N]]) -> Matrix {
    m.iter().map(|r| r.to_vec()).collect()
}

/// The matrices of F(s x s, r x r) (r 2, 3 or 5, s 2 or 4 for r = 3): `G`,
/// `B^T` and `A`.
fn matrices(r: usize, s: usize) -> (Matrix, Matrix, Matrix) {
    match (r, s) {
        (2, _) => (rows(&G2), rows(&BT2), rows(&A2)),
        (5, _) => (rows(&G5), rows(&BT5), rows(&A5)),
        (_, 4) => (rows(&G4), rows(&BT5), rows(&A4)),
        _ => (rows(&G), rows(&BT), rows(&A)),
    }
}

/// `G g G^T` of one `r x r` kernel for output tiles of side `s`, position
/// `a * i + j` (`a = r + s - 1`).
fn transform_kernel(g: &[f64], r: usize, s: usize) -> Vec<f64> {
    let (gm, _, _) = matrices(r, s);
    let a = r + s - 1;
    let mut u = vec![0.0; a * a];
    for i in 0..a {
        for j in 0..a {
            for k in 0..r {
                for l in 0..r {
                    u[a * i + j] += gm[i][k] * g[r * k + l] * gm[j][l];
                }
            }
        }
    }
    u
}

/// ONNX-order weights `[c_out, c_in, kd, r, r]` transformed and laid out as
/// the kernel reads them (this test's own copy of the layout: blocks of up to
/// 8 output channels, each `[P][kd][c_in][nb]` for `P` positions), and the
/// unrounded transforms, `[c_out][c_in][kd]`.
fn to_winograd(w: &[f64], c_in: usize, c_out: usize, kd: usize, r: usize, s: usize) -> (Vec<f16>, Vec<Vec<f64>>) {
    let (taps, positions) = (kd * c_in, (r + s - 1) * (r + s - 1));
    let mut out = vec![f16::ZERO; positions * taps * c_out];
    let mut exact = Vec::new();
    for oc in 0..c_out {
        for ci in 0..c_in {
            for kz in 0..kd {
                let u = transform_kernel(&w[((oc * c_in + ci) * kd + kz) * r * r..][..r * r], r, s);
                let (ob, nb) = (oc / 8 * 8, 8.min(c_out - oc / 8 * 8));
                for (e, v) in u.iter().enumerate() {
                    out[ob * positions * taps + (e * taps + kz * c_in + ci) * nb + oc % 8] = f16::from_f64(*v);
                }
                exact.push(u);
            }
        }
    }
    (out, exact)
}

/// For each output: the direct f64 result (bias included), the f64 result of
/// F(s x s, r x r) with the fp16 transformed weights the kernel reads, and the
/// bound of the kernel's error from the latter: its f32 transforms and sums
/// (a few 2^-24 of the sum of `|A^T U A|.|V|` terms per step) and the
/// rounding of the output to fp16 (2^-11 of the result). The last element is
/// that sum of terms, which also bounds the difference between the two
/// results (each transformed weight is within 2^-11 of its exact value).
#[allow(clippy::needless_range_loop)] // indices as in the formulas
fn reference(p: &Conv, s: usize, x: &[f64], w: &[f64], exact_u: &[Vec<f64>], b: Option<&[f64]>) -> Vec<[f64; 4]> {
    let ([id, ih, iw], [od, oh, ow], kd, r) = (p.input, p.output, p.kernel[0], p.kernel[1]);
    let (_, bt, a) = matrices(r, s);
    let n = r + s - 1;
    let (pz, py, px) = (p.pad[0] as isize, p.pad[1] as isize, p.pad[2] as isize);
    let at = |ci: usize, z: isize, y: isize, xx: isize| {
        if z < 0 || y < 0 || xx < 0 || z >= id as isize || y >= ih as isize || xx >= iw as isize {
            0.0
        } else {
            x[((ci * id + z as usize) * ih + y as usize) * iw + xx as usize]
        }
    };
    let mut out = vec![[0.0; 4]; p.y_len()];
    for oc in 0..p.c_out {
        for oz in 0..od {
            for oy in 0..oh {
                for ox in 0..ow {
                    let bias = b.map_or(0.0, |b| b[oc]);
                    let (mut direct, mut wino, mut terms) = (bias, bias, 0.0);
                    let (ty, tx, rr, c) = (oy / s, ox / s, oy % s, ox % s);
                    for ci in 0..p.c_in {
                        for kz in 0..kd {
                            let iz = (oz + kz) as isize - pz;
                            for ky in 0..r {
                                for kx in 0..r {
                                    let iy = oy as isize + ky as isize - py;
                                    let ix = ox as isize + kx as isize - px;
                                    let k = (((oc * p.c_in + ci) * kd + kz) * r + ky) * r + kx;
                                    direct += w[k] * at(ci, iz, iy, ix);
                                }
                            }
                            let u = &exact_u[(oc * p.c_in + ci) * kd + kz];
                            for i in 0..n {
                                for j in 0..n {
                                    let (mut v, mut vabs) = (0.0, 0.0);
                                    for k in 0..n {
                                        for l in 0..n {
                                            let (y, xx) = ((s * ty + k) as isize - py, (s * tx + l) as isize - px);
                                            let d = at(ci, iz, y, xx);
                                            v += bt[i][k] * d * bt[j][l];
                                            vabs += (bt[i][k] * d * bt[j][l]).abs();
                                        }
                                    }
                                    let coef = a[i][rr] * a[j][c];
                                    let rounded = f16::from_f64(u[n * i + j]).to_f64();
                                    wino += coef * rounded * v;
                                    terms += (coef * u[n * i + j]).abs() * vabs;
                                }
                            }
                        }
                    }
                    let steps = (kd * p.c_in + n * n) as f64 * 2f64.powi(-24);
                    let tol = wino.abs() * 2f64.powi(-11) + terms * steps + 2f64.powi(-24);
                    out[((oc * od + oz) * oh + oy) * ow + ox] = [direct, wino, tol, terms];
                }
            }
        }
    }
    out
}

fn params(c_in: usize, c_out: usize, hw: [usize; 2], pad_b: [usize; 2], pad_e: [usize; 2], act: Activation) -> Conv {
    Conv {
        batch: 1,
        c_in,
        c_out,
        groups: 1,
        input: [1, hw[0], hw[1]],
        output: [1, hw[0] + pad_b[0] + pad_e[0] - 2, hw[1] + pad_b[1] + pad_e[1] - 2],
        kernel: [1, 3, 3],
        stride: [1, 1, 1],
        dilation: [1, 1, 1],
        pad: [0, pad_b[0], pad_b[1]],
        act,
        layout: WeightLayout::Blocked,
    }
}

/// A 3D convolution of kernel `[kd, 3, 3]` over `d` input slices, padded
/// `pad_d` before and after along depth and 1 around each slice.
fn params3d(c_in: usize, c_out: usize, [d, h, w]: [usize; 3], kd: usize, pad_d: [usize; 2]) -> Conv {
    Conv {
        input: [d, h, w],
        output: [d + pad_d[0] + pad_d[1] + 1 - kd, h, w],
        kernel: [kd, 3, 3],
        pad: [pad_d[0], 1, 1],
        ..params(c_in, c_out, [h, w], [1, 1], [1, 1], Activation::Relu)
    }
}

/// A 5x5 convolution (kernel `[1, 5, 5]`, as the CGF and AFV blocks have)
/// padded `pad_b` before and `pad_e` after each row and column.
fn params5(c_in: usize, c_out: usize, hw: [usize; 2], pad_b: [usize; 2], pad_e: [usize; 2], act: Activation) -> Conv {
    Conv {
        output: [1, hw[0] + pad_b[0] + pad_e[0] - 4, hw[1] + pad_b[1] + pad_e[1] - 4],
        kernel: [1, 5, 5],
        ..params(c_in, c_out, hw, pad_b, pad_e, act)
    }
}

/// A 2x2 convolution over `d` slices (kernel `[kd, 2, 2]`), padded 1 on
/// every side of the axes it spans, as a transposed convolution's phases
/// are.
fn params2(c_in: usize, c_out: usize, [d, h, w]: [usize; 3], kd: usize) -> Conv {
    let pd = usize::from(kd == 2);
    Conv {
        input: [d, h, w],
        output: [d + 2 * pd + 1 - kd, h + 1, w + 1],
        kernel: [kd, 2, 2],
        pad: [pd, 1, 1],
        ..params(c_in, c_out, [h, w], [1, 1], [1, 1], Activation::Relu)
    }
}

fn bits(v: &[f16]) -> Vec<u16> {
    v.iter().map(|h| h.to_bits()).collect()
}

/// [`case_tiled`] with output tiles of side 2.
fn case(seed: u64, p: Conv, bias: bool) {
    case_tiled(seed, p, bias, 2);
}

/// Against the direct definition within the fp16 bound; the portable path's
/// bits on whatever SIMD path ran; the same bits for any split into bands.
fn case_tiled(seed: u64, p: Conv, bias: bool, tile: usize) {
    check_tiled(seed, p, bias, tile, None);
}

/// [`case_tiled`], or with `fp16_stretch` (the fp16-arithmetic products'
/// longest stretch) within that arithmetic's bound of the exact result
/// (see `fp16_arith_products_within_the_fp16_bound`) and with bits that
/// differ from the portable path's.
fn check_tiled(seed: u64, p: Conv, bias: bool, tile: usize, fp16_stretch: Option<usize>) {
    let k = Winograd { conv: p, bands: 3, tile };
    let x = to_f16(&values(seed, p.x_len()));
    let kd = p.kernel[0];
    let r = p.kernel[1];
    let w = to_f16(&values(seed + 1, r * r * kd * p.c_in * p.c_out));
    let (xf, wf) = (f16_to_f64(&x), f16_to_f64(&w));
    let (wt, exact_u) = to_winograd(&wf, p.c_in, p.c_out, kd, r, tile);
    let b: Vec<f32> = values(seed + 2, p.c_out);
    let bias_ref: Vec<f64> = b.iter().map(|v| *v as f64).collect();
    let bb = bias.then_some(&b[..]);
    let mut y = vec![f16::ZERO; p.y_len()];
    let mut work = vec![f32::NAN; k.work_len()];
    winograd_par(&crate::Sequential, &k, &x, &wt, bb, &mut y, &mut work).unwrap();
    let act = |v: f64| if p.act == Activation::Relu { v.max(0.0) } else { v };
    let n = r + tile - 1;
    let products = (kd * p.c_in * n * n) as f64;
    for (i, (g, [direct, wino, tol, terms])) in
        y.iter().zip(reference(&p, tile, &xf, &wf, &exact_u, bias.then_some(&bias_ref[..]))).enumerate()
    {
        let tol = match fp16_stretch {
            Some(k) => tol + terms * (k + 1) as f64 * 2f64.powi(-11) + products * 2f64.powi(-24),
            None => tol,
        };
        let (g, want) = (g.to_f64(), act(wino));
        assert!((g - want).abs() <= tol, "{p:?}\n[{i}]: got {g}, want {want} (tol {tol})");
        // The transform itself: rounding the weights moves the result by at most 2^-11 of the terms.
        assert!((wino - direct).abs() <= terms * 2f64.powi(-11) * 1.0001, "[{i}]: {wino} vs direct {direct}");
    }
    let mut portable = vec![f16::ZERO; p.y_len()];
    let rows = p.output[0] * p.output[1];
    let mut out = Planes::new(&mut portable, 0, rows, p.output[2]);
    let mine = &mut work[..k.band_work_len()];
    let (x, w, out) = (&x[..], &wt[..], &mut out);
    let all = Part { channels: 0..p.c_out, rows: 0..rows };
    if r == 5 {
        tiles::<f16, f16, f16, _, PORTABLE, 2, 6, POSITIONS_5X5, HALF_5X5, COLS_5X5>(&p, x, w, bb, out, all, mine)
    } else if r == 2 {
        tiles::<f16, f16, f16, _, PORTABLE, 2, 3, POSITIONS_2X2, HALF, COLS>(&p, x, w, bb, out, all, mine)
    } else if tile == 4 {
        tiles::<f16, f16, f16, _, PORTABLE, 4, 6, POSITIONS_5X5, QUARTER, COLS_4X4>(&p, x, w, bb, out, all, mine)
    } else {
        tiles::<f16, f16, f16, _, PORTABLE, 2, 4, POSITIONS, HALF, COLS>(&p, x, w, bb, out, all, mine)
    }
    .unwrap();
    if fp16_stretch.is_some() {
        assert_ne!(bits(&y), bits(&portable), "{p:?}: the fp16 products did not run");
    } else {
        assert_eq!(bits(&y), bits(&portable), "SIMD path differs from the portable path");
    }
    for tasks in [2, 3, 7] {
        let mut split = vec![f16::ZERO; p.y_len()];
        winograd_par(&Backwards(tasks), &k, x, w, bb, &mut split, &mut work).unwrap();
        assert_eq!(bits(&split), bits(&y), "split over {tasks} tasks");
    }
}

#[test]
fn same_padding_full_and_partial_channel_blocks() {
    case(1, params(16, 16, [8, 12], [1, 1], [1, 1], Activation::None), true);
    case(2, params(5, 11, [7, 9], [1, 1], [1, 1], Activation::Relu), true);
    case(3, params(3, 1, [6, 6], [1, 1], [1, 1], Activation::None), false);
}

#[test]
fn planes_of_few_chunks_split_by_channel_blocks() {
    // One chunk of tiles per plane: two and three tasks take channel blocks
    // (five blocks, the last partial, split 1 + 2 + 2 over three tasks);
    // seven tasks (three with `bands` 3) split these five blocks too.
    let p = params(12, 37, [8, 12], [1, 1], [1, 1], Activation::Relu);
    let k = Winograd { conv: p, bands: 3, tile: 2 };
    assert!(k.split_by_channels(2) && k.split_by_channels(3) && !k.split_by_channels(1));
    case(21, p, true);
    // Many chunks (tile rows of 75 tiles in three chunks each): rows.
    let wide = Winograd { conv: params(8, 37, [8, 150], [1, 1], [1, 1], Activation::Relu), bands: 3, tile: 2 };
    assert!(!wide.split_by_channels(2));
    // Fewer channel blocks than tasks: rows.
    let narrow = Winograd { conv: params(8, 8, [8, 12], [1, 1], [1, 1], Activation::Relu), bands: 3, tile: 2 };
    assert!(!narrow.split_by_channels(2));
    // The network's 192 -> 192 at 16x32 (256x512, F(4x4, 3x3): one chunk)
    // and the 160 -> 96 transposed convolution's phases at 9x17 (two).
    let deep = Winograd { conv: params(192, 192, [16, 32], [1, 1], [1, 1], Activation::Relu), bands: 4, tile: 4 };
    let phases = Winograd { conv: params2(160, 384, [1, 8, 16], 1), bands: 4, tile: 2 };
    assert!(deep.split_by_channels(2) && phases.split_by_channels(2));
}

#[test]
fn odd_sizes_and_every_padding() {
    case(4, params(8, 9, [9, 13], [0, 2], [2, 0], Activation::None), true);
    case(5, params(7, 8, [5, 5], [0, 0], [0, 0], Activation::None), true);
    case(6, params(4, 16, [3, 11], [2, 1], [0, 2], Activation::Relu), false);
}

#[test]
fn wide_rows_span_tile_chunks_and_many_input_channels_span_panels() {
    // 150 columns: 75 tiles, three chunks of up to 32; 140 input channels:
    // two panels on the x86_64 hosts (128 taps), three elsewhere (64).
    case(7, params(140, 12, [4, 150], [1, 1], [1, 1], Activation::None), true);
    case(8, params(6, 8, [6, 98], [1, 1], [1, 1], Activation::Relu), true);
}

#[test]
fn three_dimensional_kernels_sum_their_depth_taps() {
    // The hourglass's 3x3x3 with depth padding 1: the first and last output
    // slices read two input slices, the others three.
    case(9, params3d(16, 16, [4, 6, 10], 3, [1, 1]), true);
    // Odd rows per slice (tile rows end inside a slice), a partial block,
    // more taps (3 * 45) than one panel holds.
    case(10, params3d(45, 9, [3, 5, 7], 3, [1, 1]), false);
    // No depth padding (every slice reads all three), and an end slice
    // beyond the input (padding 2 after a kernel of 2: bias alone).
    case(11, params3d(3, 8, [4, 4, 6], 3, [0, 0]), true);
    case(12, params3d(5, 4, [2, 4, 4], 2, [1, 2]), true);
}

#[test]
fn five_by_five_kernels_by_six_by_six_tiles() {
    // The CGF and AFV shape: same padding 2, whole and partial blocks.
    case(14, params5(16, 16, [8, 12], [2, 2], [2, 2], Activation::Relu), true);
    case(15, params5(5, 11, [7, 9], [2, 2], [2, 2], Activation::None), true);
    // Odd sizes, every padding from 0 to 4, several tile rows per chunk.
    case(16, params5(3, 8, [9, 13], [0, 4], [4, 1], Activation::None), false);
    case(17, params5(4, 9, [5, 6], [3, 0], [1, 3], Activation::Relu), true);
    // Wide rows (three chunks), more input channels than a panel holds.
    case(18, params5(140, 8, [3, 150], [2, 2], [2, 2], Activation::None), true);
}

#[test]
fn four_by_four_tiles_of_three_by_three_kernels() {
    // Whole and partial blocks; outputs not a multiple of 4 in either axis.
    case_tiled(19, params(16, 16, [8, 12], [1, 1], [1, 1], Activation::None), true, 4);
    case_tiled(20, params(5, 11, [7, 9], [1, 1], [1, 1], Activation::Relu), true, 4);
    // Every padding from 0 to 2, several tile rows per chunk.
    case_tiled(21, params(8, 9, [9, 13], [0, 2], [2, 0], Activation::None), false, 4);
    case_tiled(22, params(4, 16, [3, 11], [2, 1], [0, 2], Activation::Relu), true, 4);
    // Wide rows: 150 columns, 38 tiles in two chunks; 140 input channels.
    case_tiled(23, params(140, 12, [4, 150], [1, 1], [1, 1], Activation::None), true, 4);
    // 130 columns: 33 tiles, chunks of 24 and 9 (96 output columns, past one
    // activation line of 64).
    case_tiled(24, params(6, 8, [6, 130], [1, 1], [1, 1], Activation::Relu), true, 4);
    // The hourglass's 3x3x3, with the depth taps of F(2x2, 3x3).
    case_tiled(25, params3d(16, 16, [4, 6, 10], 3, [1, 1]), true, 4);
    case_tiled(26, params3d(45, 9, [3, 5, 7], 3, [1, 1]), false, 4);
    case_tiled(27, params3d(5, 4, [2, 4, 4], 2, [1, 2]), true, 4);
}

#[test]
fn two_by_two_kernels_of_transposed_phases() {
    // 2D phases (odd outputs: one more than the input), whole and partial
    // blocks, more input channels than a panel holds, a wide row.
    case(28, params2(16, 36, [1, 8, 12], 1), true);
    case(29, params2(5, 11, [1, 7, 9], 1), false);
    case(30, params2(140, 12, [1, 4, 150], 1), true);
    // The other paddings.
    case(31, Conv { output: [1, 6, 10], pad: [0, 0, 1], ..params2(4, 9, [1, 6, 9], 1) }, true);
    // 3D phases: kernel [2, 2, 2], one more slice than the input.
    case(32, params2(16, 16, [4, 6, 10], 2), true);
    case(33, params2(9, 5, [3, 5, 7], 2), false);
}

#[test]
fn tile_rows_are_cut_into_even_chunks() {
    assert_eq!(chunk_tiles(40).get(), 24);
    assert_eq!(chunk_tiles(32).get(), 32);
    assert_eq!(chunk_tiles(26).get(), 32);
    assert_eq!(chunk_tiles(24).get(), 24);
    assert_eq!(chunk_tiles(8).get(), 8);
    assert_eq!(chunk_tiles(3).get(), 8);
    assert_eq!(chunk_tiles(75).get(), 32);
    // 80 columns: two chunks of 24 and 16 tiles, the same bits as any other cut.
    case(13, params(6, 8, [4, 80], [1, 1], [1, 1], Activation::None), true);
}

#[test]
fn only_what_it_computes_is_accepted() {
    let p = params(4, 4, [6, 6], [1, 1], [1, 1], Activation::None);
    assert!(Winograd::applies(&p));
    assert!(!Winograd::applies(&Conv { stride: [1, 2, 2], ..p }));
    assert!(!Winograd::applies(&Conv { dilation: [1, 2, 2], ..p }));
    assert!(!Winograd::applies(&Conv { groups: 2, ..p }));
    assert!(!Winograd::applies(&Conv { kernel: [1, 5, 3], ..p }));
    assert!(!Winograd::applies(&Conv { kernel: [1, 7, 7], ..p }));
    let p5 = params5(4, 4, [6, 6], [2, 2], [2, 2], Activation::None);
    assert!(Winograd::applies(&p5));
    assert!(!Winograd::applies(&Conv { kernel: [3, 5, 5], ..p5 }));
    assert!(!Winograd::applies(&Conv { pad: [0, 5, 2], ..p5 }));
    assert_eq!(Winograd { conv: p5, bands: 1, tile: 2 }.w_len(), 36 * 4 * 4);
    assert!(!Winograd { conv: p5, bands: 1, tile: 4 }.tile_fits());
    assert!(!Winograd { conv: p, bands: 1, tile: 3 }.tile_fits());
    assert_eq!(Winograd { conv: p, bands: 1, tile: 4 }.w_len(), 36 * 4 * 4);
    assert!(!Winograd::applies(&Conv { layout: WeightLayout::Onnx, ..p }));
    let q = params3d(4, 4, [3, 6, 6], 3, [1, 1]);
    assert!(Winograd::applies(&q));
    assert!(!Winograd::applies(&Conv { stride: [2, 1, 1], ..q }));
    assert!(!Winograd::applies(&Conv { dilation: [2, 1, 1], ..q }));
    assert!(!Winograd::applies(&Conv { pad: [3, 1, 1], ..q }));
    let k = Winograd { conv: p, bands: 2, tile: 2 };
    let (x, w) = (vec![f16::ZERO; p.x_len()], vec![f16::ZERO; k.w_len()]);
    let mut y = vec![f16::ZERO; p.y_len()];
    let mut work = vec![0f32; k.work_len()];
    assert!(winograd_par(&crate::Sequential, &k, &x, &w, None, &mut y, &mut work).is_ok());
    assert!(winograd_par(&crate::Sequential, &k, &x, &w[1..], None, &mut y, &mut work).is_err());
    assert!(winograd_par(&crate::Sequential, &k, &x, &w, None, &mut y, &mut work[1..]).is_err());
    assert!(winograd_par(&crate::Sequential, &k, &x[1..], &w, None, &mut y, &mut work).is_err());
}

/// With the feature `fp16-arith` (builds whose target has FEAT_FP16), the
/// products of full blocks are fp16 arithmetic: the transformed input is
/// rounded to fp16 (2^-11 of each of its values) and each stretch of at most
/// `STRETCH` taps is summed in fp16, a rounding of 2^-11 of the partial sum
/// per multiply-add, so each output is within `(STRETCH + 1) 2^-11` of the
/// sum of the `|A^T U A| |V|` terms of the exact Winograd result, besides the
/// f32 path's bound and an underflow allowance of 2^-24 per product. A tap
/// left out or misplaced moves an output by about a term (the cases have 8-72
/// taps), far past it. The bits also differ from the f32 path's (the fp16
/// path ran) and are the same for any split.
#[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
#[test]
fn fp16_arith_products_within_the_fp16_bound() {
    let stretch = Some(crate::conv::fp16_arith::STRETCH);
    check_tiled(40, params(8, 16, [6, 11], [1, 1], [1, 1], Activation::None), true, 2, stretch);
    // Two stretches (32 + 8 taps), several tile rows per chunk.
    check_tiled(43, params(40, 16, [9, 20], [1, 1], [1, 1], Activation::Relu), true, 4, stretch);
    // Two panels (64 + 8 taps) of depth taps, and parts split by channels.
    check_tiled(46, params3d(24, 16, [4, 5, 9], 3, [1, 1]), true, 2, stretch);
    check_tiled(49, params5(8, 16, [8, 12], [2, 2], [2, 2], Activation::None), true, 2, stretch);
    check_tiled(52, params2(16, 8, [3, 4, 6], 2), true, 2, stretch);
}
