#!/usr/bin/env python3
"""Time ONNX Runtime on the project's ONNX file at one fixed resolution, for
the side-by-side comparison with `stereo-demo bench --vs-tract`.

The input is the bundled Motorcycle pair resized to HxW (bilinear) and
normalised as the model expects (ImageNet mean/std, planar). The demo fits the
pair by box downscaling and cropping, so pixel values differ slightly; the
network's cost does not depend on them. ONNX Runtime runs fp32 (it has no fp16
convolution on CPU) with all graph optimisations.

Prints one line per thread count:
  ort: resolution=HxW threads=<n> ort_ms=<median> gmacs=<achieved GMAC/s>
(`gmacs` only with --macs, e.g. from `cgi-stereo-codegen inspect`'s totals).

  python tools/bench_ort.py [--model models/cgi_stereo_random.onnx]
      [--resolution 256x512] [--threads 1,2] [--iters 9] [--macs N]
"""

import argparse
import os
import statistics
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


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=os.path.join(ROOT, "models", "cgi_stereo_random.onnx"))
    p.add_argument("--resolution", default="256x512", help="HxW, multiples of 32")
    p.add_argument("--threads", default="1,2", help="comma-separated intra-op thread counts")
    p.add_argument("--iters", type=int, default=9, help="timed runs per thread count (after one warm-up)")
    p.add_argument("--macs", type=int, default=0, help="multiply-accumulates per inference, for gmacs=")
    args = p.parse_args()
    h, w = (int(v) for v in args.resolution.lower().split("x"))
    if h % 32 or w % 32:
        p.error("H and W must be multiples of 32")
    sample = os.path.join(ROOT, "samples", "motorcycle")
    feeds = {"left": load(os.path.join(sample, "left.png"), h, w), "right": load(os.path.join(sample, "right.png"), h, w)}
    for threads in (int(t) for t in args.threads.split(",")):
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        sess = ort.InferenceSession(args.model, opts, providers=["CPUExecutionProvider"])
        out = sess.get_outputs()[0].name
        sess.run([out], feeds)
        times = []
        for _ in range(max(1, args.iters)):
            t = time.perf_counter()
            sess.run([out], feeds)
            times.append((time.perf_counter() - t) * 1e3)
        ms = statistics.median(times)
        gmacs = f" gmacs={args.macs / (ms * 1e6):.2f}" if args.macs else ""
        print(f"ort: resolution={h}x{w} threads={threads} ort_ms={ms:.1f}{gmacs}", flush=True)


if __name__ == "__main__":
    main()
