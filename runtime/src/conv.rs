//! Convolution and transposed convolution, 1-3 spatial dimensions, grouped.
//! Weights are fp16 in generated code (any [`Element`] is accepted, so an
//! all-f32 reference build uses the same kernel).
//!
//! One kernel serves 1D, 2D and 3D: spatial shapes are `[d, h, w]` with unused
//! leading dimensions set to 1. Output is computed in tiles of
//! [`OC_BLOCK`] output channels x [`TILE`] output columns held in f32 on the
//! stack (2 KiB); each gathered input row segment is converted to f32 once and
//! reused for the whole channel block. Bias and activation are applied in the
//! epilogue before the single rounding to the output type.

use core::num::NonZeroUsize;

use crate::error::ensure;
use crate::{Element, Error};

/// Output channels accumulated together.
pub const OC_BLOCK: usize = 8;
/// Output columns accumulated together.
pub const TILE: usize = 64;

/// An activation applied in a kernel epilogue, in f32, before rounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Activation {
    /// Identity.
    None,
    /// `max(x, 0)`.
    Relu,
    /// `x < 0 ? alpha * x : x`.
    LeakyRelu(f32),
    /// `min(max(x, lo), hi)` (ReLU6 is `Clip(0, 6)`).
    Clip(f32, f32),
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
}

impl Activation {
    /// Apply to one value.
    #[inline(always)]
    pub fn apply(self, v: f32) -> f32 {
        match self {
            Activation::None => v,
            Activation::Relu => v.max(0.0),
            Activation::LeakyRelu(a) => {
                if v < 0.0 {
                    v * a
                } else {
                    v
                }
            }
            Activation::Clip(lo, hi) => v.max(lo).min(hi),
            Activation::Sigmoid => 1.0 / (1.0 + libm::expf(-v)),
        }
    }
}

/// Shape and hyper-parameters of a (transposed) convolution.
///
/// For [`conv`] the weight is `[c_out, c_in / groups, kd, kh, kw]`; for
/// [`conv_transpose`] it is `[c_in, c_out / groups, kd, kh, kw]` (ONNX layouts).
/// `pad` holds the begin paddings; end padding is implied by `output`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conv {
    /// Images in the batch.
    pub batch: usize,
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Channel groups (depthwise: `groups == c_in`).
    pub groups: usize,
    /// Input spatial shape `[d, h, w]`.
    pub input: [usize; 3],
    /// Output spatial shape `[d, h, w]`.
    pub output: [usize; 3],
    /// Kernel shape `[d, h, w]`.
    pub kernel: [usize; 3],
    /// Strides.
    pub stride: [usize; 3],
    /// Dilations.
    pub dilation: [usize; 3],
    /// Begin paddings.
    pub pad: [usize; 3],
    /// Epilogue activation.
    pub act: Activation,
}

const fn prod3(a: [usize; 3]) -> usize {
    a[0] * a[1] * a[2]
}

impl Conv {
    /// Input elements.
    pub const fn x_len(&self) -> usize {
        self.batch * self.c_in * prod3(self.input)
    }
    /// Output elements.
    pub const fn y_len(&self) -> usize {
        self.batch * self.c_out * prod3(self.output)
    }
    /// Weight elements (either layout).
    pub const fn w_len(&self) -> usize {
        if self.groups == 0 {
            return 0;
        }
        self.c_out * (self.c_in / self.groups) * prod3(self.kernel)
    }
    /// Multiply-accumulates of the convolution (for transposed: per input element).
    pub const fn macs(&self, transposed: bool) -> usize {
        if self.groups == 0 {
            return 0;
        }
        if transposed {
            self.x_len() * prod3(self.kernel) * (self.c_out / self.groups)
        } else {
            self.y_len() * prod3(self.kernel) * (self.c_in / self.groups)
        }
    }
    /// True when the parameters are well formed and the slice lengths match
    /// (`b_len` is 0 without bias, else `c_out`).
    pub const fn check(&self, x_len: usize, w_len: usize, b_len: usize, y_len: usize) -> bool {
        let mut ok = self.groups > 0 && self.c_in.is_multiple_of(self.groups) && self.c_out.is_multiple_of(self.groups);
        let mut i = 0;
        while i < 3 {
            ok = ok && self.stride[i] > 0 && self.dilation[i] > 0 && self.kernel[i] > 0;
            i += 1;
        }
        ok && x_len == self.x_len()
            && w_len == self.w_len()
            && (b_len == 0 || b_len == self.c_out)
            && y_len == self.y_len()
    }
}

/// Fill `buf[..n]` with `row[start + t * step]` for `t < n`, zero where out of range.
#[inline]
fn gather<I: Element>(row: &[I], buf: &mut [f32; TILE], start: isize, step: usize, n: usize) {
    let len = row.len() as isize;
    if step == 1 {
        let lo = (-start).clamp(0, n as isize) as usize;
        let hi = (len - start).clamp(lo as isize, n as isize) as usize;
        let Some((head, rest)) = buf.split_at_mut_checked(lo) else { return };
        head.fill(0.0);
        let Some((mid, tail)) = rest.split_at_mut_checked(hi - lo) else { return };
        let src_lo = (start + lo as isize) as usize;
        if let Some(src) = row.get(src_lo..src_lo + mid.len()) {
            I::load(src, mid);
        }
        tail.fill(0.0);
    } else {
        for (t, b) in buf.iter_mut().enumerate().take(n) {
            let ix = start + (t * step) as isize;
            *b = if ix >= 0 && ix < len { row.get(ix as usize).map_or(0.0, |v| v.to_f32()) } else { 0.0 };
        }
    }
}

/// Fill `buf[..n]` for output columns `x0 + t` of a transposed convolution:
/// input column `(x0 + t + pad - k) / stride` when that divides exactly.
#[inline]
fn gather_transposed<I: Element>(
    row: &[I],
    buf: &mut [f32; TILE],
    x0: usize,
    shift: isize,
    stride: NonZeroUsize,
    n: usize,
) {
    for (t, b) in buf.iter_mut().enumerate().take(n) {
        let q = (x0 + t) as isize + shift;
        *b = match usize::try_from(q) {
            Ok(q) if q % stride == 0 => row.get(q / stride).map_or(0.0, |v| v.to_f32()),
            _ => 0.0,
        };
    }
}

/// Multiply-accumulate `w * buf` into the first `n` lanes of `acc`.
#[inline(always)]
fn fma_row(acc: &mut [f32; TILE], buf: &[f32; TILE], w: f32, n: usize) {
    for (a, v) in acc.iter_mut().zip(buf.iter()).take(n) {
        *a += w * *v;
    }
}

/// Initialise a channel block with its biases.
#[inline]
fn init_block(acc: &mut [[f32; TILE]; OC_BLOCK], bias: Option<&[f32]>, oc0: usize, nb: usize, n: usize) {
    for (o, a) in acc.iter_mut().enumerate().take(nb) {
        let v = bias.and_then(|b| b.get(oc0 + o)).copied().unwrap_or(0.0);
        a.iter_mut().take(n).for_each(|x| *x = v);
    }
}

/// Apply the activation and store a channel block to `y` at column offset `pos`
/// within each output channel plane.
#[inline]
#[allow(clippy::too_many_arguments)]
fn store_block<O: Element>(
    acc: &[[f32; TILE]; OC_BLOCK],
    y: &mut [O],
    act: Activation,
    oc0: usize,
    nb: usize,
    plane: usize,
    pos: usize,
    n: usize,
) -> Result<(), Error> {
    for (o, a) in acc.iter().enumerate().take(nb) {
        let start = (oc0 + o) * plane + pos;
        let dst = y.get_mut(start..start + n).ok_or(Error::Shape { kernel: "conv" })?;
        for (d, v) in dst.iter_mut().zip(a.iter()) {
            *d = O::from_f32(act.apply(*v));
        }
    }
    Ok(())
}

/// Input coordinate `o * stride + k * dilation - pad`, if inside `0..len`.
#[inline(always)]
fn in_coord(o: usize, k: usize, stride: NonZeroUsize, dilation: usize, pad: usize, len: usize) -> Option<usize> {
    let i = (o * stride.get() + k * dilation) as isize - pad as isize;
    (i >= 0 && (i as usize) < len).then_some(i as usize)
}

/// Input coordinate of a transposed convolution: `(o + pad - k * dilation) / stride`
/// when it divides exactly and is inside `0..len`.
#[inline(always)]
fn in_coord_transposed(
    o: usize,
    k: usize,
    stride: NonZeroUsize,
    dilation: usize,
    pad: usize,
    len: usize,
) -> Option<usize> {
    let q = usize::try_from((o + pad) as isize - (k * dilation) as isize).ok()?;
    (q % stride == 0 && q / stride < len).then_some(q / stride)
}

/// Convolution `y = act(conv(x, w) + b)`; f32 accumulation, one rounding on store.
pub fn conv<I: Element, W: Element, O: Element>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), w.len(), b.map_or(0, <[f32]>::len), y.len()), "conv")?;
    run(p, x, w, b, y, false)
}

/// Transposed convolution `y = act(conv_transpose(x, w) + b)`.
pub fn conv_transpose<I: Element, W: Element, O: Element>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), w.len(), b.map_or(0, <[f32]>::len), y.len()), "conv_transpose")?;
    run(p, x, w, b, y, true)
}

fn run<I: Element, W: Element, O: Element>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
    transposed: bool,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let (xn, yn) = (p.c_in * prod3(p.input), p.c_out * prod3(p.output));
    for n in 0..p.batch {
        let xs = x.get(n * xn..(n + 1) * xn).ok_or(bad)?;
        let ys = y.get_mut(n * yn..(n + 1) * yn).ok_or(bad)?;
        run_image(p, xs, w, b, ys, transposed)?;
    }
    Ok(())
}

/// One image of the batch.
fn run_image<I: Element, W: Element, O: Element>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
    transposed: bool,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let groups = NonZeroUsize::new(p.groups).ok_or(bad)?;
    let stride = [NonZeroUsize::new(p.stride[0]), NonZeroUsize::new(p.stride[1]), NonZeroUsize::new(p.stride[2])];
    let [Some(sz), Some(sy), Some(sx)] = stride else { return Err(bad) };
    let (cin_g, cout_g) = (p.c_in / groups, p.c_out / groups);
    let [id, ih, iw] = p.input;
    let [od, oh, ow] = p.output;
    let [kd, kh, kw] = p.kernel;
    let ksize = kd * kh * kw;
    let in_plane = id * ih * iw;
    let out_plane = od * oh * ow;
    let coord = if transposed { in_coord_transposed } else { in_coord };
    let mut acc = [[0f32; TILE]; OC_BLOCK];
    let mut buf = [0f32; TILE];
    for g in 0..p.groups {
        for ob in (0..cout_g).step_by(OC_BLOCK) {
            let nb = OC_BLOCK.min(cout_g - ob);
            let oc0 = g * cout_g + ob;
            for oz in 0..od {
                for oy in 0..oh {
                    for ox0 in (0..ow).step_by(TILE) {
                        let n = TILE.min(ow - ox0);
                        init_block(&mut acc, b, oc0, nb, n);
                        for ic in 0..cin_g {
                            let ci = g * cin_g + ic;
                            for kz in 0..kd {
                                let Some(iz) = coord(oz, kz, sz, p.dilation[0], p.pad[0], id) else {
                                    continue;
                                };
                                for ky in 0..kh {
                                    let Some(iy) = coord(oy, ky, sy, p.dilation[1], p.pad[1], ih) else {
                                        continue;
                                    };
                                    let start = ci * in_plane + (iz * ih + iy) * iw;
                                    let row = x.get(start..start + iw).ok_or(Error::Shape { kernel: "conv" })?;
                                    for kx in 0..kw {
                                        if transposed {
                                            let shift = p.pad[2] as isize - (kx * p.dilation[2]) as isize;
                                            gather_transposed(row, &mut buf, ox0, shift, sx, n);
                                        } else {
                                            let start =
                                                (ox0 * p.stride[2] + kx * p.dilation[2]) as isize - p.pad[2] as isize;
                                            gather(row, &mut buf, start, sx.get(), n);
                                        }
                                        let tap = (kz * kh + ky) * kw + kx;
                                        for (o, a) in acc.iter_mut().enumerate().take(nb) {
                                            let wi = if transposed {
                                                (ci * cout_g + ob + o) * ksize + tap
                                            } else {
                                                ((oc0 + o) * cin_g + ic) * ksize + tap
                                            };
                                            let wv = w.get(wi).map_or(0.0, |v| v.to_f32());
                                            fma_row(a, &buf, wv, n);
                                        }
                                    }
                                }
                            }
                        }
                        store_block(&acc, y, p.act, oc0, nb, out_plane, (oz * oh + oy) * ow + ox0, n)?;
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
