//! `cgi-stereo-codegen`: inspect a model's plan or generate its module.
//!
//! ```text
//! cgi-stereo-codegen inspect MODEL.onnx --resolution HxW [--no-fold-bn] [--no-fuse-act] [--no-fuse-afv] [--no-fuse-cgf] [--no-fuse-expand] [--no-stream-pairs] [--no-fuse-context] [--no-fuse-topk] [--no-schedule] [--no-recompute] [--no-pair-rows] [--winograd] [--calibrate N] [--threads N]
//! cgi-stereo-codegen generate MODEL.onnx --resolution HxW --out DIR [--name NAME] [same options]
//! ```

use std::process::ExitCode;

use cgi_stereo_codegen::{report, Builder};

const USAGE: &str = "usage:
  cgi-stereo-codegen inspect MODEL.onnx --resolution HxW [--no-fold-bn] [--no-fuse-act] [--no-fuse-afv] [--no-fuse-cgf] [--no-fuse-expand] [--no-stream-pairs] [--no-fuse-context] [--no-fuse-topk] [--no-schedule] [--no-recompute] [--no-pair-rows] [--winograd] [--calibrate N] [--threads N]
  cgi-stereo-codegen generate MODEL.onnx --resolution HxW --out DIR [--name NAME] [--no-fold-bn] [--no-fuse-act] [--no-fuse-afv] [--no-fuse-cgf] [--no-fuse-expand] [--no-stream-pairs] [--no-fuse-context] [--no-fuse-topk] [--no-schedule] [--no-recompute] [--no-pair-rows] [--winograd] [--calibrate N] [--threads N]";

struct Args {
    command: String,
    model: String,
    height: usize,
    width: usize,
    out: Option<String>,
    name: String,
    fold_bn: bool,
    fuse_act: bool,
    fuse_afv: bool,
    fuse_cgf: bool,
    fuse_expand: bool,
    stream_pairs: bool,
    fuse_context: bool,
    fuse_topk: bool,
    schedule: bool,
    recompute: bool,
    pair_rows: bool,
    winograd: bool,
    calibrate: usize,
    threads: usize,
}

fn parse_resolution(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s
        .to_lowercase()
        .split_once('x')
        .map(|(h, w)| (h.to_string(), w.to_string()))
        .ok_or(format!("resolution '{s}' is not HxW"))?;
    Ok((
        h.parse().map_err(|_| format!("height '{h}' is not a number"))?,
        w.parse().map_err(|_| format!("width '{w}' is not a number"))?,
    ))
}

fn parse(args: &[String]) -> Result<Args, String> {
    let mut it = args.iter();
    let command = it.next().ok_or("missing command")?.clone();
    if command != "inspect" && command != "generate" {
        return Err(format!("unknown command '{command}'"));
    }
    let mut a = Args {
        command,
        model: String::new(),
        height: 0,
        width: 0,
        out: None,
        name: "cgi_stereo".into(),
        fold_bn: true,
        fuse_act: true,
        fuse_afv: true,
        fuse_cgf: true,
        fuse_expand: true,
        stream_pairs: true,
        fuse_context: true,
        fuse_topk: true,
        schedule: true,
        recompute: true,
        pair_rows: true,
        winograd: false,
        calibrate: 0,
        threads: 1,
    };
    let mut resolution = None;
    while let Some(arg) = it.next() {
        let mut value = |what: &str| it.next().cloned().ok_or(format!("{what} needs a value"));
        match arg.as_str() {
            "--resolution" => resolution = Some(parse_resolution(&value("--resolution")?)?),
            "--out" => a.out = Some(value("--out")?),
            "--name" => a.name = value("--name")?,
            "--no-fold-bn" => a.fold_bn = false,
            "--no-fuse-act" => a.fuse_act = false,
            "--no-fuse-afv" => a.fuse_afv = false,
            "--no-fuse-cgf" => a.fuse_cgf = false,
            "--no-fuse-expand" => a.fuse_expand = false,
            "--no-stream-pairs" => a.stream_pairs = false,
            "--no-fuse-context" => a.fuse_context = false,
            "--no-fuse-topk" => a.fuse_topk = false,
            "--no-schedule" => a.schedule = false,
            "--no-recompute" => a.recompute = false,
            "--no-pair-rows" => a.pair_rows = false,
            "--winograd" => a.winograd = true,
            "--calibrate" => {
                let v = value("--calibrate")?;
                a.calibrate = v.parse().map_err(|_| format!("--calibrate '{v}' is not a number of pairs"))?;
            }
            "--threads" => {
                let v = value("--threads")?;
                a.threads = v.parse().map_err(|_| format!("--threads '{v}' is not a number of threads"))?;
            }
            s if s.starts_with("--") => return Err(format!("unknown option '{s}'")),
            s if a.model.is_empty() => a.model = s.to_string(),
            s => return Err(format!("unexpected argument '{s}'")),
        }
    }
    if a.model.is_empty() {
        return Err("missing MODEL.onnx".into());
    }
    (a.height, a.width) = resolution.ok_or("missing --resolution HxW")?;
    if a.command == "generate" && a.out.is_none() {
        return Err("generate needs --out DIR".into());
    }
    Ok(a)
}

fn main() -> ExitCode {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let args = match parse(&argv) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    let builder = Builder::new(&args.model)
        .resolution(args.height, args.width)
        .module_name(&args.name)
        .fold_batchnorm(args.fold_bn)
        .fuse_activations(args.fuse_act)
        .fuse_afv(args.fuse_afv)
        .fuse_cgf(args.fuse_cgf)
        .fuse_expand_depthwise(args.fuse_expand)
        .stream_conv_pairs(args.stream_pairs)
        .fuse_context_upsample(args.fuse_context)
        .fuse_topk_regression(args.fuse_topk)
        .schedule_for_memory(args.schedule)
        .recompute_for_memory(args.recompute)
        .pair_rows(args.pair_rows)
        .winograd(args.winograd)
        .calibrate(args.calibrate)
        .threads(args.threads);
    let result = match args.command.as_str() {
        "inspect" => builder.compile().map(|c| {
            print!("{}", report::table(&c));
            print!("{}", report::fp16_report(&c));
            print!("{}", report::calibration(&c));
            println!("{}", report::peak(&c));
            println!("{}", report::totals(&c));
        }),
        _ => builder.generate(args.out.as_deref().unwrap_or(".")).map(|g| {
            println!("wrote {} and {}", g.source.display(), g.weights.display());
            println!("{}", report::totals(&g.compiled));
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
