//! `stereo-demo bench`: latency of the generated kernel at its build-time
//! resolution, optionally side by side with tract on the same ONNX file and
//! input, and per stage.
//!
//! Prints one contract line:
//! `bench: resolution=HxW threads=<n> ours_ms=<median> tract_ms=<median> speedup=<x> gmacs=<achieved GMAC/s>`
//! (`tract_ms` and `speedup` are `-` without `--vs-tract`), followed by
//! `peak_gmacs=` (one core's fused multiply-add rate, measured in the same
//! run with a register-only FMA loop at the widest SIMD the CPU has) and
//! `peak_pct=` (the achieved rate as a fraction of it, per thread), then
//! `ours_min_ms=` and, with `--vs-tract`, `tract_min_ms=` and `speedup_min=`
//! (the fastest runs, which a busy shared machine slows least). With
//! `--vs-tract` the two engines' timed runs alternate (ours, tract, tract,
//! ours, ...), so that a slow spell falls on both.

use std::time::Instant;

use anyhow::{bail, Result};
use cgi_stereo_runtime as rt;
use stereo_demo::{fit, reference::Reference};

use crate::model;

/// Options of the `bench` subcommand.
pub struct BenchOpts {
    /// Timed runs per engine (after one warm-up run).
    pub iters: usize,
    /// Tasks (threads) the generated kernel's convolutions are split into;
    /// tract runs as it comes (single-threaded).
    pub threads: usize,
    /// Also time tract on the same ONNX file and input.
    pub vs_tract: bool,
    /// Print the slowest steps of one probed run.
    pub stages: usize,
}

/// The median and the fastest of a set of timed runs, in milliseconds.
#[derive(Clone, Copy)]
struct Timing {
    median: f64,
    min: f64,
}

impl Timing {
    fn of(mut v: Vec<f64>) -> Timing {
        v.sort_by(f64::total_cmp);
        let median = v.get(v.len() / 2).copied().unwrap_or(f64::NAN);
        Timing { median, min: v.first().copied().unwrap_or(f64::NAN) }
    }
}

/// Milliseconds of one call of `f`.
fn once(f: &mut impl FnMut() -> Result<()>) -> Result<f64> {
    let t = Instant::now();
    f()?;
    Ok(t.elapsed().as_secs_f64() * 1e3)
}

/// Times `f` once to warm up, then `iters` times.
fn time_ms(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<Timing> {
    f()?;
    let times = (0..iters.max(1)).map(|_| once(&mut f)).collect::<Result<Vec<_>>>()?;
    Ok(Timing::of(times))
}

/// Times `f` and `g` once each to warm up, then `iters` times each,
/// alternating which goes first (f g, g f, ...).
fn time_alternating(
    iters: usize,
    mut f: impl FnMut() -> Result<()>,
    mut g: impl FnMut() -> Result<()>,
) -> Result<(Timing, Timing)> {
    f()?;
    g()?;
    let (mut a, mut b) = (Vec::with_capacity(iters), Vec::with_capacity(iters));
    for i in 0..iters.max(1) {
        if i % 2 == 0 {
            a.push(once(&mut f)?);
            b.push(once(&mut g)?);
        } else {
            b.push(once(&mut g)?);
            a.push(once(&mut f)?);
        }
    }
    Ok((Timing::of(a), Timing::of(b)))
}

/// Records the time between consecutive probe calls: each is the time of the
/// step(s) that produced the tensor.
struct StageTimer {
    last: Instant,
    stages: Vec<(String, Vec<usize>, f64)>,
}

impl rt::Probe for StageTimer {
    fn tensor(&mut self, name: &str, shape: &[usize], _data: rt::TensorData<'_>) {
        let now = Instant::now();
        self.stages.push((name.to_string(), shape.to_vec(), (now - self.last).as_secs_f64() * 1e3));
        self.last = now;
    }
}

/// Run the benchmark on a fitted pair; prints the `bench:` line.
pub fn run(arena: &mut model::Arena, fitted: &fit::Fitted, model_path: &std::path::Path, o: &BenchOpts) -> Result<()> {
    if o.threads == 0 || o.threads > rt::parallel::MAX_TASKS {
        bail!("--threads {}: give 1 to {}", o.threads, rt::parallel::MAX_TASKS);
    }
    let (h, w) = (model::HEIGHT, model::WIDTH);
    let l: &[u8; model::INPUT_LEN] = fitted.left.as_slice().try_into()?;
    let r: &[u8; model::INPUT_LEN] = fitted.right.as_slice().try_into()?;
    let mut out = vec![0f32; model::OUTPUT_LEN];
    let out: &mut [f32; model::OUTPUT_LEN] = out.as_mut_slice().try_into()?;
    let par = rt::parallel::Threads::new(o.threads);
    let infer = || {
        model::infer_parallel(arena, rt::image::Images::Rgb8 { left: l, right: r }, &mut *out, &par)
            .map_err(|e| anyhow::anyhow!("inference: {e}"))
    };
    let (ours, tract) = if o.vs_tract {
        let reference = Reference::new(model_path, h, w, &[])?;
        let (lf, rf) = (fit::normalised_planar(&fitted.left, h, w), fit::normalised_planar(&fitted.right, h, w));
        let (ours, tract) = time_alternating(o.iters, infer, || reference.run(&lf, &rf).map(drop))?;
        (ours, Some(tract))
    } else {
        (time_ms(o.iters, infer)?, None)
    };
    if o.stages > 0 {
        let mut timer = StageTimer { last: Instant::now(), stages: Vec::new() };
        model::infer_probed_parallel(arena, rt::image::Images::Rgb8 { left: l, right: r }, out, &mut timer, &par)
            .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
        let total: f64 = timer.stages.iter().map(|s| s.2).sum();
        timer.stages.sort_by(|a, b| b.2.total_cmp(&a.2));
        println!("slowest steps of one probed run ({total:.1} ms in all):");
        for (name, shape, ms) in timer.stages.iter().take(o.stages) {
            println!("  {ms:9.2} ms {:5.1} %  {name} {shape:?}", 100.0 * ms / total);
        }
    }
    let gmacs = model::MACS as f64 / (ours.median * 1e6);
    let peak = peak_gmacs();
    let (tract_ms, speedup, mins) = match tract {
        Some(t) => (
            format!("{:.1}", t.median),
            format!("{:.2}", t.median / ours.median),
            format!(" tract_min_ms={:.1} speedup_min={:.2}", t.min, t.min / ours.min),
        ),
        None => ("-".into(), "-".into(), String::new()),
    };
    println!(
        "bench: resolution={h}x{w} threads={} ours_ms={:.1} tract_ms={tract_ms} speedup={speedup} gmacs={gmacs:.2} peak_gmacs={peak:.1} peak_pct={:.1} ours_min_ms={:.1}{mins}",
        o.threads,
        ours.median,
        100.0 * gmacs / (peak * o.threads as f64),
        ours.min,
    );
    Ok(())
}

/// Fused multiply-adds per second of one core, in GMAC/s: 12 independent
/// vector accumulator chains (enough to hide the FMA latency) for ~0.2 s.
fn peak_gmacs() -> f64 {
    const CHAINS: usize = 12;
    let iters = 2_000_000;
    let (lanes, run): (usize, fn(usize) -> f32) = pick_fma_loop();
    let t = Instant::now();
    let sink = run(iters);
    let s = t.elapsed().as_secs_f64();
    std::hint::black_box(sink);
    (iters * CHAINS * lanes) as f64 / (s * 1e9)
}

/// The widest FMA loop the CPU runs, and its lanes.
fn pick_fma_loop() -> (usize, fn(usize) -> f32) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
            return (16, fma_avx512);
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return (8, fma_avx2);
        }
    }
    (4, fma_chains::<4>)
}

/// `x = x * m + a` on 12 accumulators of 4 lanes, `iters` times (portable).
fn fma_chains<const L: usize>(iters: usize) -> f32 {
    let mut acc = [[1.0f32; L]; 12];
    let (m, a) = (std::hint::black_box(0.999_999f32), std::hint::black_box(1e-7f32));
    for _ in 0..iters {
        for v in acc.iter_mut() {
            for x in v.iter_mut() {
                *x = x.mul_add(m, a);
            }
        }
        std::hint::black_box(&mut acc);
    }
    acc.iter().flatten().sum()
}

/// Defines an FMA loop on 12 vector registers from an instruction set's
/// vector type, splat, FMA and horizontal sum.
macro_rules! fma_loop {
    ($name:ident, $features:literal, $splat:ident, $fma:ident, $sum:expr) => {
        #[cfg(target_arch = "x86_64")]
        #[allow(unsafe_code)]
        fn $name(iters: usize) -> f32 {
            #[target_feature(enable = $features)]
            fn run(iters: usize) -> f32 {
                use std::arch::x86_64::*;
                let (m, a) = ($splat(std::hint::black_box(0.999_999)), $splat(std::hint::black_box(1e-7)));
                let mut r = [$splat(1.0); 12];
                for _ in 0..iters {
                    for x in r.iter_mut() {
                        *x = $fma(*x, m, a);
                    }
                }
                let mut total = 0.0;
                for x in r {
                    total += $sum(x);
                }
                total
            }
            // SAFETY: `pick_fma_loop` returns this function only after the CPU
            // reported every feature in `$features`.
            unsafe { run(iters) }
        }
    };
}

fma_loop!(fma_avx512, "avx512f,fma", _mm512_set1_ps, _mm512_fmadd_ps, |v| _mm512_reduce_add_ps(v));
fma_loop!(fma_avx2, "avx2,fma", _mm256_set1_ps, _mm256_fmadd_ps, |v| {
    let mut lanes = [0f32; 8];
    // SAFETY: `lanes` holds 8 f32.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), v) };
    lanes.iter().sum::<f32>()
});
