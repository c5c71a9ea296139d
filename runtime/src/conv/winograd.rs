//! 3x3 and 5x5 convolutions of stride 1 by Winograd's minimal filtering,
//! F(2x2, 3x3), F(4x4, 3x3) and F(2x2, 5x5): each 2x2 (4x4) block of output
//! pixels (a tile) is `A^T [(G g G^T) . (B^T d B)] A` for its 4x4 (6x6)
//! input patch `d`, 16 multiply-adds per input channel for 4 outputs instead
//! of the direct form's 36, 36 for 16 (direct 144), 36 for 4 (direct 100).
//! F(4x4, 3x3) and F(2x2, 5x5) evaluate at 0, 1, -1, 2, -2 and infinity and
//! share `B^T`; F(4x4, 3x3) serves the larger planes ([`Winograd::best_tile`]),
//! F(2x2, 5x5) the CGF blocks' 5x5 convolutions ([`crate::cgf`]) where it
//! pays off. F(2x2, 2x2), 3x3 input tiles at the points 0, 1 and infinity
//! (9 products for 4 outputs, direct 16), computes 2x2 convolutions: the
//! phases of the network's transposed convolutions.
//! A 3D convolution of kernel `[kd, 3, 3]` (the hourglass's 3x3x3) is the sum
//! over its `kd` depth taps of such 2D ones: each output slice's products take
//! the transformed patches of the `kd` input slices it reads as further taps
//! (input channel `kz * c_in + ci`), so its multiply-adds are 4/9 of the
//! direct form's too. A chunk of tiles goes through the output slices in
//! order and the work keeps the `kd` input slices last transformed, each in a
//! fixed slot (`iz % kd`): the next output slice transforms only the one
//! input slice it adds, a third of the input transforms of a 3x3x3 layer.
//!
//! The generator transforms the kernels (`U = G g G^T`, 16 values per output
//! channel, input channel and depth tap) at build time; the kernel transforms
//! the input patches of up to [`TILES`] tiles of one tile row (of several
//! whole tile rows where a row has at most half as many) into a work
//! buffer (`V = B^T d B`, only additions), multiplies them with the
//! transformed kernels on the same register kernels as the direct convolution
//! (one product per transformed position, the input channels of the depth
//! taps inside the input as its taps), keeps the 16 products of a block of
//! output channels, and sums them into the 2x2 outputs (`A^T M A`: additions).
//! Bias and activation follow, then the one rounding to the output type.
//!
//! The transforms work on a row's even and odd columns apart, so that a
//! tile's columns `2t..2t + 4` are elements `t` and `t + 1` of two arrays and
//! every loop runs over whole vectors of tiles: the input transform, the
//! output transform and the interleave of a tile's two output columns. At
//! 256x512 on one AVX-512 core (stop 35) that took the network's Winograd
//! convolutions from 99.5 to 77.1 ms (sums of per-step minima, 8 alternating
//! rounds); before, about 40 % of their samples outside the register kernel
//! went to scalar loops there.
//!
//! The additions are plain f32 operations in a fixed order and the products
//! fused multiply-adds in tap order on every path, so every SIMD path gives
//! the portable path's bits, and a tile's bits do not depend on the band of
//! rows it is computed in nor on how a tile row is cut into chunks: tiles
//! start at even rows and columns of each output slice. The results differ
//! from the direct form's in rounding only. With the runtime's feature
//! `fp16-arith` (FEAT_FP16 targets) the products of full channel blocks are
//! fp16 arithmetic instead (see `tiles`): the same bits for any split, but
//! not the portable path's.
//!
//! Weights: the blocked layout ([`super::blocked_start`]) with `P` = 16 (36)
//! kernel positions, the transformed position `e = 4 * i + j` (`6 * i + j`)
//! major: a block of `nb` output channels holds `[P][kd][c_in][nb]`.

use core::num::NonZeroUsize;
use core::ops::Range;

use super::{
    apply_half, apply_taps, load, store, zero_pad, Conv, Layout, Part, Reads, Run, WeightLayout, BASE_ISA, FP16_ARITH,
    OC_BLOCK, PANEL_TAPS, PORTABLE, TILE,
};
#[cfg(all(feature = "std", target_arch = "x86_64"))]
use super::{AVX2, AVX512};
use crate::parallel::{bands, run_each, Parallel, Planes, Rows, MAX_TASKS};
use crate::{Element, Error};

/// Tiles transformed and multiplied together: the lanes of
/// the products, two AVX-512 vectors (the register kernel's widest chunk),
/// four AVX2 ones, eight NEON ones. With 24 (three AVX2 vectors) AVX-512
/// computed 32 lanes for 24 and widened each panel's weights for fewer
/// tiles: at 256x512 on one AVX-512 core the Winograd convolutions took
/// 62.9 ms in all with 24, 48.8-50.2 ms with 32 (sums of per-step minima).
/// The output rows of a chunk (`2 * TILES` columns) fill one [`TILE`] line.
pub const TILES: usize = 32;
const _: () = assert!(2 * TILES <= TILE);
/// Positions of the transformed 4x4 tile of F(2x2, 3x3).
pub const POSITIONS: usize = 16;
/// Positions of the transformed 6x6 tile of F(2x2, 5x5).
pub const POSITIONS_5X5: usize = 36;
/// Positions of the transformed 3x3 tile of F(2x2, 2x2).
pub const POSITIONS_2X2: usize = 9;
/// Output channels (four blocks) from which [`Winograd::pays_off`] for a 2D
/// convolution.
pub const MIN_CHANNELS: usize = 32;
/// Output channels (two blocks) from which it pays off for a 3D one.
pub const MIN_CHANNELS_3D: usize = 16;
/// Output channels from which F(2x2, 2x2) pays off for a 2D convolution.
pub const MIN_CHANNELS_2X2: usize = 64;
/// Output pixels of a slice (16 tiles) from which F(2x2, 5x5) pays off.
pub const MIN_PIXELS_5X5: usize = 64;
/// Output pixels of a slice (32 tiles of 4x4, one chunk's lanes) from which
/// a 3x3 convolution that pays off by Winograd takes F(4x4, 3x3).
pub const MIN_PIXELS_4X4: usize = 16 * TILES;
/// Input columns the tiles of a 4x4 (6x6) transform read: 2 (4) past their 2.
const COLS: usize = 2 * TILES + 2;
/// Even (or odd) columns among them.
const HALF: usize = TILES + 1;
/// [`COLS`] of F(2x2, 5x5).
const COLS_5X5: usize = 2 * TILES + 4;
/// [`HALF`] of F(2x2, 5x5).
const HALF_5X5: usize = TILES + 2;
/// Input columns of each residue modulo 4 that the tiles of F(4x4, 3x3)
/// read: tile `t` reads columns `4t..4t + 6`.
const QUARTER: usize = TILES + 1;
/// The columns of a chunk's input rows for F(4x4, 3x3): [`QUARTER`] of each
/// residue (the last 2 of them past the tiles' `4 * TILES + 2`).
const COLS_4X4: usize = 4 * QUARTER;
/// Output columns of a chunk's rows: [`TILES`] tiles of up to 4 columns.
const LINE: usize = 4 * TILES;

/// A convolution [`Winograd::applies`] to, and the bands of output rows that
/// may be computed at once (each with its own work memory).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Winograd {
    /// The convolution (its weights transformed, see the module doc).
    pub conv: Conv,
    /// Bands of rows at once (at least 1): the work is
    /// [`Self::band_work_len`] times this.
    pub bands: usize,
    /// Output tile side: 2 (F(2x2, 3x3) or F(2x2, 5x5)) or, for a 3x3
    /// kernel, 4 (F(4x4, 3x3), see [`Self::best_tile`]).
    pub tile: usize,
}

impl Winograd {
    /// Whether the kernel computes `c`: 2D 2x2, 3x3 or 5x5, or 3D `[kd, 2,
    /// 2]`, `[kd, 3, 3]` or `[1, 5, 5]` (2x2: the phases of a transposed
    /// convolution, see the generator's lowering), stride and dilation 1,
    /// one group, padding less than the kernel on each side of a row or
    /// column and less than `kd` before the first slice, blocked weights.
    pub const fn applies(c: &Conv) -> bool {
        let k = c.kernel[1];
        c.kernel[0] >= 1
            && (k == 2 || k == 3 || (k == 5 && c.kernel[0] == 1))
            && c.kernel[2] == k
            && c.stride[0] == 1
            && c.stride[1] == 1
            && c.stride[2] == 1
            && c.dilation[0] == 1
            && c.dilation[1] == 1
            && c.dilation[2] == 1
            && c.groups == 1
            && c.pad[0] < c.kernel[0]
            && c.pad[1] < k
            && c.pad[2] < k
            && c.c_in > 0
            && c.c_out > 0
            && matches!(c.layout, WeightLayout::Blocked)
    }

    /// Whether F(2x2, 3x3) is worth it for `c` (which it must
    /// [`apply`](Self::applies) to): at least [`MIN_CHANNELS_3D`] output
    /// channels for a 3D convolution (`kd > 1`), [`MIN_CHANNELS`] for a 2D
    /// one. Each tile's input transform serves every output channel block, so
    /// with few blocks it costs about what the saved multiply-adds do, and the
    /// direct form then computes several rows per converted input row. Before
    /// stop 35's vector transforms, the hourglass's 3x3x3 convolutions
    /// 16 -> 16 at 24x32x64 took 4.0-4.2 ms direct and 4.5-4.8 ms so (one
    /// AVX-512 core, 256x512); with them, 10.9 and 8.8 ms each (scratch, a
    /// core shared with CI), the three in the network 43.5 against 30.7 ms. 2D
    /// ones keep the threshold of 32: CGI-Stereo has no 2D 3x3 convolution of
    /// stride 1 to fewer channels, so that case was not measured, and a pair
    /// of them left direct streams (`conv_pair`), the tensor between the two
    /// kept out of the arena.
    ///
    /// F(2x2, 5x5) (36 products for 100) pays off from [`MIN_CHANNELS`]
    /// output channels and [`MIN_PIXELS_5X5`] output pixels. Stop 43 timed
    /// the CGF's and AFV's 5x5 convolutions on one AVX2 core (Zen 3, minima
    /// of 15 runs of every level, direct against F(2x2, 5x5), one sitting;
    /// the README's Speed section has the ranges of all): 8 -> 8 at
    /// 64x128 0.67x; 16 -> 16 at 32x64 0.96x and at 48x156 0.87x; 32 -> 32
    /// at 16x32 1.35x and at 24x78 1.21x; 48 -> 48 at 8x16 1.63x and at
    /// 12x39 1.45x; but 32 -> 32 at 4x8 1.01x and 48 -> 48 at 2x4 0.47x,
    /// where most of each 6x6 tile lies in the padding.
    ///
    /// F(2x2, 2x2) (9 products for 16) computes the phases of the network's
    /// transposed convolutions (see the generator's lowering). It pays off
    /// for a 3D one from one channel block, for a 2D one from
    /// [`MIN_CHANNELS_2X2`]. Stop 45 timed the phase convolutions of the
    /// network's transposed ones at 256x512 on one AVX2 core (minima of 9
    /// runs, 5 for the larger, one sitting), against the direct form of the
    /// same phases: 3D 32 -> 16 (128 phase channels) 7.80 -> 6.60 ms, 48 ->
    /// 32 (256) 3.76 -> 2.39, 16 -> 1 (8) 3.77 -> 2.95; 2D 192 -> 32 (128)
    /// 2.10 -> 1.57, 160 -> 96 (384) 1.59 -> 0.97, 32 -> 32 (128) 4.83 ->
    /// 3.52, 64 -> 24 (96) 1.98 -> 1.41; but 64 -> 9 (36, the superpixel
    /// head) 12.61 -> 20.74, and 128 -> 9 40.5 -> 56.0.
    pub const fn pays_off(c: &Conv) -> bool {
        if c.kernel[1] == 2 {
            return c.c_out >= if c.kernel[0] > 1 { OC_BLOCK } else { MIN_CHANNELS_2X2 };
        }
        if c.kernel[1] == 5 {
            return c.c_out >= MIN_CHANNELS && c.output[1] * c.output[2] >= MIN_PIXELS_5X5;
        }
        c.c_out >= if c.kernel[0] > 1 { MIN_CHANNELS_3D } else { MIN_CHANNELS }
    }

    /// Whether the tile side is one the kernel has for this kernel size: 2,
    /// or 4 for a 3x3 kernel.
    pub const fn tile_fits(&self) -> bool {
        self.tile == 2 || (self.tile == 4 && self.conv.kernel[1] == 3)
    }

    /// The output tile side for `c` (which it must [`apply`](Self::applies)
    /// to and [`pay off`](Self::pays_off) for): 4, F(4x4, 3x3), for a 3x3
    /// kernel whose output slices have at least [`MIN_PIXELS_4X4`] pixels,
    /// else 2. A 6x6 tile of 4x4 outputs takes 36 products for 16 outputs per
    /// input channel (F(2x2, 3x3): 16 for 4), and its transforms cost about
    /// as much per output, but a slice of fewer than 32 such tiles leaves
    /// lanes of the register kernels empty. Stop 45 timed the network's
    /// shapes on one AVX2 core (Zen 3, minima of 9-30 runs, F(2x2, 3x3)
    /// against F(4x4, 3x3), one sitting): 64 -> 64 at 128x256 1.51x, 48 ->
    /// 48 at 64x128 1.52x, 96 -> 48 at 64x128 1.42x, 32 -> 32 at 128x256
    /// 1.35x, 192 -> 192 at 16x32 1.33x, 3x3x3 16 -> 16 at 24x32x64 1.35x and
    /// 32 -> 32 at 12x16x32 1.25x; at 512 pixels 48 -> 48 (16x32) 1.13x, 64
    /// -> 64 1.03x; below it, 192 -> 192 and 64 -> 64 at 8x16 0.72x and
    /// 0.71x, 3x3x3 16 -> 16 at 24x8x16 0.71x, 32 -> 32 at 12x4x8 0.39x.
    pub const fn best_tile(c: &Conv) -> usize {
        if c.kernel[1] == 3 && c.output[1] * c.output[2] >= MIN_PIXELS_4X4 {
            4
        } else {
            2
        }
    }

    /// Taps of one transformed position's product: the input channels of
    /// every depth tap, `kd * c_in`.
    pub const fn taps(&self) -> usize {
        self.conv.kernel[0] * self.conv.c_in
    }

    /// Transformed positions: [`POSITIONS`] for F(2x2, 3x3),
    /// [`POSITIONS_5X5`] (6x6 input tiles) for F(2x2, 5x5) and F(4x4, 3x3),
    /// [`POSITIONS_2X2`] for F(2x2, 2x2).
    pub const fn positions(&self) -> usize {
        if self.conv.kernel[1] == 2 {
            POSITIONS_2X2
        } else if self.conv.kernel[1] == 5 || self.tile == 4 {
            POSITIONS_5X5
        } else {
            POSITIONS
        }
    }

    /// Weight elements: [`Self::positions`] per output channel and tap.
    pub const fn w_len(&self) -> usize {
        self.positions() * self.taps() * self.conv.c_out
    }

    /// f32 work elements of one band: the transformed input of [`TILES`]
    /// tiles of every tap, plus the tail the register kernels may read past
    /// the last row.
    pub const fn band_work_len(&self) -> usize {
        self.positions() * self.taps() * TILES + TILE
    }

    /// f32 work elements for [`Self::bands`] bands.
    pub const fn work_len(&self) -> usize {
        self.band_work_len() * if self.bands > 1 { self.bands } else { 1 }
    }

    /// Whether [`winograd_par`] splits the output over `tasks` tasks by
    /// channel blocks rather than by rows: where the chunks of tiles (see
    /// [`rows_per_chunk`]) number fewer than two per task and there is a
    /// channel block for every task. Each task of a row split computes every
    /// chunk its rows touch, whole, so a plane of one or two chunks (the
    /// 192 -> 192 3x3 at 16x32, whose four tile rows are one chunk, or the
    /// phases of the 160 -> 96 transposed convolution at 9x17 output, two
    /// chunks of three and two tile rows) was computed about twice on two
    /// threads, and ran slower than on one (stop 49: 2.41 -> 3.48 ms). By
    /// channels, each task transforms the whole input, multiplies it with
    /// its own blocks' weights and stores their planes.
    pub const fn split_by_channels(&self, tasks: usize) -> bool {
        let (c, s) = (&self.conv, if self.tile > 0 { self.tile } else { 1 });
        let tiles_x = c.output[2].div_ceil(s);
        let per_chunk = rows_per_chunk(tiles_x).get();
        let per_row = tiles_x.div_ceil(chunk_width(tiles_x).get());
        let chunks = c.output[0] * c.output[1].div_ceil(s).div_ceil(per_chunk) * per_row;
        tasks > 1 && chunks < 2 * tasks && c.c_out.div_ceil(OC_BLOCK) >= tasks
    }

    /// Multiply-accumulates of the direct form (the figure `totals:` and the
    /// benchmarks count; the kernel performs 4/9 of them).
    pub const fn macs(&self) -> usize {
        self.conv.macs(false)
    }

    /// True when the kernel applies and the slice lengths match.
    pub const fn check(&self, x_len: usize, w_len: usize, b_len: usize, y_len: usize, work_len: usize) -> bool {
        Self::applies(&self.conv)
            && self.tile_fits()
            && self.conv.check(x_len, self.conv.w_len(), b_len, y_len)
            && w_len == self.w_len()
            && work_len == self.work_len()
    }
}

/// `y = act(conv(x, w) + b)` by Winograd's minimal filtering (the form
/// `p.tile` and the kernel size name), its output rows split over up to
/// [`Winograd::bands`] of `par`'s tasks; the bits are the same for any split.
pub fn winograd_par<Q: Parallel + ?Sized, I: Element, W: Element, O: Element>(
    par: &Q,
    p: &Winograd,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut [O],
    work: &mut [f32],
) -> Result<(), Error> {
    let ok = p.check(x.len(), w.len(), b.map_or(0, <[f32]>::len), y.len(), work.len());
    crate::error::ensure(ok, "winograd")?;
    let bad = Error::Shape { kernel: "winograd" };
    let c = &p.conv;
    let (xn, yn) = (c.x_len() / c.batch.max(1), c.y_len() / c.batch.max(1));
    // Output rows `oz * oh + oy` of every slice, split into bands.
    let (rows, width) = (c.output[0] * c.output[1], c.output[2]);
    let band_len = p.band_work_len();
    let tile_rows = c.output[0] * c.output[1].div_ceil(p.tile.max(1));
    let tasks = par.tasks().clamp(1, MAX_TASKS).min(p.bands.max(1));
    let by_channels = p.split_by_channels(tasks);
    let tasks = if by_channels { tasks } else { tasks.min(tile_rows) };
    let blocks = c.c_out.div_ceil(OC_BLOCK);
    for n in 0..c.batch {
        let xs = x.get(n * xn..(n + 1) * xn).ok_or(bad)?;
        let ys = y.get_mut(n * yn..(n + 1) * yn).ok_or(bad)?;
        if tasks <= 1 {
            let mine = work.get_mut(..band_len).ok_or(bad)?;
            band(
                p,
                xs,
                w,
                b,
                &mut Planes::new(ys, 0, rows, width),
                Part { channels: 0..c.c_out, rows: 0..rows },
                mine,
            )?;
            continue;
        }
        let mut results = [Ok(()); MAX_TASKS];
        if by_channels {
            // Whole channel blocks per task, each task's planes one slice.
            let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
            let (mut rest, mut work) = (ys, &mut work[..]);
            for (t, result) in results.iter_mut().enumerate().take(tasks) {
                let first = |t: usize| (t * blocks / tasks * OC_BLOCK).min(c.c_out);
                let channels = first(t)..if t + 1 == tasks { c.c_out } else { first(t + 1) };
                let (planes, tail) = rest.split_at_mut_checked(channels.len() * rows * width).ok_or(bad)?;
                let (mine, more) = work.split_at_mut_checked(band_len).ok_or(bad)?;
                (rest, work) = (tail, more);
                let job = move || {
                    let mut out = Planes::new(planes, channels.start, rows, width);
                    *result = band(p, xs, w, b, &mut out, Part { channels: channels.clone(), rows: 0..rows }, mine);
                };
                if jobs.push(job).is_err() {
                    return Err(bad);
                }
            }
            run_each(par, &mut jobs);
        } else {
            let mut parts = bands(ys, c.c_out, rows, width, tasks).ok_or(bad)?;
            let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
            let mut rest = &mut work[..];
            for (part, result) in parts.iter_mut().zip(results.iter_mut()) {
                let (mine, tail) = rest.split_at_mut_checked(band_len).ok_or(bad)?;
                rest = tail;
                let range = part.range();
                let job =
                    move || *result = band(p, xs, w, b, part, Part { channels: 0..c.c_out, rows: range.clone() }, mine);
                if jobs.push(job).is_err() {
                    return Err(bad);
                }
            }
            run_each(par, &mut jobs);
        }
        results.iter().try_for_each(|r| *r)?;
    }
    Ok(())
}

/// The output channels and rows of `part` (channels from a multiple of
/// [`OC_BLOCK`]) of one image, by F(2x2, 2x2), F(2x2, 3x3), F(4x4, 3x3) or
/// F(2x2, 5x5) as the kernel's size and the tile side say.
fn band<I: Element, W: Element, O: Element, R: Rows<O>>(
    k: &Winograd,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
    work: &mut [f32],
) -> Result<(), Error> {
    let p = &k.conv;
    if p.kernel[1] == 5 {
        band_on::<I, W, O, R, 2, 6, POSITIONS_5X5, HALF_5X5, COLS_5X5>(p, x, w, b, y, part, work)
    } else if p.kernel[1] == 2 {
        band_on::<I, W, O, R, 2, 3, POSITIONS_2X2, HALF, COLS>(p, x, w, b, y, part, work)
    } else if k.tile == 4 {
        band_on::<I, W, O, R, 4, 6, POSITIONS_5X5, QUARTER, COLS_4X4>(p, x, w, b, y, part, work)
    } else {
        band_on::<I, W, O, R, 2, 4, POSITIONS, HALF, COLS>(p, x, w, b, y, part, work)
    }
}

/// [`tiles`] on the widest SIMD the CPU has (chosen as for the direct
/// convolution). Each tile size is its own function per instruction set:
/// with both inlined into one, the 3D 3x3x3 16 -> 16 at 24x32x64 took
/// 9.1-10.6 ms against 5.9-9.8 before F(2x2, 5x5) came in (one AVX2 core,
/// stop 43, alternating runs). Never inlined, so that the stack frame of a
/// call holds only its own size's work arrays: inlined into [`band`], both
/// sizes' arrays shared one frame, and the bare-metal aarch64 image's stack
/// use went from 46,624 to 87,104 bytes.
#[allow(unsafe_code)]
#[inline(never)]
fn band_on<
    I: Element,
    W: Element,
    O: Element,
    R: Rows<O>,
    const S: usize,
    const A: usize,
    const P: usize,
    const H: usize,
    const C: usize,
>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
    work: &mut [f32],
) -> Result<(), Error> {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    {
        let f16c = std::is_x86_feature_detected!("f16c");
        if f16c && std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU reports AVX-512F and F16C, the features the function enables.
            return unsafe { band_avx512::<I, W, O, R, S, A, P, H, C>(p, x, w, b, y, part, work) };
        }
        if f16c && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU reports AVX2, FMA and F16C, the features the function enables.
            return unsafe { band_avx2::<I, W, O, R, S, A, P, H, C>(p, x, w, b, y, part, work) };
        }
    }
    tiles::<I, W, O, R, BASE_ISA, S, A, P, H, C>(p, x, w, b, y, part, work)
}

/// [`tiles`] compiled for AVX-512F.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f,f16c")]
fn band_avx512<
    I: Element,
    W: Element,
    O: Element,
    R: Rows<O>,
    const S: usize,
    const A: usize,
    const P: usize,
    const H: usize,
    const C: usize,
>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
    work: &mut [f32],
) -> Result<(), Error> {
    tiles::<I, W, O, R, AVX512, S, A, P, H, C>(p, x, w, b, y, part, work)
}

/// [`tiles`] compiled for AVX2.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma,f16c")]
fn band_avx2<
    I: Element,
    W: Element,
    O: Element,
    R: Rows<O>,
    const S: usize,
    const A: usize,
    const P: usize,
    const H: usize,
    const C: usize,
>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
    work: &mut [f32],
) -> Result<(), Error> {
    tiles::<I, W, O, R, AVX2, S, A, P, H, C>(p, x, w, b, y, part, work)
}

/// The tile rows that cover `part`'s output rows (`oz * oh + oy`), in chunks of
/// up to [`TILES`] tiles (part of a tile row, or whole tile rows where they
/// are narrow, see [`rows_per_chunk`]), each chunk through the output slices
/// that hold any of its rows, in order:
/// transform the input slices the slice's depth taps read that the previous
/// slice did not, then per block of `part`'s output channels multiply, gather
/// the outputs and store the rows inside `part`.
///
/// Tiles of `S x S` output pixels and `A x A` input pixels (`S, A` = 2, 4
/// for F(2x2, 3x3), 4, 6 for F(4x4, 3x3), 2, 6 for F(2x2, 5x5)), `P = A * A`
/// transformed positions, rows of `C` input columns (`H` of each residue
/// modulo `S`) per chunk.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn tiles<
    I: Element,
    W: Element,
    O: Element,
    R: Rows<O>,
    const ISA: u8,
    const S: usize,
    const A: usize,
    const P: usize,
    const H: usize,
    const C: usize,
>(
    p: &Conv,
    x: &[I],
    w: &[W],
    b: Option<&[f32]>,
    y: &mut R,
    part: Part,
    work: &mut [f32],
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "winograd" };
    let Part { channels, rows } = part;
    let [id, _, _] = p.input;
    let [od, oh, ow] = p.output;
    let kd = p.kernel[0];
    // A divisor without a panic path (the no_std images link no panic).
    let depth = NonZeroUsize::new(kd).ok_or(bad)?;
    let taps = kd * p.c_in;
    let tiles_x = ow.div_ceil(S);
    // Narrow rows: a chunk holds whole tile rows, as many as fit, so that
    // each weight widened serves up to TILES tiles (and the register kernels
    // keep their widest chunk of lanes).
    let per_chunk = rows_per_chunk(tiles_x);
    let chunk = chunk_width(tiles_x);
    let lay = Layout { layout: WeightLayout::Blocked, transposed: false, cin_g: taps, cout_g: p.c_out, ksize: P };
    let mut ws = [[0f32; OC_BLOCK]; PANEL_TAPS];
    // Where each tap of a panel reads its transformed input, from the first
    // row of its position.
    let mut offsets = [0usize; PANEL_TAPS];
    // The products of one channel block, by transformed position.
    let mut products = [[[0f32; TILE]; OC_BLOCK]; P];
    let slices = rows.start / oh.max(1)..rows.end.div_ceil(oh.max(1)).min(od);
    // The tile rows of slice `oz` that hold output rows inside `rows`.
    let tile_rows = |oz: usize| {
        let first = oz * oh;
        (rows.start.max(first) - first) / S..(rows.end.min(first + oh) - first).div_ceil(S)
    };
    let all_rows = oh.div_ceil(S);
    // The products in fp16 arithmetic (feature `fp16-arith`, NEON) where
    // every block of the part is full: the transformed input is narrowed in
    // place as it is computed, and the weights are read as stored.
    let half = FP16_ARITH
        && ISA != PORTABLE
        && channels.start.is_multiple_of(OC_BLOCK)
        && channels.len().is_multiple_of(OC_BLOCK);
    for ty0 in (0..all_rows).step_by(per_chunk.get()) {
        // Tile rows ty0..ty0 + k, each in lanes `j * n..` of the chunk.
        let k = per_chunk.get().min(all_rows - ty0);
        for tx0 in (0..tiles_x).step_by(chunk.get()) {
            let n = chunk.get().min(tiles_x - tx0);
            // Lanes each tile row's transform writes: a whole chunk where it
            // is one tile row (loops of fixed length), else its own tiles.
            let count = if k > 1 { n } else { TILES };
            // The input slices whose transform the work holds: slice `iz`
            // at taps `(iz % kd) * c_in..`, so that consecutive output
            // slices transform only the one input slice they add.
            let mut held = 0..0;
            let overlaps = |oz: &usize| {
                let t = tile_rows(*oz);
                t.start < ty0 + k && ty0 < t.end
            };
            for oz in slices.clone().filter(overlaps) {
                // The depth taps that read an input slice (none: the bias alone).
                let inside = |k: &usize| (oz + k).checked_sub(p.pad[0]).is_some_and(|iz| iz < id);
                let k0 = (0..kd).find(inside).unwrap_or(kd);
                let k1 = (0..kd).rfind(inside).map_or(k0, |k| k + 1);
                let needed = (oz + k0).saturating_sub(p.pad[0])..(oz + k1).saturating_sub(p.pad[0]);
                for iz in needed.clone().filter(|iz| !held.contains(iz)) {
                    for j in 0..k {
                        let tiles = (ty0 + j, tx0, n, j * n, count);
                        let tap0 = iz % depth * p.c_in;
                        transform_input::<I, ISA, S, A, H, C>(p, x, (iz, tap0), tiles, work)?;
                        if half {
                            narrow_work(work, (P, taps), (tap0, p.c_in), j * n..j * n + count.min(TILES));
                        }
                    }
                }
                held = needed;
                // Depth tap k reads slot (base + k) mod kd: the taps before
                // `wrap` sit `base` slots on, the others `kd - base` back.
                let base = (oz + kd - p.pad[0] % depth) % depth;
                let (shift, wrap) = (base * p.c_in, (kd - base) * p.c_in);
                let used = k0 * p.c_in..k1 * p.c_in;
                for ob in channels.clone().step_by(OC_BLOCK) {
                    let nb = OC_BLOCK.min(channels.end - ob);
                    for acc in products.iter_mut() {
                        for a in acc.iter_mut().take(nb) {
                            a.iter_mut().take(TILES).for_each(|v| *v = 0.0);
                        }
                    }
                    // Each panel's offsets serve all P positions.
                    for t0 in used.clone().step_by(PANEL_TAPS) {
                        let len = PANEL_TAPS.min(used.end - t0);
                        // In fp16, a row of `TILES` f32 holds its fp16 values in its
                        // first half: u16 index `2 * row` on.
                        let scale = if half { 2 } else { 1 };
                        // The largest offset, the same for every position's reads.
                        let mut most = 0;
                        for (t, o) in (t0..).zip(offsets.iter_mut().take(len)) {
                            *o = scale * if t < wrap { (t + shift) * TILES } else { (t - wrap) * TILES };
                            most = most.max(*o);
                        }
                        let offsets = &offsets[..len];
                        if half {
                            let reads = (as_half(work), offsets, most);
                            half_products(&lay, w, (ob, t0), reads, &mut products[..], k * n)?;
                            continue;
                        }
                        for (e, acc) in products.iter_mut().enumerate() {
                            let run = Run { first: 0, len, linear: e * taps + t0 };
                            lay.widen_taps::<W, ISA>(w, (0, ob, nb), &[run], &mut ws[..len]);
                            let panel = work.get(e * taps * TILES..).unwrap_or_default();
                            apply_taps::<f32, W, ISA>(
                                acc,
                                &Reads::with_most(panel, offsets, most),
                                &ws[..len],
                                nb,
                                k * n,
                            );
                        }
                    }
                    store_tiles::<O, R, ISA, S>(p, &products[..], b, y, (ob, nb), (oz, ty0, k, tx0, n), &rows)?;
                }
            }
        }
    }
    Ok(())
}

/// One panel of taps `t0..` (input channels of the depth taps) of every
/// transformed position's products of the full block `ob`, in fp16
/// arithmetic: `panels` is the work as u16 values, its rows narrowed in
/// place ([`narrow_work`]), `offsets` the panel's rows in it (from position
/// 0's, the largest `most`), and the weights are read as stored (fp16,
/// blocked layout: one run of `OC_BLOCK` per tap).
#[inline(always)]
fn half_products<W: Element>(
    lay: &Layout,
    w: &[W],
    (ob, t0): (usize, usize),
    (panels, offsets, most): (&[u16], &[usize], usize),
    products: &mut [[[f32; TILE]; OC_BLOCK]],
    lanes: usize,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "winograd" };
    let bits = W::f16_bits(w).ok_or(bad)?;
    let (base, per_tap) = lay.block(0, ob);
    let len = offsets.len();
    if per_tap != OC_BLOCK {
        return Err(bad);
    }
    // One stretch end: the panel's taps, summed in stretches of at most
    // `fp16_arith::STRETCH`.
    let ends = [len];
    for (e, acc) in products.iter_mut().enumerate() {
        let start = base + (e * lay.cin_g + t0) * OC_BLOCK;
        let ws = bits.get(start..start + len * OC_BLOCK).ok_or(bad)?.as_chunks::<OC_BLOCK>().0;
        let panel = panels.get(2 * e * lay.cin_g * TILES..).unwrap_or_default();
        let reads = Reads::with_most(&[], offsets, most).with_half(panel, &ends);
        if !reads.fp16() {
            return Err(bad);
        }
        apply_half(acc, &reads, ws, lanes);
    }
    Ok(())
}

/// Narrow in place ([`crate::f16neon::narrow_in_place`]) lanes `lanes` of
/// the rows of taps `tap0..tap0 + c_in` of each of the `positions`
/// transformed positions (of `taps` taps each), where the fp16 products are
/// built; nothing in other builds.
#[inline(always)]
fn narrow_work(work: &mut [f32], (positions, taps): (usize, usize), (tap0, c_in): (usize, usize), lanes: Range<usize>) {
    #[cfg(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16"))]
    for e in 0..positions {
        let first = (e * taps + tap0) * TILES;
        for row in (first..first + c_in * TILES).step_by(TILES) {
            crate::f16neon::narrow_in_place(work, row, lanes.clone());
        }
    }
    #[cfg(not(all(feature = "fp16-arith", target_arch = "aarch64", target_feature = "fp16")))]
    let _ = (work, positions, taps, tap0, c_in, lanes);
}

/// The work's memory as u16 values, twice as many: the rows that
/// [`narrow_work`] narrowed hold their fp16 values in their first half.
#[inline(always)]
#[allow(unsafe_code)]
fn as_half(work: &[f32]) -> &[u16] {
    // SAFETY: the pointer and the byte length (`4 * work.len()`) are
    // `work`'s, u16's alignment divides f32's, every bit pattern is a valid
    // u16, and the shared borrow of `work` is held for the result's lifetime.
    unsafe { core::slice::from_raw_parts(work.as_ptr().cast::<u16>(), 2 * work.len()) }
}

/// Tiles of one tile row of `tiles_x` in a chunk: the whole row where a chunk
/// holds several ([`rows_per_chunk`]), else [`chunk_tiles`].
const fn chunk_width(tiles_x: usize) -> NonZeroUsize {
    match NonZeroUsize::new(tiles_x) {
        Some(row) if rows_per_chunk(tiles_x).get() > 1 => row,
        _ => chunk_tiles(tiles_x),
    }
}

/// Whole tile rows of `tiles_x` tiles per chunk: as many as [`TILES`] holds
/// where that is two or more, else 1 (the row is cut by [`chunk_tiles`]).
const fn rows_per_chunk(tiles_x: usize) -> NonZeroUsize {
    let rows = if tiles_x > 0 && 2 * tiles_x <= TILES { TILES / tiles_x } else { 1 };
    match NonZeroUsize::new(rows) {
        Some(n) => n,
        None => NonZeroUsize::MIN,
    }
}

/// Tiles per chunk of a tile row of `tiles_x`: as many chunks as [`TILES`]
/// needs, of equal size rounded up to whole 8-lane vectors (40 tiles go as
/// 24 + 16, not 32 + 8, whose second chunk would keep the register kernels at
/// one vector of lanes). Not zero, so that the loop's `step_by` cannot
/// panic (the no_std images link no panic).
const fn chunk_tiles(tiles_x: usize) -> NonZeroUsize {
    let chunks = tiles_x.div_ceil(TILES);
    let even = if chunks > 0 { tiles_x.div_ceil(chunks) } else { TILES };
    let up = even.next_multiple_of(8);
    match NonZeroUsize::new(if up < TILES { up } else { TILES }) {
        Some(n) => n,
        None => NonZeroUsize::MIN,
    }
}

/// `V = B^T d B` of every input channel of input slice `iz` for tiles
/// `tx0..tx0 + n` of tile row `ty`, into lanes `lane0..lane0 + count` of
/// `v[(e * taps + tap0 + ci) * TILES..]` (`taps` the kernel's taps per
/// position, `e = A * i + j` the transformed position of an `A x A` tile
/// whose output is `S x S`), tile `tx0 + t` in lane `lane0 + t`; input
/// outside the image is 0. Lanes past the `n` tiles (`count > n`) get values
/// of stale input.
#[inline(always)]
fn transform_input<I: Element, const ISA: u8, const S: usize, const A: usize, const H: usize, const C: usize>(
    p: &Conv,
    x: &[I],
    (iz, tap0): (usize, usize),
    (ty, tx0, n, lane0, count): (usize, usize, usize, usize, usize),
    v: &mut [f32],
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "winograd" };
    let [id, ih, iw] = p.input;
    let taps = p.kernel[0] * p.c_in;
    let cols = S * n + A - S;
    let c0 = (S * tx0) as isize - p.pad[2] as isize;
    // The input columns inside the image, and where they go in a row of `d`.
    let lo = c0.max(0) as usize;
    let hi = ((c0 + cols as isize).max(0) as usize).min(iw);
    let at = (lo as isize - c0) as usize;
    let mut d = [[0f32; C]; A];
    // The rows of `d`, then of `B^T d`, each split into its columns of each
    // residue modulo `S` (even and odd ones for `S` = 2).
    let mut split = [[[0f32; H]; A]; S];
    let mut bt = [[[0f32; H]; A]; S];
    for ci in 0..p.c_in {
        for (k, row) in d.iter_mut().enumerate() {
            let iy = (S * ty + k) as isize - p.pad[1] as isize;
            if iy < 0 || iy as usize >= ih || lo >= hi || iz >= id {
                row.iter_mut().take(cols).for_each(|v| *v = 0.0);
                continue;
            }
            let start = ((ci * id + iz) * ih + iy as usize) * iw;
            let src = x.get(start + lo..start + hi).ok_or(bad)?;
            // Only the padding columns are zeroed, not the row (in the
            // Cortex-A76 image about 73,000 calls of memset per inference;
            // memset 10.1 -> 6.5 M instructions); the head before the load,
            // whose lanes its fixed-size store may reach, the tail after.
            let end = at + (hi - lo);
            zero_pad(row, 0, at);
            load::<I, ISA>(src, row.get_mut(at..end).ok_or(bad)?);
            zero_pad(row, end, cols.saturating_sub(end));
        }
        // Every column of the work arrays is computed, also those past the
        // chunk's (from stale input): the loops then have fixed lengths and
        // vectorise, and no product of those columns is stored.
        deinterleave(&d, &mut split);
        for (part, out) in split.iter().zip(bt.iter_mut()) {
            transform_rows(part, out);
        }
        // Then B: tile t reads columns S t..S t + A of each row, that is
        // column t + c / S of residue c % S for its column c.
        let count = count.min(TILES);
        for i in 0..A {
            let row = |j: usize| ((A * i + j) * taps + tap0 + ci) * TILES + lane0;
            let span = |j: usize| row(j)..row(j) + count;
            let residue = |r: usize| bt.get(r).and_then(|b| b.get(i)).map_or(&[][..], |b| &b[..]);
            if S == 4 {
                // Columns 4t..4t + 6: a0..a3 of the four residues, a4 and a5
                // of residues 0 and 1 one on.
                let (q0, q1, q2, q3) = (residue(0), residue(1), residue(2), residue(3));
                let cols = [&q0[..count], &q1[..count], &q2[..count], &q3[..count], &q0[1..], &q1[1..]];
                transform_cols6(cols, v, row, count, taps * TILES)?;
                continue;
            }
            let (e, o) = (residue(0), residue(1));
            let (e0, e1, o0, o1) = (&e[..count], &e[1..], &o[..count], &o[1..]);
            if A == 3 {
                // Columns 2t..2t + 3: a0 = e0, a1 = o0, a2 = e1.
                v.get_mut(span(0)).ok_or(bad)?.iter_mut().zip(e0.iter().zip(o0)).for_each(|(v, (a0, a1))| *v = a0 - a1);
                v.get_mut(span(1)).ok_or(bad)?.iter_mut().zip(o0).for_each(|(v, a1)| *v = *a1);
                v.get_mut(span(2)).ok_or(bad)?.iter_mut().zip(e1.iter().zip(o0)).for_each(|(v, (a2, a1))| *v = a2 - a1);
                continue;
            }
            if A == 4 {
                v.get_mut(span(0)).ok_or(bad)?.iter_mut().zip(e0.iter().zip(e1)).for_each(|(v, (a0, a2))| *v = a0 - a2);
                v.get_mut(span(1)).ok_or(bad)?.iter_mut().zip(o0.iter().zip(e1)).for_each(|(v, (a1, a2))| *v = a1 + a2);
                v.get_mut(span(2)).ok_or(bad)?.iter_mut().zip(o0.iter().zip(e1)).for_each(|(v, (a1, a2))| *v = a2 - a1);
                v.get_mut(span(3)).ok_or(bad)?.iter_mut().zip(o0.iter().zip(o1)).for_each(|(v, (a1, a3))| *v = a1 - a3);
                continue;
            }
            // Columns 2t..2t + 6: a0 = e0, a1 = o0, a2 = e1, a3 = o1, a4 = e2, a5 = o2.
            transform_cols6([e0, o0, e1, o1, &e[2..], &o[2..]], v, row, count, taps * TILES)?;
        }
    }
    Ok(())
}

/// The rows of `d` split by column residue modulo `S`: `parts[r][k][t]` is
/// `d[k][S * t + r]`.
#[inline(always)]
fn deinterleave<const S: usize, const A: usize, const H: usize, const C: usize>(
    d: &[[f32; C]; A],
    parts: &mut [[[f32; H]; A]; S],
) {
    if let [p0, p1, p2, p3] = parts.as_mut_slice() {
        for (k, row) in d.iter().enumerate() {
            let (Some(a), Some(b), Some(c), Some(e)) = (p0.get_mut(k), p1.get_mut(k), p2.get_mut(k), p3.get_mut(k))
            else {
                continue;
            };
            let outs = a.iter_mut().zip(b.iter_mut()).zip(c.iter_mut().zip(e.iter_mut()));
            for (((a, b), (c, e)), q) in outs.zip(row.as_chunks::<4>().0) {
                (*a, *b, *c, *e) = (q[0], q[1], q[2], q[3]);
            }
        }
    } else if let [even, odd] = parts.as_mut_slice() {
        for ((row, e), o) in d.iter().zip(even.iter_mut()).zip(odd.iter_mut()) {
            for ((pair, e), o) in row.as_chunks::<2>().0.iter().zip(e.iter_mut()).zip(o.iter_mut()) {
                (*e, *o) = (pair[0], pair[1]);
            }
        }
    }
}

/// `B` of a 6x6 tile on one row `i` of `B^T d`: `a[c]` holds column `c` of
/// each of the `count` tiles; `row(j)` is where transformed position `6 i +
/// j` of the first tile goes in `v`, the rows `stride` apart.
#[inline(always)]
fn transform_cols6(
    [a0, a1, a2, a3, a4, a5]: [&[f32]; 6],
    v: &mut [f32],
    row: impl Fn(usize) -> usize,
    count: usize,
    stride: usize,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "winograd" };
    let ends = a0.iter().zip(a2).zip(a4);
    for (v, ((a0, a2), a4)) in v.get_mut(row(0)..row(0) + count).ok_or(bad)?.iter_mut().zip(ends) {
        *v = bt6_first(*a0, *a2, *a4);
    }
    // Rows 1 to 4 in one pass, which shares their terms: the four rows of
    // `v`, `stride` apart.
    let four = v.get_mut(row(1)..row(4) + count).ok_or(bad)?;
    let (v1, rest) = four.split_at_mut_checked(stride).ok_or(bad)?;
    let (v2, rest) = rest.split_at_mut_checked(stride).ok_or(bad)?;
    let (v3, v4) = rest.split_at_mut_checked(stride).ok_or(bad)?;
    let outs = v1.iter_mut().zip(v2.iter_mut()).zip(v3.iter_mut().zip(v4.iter_mut()));
    let inner = a1.iter().zip(a2).zip(a3.iter().zip(a4));
    for (((v1, v2), (v3, v4)), ((a1, a2), (a3, a4))) in outs.take(count).zip(inner) {
        [*v1, *v2, *v3, *v4] = bt6_inner([*a1, *a2, *a3, *a4]);
    }
    for (v, ((a1, a3), a5)) in v.get_mut(row(5)..row(5) + count).ok_or(bad)?.iter_mut().zip(a1.iter().zip(a3).zip(a5)) {
        *v = bt6_first(*a1, *a3, *a5);
    }
    Ok(())
}

/// Row 0 of `B^T` for a 6x6 tile, `4 a0 - 5 a2 + a4` (row 5 is the same of
/// `a1, a3, a5`).
#[inline(always)]
fn bt6_first(a0: f32, a2: f32, a4: f32) -> f32 {
    4.0 * a0 - 5.0 * a2 + a4
}

/// Rows 1 to 4 of `B^T` for a 6x6 tile, of `a1..=a4`:
/// `(a4 - 4 a2) ± (a3 - 4 a1)` and `(a4 - a2) ± 2 (a3 - a1)`.
#[inline(always)]
fn bt6_inner([a1, a2, a3, a4]: [f32; 4]) -> [f32; 4] {
    let (p, q) = (a4 - 4.0 * a2, a3 - 4.0 * a1);
    let (r, s) = (a4 - a2, 2.0 * (a3 - a1));
    [p + q, p - q, r + s, r - s]
}

/// `B^T d` of the `A` rows `d`, column by column. For a 3x3 tile: rows
/// d0 - d1, d1, d2 - d1; for a 4x4 one: d0 - d2, d1 + d2, d2 - d1, d1 - d3;
/// for a 6x6 one, [`bt6_first`] and [`bt6_inner`].
#[inline(always)]
fn transform_rows<const A: usize, const H: usize>(d: &[[f32; H]; A], s: &mut [[f32; H]; A]) {
    match (d.as_slice(), s.as_mut_slice()) {
        ([d0, d1, d2], [s0, s1, s2]) => {
            let outs = s0.iter_mut().zip(s1.iter_mut()).zip(s2.iter_mut());
            for (((a, b), c), ((x0, x1), x2)) in outs.zip(d0.iter().zip(d1).zip(d2)) {
                *a = x0 - x1;
                *b = *x1;
                *c = x2 - x1;
            }
        }
        ([d0, d1, d2, d3], [s0, s1, s2, s3]) => {
            let outs = s0.iter_mut().zip(s1.iter_mut()).zip(s2.iter_mut()).zip(s3.iter_mut());
            for ((((a, b), c), e), (((x0, x1), x2), x3)) in outs.zip(d0.iter().zip(d1).zip(d2).zip(d3)) {
                *a = x0 - x2;
                *b = x1 + x2;
                *c = x2 - x1;
                *e = x1 - x3;
            }
        }
        ([d0, d1, d2, d3, d4, d5], [s0, s1, s2, s3, s4, s5]) => {
            for t in 0..H {
                s0[t] = bt6_first(d0[t], d2[t], d4[t]);
                [s1[t], s2[t], s3[t], s4[t]] = bt6_inner([d1[t], d2[t], d3[t], d4[t]]);
                s5[t] = bt6_first(d1[t], d3[t], d5[t]);
            }
        }
        _ => {}
    }
}

/// `A^T M A` of one channel block's products `m` (by transformed position,
/// 16 or 36 of them) for `S x S` output tiles, then bias, activation and
/// store: for tile rows `ty = ty0 + j`, `j < k`, whose tiles are lanes
/// `j * n..j * n + n`, rows `S * ty + r` of output slice `oz` inside the
/// slice and `rows` (`oz * oh + oy`), columns from `S * tx0`.
/// The sums go in a fixed order, over the rows `i` of each column `j`
/// first, `A^T M`, then along the row.
#[inline(always)]
fn store_tiles<O: Element, R: Rows<O>, const ISA: u8, const S: usize>(
    p: &Conv,
    m: &[[[f32; TILE]; OC_BLOCK]],
    b: Option<&[f32]>,
    y: &mut R,
    (ob, nb): (usize, usize),
    (oz, ty0, k, tx0, n): (usize, usize, usize, usize, usize),
    rows: &Range<usize>,
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "winograd" };
    let oh = p.output[1];
    let x0 = S * tx0;
    let cols = (S * n).min(p.output[2].saturating_sub(x0));
    // Output rows S * ty..S * ty + S, before the activation.
    let mut lines = [[0f32; LINE]; S];
    let mut acted = [0f32; LINE];
    // The columns of a line that hold outputs: tile row j's start at S * j * n.
    let used = (S * (k - 1) * n + cols).min(LINE);
    for o in 0..nb.min(OC_BLOCK) {
        let bias = b.and_then(|b| b.get(ob + o)).copied().unwrap_or(0.0);
        // The output sums for the tile's positions (16, 9 or 36) and side.
        let written = if let Ok(two) = <&mut [[f32; LINE]; 2]>::try_from(&mut lines[..]) {
            if let Ok(m) = <&[[[f32; TILE]; OC_BLOCK]; POSITIONS]>::try_from(m) {
                output_4x4(m, o, bias, two);
                true
            } else if let Ok(m) = <&[[[f32; TILE]; OC_BLOCK]; POSITIONS_2X2]>::try_from(m) {
                output_3x3(m, o, bias, two);
                true
            } else if let Ok(m) = <&[[[f32; TILE]; OC_BLOCK]; POSITIONS_5X5]>::try_from(m) {
                output_6x6(m, o, bias, two);
                true
            } else {
                false
            }
        } else if let (Ok(four), Ok(m)) = (
            <&mut [[f32; LINE]; 4]>::try_from(&mut lines[..]),
            <&[[[f32; TILE]; OC_BLOCK]; POSITIONS_5X5]>::try_from(m),
        ) {
            output_6x6_4(m, o, bias, four);
            true
        } else {
            false
        };
        if !written {
            return Err(bad);
        }
        for (r, line) in lines.iter().enumerate() {
            let halves = line.as_chunks::<TILE>().0.iter().zip(acted.as_chunks_mut::<TILE>().0);
            for (h, (src, dst)) in halves.enumerate() {
                if used > h * TILE {
                    p.act.apply_all(src, dst, (used - h * TILE).min(TILE));
                }
            }
            for j in 0..k {
                let oy = S * (ty0 + j) + r;
                if oy >= oh || !rows.contains(&(oz * oh + oy)) {
                    continue;
                }
                let dst = y.row_mut(ob + o, oz * oh + oy).ok_or(bad)?.get_mut(x0..x0 + cols).ok_or(bad)?;
                store::<O, ISA>(acted.get(S * j * n..S * j * n + cols).ok_or(bad)?, dst);
            }
        }
    }
    Ok(())
}

/// The two output rows of output channel `o` of a block (plus `bias`) from
/// the 9 products of F(2x2, 2x2): `A^T` has rows `1 1 0` and `0 1 1`.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // `o` indexes the second dimension of `m`
fn output_3x3(m: &[[[f32; TILE]; OC_BLOCK]; POSITIONS_2X2], o: usize, bias: f32, lines: &mut [[f32; LINE]; 2]) {
    let o = o.min(OC_BLOCK - 1);
    let [l0, l1] = lines;
    let pairs = l0.as_chunks_mut::<2>().0.iter_mut().zip(l1.as_chunks_mut::<2>().0.iter_mut());
    for (t, (q0, q1)) in pairs.enumerate().take(TILES) {
        let v = |e: usize| m[e][o][t];
        let (r0, r1) = (|j: usize| v(j) + v(3 + j), |j: usize| v(3 + j) + v(6 + j));
        let (a, b) = ([r0(0), r0(1), r0(2)], [r1(0), r1(1), r1(2)]);
        *q0 = [a[0] + a[1] + bias, a[1] + a[2] + bias];
        *q1 = [b[0] + b[1] + bias, b[1] + b[2] + bias];
    }
}

/// The two output rows of output channel `o` of a block (plus `bias`) from
/// the 16 products of F(2x2, 3x3), every tile of the chunk's arrays (a loop
/// of fixed length that vectorises; only the chunk's columns are stored).
#[inline(always)]
#[allow(clippy::needless_range_loop)] // `o` indexes the second dimension of `m`
fn output_4x4(m: &[[[f32; TILE]; OC_BLOCK]; POSITIONS], o: usize, bias: f32, lines: &mut [[f32; LINE]; 2]) {
    let o = o.min(OC_BLOCK - 1);
    let [l0, l1] = lines;
    let pairs = l0.as_chunks_mut::<2>().0.iter_mut().zip(l1.as_chunks_mut::<2>().0.iter_mut());
    for (t, (q0, q1)) in pairs.enumerate().take(TILES) {
        let v = |e: usize| m[e][o][t];
        // `A^T M`: rows 0 and 1 of transformed column `j`.
        let r0 = |j: usize| v(j) + v(4 + j) + v(8 + j);
        let r1 = |j: usize| v(4 + j) - v(8 + j) - v(12 + j);
        let (a, b) = ([r0(0), r0(1), r0(2), r0(3)], [r1(0), r1(1), r1(2), r1(3)]);
        // Then `A`: columns 2t and 2t + 1 of tile t, side by side.
        *q0 = [a[0] + a[1] + a[2] + bias, a[1] - a[2] - a[3] + bias];
        *q1 = [b[0] + b[1] + b[2] + bias, b[1] - b[2] - b[3] + bias];
    }
}

/// [`output_4x4`] for the 36 products of F(2x2, 5x5): `A^T` has rows
/// `1 1 1 1 1 0` and `0 1 -1 2 -2 1`.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // `o` indexes the second dimension of `m`
fn output_6x6(m: &[[[f32; TILE]; OC_BLOCK]; POSITIONS_5X5], o: usize, bias: f32, lines: &mut [[f32; LINE]; 2]) {
    let o = o.min(OC_BLOCK - 1);
    let at0 = |v: [f32; 6]| v[0] + v[1] + v[2] + v[3] + v[4];
    let at1 = |v: [f32; 6]| (v[1] - v[2]) + 2.0 * (v[3] - v[4]) + v[5];
    let [l0, l1] = lines;
    let pairs = l0.as_chunks_mut::<2>().0.iter_mut().zip(l1.as_chunks_mut::<2>().0.iter_mut());
    for (t, (q0, q1)) in pairs.enumerate().take(TILES) {
        let v = |e: usize| m[e][o][t];
        // `A^T M`: rows 0 and 1 of transformed column `j`, written out (an
        // array of columns mapped by `at0` and `at1` ran as scalar code: at
        // 16 -> 16 it took most of the kernel's time).
        let r0 = |j: usize| v(j) + v(6 + j) + v(12 + j) + v(18 + j) + v(24 + j);
        let r1 = |j: usize| (v(6 + j) - v(12 + j)) + 2.0 * (v(18 + j) - v(24 + j)) + v(30 + j);
        let a = [r0(0), r0(1), r0(2), r0(3), r0(4), r0(5)];
        let b = [r1(0), r1(1), r1(2), r1(3), r1(4), r1(5)];
        // Then `A`: columns 2t and 2t + 1 of tile t, side by side.
        *q0 = [at0(a) + bias, at1(a) + bias];
        *q1 = [at0(b) + bias, at1(b) + bias];
    }
}

/// The four output rows of output channel `o` of a block (plus `bias`) from
/// the 36 products of F(4x4, 3x3): `A^T` has rows `1 1 1 1 1 0`,
/// `0 1 -1 2 -2 0`, `0 1 1 4 4 0` and `0 1 -1 8 -8 1`, each applied to the
/// sums `v1 + v2`, `v3 + v4` and differences `v1 - v2`, `v3 - v4` it shares.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // `o` indexes the second dimension of `m`
fn output_6x6_4(m: &[[[f32; TILE]; OC_BLOCK]; POSITIONS_5X5], o: usize, bias: f32, lines: &mut [[f32; LINE]; 4]) {
    let o = o.min(OC_BLOCK - 1);
    let at = |v: [f32; 6]| {
        let (s12, d12, s34, d34) = (v[1] + v[2], v[1] - v[2], v[3] + v[4], v[3] - v[4]);
        [v[0] + s12 + s34, d12 + 2.0 * d34, s12 + 4.0 * s34, (d12 + 8.0 * d34) + v[5]]
    };
    let [l0, l1, l2, l3] = lines;
    let quads = l0.as_chunks_mut::<4>().0.iter_mut().zip(l1.as_chunks_mut::<4>().0.iter_mut());
    let quads = quads.zip(l2.as_chunks_mut::<4>().0.iter_mut().zip(l3.as_chunks_mut::<4>().0.iter_mut()));
    for (t, ((q0, q1), (q2, q3))) in quads.enumerate().take(TILES) {
        let v = |e: usize| m[e][o][t];
        // `A^T M`: the four rows of transformed column `j`, written out.
        let col = |j: usize| {
            let (s12, d12) = (v(6 + j) + v(12 + j), v(6 + j) - v(12 + j));
            let (s34, d34) = (v(18 + j) + v(24 + j), v(18 + j) - v(24 + j));
            [v(j) + s12 + s34, d12 + 2.0 * d34, s12 + 4.0 * s34, (d12 + 8.0 * d34) + v(30 + j)]
        };
        let c = [col(0), col(1), col(2), col(3), col(4), col(5)];
        // Then `A`: columns 4t..4t + 4 of tile t, side by side.
        for (r, q) in [q0, q1, q2, q3].into_iter().enumerate() {
            let row = at([c[0][r], c[1][r], c[2][r], c[3][r], c[4][r], c[5][r]]);
            *q = [row[0] + bias, row[1] + bias, row[2] + bias, row[3] + bias];
        }
    }
}

#[cfg(test)]
mod tests;
