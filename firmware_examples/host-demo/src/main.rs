//! `stereo-demo`: run the generated CGI-Stereo kernel on a stereo pair.
//!
//! ```text
//! stereo-demo [--left L.png --right R.png] [--out disparity.png] [--verify] [--iters N]
//! stereo-demo eval --left L.png --right R.png --gt GT.pfm [--mask M.png] [--out D.png]
//! stereo-demo bench [--vs-tract] [--iters N] [--threads T] [--stages K] [--left L.png --right R.png]
//! ```
//! Without arguments it runs on the bundled Middlebury pair and writes
//! `disparity.png`. The model and resolution are fixed at build time
//! (`STEREO_DEMO_MODEL`, `STEREO_DEMO_RESOLUTION`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use cgi_stereo_runtime as rt;
use stereo_demo::{colormap, fit, image, metrics, pfm, reference::Reference};

mod bench;

include!(concat!(env!("OUT_DIR"), "/model.rs"));

/// The activation arena lives in `.bss`, as it would in firmware.
static ARENA: Mutex<model::Arena> = Mutex::new(model::Arena::new());

const MODEL_PATH: &str = env!("STEREO_DEMO_MODEL_PATH");
const COST_TENSOR: &str = env!("STEREO_DEMO_COST_TENSOR");
const SAMPLES: &str = env!("STEREO_DEMO_SAMPLES");

fn maxdisp() -> f32 {
    env!("STEREO_DEMO_MAXDISP").parse().unwrap_or(192.0)
}

#[derive(Default)]
struct Opts {
    eval: bool,
    bench: bool,
    vs_tract: bool,
    threads: usize,
    stages: usize,
    left: Option<PathBuf>,
    right: Option<PathBuf>,
    out: Option<PathBuf>,
    gt: Option<PathBuf>,
    mask: Option<PathBuf>,
    verify: bool,
    iters: usize,
}

const USAGE: &str = "usage: stereo-demo [--left L.png --right R.png] [--out D.png] [--verify] [--iters N]
       stereo-demo eval --left L.png --right R.png --gt GT.pfm [--mask M.png] [--out D.png]
       stereo-demo bench [--vs-tract] [--iters N] [--threads T] [--stages K] [--left L.png --right R.png]";

fn parse_args() -> Result<Opts> {
    let mut o = Opts { iters: 3, threads: 1, ..Opts::default() };
    let mut args = std::env::args().skip(1).peekable();
    match args.peek().map(String::as_str) {
        Some("eval") => o.eval = true,
        Some("bench") => {
            o.bench = true;
            o.iters = 9;
        }
        _ => {}
    }
    if o.eval || o.bench {
        args.next();
    }
    while let Some(a) = args.next() {
        let mut val = |name: &str| args.next().with_context(|| format!("{name} needs a value\n{USAGE}"));
        match a.as_str() {
            "--left" => o.left = Some(val("--left")?.into()),
            "--right" => o.right = Some(val("--right")?.into()),
            "--out" => o.out = Some(val("--out")?.into()),
            "--gt" => o.gt = Some(val("--gt")?.into()),
            "--mask" => o.mask = Some(val("--mask")?.into()),
            "--verify" => o.verify = true,
            "--iters" => o.iters = val("--iters")?.parse().context("--iters")?,
            "--threads" if o.bench => o.threads = val("--threads")?.parse().context("--threads")?,
            "--stages" if o.bench => o.stages = val("--stages")?.parse().context("--stages")?,
            "--vs-tract" if o.bench => o.vs_tract = true,
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => bail!("unknown argument '{other}'\n{USAGE}"),
        }
    }
    if o.left.is_some() != o.right.is_some() {
        bail!("give both --left and --right\n{USAGE}");
    }
    if o.eval && (o.left.is_none() || o.gt.is_none()) {
        bail!("eval needs --left, --right and --gt\n{USAGE}");
    }
    Ok(o)
}

/// Collects one named tensor from a probed inference.
struct Capture {
    name: &'static str,
    data: Vec<f32>,
}

impl rt::Probe for Capture {
    fn tensor(&mut self, name: &str, _shape: &[usize], data: rt::TensorData<'_>) {
        if name == self.name {
            self.data = (0..data.len()).map(|i| data.get_f32(i)).collect();
        }
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    let opts = parse_args()?;
    let samples = PathBuf::from(SAMPLES).join("motorcycle");
    let left_path = opts.left.clone().unwrap_or_else(|| samples.join("left.png"));
    let right_path = opts.right.clone().unwrap_or_else(|| samples.join("right.png"));
    let left = image::load_png(&left_path)?;
    let right = image::load_png(&right_path)?;
    let (h, w) = (model::HEIGHT, model::WIDTH);
    let fitted = fit::fit(&left, &right, h, w)?;
    let l: &[u8; model::INPUT_LEN] = fitted.left.as_slice().try_into()?;
    let r: &[u8; model::INPUT_LEN] = fitted.right.as_slice().try_into()?;
    let mut disparity: Box<[f32; model::OUTPUT_LEN]> =
        vec![0f32; model::OUTPUT_LEN].into_boxed_slice().try_into().map_err(|_| anyhow::anyhow!("output buffer"))?;
    let mut arena = ARENA.lock().map_err(|_| anyhow::anyhow!("arena lock poisoned"))?;
    if opts.bench {
        let o =
            bench::BenchOpts { iters: opts.iters, threads: opts.threads, vs_tract: opts.vs_tract, stages: opts.stages };
        return bench::run(&mut arena, &fitted, std::path::Path::new(MODEL_PATH), &o);
    }

    model::infer_rgb8(&mut arena, l, r, &mut disparity).map_err(|e| anyhow::anyhow!("inference: {e}"))?;
    let mut times = Vec::with_capacity(opts.iters);
    for _ in 0..opts.iters.max(1) {
        let t = Instant::now();
        model::infer_rgb8(&mut arena, l, r, &mut disparity).map_err(|e| anyhow::anyhow!("inference: {e}"))?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];

    let full = fitted.restore(&disparity[..], w);
    let (oh, ow) = fitted.orig;
    let out = opts.out.clone().unwrap_or_else(|| PathBuf::from("disparity.png"));
    let mut sorted: Vec<f32> = full.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f32::total_cmp);
    let p99 = sorted.get(sorted.len() * 99 / 100).copied().unwrap_or(1.0);
    let scale = (p99.max(1.0) / 8.0).ceil() * 8.0;
    image::save_png(&out, &colormap::render(&full, ow, oh, scale))?;
    let model_name =
        std::path::Path::new(MODEL_PATH).file_name().map_or("model".into(), |f| f.to_string_lossy().into_owned());
    println!(
        "{}: {ow}x{oh}, disparity {:.1}..{:.1} px, colour scale 0 (blue) .. {scale} px (red)",
        out.display(),
        sorted.first().unwrap_or(&0.0),
        sorted.last().unwrap_or(&0.0)
    );
    println!(
        "latency: {median:.1} ms median of {} runs ({model_name} at {h}x{w}, input {}x{} downscaled x{}, arena {} KiB, weights {} KiB)",
        times.len(),
        left.width,
        left.height,
        fitted.factor,
        model::ARENA_BYTES / 1024,
        model::WEIGHT_BYTES / 1024
    );

    if opts.eval {
        let gt = pfm::read(opts.gt.as_deref().context("--gt")?)?;
        if (gt.width, gt.height) != (ow, oh) {
            bail!("ground truth is {}x{}, images are {ow}x{oh}", gt.width, gt.height);
        }
        let mask = match &opts.mask {
            Some(m) => {
                let m = image::load_png(m)?;
                if (m.width, m.height) != (ow, oh) {
                    bail!("mask is {}x{}, images are {ow}x{oh}", m.width, m.height);
                }
                Some(m.data.chunks_exact(3).map(|p| p[0] > 127).collect::<Vec<bool>>())
            }
            None => None,
        };
        println!("{}", metrics::accuracy(&full, &gt.data, mask.as_deref(), maxdisp()));
    }

    if opts.verify {
        verify(&mut arena, &fitted, l, r, &disparity[..])?;
    }
    Ok(())
}

/// Compare with tract on the same ONNX file and input; prints the `verify:` line.
fn verify(
    arena: &mut model::Arena,
    fitted: &fit::Fitted,
    l: &[u8; model::INPUT_LEN],
    r: &[u8; model::INPUT_LEN],
    ours: &[f32],
) -> Result<()> {
    let (h, w) = (model::HEIGHT, model::WIDTH);
    if COST_TENSOR.is_empty() {
        bail!("the model has no TopK node: no cost volume to compare");
    }
    // First, so a build without tract says so before it runs anything.
    let reference =
        Reference::new(std::path::Path::new(MODEL_PATH), h, w, &["disparity".to_string(), COST_TENSOR.to_string()])?;
    let mut cap = Capture { name: COST_TENSOR, data: Vec::new() };
    let mut scratch: Box<[f32; model::OUTPUT_LEN]> =
        vec![0f32; model::OUTPUT_LEN].into_boxed_slice().try_into().map_err(|_| anyhow::anyhow!("buffer"))?;
    model::infer_probed(arena, rt::image::Images::Rgb8 { left: l, right: r }, &mut scratch, &mut cap)
        .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
    let outs =
        reference.run(&fit::normalised_planar(&fitted.left, h, w), &fit::normalised_planar(&fitted.right, h, w))?;
    let (ref_disp, ref_cost) = (&outs[0], &outs[1]);
    let levels = ref_cost.len() / ((h / 4) * (w / 4));
    let ours_top = metrics::top2(&cap.data, levels);
    let ref_top = metrics::top2(ref_cost, levels);
    let agree: Vec<bool> = ours_top.iter().zip(&ref_top).map(|(a, b)| a.0 == b.0).collect();
    let (pct, mean, max) = metrics::agreement(ours, ref_disp, &agree, h, w);
    println!(
        "verify: cost_rel_l2={:.3e} disp_agree_pct={pct:.2} disp_mean_abs_px={mean:.4} disp_max_abs_px={max:.4}",
        metrics::rel_l2(&cap.data, ref_cost)
    );
    Ok(())
}
