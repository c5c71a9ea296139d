//! Two 2D convolutions in a row, streamed over output rows so that the first
//! one's output never exists whole: the inverted-residual pattern (a 1x1
//! expansion to 6x the channels, then a depthwise 3x3), whose expanded tensor
//! is the largest activation of the feature network.
//!
//! The output rows of the second convolution `b` are computed
//! [`ConvPair::rows`] at a time: the rows of `a`'s output they read are kept
//! in a window (rows shared with the previous step are moved, not
//! recomputed), and the new rows of `a` are computed from a window of their
//! own input rows. Both convolutions run through [`conv_par`] on those
//! windows, so every output element is accumulated in the same order as by
//! the unfused pair and the result is bit-identical. With `rows` covering the
//! whole output, `a`'s output is computed whole into the work memory (the
//! unfused pair, with the intermediate tensor as work memory): the generator
//! chooses that where the arena's peak allows it.
//!
//! With more than one task and [`ConvPair::bands`] above 1, the output rows
//! are cut into bands that run as whole streams at once, each on its own part
//! of the work memory and starting with the rows of `a` it reads (the rows it
//! shares with the band before it are computed twice): one hand-over to the
//! tasks per pair instead of two per output row, which for the pairs of the
//! feature network cost more than the row's work.

use core::num::NonZeroUsize;
use core::ops::Range;

use crate::conv::{conv_par, conv_rows, conv_transpose_par, Conv};
use crate::error::ensure;
use crate::parallel::{bands, run_each, Parallel, Planes, Rows, Sequential, MAX_TASKS};
use crate::{Element, Error};

/// The pair: `y = b(a(x))`, both 2D (`input[0] == output[0] == kernel[0] == 1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvPair {
    /// The first convolution, on the whole input.
    pub a: Conv,
    /// The second convolution, on `a`'s output.
    pub b: Conv,
    /// `b` is a transposed convolution (an upsampling reader, as CGI-Stereo's
    /// superpixel head: 4x4, stride 2).
    pub transposed: bool,
    /// Bands of output rows that may be computed at once (at least 1), each
    /// with its own work memory: the work is [`Self::band_work_len`] times
    /// this (unless [`Self::whole`]).
    pub bands: usize,
    /// Output rows computed per step (at least 1; exactly 1 for a transposed
    /// `b`, which streams row by row). More rows move the window's shared
    /// rows and call the kernels less often, for more work memory.
    pub rows: usize,
}

/// A 2D convolution of one image.
const fn is_2d(c: &Conv) -> bool {
    c.batch == 1 && c.input[0] == 1 && c.output[0] == 1 && c.kernel[0] == 1
}

/// `c` for one output row, on a compact window of its `kernel[1]` input rows.
const fn one_row(c: &Conv) -> Conv {
    Conv {
        input: [1, c.kernel[1], c.input[2]],
        output: [1, 1, c.output[2]],
        stride: [1, 1, c.stride[2]],
        dilation: [1, 1, c.dilation[2]],
        pad: [0, 0, c.pad[2]],
        ..*c
    }
}

/// Input rows that `n >= 1` consecutive output rows of `c` read, from the
/// first one's first tap to the last one's last.
const fn window_rows(c: &Conv, n: usize) -> usize {
    (n - 1) * c.stride[1] + (c.kernel[1] - 1) * c.dilation[1] + 1
}

/// `c` for `n` output rows on a compact window of `rows` input rows whose
/// first row is the first output row's first tap (no row padding: rows
/// outside `c`'s input are zero rows of the window).
const fn row_window(c: &Conv, rows: usize, n: usize) -> Conv {
    Conv { input: [1, rows, c.input[2]], output: [1, n, c.output[2]], pad: [0, 0, c.pad[2]], ..*c }
}

impl ConvPair {
    /// Work elements: `a`'s whole output when [`Self::whole`], else
    /// [`Self::band_work_len`] for each of [`Self::bands`] bands.
    pub const fn work_len(&self) -> usize {
        if self.whole() {
            return self.a.y_len();
        }
        self.band_work_len() * if self.bands > 1 { self.bands } else { 1 }
    }

    /// True when one step computes every output row (`rows` at least `b`'s
    /// output rows): `a`'s output is then computed whole, and each
    /// convolution splits its output channels over the tasks (no bands).
    pub const fn whole(&self) -> bool {
        !self.transposed && self.rows >= self.b.output[1]
    }

    /// Rows per step as the kernel runs them: `rows`, at least 1 and at most
    /// `b`'s output rows.
    const fn step_rows(&self) -> usize {
        let n = min(self.rows, self.b.output[1]);
        if n > 1 {
            n
        } else {
            1
        }
    }

    /// Work elements of one band: `a`'s input window and new output rows
    /// for one call, `b`'s input window and output rows for one step of
    /// [`Self::rows`]. For a transposed `b`: `a`'s input window, a ring of `a`'s
    /// output rows, `b`'s window of them and its output row.
    pub const fn band_work_len(&self) -> usize {
        let (a, b) = (&self.a, &self.b);
        if self.transposed {
            let ring = transposed_rows(b) * a.c_out * a.output[2];
            let chunk = a.c_in * a.kernel[1] * chunk_cols(a) + a.c_out * min(COLS, a.output[2]);
            return chunk + 2 * ring + b.c_out * b.output[2];
        }
        let (n, fresh) = (self.step_rows(), self.new_rows());
        let win = window_rows(b, n);
        a.c_in * window_rows(a, fresh) * a.input[2] + a.c_out * (fresh + win) * a.output[2] + b.c_out * n * b.output[2]
    }

    /// Rows of `a` computed per call: those a step adds to the window after
    /// the first (the first step computes its window in calls of this many).
    const fn new_rows(&self) -> usize {
        let win = window_rows(&self.b, self.step_rows());
        min(self.step_rows() * self.b.stride[1], win)
    }

    /// Multiply-accumulates of both convolutions.
    pub const fn macs(&self) -> usize {
        self.a.macs(false) + self.b.macs(self.transposed)
    }

    /// True when the pair is consistent (both 2D, `b` reads `a`'s output, both
    /// carry a bias) and the slice lengths match.
    #[allow(clippy::too_many_arguments)]
    pub const fn check(&self, x: usize, wa: usize, ba: usize, wb: usize, bb: usize, y: usize, work: usize) -> bool {
        let (a, b) = (&self.a, &self.b);
        is_2d(a)
            && is_2d(b)
            && b.c_in == a.c_out
            && b.input[1] == a.output[1]
            && b.input[2] == a.output[2]
            && a.check(x, wa, ba, a.y_len())
            && ba == a.c_out
            && b.check(a.y_len(), wb, bb, y)
            && bb == b.c_out
            && b.kernel[1] > 0
            && b.stride[1] > 0
            && a.kernel[1] > 0
            && a.stride[1] > 0
            && self.rows > 0
            && (self.rows == 1 || !self.transposed)
            && work == self.work_len()
    }
}

/// Fill the compact window `win` (`[c, k, cols.1]`) with the columns
/// `cols.0..cols.0 + cols.1` of rows `first + t * step` (`t < k`) of `x`
/// (`[c, h, w]`), zero rows outside `0..h`.
#[allow(clippy::too_many_arguments)]
fn gather_window<E: Element>(
    x: &[E],
    h: usize,
    w: NonZeroUsize,
    cols: (usize, NonZeroUsize),
    k: usize,
    first: isize,
    step: usize,
    win: &mut [E],
) {
    let (wx, wn) = (w.get(), cols.1.get());
    let Some(plane) = NonZeroUsize::new(h * wx) else { return };
    let Some(chan) = NonZeroUsize::new(k * wn) else { return };
    // Channel by channel through `get`: zipping two chunk iterators divides by
    // their chunk sizes, which the no_std images must not be able to panic on.
    for (c, wc) in win.chunks_exact_mut(chan.get()).enumerate() {
        let xc = x.get(c * plane.get()..).unwrap_or_default();
        for (t, row) in wc.chunks_exact_mut(wn).enumerate() {
            let r = first + (t * step) as isize;
            match usize::try_from(r) {
                Ok(r) if r < h => {
                    for (d, s) in row.iter_mut().zip(xc.get(r * wx + cols.0..).unwrap_or_default()) {
                        *d = *s;
                    }
                }
                _ => row.fill(E::default()),
            }
        }
    }
}

/// Copy `n` output rows `rows` (`[c, n, w]`, `c` planes) into rows `at..at + n` of `y`.
fn put_output_rows<E: Copy>(rows: &[E], w: NonZeroUsize, n: usize, c: usize, at: usize, y: &mut impl Rows<E>) {
    let Some(plane_len) = NonZeroUsize::new(n * w.get()) else { return };
    for (plane, src) in rows.chunks_exact(plane_len.get()).take(c).enumerate() {
        for (t, row) in src.chunks_exact(w.get()).enumerate() {
            if let Some(dst) = y.row_mut(plane, at + t) {
                for (d, s) in dst.iter_mut().zip(row) {
                    *d = *s;
                }
            }
        }
    }
}

/// Output columns of `a` computed per call when `b` is transposed: its input
/// window is then `c_in x k x chunk_cols(a)` instead of whole rows (for the
/// superpixel head at 256x512, 13 KB instead of 98 KB of work memory, which
/// sits at the arena's peak).
const COLS: usize = 32;

const fn min(a: usize, b: usize) -> usize {
    if a < b {
        a
    } else {
        b
    }
}

/// Input columns `a` reads for [`COLS`] output columns (at most its width).
const fn chunk_cols(a: &Conv) -> usize {
    min((COLS - 1) * a.stride[2] + (a.kernel[2] - 1) * a.dilation[2] + 1, a.input[2])
}

/// Rows of `a`'s output a transposed `b` reads for one output row: at most
/// `(kernel - 1) * dilation / stride + 1`.
const fn transposed_rows(b: &Conv) -> usize {
    // `checked_div`: no division that can panic (a zero stride fails `check`).
    match (b.kernel[1].saturating_sub(1) * b.dilation[1]).checked_div(b.stride[1]) {
        Some(q) => q + 1,
        None => 1,
    }
}

/// The input rows `lo..=hi` of transposed `b` that output row `oy` reads (a
/// non-empty range inside `0..b.input[1]`; rows outside it get no tap) and the
/// begin padding that makes row `lo` the window's first.
fn transposed_window(b: &Conv, oy: usize, s: NonZeroUsize) -> (usize, usize, usize) {
    let reach = oy + b.pad[1];
    let span = (b.kernel[1] - 1) * b.dilation[1];
    let last = b.input[1].saturating_sub(1);
    let top = (reach / s).min(last);
    let lo = ((reach.saturating_sub(span) + s.get() - 1) / s).min(top);
    (lo, top, reach - lo * s.get())
}

/// [`conv_pair_par`] for a transposed `b`: `a`'s output rows are computed in
/// order into a ring of [`transposed_rows`] rows; each output row of `b` is a
/// transposed convolution of the window of rows it reads, with the begin
/// padding shifted so that exactly the taps of the whole convolution apply
/// (the kernel skips rows outside its input, as it skips them at the borders).
#[allow(clippy::too_many_arguments)]
fn transposed_pair<Q: Parallel + ?Sized, E: Element, W: Element>(
    par: &Q,
    p: &ConvPair,
    x: &[E],
    a_wb: (&[W], &[f32]),
    b_wb: (&[W], &[f32]),
    y: &mut impl Rows<E>,
    band: Range<usize>,
    work: &mut [E],
) -> Result<(), Error> {
    let bad = Error::Shape { kernel: "conv_pair" };
    let (a, b) = (&p.a, &p.b);
    let ar = one_row(a);
    let (xw, aw, bw) = (
        NonZeroUsize::new(a.input[2]).ok_or(bad)?,
        NonZeroUsize::new(a.output[2]).ok_or(bad)?,
        NonZeroUsize::new(b.output[2]).ok_or(bad)?,
    );
    let sb = NonZeroUsize::new(b.stride[1]).ok_or(bad)?;
    let ring_rows = NonZeroUsize::new(transposed_rows(b)).ok_or(bad)?;
    let row_len = NonZeroUsize::new(a.c_out * aw.get()).ok_or(bad)?;
    let (xwin, rest) = work.split_at_mut_checked(a.c_in * a.kernel[1] * chunk_cols(a)).ok_or(bad)?;
    let (chunk, rest) = rest.split_at_mut_checked(a.c_out * COLS.min(a.output[2])).ok_or(bad)?;
    let (ring, rest) = rest.split_at_mut_checked(ring_rows.get() * row_len.get()).ok_or(bad)?;
    let (bwin, brow) = rest.split_at_mut_checked(ring_rows.get() * row_len.get()).ok_or(bad)?;
    // a's next row to compute: the first one the band reads.
    let mut next = transposed_window(b, band.start, sb).0;
    let mut window = None; // the rows in `bwin`
    for oy in band {
        let (lo, hi, pad) = transposed_window(b, oy, sb);
        while next <= hi {
            let slot = (next % ring_rows) * row_len.get();
            let first = (next * a.stride[1]) as isize - a.pad[1] as isize;
            // `COLS` output columns at a time, each from the input columns it reads.
            for c0 in (0..aw.get()).step_by(COLS) {
                let n = COLS.min(aw.get() - c0);
                let (sx, pad) = (a.stride[2], a.pad[2]);
                let g0 = (c0 * sx).saturating_sub(pad);
                let end = ((c0 + n - 1) * sx + (a.kernel[2] - 1) * a.dilation[2] + 1).saturating_sub(pad);
                let cols = NonZeroUsize::new(end.min(xw.get()).saturating_sub(g0)).ok_or(bad)?;
                let part = Conv {
                    input: [1, ar.input[1], cols.get()],
                    output: [1, 1, n],
                    pad: [0, 0, (pad + g0).checked_sub(c0 * sx).ok_or(bad)?],
                    ..ar
                };
                let win = xwin.get_mut(..part.x_len()).ok_or(bad)?;
                gather_window(x, a.input[1], xw, (g0, cols), a.kernel[1], first, a.dilation[1], win);
                let out = chunk.get_mut(..part.y_len()).ok_or(bad)?;
                conv_par(par, &part, win, a_wb.0, Some(a_wb.1), out)?;
                for (c, src) in out.chunks_exact(n.max(1)).enumerate() {
                    let at = slot + c * aw.get() + c0;
                    for (d, v) in ring.get_mut(at..at + n).ok_or(bad)?.iter_mut().zip(src) {
                        *d = *v;
                    }
                }
            }
            next += 1;
        }
        // The window `[c, rows, w]` of rows lo..=hi, from the ring (output rows
        // reading the same rows share it: with stride 2, pairs of rows).
        let rows = hi + 1 - lo;
        if window != Some((lo, hi)) {
            let Some(chan) = NonZeroUsize::new(rows * aw.get()) else { return Err(bad) };
            for (c, wc) in bwin.chunks_exact_mut(chan.get()).take(a.c_out).enumerate() {
                for (t, dst) in wc.chunks_exact_mut(aw.get()).enumerate() {
                    let at = ((lo + t) % ring_rows) * row_len.get() + c * aw.get();
                    for (d, v) in dst.iter_mut().zip(ring.get(at..at + aw.get()).ok_or(bad)?) {
                        *d = *v;
                    }
                }
            }
            window = Some((lo, hi));
        }
        let row = Conv { input: [1, rows, b.input[2]], output: [1, 1, b.output[2]], pad: [0, pad, b.pad[2]], ..*b };
        let win = bwin.get(..row.x_len()).ok_or(bad)?;
        let out = brow.get_mut(..row.y_len()).ok_or(bad)?;
        conv_transpose_par(par, &row, win, b_wb.0, Some(b_wb.1), out)?;
        put_output_rows(out, bw, 1, b.c_out, oy, y);
    }
    Ok(())
}

/// `y = b(a(x))` streamed over `b`'s output rows. With `par` offering more
/// than one task, the rows are cut into up to [`ConvPair::bands`] bands run at
/// once (each sequential inside); with one band, the convolutions split their
/// output channels over `par`'s tasks. Either way every element is computed by
/// the same loop, so the output is the same for any number of tasks.
pub fn conv_pair_par<Q: Parallel + ?Sized, E: Element, W: Element>(
    par: &Q,
    p: &ConvPair,
    x: &[E],
    a_wb: (&[W], &[f32]),
    b_wb: (&[W], &[f32]),
    y: &mut [E],
    work: &mut [E],
) -> Result<(), Error> {
    let ok = p.check(x.len(), a_wb.0.len(), a_wb.1.len(), b_wb.0.len(), b_wb.1.len(), y.len(), work.len());
    ensure(ok, "conv_pair")?;
    if p.whole() {
        // `a`'s output whole into `work`, then `b` on it.
        conv_par(par, &p.a, x, a_wb.0, Some(a_wb.1), work)?;
        return conv_par(par, &p.b, work, b_wb.0, Some(b_wb.1), y);
    }
    let bad = Error::Shape { kernel: "conv_pair" };
    let b = &p.b;
    let (planes, rows, width) = (b.c_out, b.output[1], b.output[2]);
    let n = par.tasks().min(p.bands).min(rows).min(MAX_TASKS);
    let band_len = NonZeroUsize::new(p.band_work_len()).ok_or(bad)?;
    if n <= 1 {
        let work = work.get_mut(..band_len.get()).ok_or(bad)?;
        return stream(par, p, x, a_wb, b_wb, &mut Planes::new(y, 0, rows, width), 0..rows, work);
    }
    let mut parts = bands(y, planes, rows, width, n).ok_or(bad)?;
    let mut results = [Ok(()); MAX_TASKS];
    {
        let mut jobs: heapless::Vec<_, MAX_TASKS> = heapless::Vec::new();
        let works = work.chunks_exact_mut(band_len.get());
        for ((part, result), work) in parts.iter_mut().zip(results.iter_mut()).zip(works) {
            let range = part.range();
            let job = move || *result = stream(&Sequential, p, x, a_wb, b_wb, part, range.clone(), work);
            if jobs.push(job).is_err() {
                return Err(bad);
            }
        }
        run_each(par, &mut jobs);
    }
    results.iter().try_for_each(|r| *r)
}

/// Output rows `band` of the pair into `y`, on one band's work memory.
#[allow(clippy::too_many_arguments)]
fn stream<Q: Parallel + ?Sized, E: Element, W: Element>(
    par: &Q,
    p: &ConvPair,
    x: &[E],
    a_wb: (&[W], &[f32]),
    b_wb: (&[W], &[f32]),
    y: &mut impl Rows<E>,
    band: Range<usize>,
    work: &mut [E],
) -> Result<(), Error> {
    if p.transposed {
        return transposed_pair(par, p, x, a_wb, b_wb, y, band, work);
    }
    let bad = Error::Shape { kernel: "conv_pair" };
    let (a, b) = (&p.a, &p.b);
    let (xw, aw, bw) = (
        NonZeroUsize::new(a.input[2]).ok_or(bad)?,
        NonZeroUsize::new(a.output[2]).ok_or(bad)?,
        NonZeroUsize::new(b.output[2]).ok_or(bad)?,
    );
    let step = NonZeroUsize::new(p.step_rows()).ok_or(bad)?;
    let win = window_rows(b, step.get());
    let fresh = NonZeroUsize::new(p.new_rows()).ok_or(bad)?;
    let (xwin, rest) = work.split_at_mut_checked(a.c_in * window_rows(a, fresh.get()) * xw.get()).ok_or(bad)?;
    let (arows, rest) = rest.split_at_mut_checked(a.c_out * fresh.get() * aw.get()).ok_or(bad)?;
    let (bwin, brows) = rest.split_at_mut_checked(a.c_out * win * aw.get()).ok_or(bad)?;
    let chan = NonZeroUsize::new(win * aw.get()).ok_or(bad)?;
    // Window rows shared by consecutive full steps: the last `win - step * stride`.
    let (advance, carry) = (step.get() * b.stride[1], win.saturating_sub(step.get() * b.stride[1]));
    let mut yo = band.start;
    while yo < band.end {
        let n = step.get().min(band.end - yo);
        // Window row `j` is a's output row `top + j`; rows outside `0..a.output[1]` are zeros.
        let top = (yo * b.stride[1]) as isize - b.pad[1] as isize;
        let need = window_rows(b, n);
        let kept = if yo > band.start { carry.min(need) } else { 0 };
        if kept > 0 {
            for wc in bwin.chunks_exact_mut(chan.get()) {
                // Forward, element by element through `get` (the ranges overlap
                // when more rows are kept than the window advances; `copy_within`
                // could panic, which the no_std images must not be able to).
                for i in 0..kept * aw.get() {
                    let Some(v) = wc.get(advance * aw.get() + i).copied() else { break };
                    if let Some(d) = wc.get_mut(i) {
                        *d = v;
                    }
                }
            }
        }
        if par.tasks() <= 1 {
            // One task: a's rows straight into the window, b's into `y`.
            let rows_a = a.output[1] as isize;
            // max/min, not clamp, whose assertion of its bounds is a panic path.
            let lo = (top + kept as isize).max(0).min(rows_a);
            let hi = (top + need as isize).min(rows_a).max(lo);
            let (lo_j, hi_j) = ((lo - top) as usize, (hi - top) as usize);
            zero_rows(bwin, chan, aw, kept..lo_j);
            zero_rows(bwin, chan, aw, hi_j..need);
            if hi > lo {
                let mut view = WindowRows { data: &mut *bwin, chan, width: aw, top, rows: need };
                conv_rows(a, x, a_wb.0, Some(a_wb.1), &mut view, lo as usize..hi as usize)?;
            }
            let c = row_window(b, win, n);
            conv_rows(&c, bwin, b_wb.0, Some(b_wb.1), &mut Shifted { inner: &mut *y, at: yo }, 0..n)?;
            yo += n;
            continue;
        }
        let mut j = kept;
        while j < need {
            let r = top + j as isize;
            let Ok(r) = usize::try_from(r) else {
                zero_rows(bwin, chan, aw, j..j + 1);
                j += 1;
                continue;
            };
            if r >= a.output[1] {
                zero_rows(bwin, chan, aw, j..need);
                break;
            }
            // Rows `r..r + m` of a: up to the window's end, a's last row and `fresh` rows.
            let m = (need - j).min(a.output[1] - r).min(fresh.get());
            let first = (r * a.stride[1]) as isize - a.pad[1] as isize;
            let part = if first <= 0 {
                // Rows from the top: x itself, the padding as in the whole convolution.
                let c = Conv { output: [1, m, aw.get()], pad: [0, first.unsigned_abs(), a.pad[2]], ..*a };
                let out = arows.get_mut(..c.y_len()).ok_or(bad)?;
                conv_par(par, &c, x, a_wb.0, Some(a_wb.1), out)?;
                out
            } else {
                let k = window_rows(a, m);
                let c = row_window(a, k, m);
                let xs = xwin.get_mut(..c.x_len()).ok_or(bad)?;
                gather_window(x, a.input[1], xw, (0, xw), k, first, 1, xs);
                let out = arows.get_mut(..c.y_len()).ok_or(bad)?;
                conv_par(par, &c, xs, a_wb.0, Some(a_wb.1), out)?;
                out
            };
            let len = NonZeroUsize::new(m * aw.get()).ok_or(bad)?;
            // Channel by channel through `get` (zipping two chunk iterators divides
            // by their chunk sizes, see `gather_window`).
            for (c, src) in part.chunks_exact(len.get()).enumerate() {
                let at = c * chan.get() + j * aw.get();
                for (d, v) in bwin.get_mut(at..at + len.get()).ok_or(bad)?.iter_mut().zip(src) {
                    *d = *v;
                }
            }
            j += m;
        }
        let c = row_window(b, win, n);
        let out = brows.get_mut(..c.y_len()).ok_or(bad)?;
        conv_par(par, &c, bwin, b_wb.0, Some(b_wb.1), out)?;
        put_output_rows(out, bw, n, b.c_out, yo, y);
        yo += n;
    }
    Ok(())
}

/// Rows `top..top + rows` of `a`'s output (`top` may be negative) as the rows
/// of the compact window `data` (`[c, rows, width]`, channels of `chan`
/// elements), so that [`conv_rows`] computes them in place.
struct WindowRows<'a, E> {
    data: &'a mut [E],
    chan: NonZeroUsize,
    width: NonZeroUsize,
    top: isize,
    rows: usize,
}

impl<E> Rows<E> for WindowRows<'_, E> {
    fn row_mut(&mut self, plane: usize, row: usize) -> Option<&mut [E]> {
        let t = usize::try_from(isize::try_from(row).ok()?.checked_sub(self.top)?).ok()?;
        if t >= self.rows {
            return None;
        }
        let start = plane.checked_mul(self.chan.get())?.checked_add(t * self.width.get())?;
        self.data.get_mut(start..start.checked_add(self.width.get())?)
    }
}

/// Rows `at..` of `inner`: row `t` of one step is output row `at + t`.
struct Shifted<'a, R> {
    inner: &'a mut R,
    at: usize,
}

impl<E, R: Rows<E>> Rows<E> for Shifted<'_, R> {
    fn row_mut(&mut self, plane: usize, row: usize) -> Option<&mut [E]> {
        self.inner.row_mut(plane, self.at.checked_add(row)?)
    }
}

/// Zero rows `rows` of every channel of the window `win` (channels of
/// `chan` elements, rows of `w`).
fn zero_rows<E: Element>(win: &mut [E], chan: NonZeroUsize, w: NonZeroUsize, rows: Range<usize>) {
    for wc in win.chunks_exact_mut(chan.get()) {
        wc.get_mut(rows.start * w.get()..rows.end * w.get()).unwrap_or_default().fill(E::default());
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;
    use std::vec::Vec;

    use half::f16;

    use super::*;
    use crate::conv::{conv, Activation, WeightLayout};
    use crate::testutil::{to_f16, values};

    #[allow(clippy::too_many_arguments)]
    fn conv2d(
        c_in: usize,
        c_out: usize,
        groups: usize,
        hw: [usize; 2],
        k: usize,
        s: usize,
        pad: usize,
        dil: usize,
    ) -> Conv {
        let out = |n: usize| (n + 2 * pad - dil * (k - 1) - 1) / s + 1;
        Conv {
            batch: 1,
            c_in,
            c_out,
            groups,
            input: [1, hw[0], hw[1]],
            output: [1, out(hw[0]), out(hw[1])],
            kernel: [1, k, k],
            stride: [1, s, s],
            dilation: [1, dil, dil],
            pad: [0, pad, pad],
            act: Activation::Clip(0.0, 6.0),
            layout: WeightLayout::Onnx,
        }
    }

    #[test]
    fn the_streamed_pair_is_bit_identical_to_two_convolutions() {
        let cases = [
            // Inverted residual at stride 2 and 1: 1x1 expansion, depthwise 3x3.
            (conv2d(4, 24, 1, [9, 13], 1, 1, 0, 1), 24, 3, 2, 1, 1),
            (conv2d(8, 48, 1, [6, 10], 1, 1, 0, 1), 48, 3, 1, 1, 1),
            // A 3x3 producer at stride 2 and a dilated 5x5 consumer (no window reuse).
            (conv2d(3, 16, 1, [12, 9], 3, 2, 1, 1), 16, 5, 1, 4, 2),
        ];
        // Both weight layouts: the fp16-arithmetic kernel (feature
        // `fp16-arith`) takes the blocked one.
        let layouts = [WeightLayout::Onnx, WeightLayout::Blocked];
        for (i, ((a, groups, kb, sb, pb, db), layout)) in
            cases.into_iter().flat_map(|c| layouts.map(|l| (c, l))).enumerate()
        {
            let a = Conv { layout, ..a };
            let mut b = conv2d(a.c_out, a.c_out, groups, [a.output[1], a.output[2]], kb, sb, pb, db);
            (b.act, b.layout) = (Activation::None, layout);
            let x = to_f16(&values(1 + i as u64, a.x_len()));
            let wa = to_f16(&values(2, a.w_len()));
            let wb = to_f16(&values(3, b.w_len()));
            let (ba, bb) = (values(4, a.c_out), values(5, b.c_out));
            let mut mid = vec![f16::ZERO; a.y_len()];
            let mut want = vec![f16::ZERO; b.y_len()];
            conv(&a, &x, &wa, Some(&ba), &mut mid).unwrap();
            conv(&b, &mid, &wb, Some(&bb), &mut want).unwrap();
            every_split(ConvPair { a, b, transposed: false, bands: 1, rows: 1 }, &x, (&wa, &ba), (&wb, &bb), &want, i);
        }
    }

    /// Run the pair sequentially and with 2 to 4 tasks (run last to first)
    /// for every band count up to 5 and (unless `b` is transposed) every
    /// number of rows per step up to one more than `b`'s output rows, and
    /// compare each output bit for bit with `want`. The work memory starts
    /// out as NaN, so a row the kernel reads but never wrote shows.
    fn every_split(p: ConvPair, x: &[f16], a_wb: (&[f16], &[f32]), b_wb: (&[f16], &[f32]), want: &[f16], case: usize) {
        let want: Vec<u16> = want.iter().map(|v| v.to_bits()).collect();
        let most_rows = if p.transposed { 1 } else { p.b.output[1] + 1 };
        for (bands, rows) in (1..=5).flat_map(|b| (1..=most_rows).map(move |r| (b, r))) {
            let p = ConvPair { bands, rows, ..p };
            for tasks in 1..=4 {
                let mut got = vec![f16::ZERO; p.b.y_len()];
                let mut work = vec![f16::NAN; p.work_len()];
                conv_pair_par(&crate::testutil::Backwards(tasks), &p, x, a_wb, b_wb, &mut got, &mut work).unwrap();
                let got: Vec<u16> = got.iter().map(|v| v.to_bits()).collect();
                assert_eq!(got, want, "case {case}, {bands} bands, {rows} rows per step, {tasks} tasks");
            }
        }
    }

    /// A transposed 2D convolution `c_in -> c_out` of kernel `k`, stride `s`,
    /// begin and end padding `pad`, on `hw`.
    fn transposed(c_in: usize, c_out: usize, hw: [usize; 2], k: usize, s: usize, pad: usize) -> Conv {
        let out = |n: usize| (n - 1) * s + k - 2 * pad;
        Conv {
            input: [1, hw[0], hw[1]],
            output: [1, out(hw[0]), out(hw[1])],
            kernel: [1, k, k],
            stride: [1, s, s],
            pad: [0, pad, pad],
            act: Activation::None,
            ..conv2d(c_in, c_out, 1, hw, 1, 1, 0, 1)
        }
    }

    #[test]
    fn a_streamed_transposed_reader_is_bit_identical_to_the_two_convolutions() {
        // (a, b's kernel, stride, padding): the superpixel head's 4x4 / 2 / 1,
        // a 3x3 / 2 / 1, a 2x2 / 2 / 0 (no window overlap), a 5x5 / 3 / 2; the
        // wide ones take several column chunks of `a` (the last one partial).
        let a = conv2d(3, 16, 1, [9, 13], 3, 1, 1, 1);
        let strided = conv2d(3, 8, 1, [12, 9], 3, 2, 1, 1);
        let wide = conv2d(3, 16, 1, [5, 70], 3, 1, 1, 1);
        let wide_strided = conv2d(3, 8, 1, [6, 75], 3, 2, 1, 1);
        let cases =
            [(a, 4, 2, 1), (a, 3, 2, 1), (a, 2, 2, 0), (strided, 5, 3, 2), (wide, 4, 2, 1), (wide_strided, 3, 2, 1)];
        let layouts = [WeightLayout::Onnx, WeightLayout::Blocked];
        for (i, ((a, k, s, pad), layout)) in cases.into_iter().flat_map(|c| layouts.map(|l| (c, l))).enumerate() {
            let a = Conv { layout, ..a };
            let b = Conv { layout, ..transposed(a.c_out, 5, [a.output[1], a.output[2]], k, s, pad) };
            let x = to_f16(&values(7 + i as u64, a.x_len()));
            let wa = to_f16(&values(8, a.w_len()));
            let wb = to_f16(&values(9, b.w_len()));
            let (ba, bb) = (values(10, a.c_out), values(11, b.c_out));
            let mut mid = vec![f16::ZERO; a.y_len()];
            let mut want = vec![f16::ZERO; b.y_len()];
            conv(&a, &x, &wa, Some(&ba), &mut mid).unwrap();
            crate::conv::conv_transpose(&b, &mid, &wb, Some(&bb), &mut want).unwrap();
            every_split(ConvPair { a, b, transposed: true, bands: 1, rows: 1 }, &x, (&wa, &ba), (&wb, &bb), &want, i);
        }
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let a = conv2d(4, 24, 1, [9, 13], 1, 1, 0, 1);
        let b = conv2d(24, 24, 24, [9, 13], 3, 2, 1, 1);
        let p = ConvPair { a, b, transposed: false, bands: 2, rows: 3 };
        let v = vec![0f32; 10_000];
        let mut y = vec![0f32; b.y_len()];
        let mut work = vec![0f32; p.work_len() + 1];
        let r = conv_pair_par(
            &crate::Sequential,
            &p,
            &v[..a.x_len()],
            (&v[..a.w_len()], &v[..24]),
            (&v[..b.w_len()], &v[..24]),
            &mut y,
            &mut work,
        );
        assert_eq!(r, Err(Error::Shape { kernel: "conv_pair" }));
    }
}
