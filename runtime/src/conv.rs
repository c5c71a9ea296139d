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

use core::ops::Range;

use crate::error::ensure;
use crate::fma::mul_add;
use crate::parallel::{bands, run_each, Parallel, Planes, Rows, Sequential, MAX_TASKS};
#[cfg(all(feature = "std", target_arch = "x86_64"))]
use crate::prefetch;
use crate::{Element, Error};
use phases::RowPhases;
use tap_order::TapOrder;

/// Output channels accumulated together.
pub const OC_BLOCK: usize = 8;
/// Output columns accumulated together.
pub const TILE: usize = 64;
/// Extra columns gathered with a row (of each phase of a strided row, see
/// [`phases`]) so that its horizontal taps read the same converted stretch
/// at successive offsets (`kx * dilation` at stride 1), up to this many
/// columns past a tile; wider kernels gather per tap.
const HALO: usize = 16;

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
    /// Apply to lanes `..n` of `src` into `dst`, rounded up to a whole
    /// [`ACT_CHUNK`] (the match is outside the loop). A narrow tile's
    /// activation so costs its lanes, not the whole tile's.
    #[inline(always)]
    pub fn apply_all(self, src: &[f32; TILE], dst: &mut [f32; TILE], n: usize) {
        self.with(MapInto { src, dst, n });
    }

    /// Apply to one value.
    #[inline(always)]
    pub fn apply(self, v: f32) -> f32 {
        self.with(One(v))
    }

    /// `k` run with this activation's function: the one match on the
    /// activation, outside `k`'s loops.
    #[inline(always)]
    fn with<K: WithActivation>(self, k: K) -> K::Out {
        match self {
            Activation::None => k.run(|v| v),
            Activation::Relu => k.run(|v| at_least(v, 0.0)),
            Activation::LeakyRelu(a) => k.run(move |v| if v < 0.0 { v * a } else { v }),
            Activation::Clip(lo, hi) => k.run(move |v| at_most(at_least(v, lo), hi)),
            Activation::Sigmoid => k.run(|v| 1.0 / (1.0 + crate::exp::expf(-v))),
        }
    }
}

/// Code generic over an activation's function, given it by
/// [`Activation::with`].
trait WithActivation {
    /// What the code returns.
    type Out;
    /// The code, with the activation's function `f`.
    fn run(self, f: impl Fn(f32) -> f32 + Copy) -> Self::Out;
}

/// [`Activation::apply`]: the function of one value.
struct One(f32);

impl WithActivation for One {
    type Out = f32;
    #[inline(always)]
    fn run(self, f: impl Fn(f32) -> f32 + Copy) -> f32 {
        f(self.0)
    }
}

/// [`Activation::apply_all`]: [`map_into`] of lanes `..n`.
struct MapInto<'a> {
    src: &'a [f32; TILE],
    dst: &'a mut [f32; TILE],
    n: usize,
}

impl WithActivation for MapInto<'_> {
    type Out = ();
    #[inline(always)]
    fn run(self, f: impl Fn(f32) -> f32 + Copy) {
        map_into(self.src, self.dst, self.n, f);
    }
}

/// [`store_activated`]: [`store_mapped`] of the activation's function.
struct StoreActivated<'a, E, const ISA: u8> {
    src: &'a [f32; TILE],
    dst: &'a mut [E],
}

impl<E: Element, const ISA: u8> WithActivation for StoreActivated<'_, E, ISA> {
    type Out = ();
    #[inline(always)]
    fn run(self, f: impl Fn(f32) -> f32 + Copy) {
        store_mapped::<E, ISA>(self.src, self.dst, f);
    }
}

/// `max(v, lo)`, `lo` for a NaN `v` (the bounds are not NaN). On x86_64 a
/// compare and select, which is one `vmaxps` per vector: `f32::max`'s NaN
/// rule takes a compare and a blend more there, and in the 16 -> 96
/// expansion at 192x624 (ReLU6) the two bounds were 9.3 M of its 113.6 M
/// instructions (callgrind; 108.0 M after). Elsewhere `f32::max`, which is
/// one instruction (`fmaxnm`, `vmaxnm`): the select raised the Cortex-A53
/// image's count by 1.28 M. Both forms give the same value for every `v`
/// (with a bound of -0.0, up to the sign of a zero result).
#[inline(always)]
fn at_least(v: f32, lo: f32) -> f32 {
    if cfg!(target_arch = "x86_64") {
        if v > lo {
            v
        } else {
            lo
        }
    } else {
        v.max(lo)
    }
}

/// `min(v, hi)` for a `v` that is not NaN (after [`at_least`]), in the
/// same form as [`at_least`] on each architecture.
#[inline(always)]
fn at_most(v: f32, hi: f32) -> f32 {
    if cfg!(target_arch = "x86_64") {
        if v < hi {
            v
        } else {
            hi
        }
    } else {
        v.min(hi)
    }
}

/// Lanes per step of [`Activation::apply_all`] (one AVX-512 vector, four NEON ones).
pub const ACT_CHUNK: usize = 16;

/// `dst[i] = f(src[i])` for the chunks of [`ACT_CHUNK`] lanes that hold
/// lanes `..n`, inlined so that `f` is.
#[inline(always)]
fn map_into(src: &[f32; TILE], dst: &mut [f32; TILE], n: usize, f: impl Fn(f32) -> f32) {
    const { assert!(TILE.is_multiple_of(ACT_CHUNK)) };
    let (dst, src) = (dst.as_chunks_mut::<ACT_CHUNK>().0, src.as_chunks::<ACT_CHUNK>().0);
    for (d, s) in dst.iter_mut().zip(src).take(n.div_ceil(ACT_CHUNK)) {
        for (d, v) in d.iter_mut().zip(s) {
            *d = f(*v);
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
    /// Order of the weight elements.
    pub layout: WeightLayout,
}

/// Order of a convolution's weight elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightLayout {
    /// As in ONNX (see [`Conv`]).
    Onnx,
    /// Each group's output channels in blocks of [`OC_BLOCK`] (the last one
    /// holds the rest, `nb` channels), each block `[c_in_per_group, kd, kh,
    /// kw, nb]`: the weights one tap applies to a channel block are
    /// contiguous, and nothing is padded (as many elements as ONNX). The
    /// generator lays weights out so; both layouts give the same bits.
    Blocked,
}

/// Elements of a weight tensor in the [`WeightLayout::Blocked`] order.
pub const fn blocked_len(groups: usize, cin_g: usize, cout_g: usize, ksize: usize) -> usize {
    groups * cout_g * cin_g * ksize
}

/// Where the block of channel `oc` of group `g` starts in the
/// [`WeightLayout::Blocked`] order, and its channels (`nb`).
pub const fn blocked_start(g: usize, oc: usize, cin_g: usize, cout_g: usize, ksize: usize) -> (usize, usize) {
    let first = oc / OC_BLOCK * OC_BLOCK;
    let nb = if cout_g - first < OC_BLOCK { cout_g - first } else { OC_BLOCK };
    ((g * cout_g + first) * cin_g * ksize, nb)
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
    /// Weight elements (in `layout`; for ONNX either convolution's layout).
    pub const fn w_len(&self) -> usize {
        if self.groups == 0 {
            return 0;
        }
        let (cin_g, cout_g, ksize) = (self.c_in / self.groups, self.c_out / self.groups, prod3(self.kernel));
        match self.layout {
            WeightLayout::Onnx => self.c_out * cin_g * ksize,
            WeightLayout::Blocked => blocked_len(self.groups, cin_g, cout_g, ksize),
        }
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

/// Widen `src` into `dst` with `ISA`'s conversion instructions where the
/// element is f16 (F16C / AVX-512 on x86_64, `fcvtl` on aarch64), else
/// element by element.
#[inline(always)]
#[allow(unsafe_code)]
pub(crate) fn load<E: Element, const ISA: u8>(src: &[E], dst: &mut [f32]) {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if let Some(bits) = E::f16_bits(src) {
        match ISA {
            // SAFETY: ISA is AVX512 only inside functions entered after the
            // CPU reported AVX-512F and F16C (`run_image_avx512`, the AFV's
            // `correlation_rows_avx512`).
            AVX512 => return unsafe { crate::f16c::widen_avx512(bits, dst) },
            // SAFETY: ISA is AVX2 only inside functions entered after the CPU
            // reported AVX2 and F16C (`run_image_avx2`, `correlation_rows_avx2`).
            AVX2 => return unsafe { crate::f16c::widen_f16c(bits, dst) },
            _ => {}
        }
    }
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    if let (NEON, Some(bits)) = (ISA, E::f16_bits(src)) {
        return crate::f16neon::widen(bits, dst);
    }
    E::load(src, dst)
}

/// Narrow `src` into `dst` like [`Element::store`], with `ISA`'s conversion
/// instructions where the element is f16.
#[inline(always)]
fn store<E: Element, const ISA: u8>(src: &[f32], dst: &mut [E]) {
    if !narrow_vectors::<E, ISA>(src, dst, |v| v) {
        E::store(src, dst)
    }
}

/// `act` of `src`, narrowed into `dst`: [`Activation::apply_all`] and
/// [`store`] in one pass over the values.
#[inline(always)]
fn store_activated<E: Element, const ISA: u8>(act: Activation, src: &[f32; TILE], dst: &mut [E]) {
    act.with(StoreActivated::<E, ISA> { src, dst });
}

/// [`store`] of `f` of each value of `src`: with `ISA`'s conversion
/// instructions, `f` is applied to each vector in registers before it is
/// converted; otherwise as [`Activation::apply_all`] into a buffer, then
/// `Element::store` of its first `dst.len()` values (which a Cortex-M7 image
/// ran in 8.82 M instructions fewer than per [`ACT_CHUNK`] values). The
/// depthwise kernel stores this way, and the pointwise one where a tile is
/// one row piece. On the x86_64 hosts the fused conversion is a call where
/// [`store`]'s is inlined, so it did not pay in the general loop (callgrind,
/// AVX2: four of its layers in the 256x512 network 26.17 -> 26.24 M
/// instructions) nor for the pointwise tiles of several row pieces (twelve
/// layers 542.7 -> 543.9 M with them, 541.8 M without).
#[inline(always)]
fn store_mapped<E: Element, const ISA: u8>(src: &[f32; TILE], dst: &mut [E], f: impl Fn(f32) -> f32 + Copy) {
    if !narrow_vectors::<E, ISA>(src, dst, f) {
        let mut buf = [0f32; TILE];
        map_into(src, &mut buf, dst.len(), f);
        E::store(&buf, dst);
    }
}

/// `f` of each value of `src` narrowed into `dst` by `ISA`'s conversion
/// instructions (the shorter's length), `f` applied in registers; false,
/// with nothing written, where the element is not f16 or `ISA` has none. The
/// one choice of instructions behind [`store`] and [`store_mapped`]; `E` and
/// `ISA` are constants, so the choice folds away where it is inlined.
#[inline(always)]
#[allow(unsafe_code)]
fn narrow_vectors<E: Element, const ISA: u8>(src: &[f32], dst: &mut [E], f: impl Fn(f32) -> f32 + Copy) -> bool {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if let Some(bits) = E::f16_bits_mut(dst) {
        match ISA {
            // SAFETY: as in `load`.
            AVX512 => unsafe { crate::f16c::narrow_mapped_avx512(src, bits, f) },
            // SAFETY: as in `load`.
            AVX2 => unsafe { crate::f16c::narrow_mapped_f16c(src, bits, f) },
            _ => return false,
        }
        return true;
    }
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    if let (NEON, Some(bits)) = (ISA, E::f16_bits_mut(dst)) {
        crate::f16neon::narrow_mapped(src, bits, f);
        return true;
    }
    // Builds with no vector conversions (no_std x86_64, other targets).
    let _ = (src, dst, f);
    false
}

/// Fill `buf[..n]` with `row[start + t * step]` for `t < n`, zero where out
/// of range; the lanes past `n` are not meant to be read (up to [`ZERO_RUN`]
/// of them may be zeroed, the rest are left as they are). Strided rows are widened
/// through `span`, which keeps the last widened stretch of row `key` for the
/// next horizontal tap.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gather<I: Element, const ISA: u8>(
    row: &[I],
    key: usize,
    buf: &mut [f32],
    start: isize,
    step: usize,
    n: usize,
    span: &mut Span,
) {
    let len = row.len() as isize;
    // Only `buf[..n]` is written: the lanes past it are never stored, and
    // zeroing a whole panel row (80 values) for a narrow tile made this
    // function mostly a memset at small widths.
    let n = n.min(buf.len());
    if step == 1 {
        // min/max rather than clamp: clamp asserts its bounds, and a slice
        // length always fits isize, so 0 <= lo <= hi <= n.
        let n = n as isize;
        let lo = (-start).max(0).min(n);
        let hi = (len - start).max(lo).min(n);
        let (lo, hi, n) = (lo as usize, hi as usize, n as usize);
        // The zero padding before and after the row's data is mostly a lane
        // or two, for which a call to memset cost more than the lanes.
        zero_pad(buf, 0, lo);
        let src_lo = (start + lo as isize) as usize;
        if let (Some(src), Some(mid)) = (row.get(src_lo..src_lo + (hi - lo)), buf.get_mut(lo..hi)) {
            load::<I, ISA>(src, mid);
        }
        zero_pad(buf, hi, n - hi);
    } else {
        let Some(buf) = buf.get_mut(..n) else { return };
        // Widen the stretch the taps read in one go (vector conversion), then
        // pick every `step`-th value of it.
        let Some(step) = NonZeroUsize::new(step) else { return };
        let lo = start.max(0);
        let hi = (start + ((n.max(1) - 1) * step.get()) as isize + 1).min(len).max(lo);
        if span.key != key || lo < span.lo || hi > span.hi {
            let end = (lo + STRIDED_SPAN as isize).min(len).max(lo);
            if let Some(src) = row.get(lo as usize..end as usize) {
                load::<I, ISA>(src, &mut span.vals);
                (span.key, span.lo, span.hi) = (key, lo, end);
            }
        }
        // Lanes `t_lo..t_hi` read columns inside `lo..hi`; the others are zero.
        // (max/min, not clamp, whose assertion of its bounds is a panic path
        // where it is not inlined.)
        let t_lo = div_rem((lo - start) as usize + step.get() - 1, step).0.min(n);
        let t_hi = div_rem((hi - start) as usize + step.get() - 1, step).0.max(t_lo).min(n);
        let Some((head, rest)) = buf.split_at_mut_checked(t_lo) else { return };
        let Some((mid, tail)) = rest.split_at_mut_checked(t_hi - t_lo) else { return };
        head.fill(0.0);
        tail.fill(0.0);
        let first = start + (t_lo * step.get()) as isize;
        if span.key == key && lo >= span.lo && hi <= span.hi {
            let vals = span.vals.get((first - span.lo) as usize..).unwrap_or_default();
            if step.get() == 2 {
                // Pairs rather than `step_by`, which the compiler vectorises.
                for (b, pair) in mid.iter_mut().zip(vals.chunks_exact(2)) {
                    if let [v, _] = pair {
                        *b = *v;
                    }
                }
            } else {
                for (b, v) in mid.iter_mut().zip(vals.iter().step_by(step.get())) {
                    *b = *v;
                }
            }
        } else {
            for (t, b) in mid.iter_mut().enumerate() {
                let ix = first + (t * step.get()) as isize;
                *b = row.get(ix as usize).map_or(0.0, |v| v.to_f32());
            }
        }
    }
}

/// Zero `buf[at..at + k]`; with `k <= ZERO_RUN` by one fixed-size store of
/// `ZERO_RUN` lanes where `buf` has them (the lanes past `k` are written
/// after it or not read: a gather's lanes past its tile are never stored).
#[inline(always)]
fn zero_pad(buf: &mut [f32], at: usize, k: usize) {
    if k == 0 {
        return;
    }
    match buf.get_mut(at..at + ZERO_RUN).and_then(|s| <&mut [f32; ZERO_RUN]>::try_from(s).ok()) {
        // `black_box` keeps LLVM from merging this store with the fill below
        // into one call to memset of a computed length (which it does).
        Some(s) if k <= ZERO_RUN => *s = core::hint::black_box([0.0; ZERO_RUN]),
        _ => buf.get_mut(at..at + k).unwrap_or_default().fill(0.0),
    }
}

/// The widest padding [`zero_pad`] zeroes with one fixed-size store.
const ZERO_RUN: usize = 8;

/// The last stretch of an input row widened by a strided [`gather`].
struct Span {
    /// Widened values. The last pick of a stride-2 row (at most
    /// `STRIDED_SPAN - 1`) needs one more for a whole pair; four keep the
    /// array a whole number of vectors (with one, the Cortex-A53 image ran
    /// 4.6 M more instructions).
    vals: [f32; STRIDED_SPAN + 4],
    /// Which row (its offset in the input); `usize::MAX` for none.
    key: usize,
    /// Columns `lo..hi` of that row are in `vals`.
    lo: isize,
    hi: isize,
}

impl Span {
    fn new() -> Self {
        Span { vals: [0.0; STRIDED_SPAN + 4], key: usize::MAX, lo: 0, hi: 0 }
    }
}

/// The longest stretch of a row a strided gather widens at once (a tile at
/// stride 4).
const STRIDED_SPAN: usize = 4 * TILE;

/// Lanes processed together by [`fma_row`]: a whole number of SIMD vectors
/// on every target (SSE/NEON 4, AVX 8, AVX-512 16).
const LANES: usize = 16;

/// Multiply-accumulate `w * buf` into at least the first `n` lanes of `acc`
/// (rounded up to [`LANES`]; the extra lanes hold values never stored).
/// Fixed-size chunks let the compiler vectorise without a scalar tail. Each
/// step gives the bits of one fused multiply-add, as the SIMD kernels do, so
/// every target and SIMD width gives the same bits: where inputs `I` and
/// weights `W` have at most 24 significant bits together (e.g. both f16) the
/// product is exact and a plain multiply and add is that; otherwise
/// [`crate::fma::mul_add`] (on targets without a vector FMA in `core`, a
/// scalar instruction per step, so f16 models keep the plain form). Inside
/// the AVX2 and AVX-512 variants, whose targets have FMA, an exact product
/// takes the fused instruction too: one instruction instead of two, and the
/// same bits, since the product rounds to itself.
#[inline(always)]
fn fma_row<I: Element, W: Element, const ISA: u8>(acc: &mut [f32; TILE], buf: &[f32; TILE], w: f32, n: usize) {
    let step = |a: &mut f32, v: f32| fma_step::<I, W, ISA>(a, v, w);
    if n == TILE {
        for (a, v) in acc.iter_mut().zip(buf.iter()) {
            step(a, *v);
        }
        return;
    }
    let chunks = n.div_ceil(LANES);
    for (a, v) in acc.chunks_exact_mut(LANES).zip(buf.chunks_exact(LANES)).take(chunks) {
        for (a, v) in a.iter_mut().zip(v) {
            step(a, *v);
        }
    }
}

/// `a = w * v + a` rounded once, as [`fma_row`] computes each lane: a plain
/// multiply and add where the product of an `I` and a `W` is exact and the
/// variant has no FMA, else [`mul_add`].
#[inline(always)]
fn fma_step<I: Element, W: Element, const ISA: u8>(a: &mut f32, v: f32, w: f32) {
    let exact = I::SIGNIFICAND_BITS + W::SIGNIFICAND_BITS <= 24 && !has_fma(ISA);
    *a = if exact { *a + w * v } else { mul_add(w, v, *a) };
}

/// Whether `ISA`'s variant is compiled with FMA, so that [`mul_add`] is one
/// vector instruction there.
const fn has_fma(isa: u8) -> bool {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if isa == AVX2 || isa == AVX512 {
        return true;
    }
    let _ = isa;
    false
}

/// Initialise a channel block with its biases.
#[inline(always)]
fn init_block(acc: &mut [[f32; TILE]; OC_BLOCK], bias: Option<&[f32]>, oc0: usize, nb: usize, n: usize) {
    for (o, a) in acc.iter_mut().enumerate().take(nb) {
        let v = bias.and_then(|b| b.get(oc0 + o)).copied().unwrap_or(0.0);
        a.iter_mut().take(n).for_each(|x| *x = v);
    }
}

/// Apply the activation and store a channel block to `y`: lane `t` goes to
/// column `ox0 + t * step` of output row `row` (`oz * oh + oy`) of each channel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn store_block<O: Element, R: Rows<O>, const ISA: u8>(
    acc: &[[f32; TILE]; OC_BLOCK],
    y: &mut R,
    act: Activation,
    oc0: usize,
    nb: usize,
    row: usize,
    ox0: usize,
    (n, step): (usize, NonZeroUsize),
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let mut out = [0f32; TILE];
    let mut narrow = [O::default(); TILE];
    for (o, a) in acc.iter().enumerate().take(nb) {
        act.apply_all(a, &mut out, n);
        let line = y.row_mut(oc0 + o, row).ok_or(bad)?;
        if step.get() == 1 {
            let dst = line.get_mut(ox0..ox0 + n).ok_or(bad)?;
            store::<O, ISA>(&out, dst);
        } else {
            store::<O, ISA>(&out, narrow.get_mut(..n).unwrap_or_default());
            let dst = line.get_mut(ox0..ox0 + (n - 1) * step.get() + 1).ok_or(bad)?;
            for (d, v) in dst.iter_mut().step_by(step.get()).zip(narrow.iter()) {
                *d = *v;
            }
        }
    }
    Ok(())
}

/// Apply the activation and store the two phases of a transposed
/// convolution of stride 2 for a channel block: lane `t` of `acc.0` goes to
/// column `ox0 + 2 * t` and of `acc.1` to `ox0 + 2 * t + 1` of output row
/// `row`, interleaved in f32 and stored as one stretch of `2 * n` columns
/// (one vector store per 16 columns where [`store_block`] stores one value
/// at a time).
#[inline(always)]
fn store_phase_pair<O: Element, R: Rows<O>, const ISA: u8>(
    acc: (&[[f32; TILE]; OC_BLOCK], &[[f32; TILE]; OC_BLOCK]),
    y: &mut R,
    act: Activation,
    (oc0, nb): (usize, usize),
    row: usize,
    ox0: usize,
    n: usize,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let mut out = [[0f32; TILE]; 2];
    let mut wide = [0f32; 2 * TILE];
    for (o, (a0, a1)) in acc.0.iter().zip(acc.1).enumerate().take(nb) {
        let [e, d] = &mut out;
        act.apply_all(a0, e, n);
        act.apply_all(a1, d, n);
        for ((pair, &e), &d) in wide.as_chunks_mut::<2>().0.iter_mut().zip(e.iter()).zip(d.iter()) {
            *pair = [e, d];
        }
        let line = y.row_mut(oc0 + o, row).ok_or(bad)?;
        let dst = line.get_mut(ox0..ox0 + 2 * n).ok_or(bad)?;
        store::<O, ISA>(wide.get(..2 * n).unwrap_or_default(), dst);
    }
    Ok(())
}

/// Input coordinate `o * stride + k * dilation - pad`, if inside `0..len`.
#[inline(always)]
fn in_coord(o: usize, k: usize, stride: NonZeroUsize, dilation: usize, pad: usize, len: usize) -> Option<usize> {
    let i = (o * stride.get() + k * dilation) as isize - pad as isize;
    (i >= 0 && (i as usize) < len).then_some(i as usize)
}

/// First input column of a transposed convolution's tap: `(pos - neg) / stride`
/// (`pos` = first output column + padding, `neg` = tap offset), when it
/// divides exactly. Unsigned division by the non-zero stride has no panic path.
#[inline(always)]
fn transposed_from(pos: usize, neg: usize, stride: NonZeroUsize) -> Option<isize> {
    let (mag, negative) = if pos >= neg { (pos - neg, false) } else { (neg - pos, true) };
    let (q, r) = div_rem(mag, stride);
    if r != 0 {
        return None;
    }
    let q = q as isize;
    Some(if negative { -q } else { q })
}

/// `(x / s, x % s)`, with shifts for the strides convolutions have (1 and 2):
/// a division instruction per tap and row cost more than a narrow tap's
/// multiply-adds.
#[inline(always)]
fn div_rem(x: usize, s: NonZeroUsize) -> (usize, usize) {
    match s.get() {
        1 => (x, 0),
        2 => (x >> 1, x & 1),
        _ => (x / s, x % s),
    }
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
    let (i, r) = div_rem(q, stride);
    (r == 0 && i < len).then_some(i)
}

/// Convolution `y = act(conv(x, w) + b)`; f32 accumulation, one rounding on store.
pub fn conv<I: Element, W: Element, O: Element>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
) -> Result<(), Error> {
    conv_par(&Sequential, p, x, w, b, y)
}

/// [`conv`] with its output channels split over `par`'s tasks.
pub fn conv_par<Q: Parallel + ?Sized, I: Element, W: Element, O: Element>(
    par: &Q,
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), w.len(), b.map_or(0, <[f32]>::len), y.len()), "conv")?;
    run(par, p, x, w, b, y, false)
}

/// Output rows `rows` (`oz * oh + oy`) of every channel of the one-image
/// convolution `p` on one task, written through `y`, which maps each
/// (channel, row) of the whole output to its destination: the streamed pair
/// ([`crate::pair`]) computes `a`'s rows straight into its window and `b`'s
/// into the output, without copying either. Each element is computed by the
/// same loop as by [`conv`], so it has the same bits.
pub(crate) fn conv_rows<I: Element, W: Element, O: Element, R: Rows<O>>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    rows: Range<usize>,
) -> Result<(), Error> {
    let ok = p.batch == 1
        && p.check(x.len(), w.len(), b.map_or(0, <[f32]>::len), p.y_len())
        && rows.start <= rows.end
        && rows.end <= p.output[0] * p.output[1];
    ensure(ok, "conv")?;
    run_image(p, x, w, b, y, false, Part { channels: 0..p.c_out, rows })
}

/// Transposed convolution `y = act(conv_transpose(x, w) + b)`.
pub fn conv_transpose<I: Element, W: Element, O: Element>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
) -> Result<(), Error> {
    conv_transpose_par(&Sequential, p, x, w, b, y)
}

/// [`conv_transpose`] with its output channels split over `par`'s tasks.
pub fn conv_transpose_par<Q: Parallel + ?Sized, I: Element, W: Element, O: Element>(
    par: &Q,
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(x.len(), w.len(), b.map_or(0, <[f32]>::len), y.len()), "conv_transpose")?;
    run(par, p, x, w, b, y, true)
}

fn run<Q: Parallel + ?Sized, I: Element, W: Element, O: Element>(
    par: &Q,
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
        run_split(par, p, xs, w, b, ys, transposed)?;
    }
    Ok(())
}

/// One image, split over `par`'s tasks either by output channel blocks (each
/// task writes whole planes) or by output rows (each task writes a band of
/// rows of every channel), whichever divides more evenly, rows when both do
/// equally: a task of a row split reads only its rows of the input, once for
/// up to `SUPER` channel blocks, where a task of a channel split reads all of
/// it (at 384x1248 the hourglass's 16- and 32-channel 3D convolutions, whose
/// inputs outgrow the caches, ran slower on two threads split by channels).
/// A depthwise convolution splits by channels on a tie: each channel reads
/// only its own input plane, so a task of a channel split reads no more input
/// than one of a row split, and it widens no halo rows twice (the 384-channel
/// 3x3 at 16x32 on two tasks: 211 K fewer instructions under callgrind, stop
/// 49; its two-thread timings moved with the machine's load more than with the
/// split). A per-row call of a streamed kernel splits by channels. Every
/// output element is computed by the same loop either way.
fn run_split<Q: Parallel + ?Sized, I: Element, W: Element, O: Element>(
    par: &Q,
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
    transposed: bool,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let cout_g = p.c_out / p.groups.max(1);
    let per_group = cout_g.div_ceil(OC_BLOCK);
    let blocks = p.groups * per_group;
    let rows = p.output[0] * p.output[1];
    let width = p.output[2];
    let tasks = par.tasks().clamp(1, MAX_TASKS);
    // Balance of a split of `units` over the tasks: units / (tasks * largest share).
    let largest = |units: usize| units.div_ceil(tasks);
    let (by_rows_balance, by_blocks_balance) = (rows * largest(blocks), blocks * largest(rows));
    let by_rows = if depthwise::applies(p, transposed) {
        by_rows_balance > by_blocks_balance
    } else {
        by_rows_balance >= by_blocks_balance
    };
    let tasks = tasks.min(if by_rows { rows } else { blocks });
    if tasks <= 1 {
        let all = Part { channels: 0..p.c_out, rows: 0..rows };
        return run_image(p, x, w, b, &mut Planes::new(y, 0, rows, width), transposed, all);
    }
    let mut results = [Ok(()); MAX_TASKS];
    if by_rows {
        let mut parts = bands(y, p.c_out, rows, width, tasks).ok_or(bad)?;
        let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
        for (part, result) in parts.iter_mut().zip(results.iter_mut()) {
            let range = part.range();
            let job = move || {
                let mine = Part { channels: 0..p.c_out, rows: range.clone() };
                *result = run_image(p, x, w, b, part, transposed, mine);
            };
            if jobs.push(job).is_err() {
                return Err(bad);
            }
        }
        run_each(par, &mut jobs);
    } else {
        // First output channel of block `k` (`c_out` past the last).
        let block_start =
            |k: usize| if k >= blocks { p.c_out } else { (k / per_group) * cout_g + (k % per_group) * OC_BLOCK };
        let plane = rows * width;
        let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
        let mut rest = y;
        for (t, result) in results.iter_mut().enumerate().take(tasks) {
            let channels = block_start(t * blocks / tasks)..block_start((t + 1) * blocks / tasks);
            let (mine, tail) = rest.split_at_mut_checked(channels.len() * plane).ok_or(bad)?;
            rest = tail;
            let job = move || {
                let mut out = Planes::new(mine, channels.start, rows, width);
                let mine = Part { channels: channels.clone(), rows: 0..rows };
                *result = run_image(p, x, w, b, &mut out, transposed, mine);
            };
            if jobs.push(job).is_err() {
                return Err(bad);
            }
        }
        run_each(par, &mut jobs);
    }
    results.iter().try_for_each(|r| *r)
}

/// The output channels and rows (`oz * oh + oy`) one task computes.
#[derive(Debug, Clone)]
struct Part {
    channels: Range<usize>,
    rows: Range<usize>,
}

/// One image of the batch, on the widest SIMD the CPU has.
///
/// no_std builds use the target features they are compiled for. With the
/// `std` feature on x86_64 the CPU is asked at run time and the same loops are
/// compiled a second and third time for AVX2 and AVX-512 (both with F16C,
/// whose instructions convert fp16 rows and weights). Every path accumulates
/// with fused multiply-adds in the same order, and the conversions give the
/// bits of the bit code, so every path gives the same bits.
#[allow(unsafe_code)]
fn run_image<I: Element, W: Element, O: Element, R: Rows<O>>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    transposed: bool,
    part: Part,
) -> Result<(), Error> {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    {
        let f16c = std::is_x86_feature_detected!("f16c");
        if f16c && std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU reports AVX-512F and F16C, the features the function enables.
            return unsafe { run_image_avx512(p, x, w, b, y, transposed, part) };
        }
        if f16c && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU reports AVX2, FMA and F16C, the features the function enables.
            return unsafe { run_image_avx2(p, x, w, b, y, transposed, part) };
        }
    }
    run_image_body::<I, W, O, R, BASE_ISA>(p, x, w, b, y, transposed, part)
}

/// Inner kernel: the portable reference (also partial channel blocks); the
/// tests compare every SIMD path with it.
#[cfg_attr(all(target_arch = "aarch64", target_feature = "neon", not(test)), allow(dead_code))]
const PORTABLE: u8 = 0;
/// Inner kernel: AVX2, 8 lanes.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(crate) const AVX2: u8 = 1;
/// Inner kernel: AVX-512F, 16 lanes.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(crate) const AVX512: u8 = 2;
/// Inner kernel: NEON, 4 lanes (baseline on aarch64).
#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
const NEON: u8 = 3;

/// The inner kernel without run-time detection.
#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
pub(crate) const BASE_ISA: u8 = NEON;
#[cfg(not(all(target_arch = "aarch64", target_feature = "neon")))]
pub(crate) const BASE_ISA: u8 = PORTABLE;

/// [`run_image_body`] compiled for AVX-512F.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f,f16c")]
fn run_image_avx512<I: Element, W: Element, O: Element, R: Rows<O>>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    transposed: bool,
    part: Part,
) -> Result<(), Error> {
    run_image_body::<I, W, O, R, AVX512>(p, x, w, b, y, transposed, part)
}

/// [`run_image_body`] compiled for AVX2.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma,f16c")]
fn run_image_avx2<I: Element, W: Element, O: Element, R: Rows<O>>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    transposed: bool,
    part: Part,
) -> Result<(), Error> {
    run_image_body::<I, W, O, R, AVX2>(p, x, w, b, y, transposed, part)
}

/// The convolution loops (inlined into each SIMD variant): depthwise
/// convolutions channel by channel ([`depthwise`]), all others by
/// [`run_general`].
#[inline(always)]
fn run_image_body<I: Element, W: Element, O: Element, R: Rows<O>, const ISA: u8>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    transposed: bool,
    part: Part,
) -> Result<(), Error> {
    if depthwise::applies(p, transposed) {
        return depthwise::run::<I, W, O, R, ISA>(p, x, w, b, y, part);
    }
    if pointwise::applies(p, transposed) {
        return pointwise::run::<I, W, O, R, ISA>(p, x, w, b, y, part);
    }
    run_general::<I, W, O, R, ISA>(p, x, w, b, y, transposed, part)
}

/// The general convolution loops; `ISA` picks the inner kernel of full
/// channel blocks (see [`apply_taps`]).
///
/// Output is computed tile by tile (one output row segment of up to [`TILE`]
/// columns) for up to [`SUPER`] channel blocks of one group at once, so each
/// input row is converted to f32 once per tile for all of them. On the
/// x86_64 hosts the weights of those blocks are widened once for all their
/// tiles where they fit [`WEIGHT_CACHE`].
#[inline(always)]
fn run_general<I: Element, W: Element, O: Element, R: Rows<O>, const ISA: u8>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    transposed: bool,
    part: Part,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv" };
    let groups = NonZeroUsize::new(p.groups).ok_or(bad)?;
    let stride = [NonZeroUsize::new(p.stride[0]), NonZeroUsize::new(p.stride[1]), NonZeroUsize::new(p.stride[2])];
    let [Some(sz), Some(sy), Some(sx)] = stride else { return Err(bad) };
    let (cin_g, cout_g) = (p.c_in / groups, p.c_out / groups);
    let [id, ih, iw] = p.input;
    let [_, oh, ow] = p.output;
    let oh_nz = NonZeroUsize::new(oh).ok_or(bad)?;
    let [kd, kh, kw] = p.kernel;
    let ksize = kd * kh * kw;
    let in_plane = id * ih * iw;
    // A closure, not a function pointer: it inlines (one call per tap row).
    let coord = |o, k, s, d, pad, len| {
        if transposed {
            in_coord_transposed(o, k, s, d, pad, len)
        } else {
            in_coord(o, k, s, d, pad, len)
        }
    };
    let mut acc = [[[0f32; TILE]; OC_BLOCK]; SUPER];
    let mut panel = Panel::new(ksize);
    let mut span = Span::new();
    let dx = p.dilation[2];
    // A row's horizontal taps read the converted row of their phase (one
    // at stride 1) at successive offsets, where the phases allow it.
    let row_phases = if transposed { None } else { RowPhases::new(kw, dx, p.pad[2], sx) };
    let spacing = row_phases.as_ref().and_then(RowPhases::spacing);
    // With several phases, each horizontal tap's offset from the panel row
    // of its row's first phase.
    let mut tap_offsets = [0usize; phases::MAX_KW];
    if let Some(ph) = &row_phases {
        for (o, &(i, off)) in tap_offsets.iter_mut().zip(ph.taps()) {
            *o = i * ROW + off;
        }
    }
    let lay = Layout { layout: p.layout, transposed, cin_g, cout_g, ksize };
    let group = fp16_group(p, transposed);
    // Panel rows per input row that a tile may take: the phase rows of a
    // strided row (at most the stride or the taps, whatever the padding), or
    // one per horizontal tap.
    let per_row = row_phases.as_ref().map_or(kw, |_| kw.min(sx.get()));
    // Planar rows of large inputs: the next tile's stretch of each row asked
    // for while this one converts (see [`prefetch::lines`]). On one AVX2
    // core, alternating builds, 3->32 s2 at 384x1248 and the 1x1 expansion
    // 24->144 at 96x312 were faster with it in all seven rounds (best-of
    // minima 5.6 -> 5.0 and 5.7 -> 5.3 ms); a 3D volume (16->32 s2 at
    // 24x48x156) was slower in four of five, so kernels deeper than one
    // slice go without (README, stop 47).
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    let prefetch_next = kd == 1 && prefetch::worth(x);
    // A transposed convolution of stride s computes its output columns in s
    // phases: columns `r, r + s, ..` receive exactly the taps `kx` with
    // `(r + pad - kx * dilation) % s == 0`, from contiguous input columns.
    let (phases, step) = if transposed { (sx.get(), sx) } else { (1, NonZeroUsize::MIN) };
    let dy = NonZeroUsize::new(p.dilation[1]).ok_or(bad)?;
    // A transposed convolution's taps shared by a tile's sets (see below).
    let mut shared_taps = [(0usize, 0usize, 0usize); PANEL_TAPS];
    // The weight cache is zeroed (once per call) only where this part's
    // tiles would widen the weights again more often than the cache has
    // entries: not in the row by row calls of a streamed layer.
    let per_block = cin_g * ksize;
    let tiles = part.rows.len() * ow.div_ceil(TILE);
    let reused = tiles.saturating_sub(1) * per_block * part.channels.len().div_ceil(OC_BLOCK);
    let mut storage;
    let room: &mut [[f32; OC_BLOCK]] = if WEIGHT_CACHE > 0 && reused >= WEIGHT_CACHE {
        storage = [[0f32; OC_BLOCK]; WEIGHT_CACHE];
        &mut storage
    } else {
        &mut []
    };
    for g in 0..p.groups {
        // This task's channel blocks of the group, SUPER at a time.
        let lo = part.channels.start.max(g * cout_g);
        let hi = part.channels.end.min((g + 1) * cout_g);
        if lo >= hi {
            continue;
        }
        // Weights widened once per channel block for all its tiles, where a
        // cache of at least half the blocks fits (fewer blocks than SUPER
        // then, each input row converted for fewer; see [`WEIGHT_CACHE`]).
        let fit = room.len().checked_div(per_block).unwrap_or(0);
        let cached = fit > 0 && fit >= (SUPER / 2).min((hi - lo).div_ceil(OC_BLOCK));
        // Where a tap's weights are: a transposed convolution's cached by
        // phase (see [`tap_order`]).
        let phase_order = if cached && transposed { TapOrder::phases(p.kernel, p.stride, p.dilation) } else { None };
        let order = phase_order.as_ref();
        let linear = |ci: usize, tap: usize| order.map_or(ci * ksize + tap, |o| o.linear(cin_g, ci, tap));
        let sb_blocks = if cached { fit.min(SUPER) } else { SUPER };
        for sb in (lo..hi).step_by(OC_BLOCK * sb_blocks) {
            let sb_end = hi.min(sb + OC_BLOCK * sb_blocks);
            let blocks = (sb_end - sb).div_ceil(OC_BLOCK);
            let ob0 = sb - g * cout_g;
            let cache = cached.then(|| {
                let whole = [Run { first: 0, len: per_block, linear: 0 }];
                for j in 0..blocks {
                    let nb = OC_BLOCK.min(sb_end - (sb + j * OC_BLOCK));
                    let dst = room.get_mut(j * per_block..(j + 1) * per_block).unwrap_or_default();
                    let block = (g, ob0 + j * OC_BLOCK, nb);
                    match order {
                        Some(o) => {
                            for (ci, tap) in (0..cin_g).flat_map(|ci| (0..ksize).map(move |t| (ci, t))) {
                                let one = [Run { first: o.linear(cin_g, ci, tap), len: 1, linear: ci * ksize + tap }];
                                lay.widen_taps::<W, ISA>(w, block, &one, dst);
                            }
                        }
                        None => lay.widen_taps::<W, ISA>(w, block, &whole, dst),
                    }
                }
                room.get(..blocks * per_block).unwrap_or_default()
            });
            // With few channel blocks the tile holds several sets of
            // accumulators side by side, each input row converted once for
            // all of them: the phases of a transposed convolution (their taps
            // read the same input stretch), or consecutive output rows of a
            // convolution (which read overlapping input rows).
            let joint = phases > 1 && phases <= SETS && blocks * phases <= SUPER && ow % step == 0;
            let (outer, inner) = if joint { (1, phases) } else { (phases, 1) };
            let rows_per = if row_phases.is_some() { SUPER.checked_div(blocks).unwrap_or(1).clamp(1, SETS) } else { 1 };
            let mut zy = part.rows.start;
            while zy < part.rows.end {
                let (oz, oy) = (zy / oh_nz, zy % oh_nz);
                // Output rows zy..zy + m, of one depth slice.
                let mut m = rows_per.min(part.rows.end - zy).min(oh - oy);
                // A group of fp16 stretches fits one panel (m = 1 always does).
                while group > 0 && m > 1 && group_rows(p, group, m, per_row) > PANEL_ROWS {
                    m -= 1;
                }
                let stretch_rows = group_rows(p, group, m, per_row);
                let sets = if transposed { inner } else { m };
                for r0 in 0..outer.min(ow) {
                    let cols = (ow - r0).div_ceil(step.get());
                    for t0 in (0..cols).step_by(TILE) {
                        let n = TILE.min(cols - t0);
                        // First output column of set `q`'s tile (a phase or a row).
                        let first = |q: usize| if transposed { r0 + q + t0 * step.get() } else { t0 };
                        for q in 0..sets {
                            for j in 0..blocks {
                                let oc0 = sb + j * OC_BLOCK;
                                if let Some(a) = acc.get_mut(q * blocks + j) {
                                    init_block(a, b, oc0, OC_BLOCK.min(sb_end - oc0), n);
                                }
                            }
                        }
                        let sbk = SuperBlock { g, ob0, sb, sb_end, blocks, sets, n, cache, stretch: group * ksize };
                        // The taps of the tile's phases read contiguous input from
                        // columns a few apart, the same for every input row: one
                        // converted row serves all of them when their starts fit
                        // in the halo. Found once per tile: (set, column past
                        // `lo`, kx) in tap order.
                        let from = |q: usize, kx| transposed_from(first(q) + p.pad[2], kx * dx, sx);
                        let shared = &mut shared_taps;
                        let (mut lo, mut hi, mut count) = (isize::MAX, isize::MIN, 0);
                        if transposed {
                            for q in 0..sets {
                                for (kx, f) in (0..kw).filter_map(|kx| from(q, kx).map(|f| (kx, f))) {
                                    if let Some(t) = shared.get_mut(count) {
                                        *t = (q, 0, kx);
                                    }
                                    (lo, hi, count) = (lo.min(f), hi.max(f), count + 1);
                                }
                            }
                            for (q, off, kx) in shared.iter_mut().take(count) {
                                *off = from(*q, *kx).map_or(0, |f| (f - lo) as usize);
                            }
                        }
                        let shared = (count > 1 && hi - lo <= HALO as isize && count <= PANEL_TAPS)
                            .then(|| shared.get(..count).unwrap_or_default());
                        // Where each phase of a row is gathered from for this tile.
                        let mut phase_from = [(0isize, 0usize); phases::MAX_PHASES];
                        if let Some(ph) = &row_phases {
                            for (i, f) in phase_from.iter_mut().enumerate().take(ph.len()) {
                                *f = ph.gather(i, t0);
                            }
                        }
                        for ci in 0..cin_g {
                            // A stretch of fp16 sums never spans two flushes
                            // (see [`fp16_group`]).
                            if group > 0 && ci % group == 0 && !panel.fits_rows(stretch_rows, group * ksize) {
                                flush_super::<I, W, ISA>(&mut panel, &mut acc, &lay, w, &sbk);
                            }
                            for kz in 0..kd {
                                let Some(iz) = coord(oz, kz, sz, p.dilation[0], p.pad[0], id) else {
                                    continue;
                                };
                                let plane = (g * cin_g + ci) * in_plane + iz * ih * iw;
                                if transposed {
                                    for ky in 0..kh {
                                        let Some(iy) = coord(oy, ky, sy, p.dilation[1], p.pad[1], ih) else {
                                            continue;
                                        };
                                        let start = plane + iy * iw;
                                        let row = x.get(start..start + iw).ok_or(bad)?;
                                        let tap0 = (kz * kh + ky) * kw;
                                        if let Some(shared) = shared {
                                            if !panel.fits(shared.len()) {
                                                flush_super::<I, W, ISA>(&mut panel, &mut acc, &lay, w, &sbk);
                                            }
                                            let slot = panel.row()?;
                                            let len = n + (hi - lo) as usize;
                                            gather::<I, ISA>(row, start, slot, lo, 1, len, &mut span);
                                            // The stretch the next tile reads from this row,
                                            // asked for now: a tile reads a few lines of each
                                            // of many channel planes (the superpixel head: 64
                                            // planes of 64 KiB), which outruns the hardware
                                            // prefetchers (see [`prefetch::lines`]).
                                            #[cfg(all(feature = "std", target_arch = "x86_64"))]
                                            if let Ok(next) = usize::try_from(lo + TILE as isize) {
                                                prefetch::lines(row, next, len);
                                            }
                                            for &(q, off, kx) in shared {
                                                panel.tap(q, off, linear(ci, tap0 + kx));
                                            }
                                            continue;
                                        }
                                        for q in 0..sets {
                                            for kx in 0..kw {
                                                let Some(f) = from(q, kx) else { continue };
                                                if !panel.fits(1) {
                                                    flush_super::<I, W, ISA>(&mut panel, &mut acc, &lay, w, &sbk);
                                                }
                                                let slot = panel.row()?;
                                                gather::<I, ISA>(row, start, slot, f, 1, n, &mut span);
                                                panel.tap(q, 0, linear(ci, tap0 + kx));
                                            }
                                        }
                                    }
                                    continue;
                                }
                                // The input rows the m output rows read, in order; each
                                // is converted once for the rows (sets) that read it,
                                // so every set still gets its taps in (ky, kx) order.
                                let top = (oy * sy.get()) as isize - p.pad[1] as isize;
                                let bottom = top + ((m - 1) * sy.get() + (kh - 1) * dy.get()) as isize;
                                for iy in top.max(0)..(bottom + 1).min(ih as isize) {
                                    let mut readers = [(0usize, 0usize); SETS];
                                    let mut nr = 0;
                                    for q in 0..m {
                                        let Ok(d) = usize::try_from(iy - top - (q * sy.get()) as isize) else {
                                            continue;
                                        };
                                        let (ky, r) = div_rem(d, dy);
                                        if r == 0 && ky < kh {
                                            if let Some(slot) = readers.get_mut(nr) {
                                                *slot = (q, (kz * kh + ky) * kw);
                                                nr += 1;
                                            }
                                        }
                                    }
                                    let readers = readers.get(..nr).unwrap_or_default();
                                    if readers.is_empty() {
                                        continue;
                                    }
                                    let start = plane + iy as usize * iw;
                                    let row = x.get(start..start + iw).ok_or(bad)?;
                                    if let Some(ph) = &row_phases {
                                        // One converted stretch per phase serves every horizontal tap.
                                        if !panel.fits_rows(ph.len(), kw) {
                                            flush_super::<I, W, ISA>(&mut panel, &mut acc, &lay, w, &sbk);
                                        }
                                        #[cfg(all(feature = "std", target_arch = "x86_64"))]
                                        if prefetch_next {
                                            if let Some(&(from, extra)) = phase_from.first() {
                                                let next = from + (TILE * sx.get()) as isize;
                                                if let Ok(next) = usize::try_from(next) {
                                                    prefetch::lines(row, next, (n + extra) * sx.get());
                                                }
                                            }
                                        }
                                        if let (Some(spacing), [(from, extra), ..]) = (spacing, phase_from) {
                                            let slot = panel.row()?;
                                            if sx.get() == 1 {
                                                // The common case, with the stride a constant.
                                                gather::<I, ISA>(row, start, slot, from, 1, n + extra, &mut span);
                                            } else {
                                                gather::<I, ISA>(
                                                    row,
                                                    start,
                                                    slot,
                                                    from,
                                                    sx.get(),
                                                    n + extra,
                                                    &mut span,
                                                );
                                            }
                                            for &(q, tap0) in readers {
                                                panel.taps(q, spacing, (ci, tap0), kw);
                                            }
                                            continue;
                                        }
                                        let first_row = panel.rows_used();
                                        for &(from, extra) in phase_from.iter().take(ph.len()) {
                                            let slot = panel.row()?;
                                            gather::<I, ISA>(row, start, slot, from, sx.get(), n + extra, &mut span);
                                        }
                                        let mut offs = tap_offsets;
                                        for o in offs.iter_mut() {
                                            *o += first_row * ROW;
                                        }
                                        let offs = offs.get(..kw).unwrap_or_default();
                                        for &(q, tap0) in readers {
                                            panel.taps_at(q, offs, (ci, tap0));
                                        }
                                        continue;
                                    }
                                    for kx in 0..kw {
                                        if !panel.fits(1) {
                                            flush_super::<I, W, ISA>(&mut panel, &mut acc, &lay, w, &sbk);
                                        }
                                        let slot = panel.row()?;
                                        let from = (t0 * sx.get() + kx * dx) as isize - p.pad[2] as isize;
                                        gather::<I, ISA>(row, start, slot, from, sx.get(), n, &mut span);
                                        for &(q, tap0) in readers {
                                            panel.tap(q, 0, ci * ksize + tap0 + kx);
                                        }
                                    }
                                }
                            }
                        }
                        flush_super::<I, W, ISA>(&mut panel, &mut acc, &lay, w, &sbk);
                        if transposed && sets == 2 && step.get() == 2 {
                            // The two phases of the row side by side: one
                            // contiguous store per channel, lanes interleaved.
                            for j in 0..blocks {
                                let oc0 = sb + j * OC_BLOCK;
                                let nb = OC_BLOCK.min(sb_end - oc0);
                                let (Some(a0), Some(a1)) = (acc.get(j), acc.get(blocks + j)) else { continue };
                                store_phase_pair::<O, R, ISA>((a0, a1), y, p.act, (oc0, nb), zy, first(0), n)?;
                            }
                            continue;
                        }
                        for q in 0..sets {
                            let row = if transposed { zy } else { zy + q };
                            for j in 0..blocks {
                                let oc0 = sb + j * OC_BLOCK;
                                let nb = OC_BLOCK.min(sb_end - oc0);
                                let Some(a) = acc.get(q * blocks + j) else { continue };
                                store_block::<O, R, ISA>(a, y, p.act, oc0, nb, row, first(q), (n, step))?;
                            }
                        }
                    }
                }
                zy += m;
            }
        }
    }
    Ok(())
}

/// Channel blocks computed together over one converted panel.
const SUPER: usize = 8;

/// Input channels whose taps the general loop sums in one fp16 stretch (see
/// `fp16_arith`): as many as one panel holds with a row per tap, so a
/// function of the kernel's size alone. A layer computed in row or column
/// windows (the streamed pair) has other input shapes, paddings, strides and
/// dilations, and must get the same stretches. With 64 taps and 32 rows,
/// a 1x1 kernel's group is the pointwise kernel's chunk, so either kernel
/// gives a 1x1 layer the same bits. 0 (all in f32) where not built with fp16
/// arithmetic, for transposed convolutions and for kernels of more taps than
/// a panel's rows.
const fn fp16_group(p: &Conv, transposed: bool) -> usize {
    let ksize = p.kernel[0] * p.kernel[1] * p.kernel[2];
    if !FP16_ARITH || transposed || ksize == 0 {
        return 0;
    }
    let room = if PANEL_TAPS < PANEL_ROWS { PANEL_TAPS } else { PANEL_ROWS };
    room / ksize
}

/// The most panel rows that a group of `group` input channels takes in a
/// tile of `m` output rows: per channel and kernel depth, the input rows the
/// output rows read (at most `kh` each), each as up to `per_row` panel rows.
/// Flushing the panel before each group that does not fit in what is left of
/// it keeps every stretch within one flush, so the stretches, and with them
/// the bits, are the same however the rows and channels are split over tasks.
fn group_rows(p: &Conv, group: usize, m: usize, per_row: usize) -> usize {
    let [kd, kh, _] = p.kernel;
    let (sy, dy) = (p.stride[1], p.dilation[1]);
    let spanned = m.saturating_sub(1) * sy + kh.saturating_sub(1) * dy + 1;
    group * kd * (m * kh).min(spanned) * per_row
}

/// Where the fp16 stretches of `list` end, written to `out` (tap indices,
/// ascending, the last the list's length; how many is returned), for
/// stretches of `stretch` taps in `(ci, tap)` order: a stretch ends before
/// each tap whose `ci * ksize + tap` lies in another multiple of `stretch`
/// than the tap before it. None where `stretch` is 0 (no fp16 arithmetic).
#[inline(always)]
fn stretch_ends(list: &Taps, stretch: usize, out: &mut [usize]) -> usize {
    let Some(stretch) = NonZeroUsize::new(stretch) else { return 0 };
    let mut count = 0;
    let mut push = |tap: usize| {
        if let Some(o) = out.get_mut(count) {
            *o = tap;
            count += 1;
        }
    };
    let mut last = None;
    for run in list.runs.get(..list.n_runs).unwrap_or_default() {
        let Some(end) = (run.linear + run.len).checked_sub(1) else { continue };
        if last.is_some_and(|g| g != run.linear / stretch) {
            push(run.first);
        }
        // The run's own multiples of `stretch`.
        let mut i = stretch.get() - run.linear % stretch;
        while i < run.len {
            push(run.first + i);
            i += stretch.get();
        }
        last = Some(end / stretch);
    }
    push(list.n_taps);
    count
}

/// A std build for x86_64: a host with stack and caches to spare, where the
/// weight cache, the wider panels and the depthwise tap cache are used.
const X86_HOST: bool = cfg!(all(feature = "std", target_arch = "x86_64"));

/// Taps (of [`OC_BLOCK`] channels each) of the weights of a group of
/// channel blocks widened once for all the tiles that use them, 128 KiB of
/// stack where a call uses it. Only on the x86_64 hosts (256x512, one
/// AVX-512 core: 229 -> 212 ms, medians of six alternating runs); the
/// firmware targets keep widening each panel's weights per tile (no cache, no
/// stack).
const WEIGHT_CACHE: usize = if X86_HOST { 4096 } else { 0 };

/// The most sets of accumulators in one tile: phases of a transposed
/// convolution (its stride) or output rows (see [`run_general`]).
const SETS: usize = 4;

/// The channel blocks of one group computed together for one tile.
struct SuperBlock<'a> {
    /// Group.
    g: usize,
    /// First channel within the group.
    ob0: usize,
    /// First and past-the-last output channel.
    sb: usize,
    sb_end: usize,
    /// Channel blocks (`blocks * sets` at most [`SUPER`]).
    blocks: usize,
    /// Sets of accumulators in the tile (`q * blocks + j` for set `q`).
    sets: usize,
    /// Lanes of the tile.
    n: usize,
    /// The blocks' weights widened for all their taps (`cin_g * ksize` per
    /// block, in `(ci, tap)` order), where they are cached.
    cache: Option<&'a [[f32; OC_BLOCK]]>,
    /// Taps (`ci * ksize + tap`) of one fp16 stretch ([`fp16_group`] input
    /// channels), 0 where the layer is computed in f32.
    stretch: usize,
}

/// Apply the panel's taps of each set to every block of that set, then
/// empty it. Where every set's taps have the same `(ci, tap)` in the same
/// order (the output rows of a tile away from the image's top and bottom
/// edges; checked once per flush), each block's weights are found once for
/// all the sets.
#[inline(always)]
fn flush_super<I: Element, W: Element, const ISA: u8>(
    panel: &mut Panel,
    acc: &mut [[[f32; TILE]; OC_BLOCK]; SUPER],
    lay: &Layout,
    w: &[W],
    s: &SuperBlock,
) {
    let Panel { rows, n_rows, lists, weights, half, ends, half_weights: ws16, .. } = panel;
    let flat = rows.as_flattened();
    let lists = lists.get(..s.sets).unwrap_or_default();
    // A tap reads its row from a column of the halo on, the lanes of the tile.
    let cols = s.n.div_ceil(8) * 8 + HALO;
    let exact = I::SIGNIFICAND_BITS <= 11;
    let half = half_rows(rows.get(..*n_rows).unwrap_or_default(), cols, exact, half);
    let mut n_ends = [0; SETS];
    for ((list, out), n) in lists.iter().zip(ends.iter_mut()).zip(n_ends.iter_mut()) {
        *n = stretch_ends(list, s.stretch, out);
    }
    let ends = |q: usize| ends.get(q).and_then(|e| e.get(..n_ends.get(q).copied().unwrap_or(0))).unwrap_or_default();
    if let [first, rest @ ..] = lists {
        if !rest.is_empty() && rest.iter().all(|l| l.same_weights(first)) {
            for j in 0..s.blocks {
                let ob = s.ob0 + j * OC_BLOCK;
                if let Some(ws16) = half_weights(lay, w, (s.g, ob), first.run_list(), s.cache.is_some(), ws16) {
                    let fits = |(q, list): (usize, &Taps)| Reads::of_list(flat, list).with_half(half, ends(q)).fp16();
                    if lists.iter().enumerate().all(fits) {
                        for (q, list) in lists.iter().enumerate() {
                            let Some(a) = acc.get_mut(q * s.blocks + j) else { continue };
                            apply_half(a, &Reads::of_list(flat, list).with_half(half, ends(q)), ws16, s.n);
                        }
                        continue;
                    }
                }
                let (ws, nb) = block_weights::<W, ISA>(first, j, lay, w, s, weights);
                for (q, list) in lists.iter().enumerate() {
                    let Some(a) = acc.get_mut(q * s.blocks + j) else { continue };
                    apply_taps::<I, W, ISA>(a, &Reads::of_list(flat, list).with_half(half, ends(q)), ws, nb, s.n);
                }
            }
            panel.clear();
            return;
        }
    }
    for (q, list) in lists.iter().enumerate() {
        // Checked once for all the blocks the list is applied to.
        let reads = Reads::of_list(flat, list).with_half(half, ends(q));
        let accs = acc.get_mut(q * s.blocks..(q + 1) * s.blocks).unwrap_or_default();
        for (j, a) in accs.iter_mut().enumerate() {
            if reads.fp16() {
                let ob = s.ob0 + j * OC_BLOCK;
                if let Some(ws16) = half_weights(lay, w, (s.g, ob), list.run_list(), s.cache.is_some(), ws16) {
                    apply_half(a, &reads, ws16, s.n);
                    continue;
                }
            }
            let (ws, nb) = block_weights::<W, ISA>(list, j, lay, w, s, weights);
            apply_taps::<I, W, ISA>(a, &reads, ws, nb, s.n);
        }
    }
    panel.clear();
}

/// The widened weights of block `j` of `s` for each tap of `list`, and the
/// block's channels: from the superblock's cache (the cache itself where the
/// list is one run of taps, else copied run by run into `buf`), or widened
/// from `w` into `buf`.
#[inline(always)]
fn block_weights<'a, W: Element, const ISA: u8>(
    list: &Taps,
    j: usize,
    lay: &Layout,
    w: &[W],
    s: &SuperBlock<'a>,
    buf: &'a mut [[f32; OC_BLOCK]; PANEL_TAPS],
) -> (&'a [[f32; OC_BLOCK]], usize) {
    let nb = OC_BLOCK.min(s.sb_end - (s.sb + j * OC_BLOCK));
    let n_taps = list.n_taps.min(PANEL_TAPS);
    let runs = list.runs.get(..list.n_runs).unwrap_or_default();
    let Some(cache) = s.cache else {
        lay.widen_taps::<W, ISA>(w, (s.g, s.ob0 + j * OC_BLOCK, nb), runs, &mut buf[..n_taps]);
        return (&buf[..n_taps], nb);
    };
    let per_block = lay.cin_g * lay.ksize;
    let block = cache.get(j * per_block..(j + 1) * per_block).unwrap_or_default();
    let part = |run: &Run| block.get(run.linear..run.linear + run.len).unwrap_or_default();
    if let [run] = runs {
        return (part(run), nb);
    }
    for run in runs {
        // The runs of a transposed convolution's phase are mostly one tap
        // long: those are one copy, the others element by element
        // (`copy_from_slice` called memmove for each run, 10-16 % of those
        // layers' time on AVX-512).
        if run.len == 1 {
            if let (Some(d), Some(s)) = (buf.get_mut(run.first), block.get(run.linear)) {
                *d = *s;
            }
            continue;
        }
        let dst = buf.get_mut(run.first..).unwrap_or_default();
        for (d, s) in dst.iter_mut().zip(part(run)) {
            *d = *s;
        }
    }
    (&buf[..n_taps], nb)
}

/// The weights of the full channel block at channel `ob` of group `g` for
/// each tap of `runs` (`n_taps` in all), as the fp16 bits they are stored as, copied into
/// `buf` (or, where one run holds all the taps in order, the stored bits
/// themselves), for the fp16-arithmetic kernel: where it is built, the weights are
/// fp16 in the blocked layout, the block is full and no cache holds them
/// widened. `None` otherwise (then [`block_weights`] widens them for the f32
/// kernels).
#[inline(always)]
fn half_weights<'a, W: Element>(
    lay: &Layout,
    w: &'a [W],
    (g, ob): (usize, usize),
    (runs, n_taps): (&[Run], usize),
    cached: bool,
    buf: &'a mut [[u16; OC_BLOCK]],
) -> Option<&'a [[u16; OC_BLOCK]]> {
    if !FP16_ARITH || cached || lay.layout != WeightLayout::Blocked || n_taps > buf.len() {
        return None;
    }
    let bits = W::f16_bits(w)?;
    let (base, per_tap) = lay.block(g, ob);
    if per_tap != OC_BLOCK {
        return None;
    }
    // One run of all the taps (the pointwise kernel's chunks): the stored
    // weights themselves, no copy.
    if let [run] = runs {
        if run.first == 0 && run.len == n_taps {
            let start = base + run.linear * OC_BLOCK;
            return Some(bits.get(start..start + n_taps * OC_BLOCK)?.as_chunks::<OC_BLOCK>().0);
        }
    }
    for run in runs {
        let start = base + run.linear * OC_BLOCK;
        let src = bits.get(start..start + run.len * OC_BLOCK)?;
        let dst = buf.get_mut(run.first..run.first + run.len)?;
        // A tap at a time (a call to memcpy cost more for these few).
        for (d, s) in dst.iter_mut().zip(src.as_chunks::<OC_BLOCK>().0) {
            *d = *s;
        }
    }
    buf.get(..n_taps)
}

/// `fp16_arith::block` of `reads` (which must be [`Reads::fp16`]) with the
/// fp16 weights `ws` of a full block; nothing in builds without it.
#[inline(always)]
#[allow(unsafe_code)]
fn apply_half(acc: &mut [[f32; TILE]; OC_BLOCK], reads: &Reads, ws: &[[u16; OC_BLOCK]], n: usize) {
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    if reads.half_whole {
        // SAFETY: this code exists only in builds whose target enables
        // FEAT_FP16; `reads.half_whole` is the kernel's bound.
        unsafe { fp16_arith::block(acc, reads.half, reads.offsets, reads.ends, ws, n) };
    }
    #[cfg(not(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16")))]
    let _ = (acc, reads, ws, n);
}

/// How to find the weights of a channel block for one tap.
#[derive(Clone, Copy)]
struct Layout {
    layout: WeightLayout,
    transposed: bool,
    cin_g: usize,
    cout_g: usize,
    ksize: usize,
}

impl Layout {
    /// In the ONNX layout: the weights of the block at channel `ob` of group
    /// `g` (its first `nb` channels; 0 past them) for input channel `ci` of
    /// the group and kernel position `tap`, widened. They are strided there:
    /// collected, then widened together (one vector conversion, not one per
    /// value).
    #[inline(always)]
    fn widen_onnx<W: Element, const ISA: u8>(
        &self,
        w: &[W],
        (g, ob, nb): (usize, usize, usize),
        ci: usize,
        tap: usize,
    ) -> [f32; OC_BLOCK] {
        let mut out = [0f32; OC_BLOCK];
        let mut vals = [W::default(); OC_BLOCK];
        for (o, v) in vals.iter_mut().enumerate().take(nb) {
            *v = w.get(self.onnx_index(g, ob + o, ci, tap)).copied().unwrap_or_default();
        }
        load::<W, ISA>(&vals, &mut out);
        out
    }

    /// The weights of the block at channel `ob` of group `g` (its first `nb`
    /// channels) for each tap of `runs`, widened into `out`. In the blocked
    /// layout the weights of taps that follow each other in `(ci, tap)` order
    /// are contiguous (a panel's taps mostly are): each of the panel's `runs`
    /// of such taps is widened in one call, with vector conversions, instead
    /// of one tap at a time (for a block of fewer than [`OC_BLOCK`] channels,
    /// then spread to one tap per entry).
    #[inline(always)]
    fn widen_taps<W: Element, const ISA: u8>(
        &self,
        w: &[W],
        (g, ob, nb): (usize, usize, usize),
        runs: &[Run],
        out: &mut [[f32; OC_BLOCK]],
    ) {
        let (base, per_tap) = self.block(g, ob);
        match self.layout {
            // Full blocks have a loop of their own: with the constant stride
            // and no spread, merged with the partial one it cost 2 % more
            // instructions on the Cortex-A76 image (642.5 M against 629.3 M).
            WeightLayout::Blocked if per_tap == OC_BLOCK => {
                for run in runs {
                    let start = base + run.linear * OC_BLOCK;
                    let dst = out.get_mut(run.first..run.first + run.len).unwrap_or_default().as_flattened_mut();
                    match w.get(start..start + dst.len()) {
                        Some(src) => load::<W, ISA>(src, dst),
                        None => dst.fill(0.0),
                    }
                }
            }
            WeightLayout::Blocked => {
                for run in runs {
                    let (start, len) = (base + run.linear * per_tap, run.len * per_tap);
                    let taps = out.get_mut(run.first..run.first + run.len).unwrap_or_default().as_flattened_mut();
                    let (Some(src), Some(dst)) = (w.get(start..start + len), taps.get_mut(..len)) else { continue };
                    load::<W, ISA>(src, dst);
                    // Spread from `per_tap` values per tap to `OC_BLOCK`, in
                    // place, last first: each value moves up (from `t *
                    // per_tap + k` to `t * OC_BLOCK + k`), past every value
                    // not yet moved. Lanes from `nb` on are left as they are
                    // (the kernels of partial blocks read only `nb`).
                    for t in (0..run.len).rev() {
                        for k in (0..nb).rev() {
                            if let Some(&v) = taps.get(t * per_tap + k) {
                                if let Some(o) = taps.get_mut(t * OC_BLOCK + k) {
                                    *o = v;
                                }
                            }
                        }
                    }
                }
            }
            WeightLayout::Onnx => {
                let Some(ksize) = NonZeroUsize::new(self.ksize) else { return };
                for run in runs {
                    // The run's taps are `(ci, tap)` from `linear = ci * ksize + tap` on.
                    let (mut ci, mut tap) = (run.linear / ksize, run.linear % ksize);
                    for o in out.get_mut(run.first..run.first + run.len).unwrap_or_default() {
                        *o = self.widen_onnx::<W, ISA>(w, (g, ob, nb), ci, tap);
                        tap += 1;
                        if tap == ksize.get() {
                            (ci, tap) = (ci + 1, 0);
                        }
                    }
                }
            }
        }
    }

    /// Where the block of channel `ob` of group `g` starts in the blocked
    /// layout, and its channels.
    #[inline(always)]
    fn block(&self, g: usize, ob: usize) -> (usize, usize) {
        blocked_start(g, ob, self.cin_g, self.cout_g, self.ksize)
    }

    /// Where the weight of channel `ob` of group `g` for input channel `ci`
    /// of the group and kernel position `tap` is in the ONNX layout.
    #[inline(always)]
    fn onnx_index(&self, g: usize, ob: usize, ci: usize, tap: usize) -> usize {
        if self.transposed {
            ((g * self.cin_g + ci) * self.cout_g + ob) * self.ksize + tap
        } else {
            ((g * self.cout_g + ob) * self.cin_g + ci) * self.ksize + tap
        }
    }
}

/// Converted input rows in f32 of one column tile: converted once, each
/// read by one or more taps (row and column offset, input channel and kernel
/// position) before they are applied to the accumulators together. Each
/// set of accumulators (a phase or an output row) has its own list of taps.
struct Panel {
    rows: [[f32; ROW]; PANEL_ROWS],
    /// Rows in use.
    n_rows: usize,
    /// The taps of each set of accumulators.
    lists: [Taps; SETS],
    /// The most taps any one list holds (what [`Panel::fits`] checks).
    most_taps: usize,
    /// The widened weights of one channel block for each tap of a list
    /// (filled by [`flush_super`]; kept here so that no flush zeroes its own).
    weights: [[f32; OC_BLOCK]; PANEL_TAPS],
    /// The rows in use as fp16 bits (filled by [`flush_super`]) where the
    /// fp16-arithmetic kernel is built; no room in other builds.
    half: [u16; HALF_PANEL],
    /// Where each list's fp16 stretches end ([`stretch_ends`], filled by
    /// [`flush_super`]); no room in other builds.
    ends: [[usize; STRETCH_ENDS]; SETS],
    /// The fp16 weights of one channel block for each tap of a list
    /// ([`half_weights`]); no room in other builds.
    half_weights: [[u16; OC_BLOCK]; STRETCH_ENDS],
}

/// The taps of one set of accumulators of a panel.
struct Taps {
    /// Per tap: flat offset into the panel's rows of its first lane.
    offsets: [usize; PANEL_TAPS],
    /// Taps in use.
    n_taps: usize,
    /// The largest of `offsets[..n_taps]` (0 when there are none), kept by
    /// every method that adds or removes taps, so that [`Reads`] need not
    /// look for it.
    most: usize,
    /// The taps in runs of consecutive weights (found as taps are added,
    /// once for all the channel blocks the panel is applied to): the only
    /// record of each tap's input channel and kernel position.
    runs: [Run; PANEL_TAPS],
    /// Runs in use.
    n_runs: usize,
    /// Kernel positions per input channel: `(ci, tap)` is `ci * ksize + tap`
    /// in the order of the weights.
    ksize: usize,
}

/// Taps `first..first + len` of a list, whose weights are consecutive from
/// `linear`: `ci * ksize + tap` in the weights' order, or the cache index a
/// [`TapOrder`] gives.
#[derive(Clone, Copy, Default, PartialEq)]
struct Run {
    first: usize,
    len: usize,
    linear: usize,
}

/// Columns of a panel row: a tile plus the halo of a stride-1 kernel.
const ROW: usize = TILE + HALO;
/// Rows a panel holds: 48 on the x86_64 hosts (15 KiB of f32), 24 on the
/// firmware targets (7.5 KiB of stack). A fuller panel is flushed less
/// often, each flush loading and storing the accumulators once: at 256x512
/// on one AVX-512 core (Ice Lake Xeon) the per-step minima of alternating
/// probed runs summed to 264.6 -> 259.0, 270.6 -> 263.8 and 277.8 -> 272.4
/// ms in three sittings with 48 rows and 128 taps against 24 and 64; 72
/// and 256 gave no more (272.1). Every accumulator still gets its taps in
/// the same order, so the bits do not change.
const PANEL_ROWS: usize = if X86_HOST {
    48
} else if FP16_ARITH {
    // Room for a 1x1 kernel's group of `pointwise::CHUNK` channels (see
    // [`fp16_group`]).
    32
} else {
    24
};
/// Taps a panel's list holds (and a Winograd panel's input channels): 128
/// on the x86_64 hosts, 64 on the firmware targets (see [`PANEL_ROWS`]).
const PANEL_TAPS: usize = if X86_HOST { 128 } else { 64 };

/// Whether the full channel blocks of the general and pointwise loops are
/// computed in fp16 arithmetic (`fp16_arith`: feature `fp16-arith` on an
/// aarch64 target with FEAT_FP16).
const FP16_ARITH: bool = cfg!(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"));

/// fp16 copy of a panel's rows for [`FP16_ARITH`] (none in other builds).
const HALF_PANEL: usize = if FP16_ARITH { PANEL_ROWS * ROW } else { 0 };

/// Ends of a list's fp16 stretches for [`FP16_ARITH`]: at most one per tap.
const STRETCH_ENDS: usize = if FP16_ARITH { PANEL_TAPS } else { 0 };

/// `buf` with the first `cols` values of each of `rows` narrowed to fp16 bits
/// into the same places of its start (rows `R` apart; `exact` where the rows
/// were widened from fp16, so convert back exactly), for the
/// fp16-arithmetic kernel ([`Reads::with_half`]), which reads no further in
/// a row; in other builds `buf` has no room.
#[inline(always)]
fn half_rows<'a, const R: usize>(rows: &[[f32; R]], cols: usize, exact: bool, buf: &'a mut [u16]) -> &'a [u16] {
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    for (row, dst) in rows.iter().zip(buf.chunks_exact_mut(R)) {
        let cols = cols.min(R);
        let (src, dst) = (row.get(..cols).unwrap_or_default(), dst.get_mut(..cols).unwrap_or_default());
        // Values widened from fp16 need no saturation to convert back exactly.
        if exact {
            crate::f16neon::narrow_exact(src, dst);
        } else {
            crate::f16neon::narrow(src, dst);
        }
    }
    #[cfg(not(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16")))]
    let _ = (rows, cols, exact);
    buf
}

impl Taps {
    fn new(ksize: usize) -> Self {
        Taps { offsets: [0; PANEL_TAPS], n_taps: 0, most: 0, runs: [Run::default(); PANEL_TAPS], n_runs: 0, ksize }
    }

    /// Add a tap reading from flat offset `offset`, whose weights are at
    /// `linear` (`ci * ksize + tap`, or where a [`TapOrder`] puts them).
    #[inline(always)]
    fn push(&mut self, offset: usize, linear: usize) {
        let k = self.n_taps;
        let Some(off) = self.offsets.get_mut(k) else { return };
        *off = offset;
        self.n_taps += 1;
        self.most = self.most.max(offset);
        self.extend_runs(k, 1, linear);
    }
}

impl Taps {
    /// [`Taps::push`] of `count` taps at offsets `at, at + step, ..` for
    /// kernel positions `tap, tap + 1, ..` of input channel `ci`: one run.
    #[inline(always)]
    fn push_run(&mut self, at: usize, step: usize, (ci, tap): (usize, usize), count: usize) {
        let k = self.n_taps;
        let Some(offsets) = self.offsets.get_mut(k..k + count) else { return };
        for (i, o) in offsets.iter_mut().enumerate() {
            *o = at + i * step;
        }
        self.n_taps += count;
        self.most = self.most.max(at + count.saturating_sub(1) * step);
        self.extend_runs(k, count, ci * self.ksize + tap);
    }
}

impl Taps {
    /// [`Taps::push`] of the taps at `offsets` for kernel positions `tap,
    /// tap + 1, ..` of input channel `ci`: one run.
    #[inline(always)]
    fn push_offsets(&mut self, offsets: &[usize], (ci, tap): (usize, usize)) {
        let (k, count) = (self.n_taps, offsets.len());
        let Some(dst) = self.offsets.get_mut(k..k + count) else { return };
        // One loop that copies and takes the maximum: a few offsets, for
        // which `copy_from_slice`'s call to memcpy cost more than the copy.
        for (d, &o) in dst.iter_mut().zip(offsets) {
            *d = o;
            self.most = self.most.max(o);
        }
        self.n_taps += count;
        self.extend_runs(k, count, ci * self.ksize + tap);
    }

    /// Record taps `k..k + count` (kernel positions from `linear` on) in
    /// the runs: the last run grows where they follow it.
    #[inline(always)]
    fn extend_runs(&mut self, k: usize, count: usize, linear: usize) {
        match self.n_runs.checked_sub(1).and_then(|r| self.runs.get_mut(r)) {
            Some(run) if run.linear + run.len == linear => run.len += count,
            _ => {
                if let Some(run) = self.runs.get_mut(self.n_runs) {
                    *run = Run { first: k, len: count, linear };
                    self.n_runs += 1;
                }
            }
        }
    }

    /// The runs of taps, and how many taps they hold.
    #[inline(always)]
    fn run_list(&self) -> (&[Run], usize) {
        (self.runs.get(..self.n_runs).unwrap_or_default(), self.n_taps)
    }

    /// Whether `other` has the same `(ci, tap)` in the same order (so the
    /// same weights), whatever rows and columns its taps read.
    #[inline(always)]
    fn same_weights(&self, other: &Taps) -> bool {
        self.n_taps == other.n_taps && self.runs.get(..self.n_runs) == other.runs.get(..other.n_runs)
    }
}

impl Panel {
    fn new(ksize: usize) -> Self {
        Panel {
            rows: [[0.0; ROW]; PANEL_ROWS],
            n_rows: 0,
            lists: core::array::from_fn(|_| Taps::new(ksize)),
            most_taps: 0,
            weights: [[0.0; OC_BLOCK]; PANEL_TAPS],
            half: [0; HALF_PANEL],
            ends: [[0; STRETCH_ENDS]; SETS],
            half_weights: [[0; OC_BLOCK]; STRETCH_ENDS],
        }
    }

    /// Room for one more row read by `taps` taps of any one set.
    #[inline(always)]
    fn fits(&self, taps: usize) -> bool {
        self.fits_rows(1, taps)
    }

    /// Room for `rows` more rows read by `taps` taps of any one set.
    #[inline(always)]
    fn fits_rows(&self, rows: usize, taps: usize) -> bool {
        self.n_rows + rows <= PANEL_ROWS && self.most_taps + taps <= PANEL_TAPS
    }

    /// Rows in use (the index of the next row [`Panel::row`] gives).
    #[inline(always)]
    fn rows_used(&self) -> usize {
        self.n_rows
    }

    /// The next free row, to be gathered into.
    #[inline(always)]
    fn row(&mut self) -> Result<&mut [f32; ROW], Error> {
        let row = self.rows.get_mut(self.n_rows).ok_or(Error::Shape { kernel: "conv" })?;
        self.n_rows += 1;
        Ok(row)
    }

    /// Add a tap of set `q` reading the last row from column `offset`, whose
    /// weights are at `linear` (see [`Taps::push`]).
    #[inline(always)]
    fn tap(&mut self, q: usize, offset: usize, linear: usize) {
        let at = (self.n_rows - 1) * ROW + offset;
        if let Some(list) = self.lists.get_mut(q) {
            list.push(at, linear);
            self.most_taps = self.most_taps.max(list.n_taps);
        }
    }

    /// Add the `count` taps of set `q` that read the last row from columns
    /// `0, step, 2 * step, ..` for the consecutive kernel positions from
    /// `tap` of input channel `ci` (a row's horizontal taps).
    #[inline(always)]
    fn taps(&mut self, q: usize, step: usize, (ci, tap): (usize, usize), count: usize) {
        let at = (self.n_rows - 1) * ROW;
        if let Some(list) = self.lists.get_mut(q) {
            list.push_run(at, step, (ci, tap), count);
            self.most_taps = self.most_taps.max(list.n_taps);
        }
    }

    /// Add the taps of set `q` at flat offsets `offsets` (into the panel's
    /// rows) for the consecutive kernel positions from `tap` of input
    /// channel `ci` (a row's horizontal taps over several phases).
    #[inline(always)]
    fn taps_at(&mut self, q: usize, offsets: &[usize], (ci, tap): (usize, usize)) {
        if let Some(list) = self.lists.get_mut(q) {
            list.push_offsets(offsets, (ci, tap));
            self.most_taps = self.most_taps.max(list.n_taps);
        }
    }

    /// Empty the panel.
    #[inline(always)]
    fn clear(&mut self) {
        self.n_rows = 0;
        self.most_taps = 0;
        for l in &mut self.lists {
            l.n_taps = 0;
            l.most = 0;
            l.n_runs = 0;
        }
    }
}

/// Panel rows in f32 and the offsets of a list of taps into them, with
/// whether every offset has [`TILE`] values after it (found once, when it is
/// made, for all the channel blocks and lanes the list is applied to): the
/// register kernels then read a tap's lanes without a check per tap, so
/// `whole` must never be true unless it holds.
struct Reads<'a> {
    flat: &'a [f32],
    offsets: &'a [usize],
    /// `offset + TILE <= flat.len()` for every offset (read by the SIMD
    /// kernels only).
    #[cfg_attr(
        not(any(all(feature = "std", target_arch = "x86_64"), all(target_arch = "aarch64", target_feature = "neon"))),
        allow(dead_code)
    )]
    whole: bool,
    /// The largest offset.
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    most: usize,
    /// The rows of `flat` as fp16 bits, for the fp16-arithmetic kernel
    /// (empty where the caller gave none: that kernel is then not used).
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    half: &'a [u16],
    /// `offset + TILE <= half.len()` for every offset, and stretches given.
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    half_whole: bool,
    /// Where the fp16 stretches end (see [`stretch_ends`]).
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    ends: &'a [usize],
}

impl<'a> Reads<'a> {
    /// Any offsets; their largest is found here.
    #[inline(always)]
    fn new(flat: &'a [f32], offsets: &'a [usize]) -> Self {
        let most = offsets.iter().fold(0, |m, &o| m.max(o));
        Self::with_most(flat, offsets, most)
    }

    /// The taps of a panel's list, whose largest offset the list keeps
    /// ([`Taps::most`]).
    #[inline(always)]
    fn of_list(flat: &'a [f32], list: &'a Taps) -> Self {
        let offsets = list.offsets.get(..list.n_taps).unwrap_or_default();
        Self::with_most(flat, offsets, list.most)
    }

    /// Offsets whose largest is `most`.
    #[inline(always)]
    fn with_most(flat: &'a [f32], offsets: &'a [usize], most: usize) -> Self {
        Reads {
            flat,
            offsets,
            whole: Self::fits(most, flat),
            #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
            most,
            #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
            half: &[],
            #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
            half_whole: false,
            #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
            ends: &[],
        }
    }

    /// Whether the fp16-arithmetic kernel can apply these reads (see
    /// [`Reads::with_half`]); never in builds without it.
    #[inline(always)]
    fn fp16(&self) -> bool {
        #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
        return self.half_whole;
        #[cfg(not(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16")))]
        false
    }

    /// These reads with the panel's rows also as fp16 bits, `half` (the
    /// first rows of `flat`, narrowed), and the ends of the fp16 stretches of
    /// the taps, where the fp16-arithmetic kernel is built: the full blocks
    /// whose offsets all have a tile in `half` use it where `ends` are given.
    #[inline(always)]
    #[cfg_attr(not(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16")), allow(unused_mut))]
    fn with_half(mut self, half: &'a [u16], ends: &'a [usize]) -> Self {
        #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
        {
            self.half_whole = !ends.is_empty() && self.most.checked_add(TILE).is_some_and(|end| end <= half.len());
            (self.half, self.ends) = (half, ends);
        }
        #[cfg(not(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16")))]
        let _ = (half, ends);
        self
    }

    /// Whether `most + TILE <= flat.len()`.
    #[inline(always)]
    fn fits(most: usize, flat: &[f32]) -> bool {
        most.checked_add(TILE).is_some_and(|end| end <= flat.len())
    }
}

/// Add `ws[t][o] * flat[offsets[t] + lane]` to `acc[o][lane]` for each tap
/// `t` of `reads` in order, the first `nb` channels and lanes `..n` (rounded
/// up to a whole vector: `flat` holds that many values after each offset, or
/// the tap is skipped), on `ISA`'s register kernel for a full block or one
/// channel where every offset has a whole tile after it, else on the portable
/// loop. `I` is the type the values of `flat` were
/// widened from (see [`fma_row`]).
#[inline(always)]
#[allow(unsafe_code)]
fn apply_taps<I: Element, W: Element, const ISA: u8>(
    acc: &mut [[f32; TILE]; OC_BLOCK],
    reads: &Reads,
    ws: &[[f32; OC_BLOCK]],
    nb: usize,
    n: usize,
) {
    match ISA {
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        // SAFETY: ISA is AVX512 only inside `run_image_avx512`, entered after
        // the CPU reported AVX-512F; `reads.whole` is the kernel's bound.
        AVX512 if nb == OC_BLOCK && reads.whole => unsafe { simd::block_avx512(acc, reads, ws, n) },
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        // SAFETY: ISA is AVX2 only inside `run_image_avx2`, entered after the
        // CPU reported AVX2; `reads.whole` is the kernel's bound.
        AVX2 if nb == OC_BLOCK && reads.whole => unsafe { simd::block_avx2(acc, reads, ws, n) },
        #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
        // SAFETY: this arm exists only in builds whose target enables NEON;
        // `reads.whole` is the kernel's bound.
        NEON if nb == OC_BLOCK && reads.whole => unsafe { simd::block_neon(acc, reads, ws, n) },
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        // SAFETY: as for `block_avx512`.
        AVX512 if nb == 1 && reads.whole => unsafe { simd::single_avx512(&mut acc[0], reads, ws, n) },
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        // SAFETY: as for `block_avx2`.
        AVX2 if nb == 1 && reads.whole => unsafe { simd::single_avx2(&mut acc[0], reads, ws, n) },
        #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
        // SAFETY: as for `block_neon`.
        NEON if nb == 1 && reads.whole => unsafe { simd::single_neon(&mut acc[0], reads, ws, n) },
        _ => {
            for (&off, w) in reads.offsets.iter().zip(ws) {
                let Some(v) = reads.flat.get(off..off + TILE).and_then(|v| <&[f32; TILE]>::try_from(v).ok()) else {
                    continue;
                };
                for (a, &wv) in acc.iter_mut().zip(w).take(nb) {
                    fma_row::<I, W, ISA>(a, v, wv, n);
                }
            }
        }
    }
}

mod depthwise;
#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
mod depthwise3x3;
#[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
mod fp16_arith;
#[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
mod fp16_depthwise;
mod phases;
mod pointwise;
#[cfg(any(all(feature = "std", target_arch = "x86_64"), all(target_arch = "aarch64", target_feature = "neon")))]
mod simd;
mod tap_order;
pub mod winograd;

#[cfg(test)]
mod tests;
