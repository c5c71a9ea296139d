#!/usr/bin/env python3
"""Export CGI-Stereo to ONNX with symbolic H and W.

    python tools/export_onnx.py --random-init --seed 0 --out models/cgi_stereo_random.onnx
    python tools/export_onnx.py --checkpoint sceneflow.ckpt --out models/cgi_stereo_sceneflow.onnx

The file has inputs ``left`` and ``right`` (1x3xHxW float32, normalised with the
ImageNet mean/std), first output ``disparity`` (1xHxW float32, pixels), batch 1,
H and W symbolic (any multiple of 32 from 64 to 4096), opset 18, weights inline.
After export the file is checked by running it at two resolutions in ONNX
Runtime (when installed) against PyTorch.
"""

import argparse
import os
import sys

import numpy as np
import onnx
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cgi_stereo import CGIStereo, load_release_checkpoint  # noqa: E402
from cgi_stereo.random_init import random_model  # noqa: E402

OPSET = 18


def build_model(args) -> CGIStereo:
    if args.random_init:
        return random_model(args.seed, args.maxdisp)
    model = CGIStereo(args.maxdisp)
    load_release_checkpoint(model, args.checkpoint)
    return model.eval()


def export(model: CGIStereo, path: str, sample_hw=(128, 256)) -> None:
    h = torch.export.Dim("h", min=2, max=128)
    w = torch.export.Dim("w", min=2, max=128)
    dims = {2: 32 * h, 3: 32 * w}
    left = torch.randn(1, 3, *sample_hw)
    right = torch.randn(1, 3, *sample_hw)
    program = torch.onnx.export(
        model,
        (left, right),
        input_names=["left", "right"],
        output_names=["disparity"],
        opset_version=OPSET,
        dynamo=True,
        dynamic_shapes={"left": dims, "right": dims},
        external_data=False,
    )
    program.optimize()
    proto = program.model_proto
    # The exporter's value_info uses internal symbols that do not unify with the
    # input dims (tract then rejects fixed input facts); shapes are re-inferred
    # by every consumer anyway.
    del proto.graph.value_info[:]
    for value in list(proto.graph.input) + list(proto.graph.output):
        dims_proto = value.type.tensor_type.shape.dim
        names = ["batch", "channels", "height", "width"] if len(dims_proto) == 4 else ["batch", "height", "width"]
        for d, name in zip(dims_proto, names):
            if d.dim_param:
                d.dim_param = name
    onnx.checker.check_model(proto)
    onnx.save(proto, path)


def check_with_onnxruntime(model: CGIStereo, path: str, sizes=((64, 128), (96, 160))) -> None:
    try:
        import onnxruntime as ort
    except ImportError:
        print("onnxruntime not installed: skipped the runtime check")
        return
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    gen = torch.Generator().manual_seed(1)
    for hh, ww in sizes:
        left = torch.randn(1, 3, hh, ww, generator=gen)
        right = torch.randn(1, 3, hh, ww, generator=gen)
        with torch.no_grad():
            ref = model(left, right).numpy()
        got = sess.run(["disparity"], {"left": left.numpy(), "right": right.numpy()})[0]
        if got.shape != (1, hh, ww):
            raise SystemExit(f"ONNX output shape {got.shape} at {hh}x{ww}, expected (1, {hh}, {ww})")
        agree = np.mean(np.abs(got - ref) < 1e-3) * 100
        print(f"onnxruntime check {hh}x{ww}: {agree:.1f} % of pixels within 1e-3 px of PyTorch")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="release-format checkpoint ({'model': state_dict}, keys 'module.*')")
    src.add_argument("--random-init", action="store_true", help="seeded random weights, calibrated BN statistics")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--maxdisp", type=int, default=192, help="multiple of 32 (default 192)")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    if args.maxdisp % 32 != 0 or args.maxdisp <= 0:
        p.error("--maxdisp must be a positive multiple of 32")
    torch.manual_seed(args.seed)
    model = build_model(args)
    export(model, args.out)
    m = onnx.load(args.out)
    ops = sorted({n.op_type for n in m.graph.node})
    size = os.path.getsize(args.out)
    print(f"wrote {args.out}: {len(m.graph.node)} nodes, {len(ops)} op types, {size / 2**20:.1f} MiB")
    print("ops:", " ".join(ops))
    check_with_onnxruntime(model, args.out)


if __name__ == "__main__":
    main()
