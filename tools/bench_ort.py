#!/usr/bin/env python3
"""Time ONNX Runtime on the project's ONNX file at one fixed resolution, for
the side-by-side comparison with `stereo-demo bench --vs-tract`.

The input is the bundled Motorcycle pair resized to HxW (bilinear) and
normalised as the model expects (ImageNet mean/std, planar). The demo fits the
pair by box downscaling and cropping, so pixel values differ slightly; the
network's cost does not depend on them. ONNX Runtime runs fp32 (it has no fp16
convolution on CPU) with all graph optimisations.

Prints one line per thread count:
  ort: resolution=HxW threads=<n> ort_ms=<median> gmacs=<achieved GMAC/s> ort_min_ms=<fastest>
(`gmacs` only with --macs, e.g. from `cgi-stereo-codegen inspect`'s totals).

With --vs-ours DEMO (a built `stereo-demo` binary, whose kernel was compiled
for the same resolution), the two alternate instead, so that a slow spell of a
shared machine falls on both: --rounds rounds per thread count, each timing
ONNX Runtime (median of --iters runs) and `DEMO bench --iters N --threads T`
(its `ours_ms=` and `ours_min_ms=`), the one first that went second the round
before. One line per round (medians, their ratio, the fastest runs and theirs)
and a summary per thread count:
  side: resolution=HxW threads=<n> round=<k> ours_ms=<x> ort_ms=<y> ratio=<y/x>
        ours_min_ms=<x> ort_min_ms=<y> ratio_of_mins=<y/x>
  side: resolution=HxW threads=<n> rounds=<r> ratio_median=<x> ratio_min=<x> ratio_max=<x>
        ratio_of_mins_median=<x>

  python tools/bench_ort.py [--model models/cgi_stereo_random.onnx]
      [--resolution 256x512] [--threads 1,2] [--iters 9] [--macs N]
      [--vs-ours target/release/stereo-demo [--rounds 4]]
"""

import argparse
import os
import re
import statistics
import subprocess
import time

import numpy as np
import onnxruntime as ort
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def load(path, h, w):
    img = Image.open(path).convert("RGB").resize((w, h), Image.BILINEAR)
    x = (np.asarray(img, dtype=np.float32) / 255.0 - MEAN) / STD
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])


def session(model, threads):
    """An ONNX Runtime session on `threads` intra-op threads, sequential, all graph optimisations."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model, opts, providers=["CPUExecutionProvider"])


def time_ort(sess, feeds, iters):
    """Median and fastest milliseconds of `iters` runs (after one warm-up)."""
    out = sess.get_outputs()[0].name
    sess.run([out], feeds)
    times = []
    for _ in range(max(1, iters)):
        t = time.perf_counter()
        sess.run([out], feeds)
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), min(times)


def time_ours(demo, resolution, threads, iters):
    """`ours_ms=` and `ours_min_ms=` of one `DEMO bench` run; an error if its kernel is for another resolution."""
    cmd = [demo, "bench", "--iters", str(max(1, iters)), "--threads", str(threads)]
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    m = re.search(r"^bench: resolution=(\S+) threads=\d+ ours_ms=([\d.]+).* ours_min_ms=([\d.]+)", text, re.M)
    if not m:
        raise SystemExit(f"no bench: line from {' '.join(cmd)}:\n{text}")
    if m.group(1) != resolution:
        raise SystemExit(f"{demo} was compiled for {m.group(1)}, not {resolution} (STEREO_DEMO_RESOLUTION)")
    return float(m.group(2)), float(m.group(3))


def side_by_side(args, feeds, resolution):
    """Alternate ONNX Runtime and the demo, round by round, and print their ratios."""
    for threads in (int(t) for t in args.threads.split(",")):
        sess = session(args.model, threads)
        ratios, of_mins = [], []
        for k in range(1, max(1, args.rounds) + 1):
            if k % 2:
                ort_ms, ort_min = time_ort(sess, feeds, args.iters)
                ours_ms, ours_min = time_ours(args.vs_ours, resolution, threads, args.iters)
            else:
                ours_ms, ours_min = time_ours(args.vs_ours, resolution, threads, args.iters)
                ort_ms, ort_min = time_ort(sess, feeds, args.iters)
            ratios.append(ort_ms / ours_ms)
            of_mins.append(ort_min / ours_min)
            print(
                f"side: resolution={resolution} threads={threads} round={k} ours_ms={ours_ms:.1f} "
                f"ort_ms={ort_ms:.1f} ratio={ratios[-1]:.2f} ours_min_ms={ours_min:.1f} "
                f"ort_min_ms={ort_min:.1f} ratio_of_mins={of_mins[-1]:.2f}",
                flush=True,
            )
        print(
            f"side: resolution={resolution} threads={threads} rounds={len(ratios)} "
            f"ratio_median={statistics.median(ratios):.2f} ratio_min={min(ratios):.2f} ratio_max={max(ratios):.2f} "
            f"ratio_of_mins_median={statistics.median(of_mins):.2f}",
            flush=True,
        )


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=os.path.join(ROOT, "models", "cgi_stereo_random.onnx"))
    p.add_argument("--resolution", default="256x512", help="HxW, multiples of 32")
    p.add_argument("--threads", default="1,2", help="comma-separated intra-op thread counts")
    p.add_argument("--iters", type=int, default=9, help="timed runs per thread count (after one warm-up)")
    p.add_argument("--macs", type=int, default=0, help="multiply-accumulates per inference, for gmacs=")
    p.add_argument("--vs-ours", metavar="DEMO", help="alternate with this stereo-demo binary's bench")
    p.add_argument("--rounds", type=int, default=4, help="alternating rounds per thread count (with --vs-ours)")
    args = p.parse_args()
    h, w = (int(v) for v in args.resolution.lower().split("x"))
    if h % 32 or w % 32:
        p.error("H and W must be multiples of 32")
    sample = os.path.join(ROOT, "samples", "motorcycle")
    feeds = {"left": load(os.path.join(sample, "left.png"), h, w), "right": load(os.path.join(sample, "right.png"), h, w)}
    if args.vs_ours:
        side_by_side(args, feeds, f"{h}x{w}")
        return
    for threads in (int(t) for t in args.threads.split(",")):
        ms, fastest = time_ort(session(args.model, threads), feeds, args.iters)
        gmacs = f" gmacs={args.macs / (ms * 1e6):.2f}" if args.macs else ""
        print(f"ort: resolution={h}x{w} threads={threads} ort_ms={ms:.1f}{gmacs} ort_min_ms={fastest:.1f}", flush=True)


if __name__ == "__main__":
    main()
