"""One exported file serves several resolutions and matches PyTorch."""

import numpy as np
import onnx
import pytest
import torch

import export_onnx
from cgi_stereo.random_init import random_model

ort = pytest.importorskip("onnxruntime")


def test_export_symbolic_hw_runs_at_two_sizes(tmp_path):
    model = random_model(seed=1, maxdisp=64)
    path = str(tmp_path / "m.onnx")
    export_onnx.export(model, path)
    proto = onnx.load(path)
    assert [i.name for i in proto.graph.input] == ["left", "right"]
    assert proto.graph.output[0].name == "disparity"
    assert proto.opset_import[0].version >= 17
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    assert dims[2].dim_param and dims[3].dim_param
    ops = {n.op_type for n in proto.graph.node}
    assert not ops & {"ScatterND", "Where", "Expand", "Shape"}
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    gen = torch.Generator().manual_seed(0)
    for h, w in ((64, 96), (96, 128)):
        left, right = torch.randn(1, 3, h, w, generator=gen), torch.randn(1, 3, h, w, generator=gen)
        with torch.no_grad():
            want = model(left, right).numpy()
        got = sess.run(["disparity"], {"left": left.numpy(), "right": right.numpy()})[0]
        assert got.shape == (1, h, w)
        # Top-2 selection is ill-conditioned with random weights: most pixels agree exactly.
        assert np.mean(np.abs(got - want) < 1e-3) > 0.95
