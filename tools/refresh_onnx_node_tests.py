#!/usr/bin/env python3
"""Refresh tests/fixtures/onnx-node from the `onnx` package's backend node tests.

For every node test whose graph uses only operators the generator supports,
writes `<case>/model.onnx` and `<case>/test_data_set_<i>/{input,output}_<j>.pb`
(the files the ONNX backend test runner reads). The Rust conformance test
reads them, so no test needs Python.

    python tools/refresh_onnx_node_tests.py            # writes tests/fixtures/onnx-node
"""

import argparse
import os
import shutil

import numpy as np
import onnx
from onnx import numpy_helper
from onnx.backend.test.case import node as node_cases

# Operators the generator supports (README, "The model-file contract").
SUPPORTED = set(
    """Conv ConvTranspose BatchNormalization Relu LeakyRelu Sigmoid Tanh Clip Exp Log Sqrt Neg Abs
    Reciprocal Floor Ceil Add Sub Mul Div Pow Max Min Sum Softmax LogSoftmax ReduceMean ReduceSum
    ReduceL2 ReduceSumSquare ReduceMax ReduceMin Concat Slice Pad Reshape Flatten Squeeze Unsqueeze
    Transpose Expand Identity Dropout TopK Resize Upsample Cast Shape Gather Constant ConstantOfShape
    Range Equal Less Greater LessOrEqual GreaterOrEqual Not Where""".split()
)


def tensor_io(model: onnx.ModelProto) -> bool:
    vals = list(model.graph.input) + list(model.graph.output)
    return all(v.type.HasField("tensor_type") for v in vals)


def main() -> None:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join(root, "tests", "fixtures", "onnx-node"))
    args = p.parse_args()
    if os.path.exists(args.out):
        shutil.rmtree(args.out)
    os.makedirs(args.out)
    written = 0
    for case in node_cases.collect_testcases():
        ops = {n.op_type for n in case.model.graph.node}
        if not ops or not ops <= SUPPORTED or not tensor_io(case.model):
            continue
        d = os.path.join(args.out, case.name)
        os.makedirs(d)
        with open(os.path.join(d, "model.onnx"), "wb") as f:
            f.write(case.model.SerializeToString())
        for i, (inputs, outputs) in enumerate(case.data_sets):
            ds = os.path.join(d, f"test_data_set_{i}")
            os.makedirs(ds)
            for kind, values, infos in (("input", inputs, case.model.graph.input), ("output", outputs, case.model.graph.output)):
                for j, (v, info) in enumerate(zip(values, infos)):
                    t = v if isinstance(v, onnx.TensorProto) else numpy_helper.from_array(np.asarray(v), info.name)
                    with open(os.path.join(ds, f"{kind}_{j}.pb"), "wb") as f:
                        f.write(t.SerializeToString())
        written += 1
    print(f"wrote {written} cases to {args.out}")


if __name__ == "__main__":
    main()
