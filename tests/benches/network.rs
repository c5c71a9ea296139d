//! Whole-network and per-stage latency of the generated kernels at the two
//! benchmark resolutions, with tract on the same ONNX file and input in the
//! same run (so the ratio holds on a noisy machine).
//!
//! `cargo bench -p cgi-stereo-tests --bench network`
//!
//! Stages are timed inside full inferences (a probe timestamps every step):
//! `features` (the 2D feature network, up to the first cost volume),
//! `volume` (AFV, hourglass with CGF: every step on a 5-D tensor) and
//! `regression` (top-2, upsampling: the rest).

use std::time::{Duration, Instant};

use cgi_stereo_runtime as rt;
use cgi_stereo_tests::{inputs, kernel, Kernel};
use criterion::{criterion_group, criterion_main, Criterion};
use stereo_demo::reference::Reference;

/// Time per stage of one probed inference.
#[derive(Default)]
struct Stages {
    last: Option<Instant>,
    seen_volume: bool,
    times: [Duration; 3],
}

impl rt::Probe for Stages {
    fn tensor(&mut self, _name: &str, shape: &[usize], _data: rt::TensorData<'_>) {
        let now = Instant::now();
        let dt = self.last.map_or(Duration::ZERO, |t| now - t);
        self.last = Some(now);
        let stage = if shape.len() == 5 {
            self.seen_volume = true;
            1
        } else if self.seen_volume {
            2
        } else {
            0
        };
        self.times[stage] += dt;
    }
}

fn network(c: &mut Criterion, name: &str) {
    let k: Kernel = kernel(name);
    let pair = inputs::motorcycle(k.h, k.w);
    let images = rt::image::Images::Rgb8 { left: &pair.left, right: &pair.right };
    let res = format!("{}x{}", k.h, k.w);
    let mut g = c.benchmark_group(format!("network_{res}"));
    g.sample_size(10).measurement_time(Duration::from_secs(if k.h > 256 { 60 } else { 20 }));
    for threads in [1, 2] {
        g.bench_function(format!("ours_{threads}_thread"), |b| {
            b.iter(|| (k.run_threads)(images, threads).expect("ours"))
        });
    }
    // The same model with the fused blocks (AFV, expansion + depthwise) off, in the same run.
    let unfused: Kernel = kernel(&format!("{name}_blocks_unfused"));
    g.bench_function("ours_1_thread_unfused_blocks", |b| {
        b.iter(|| (unfused.run_threads)(images, 1).expect("ours, blocks unfused"))
    });
    let tract = Reference::new(std::path::Path::new(k.onnx), k.h, k.w, &[]).expect("tract");
    g.bench_function("tract", |b| b.iter(|| tract.run(&pair.left_f32, &pair.right_f32).expect("tract")));
    g.finish();

    let mut g = c.benchmark_group(format!("stages_{res}"));
    g.sample_size(10).measurement_time(Duration::from_secs(if k.h > 256 { 60 } else { 20 }));
    for (i, stage) in ["features", "volume", "regression"].into_iter().enumerate() {
        g.bench_function(stage, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let mut s = Stages { last: Some(Instant::now()), ..Stages::default() };
                    (k.run)(images, &mut s).expect("ours");
                    total += s.times[i];
                }
                total
            })
        });
    }
    g.finish();
}

fn benches(c: &mut Criterion) {
    network(c, "synth_256x512");
    network(c, "synth_384x1248");
}

criterion_group!(network_benches, benches);
criterion_main!(network_benches);
