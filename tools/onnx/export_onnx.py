#!/usr/bin/env python3
"""Writes a viewmap model file (.vmnet) as an ONNX graph, batch norm folded.

The peer that issue 22 measures the networks against: the same
architecture and weights in ONNX Runtime, what a user would pick instead
of `viewmap label`. Not part of the build or the tests; run by
`tools/onnx/compare.py` (see docs/performance.md).

    python3 tools/onnx/export_onnx.py models/view.vmnet /tmp/view.onnx

The graph takes `rgb` (N, 3, H, W) and `geometry` (N, 2, H, W), encoded as
viewmap encodes them (src/segnet/infer.rs), H and W multiples of the
network's stride, and gives `probabilities` (N, C, H, W): the softmax of
the logits, as `viewmap label` writes them. The layers follow
src/segnet/model/mod.rs (`Network::infer_gemm`, the reference pass):

- encoder: two branches of conv3x3 + batch norm + ReLU modules, the depth
  branch added into the RGB branch after each stage, 2x2 max pooling
  between stages (each branch pooled; the fused RGB map is the skip);
- the global-context module, if any: the channel means through two dense
  layers (ReLU between), added at every position;
- decoder: nearest 2x upsampling, a module, the skip added, a module;
- a 1x1 classifier with bias, then the softmax.

Needs numpy and onnx.
"""

import argparse
import hashlib
import json
import struct
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

MAGIC = b"VIEWMAP-NET\0"
BN_EPS = 1e-5  # src/segnet/ops.rs BN_EPS


def read_vmnet(path):
    """The header (dict) and the tensors (name -> float32 array) of a model file."""
    data = open(path, "rb").read()
    if len(data) < len(MAGIC) + 12 + 64 or data[: len(MAGIC)] != MAGIC:
        sys.exit(f"{path}: not a viewmap model file (bad magic or too short)")
    body, digest = data[:-64], data[-64:]
    if hashlib.sha256(body).hexdigest().encode() != digest:
        sys.exit(f"{path}: model file is truncated or corrupt (checksum mismatch)")
    (version,) = struct.unpack("<I", body[12:16])
    if version != 1:
        sys.exit(f"{path}: model format version {version} is not supported (this script reads 1)")
    (hlen,) = struct.unpack("<Q", body[16:24])
    header = json.loads(body[24 : 24 + hlen])
    offset = 24 + hlen
    tensors = {}
    for t in header["tensors"]:
        n = t["len"]
        tensors[t["name"]] = np.frombuffer(body, dtype="<f4", count=n, offset=offset).astype(np.float32)
        offset += 4 * n
    if offset != len(body):
        sys.exit(f"{path}: model file has trailing bytes")
    return header, tensors


class Graph:
    """An ONNX graph under construction: nodes and initialisers."""

    def __init__(self):
        self.nodes = []
        self.inits = []
        self.count = 0

    def name(self, stem):
        self.count += 1
        return f"{stem}_{self.count}"

    def const(self, stem, array):
        n = self.name(stem)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(array), n))
        return n

    def op(self, op_type, inputs, stem, **attrs):
        out = self.name(stem)
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=out, **attrs))
        return out

    def conv(self, x, weight, bias, k):
        return self.op(
            "Conv",
            [x, self.const("w", weight), self.const("b", bias)],
            "conv",
            kernel_shape=[k, k],
            pads=[k // 2] * 4,
        )

    def module(self, x, tensors, prefix, cin, cout):
        """conv3x3 + batch norm on running statistics + ReLU, the norm folded in."""
        w = tensors[f"{prefix}.weight"].reshape(cout, cin, 3, 3)
        gamma, beta = tensors[f"{prefix}.gamma"], tensors[f"{prefix}.beta"]
        mean, var = tensors[f"{prefix}.running_mean"], tensors[f"{prefix}.running_var"]
        # The same fold as src/segnet/model/mod.rs folded_batch_norm, in f32.
        scale = (gamma / np.sqrt(var + np.float32(BN_EPS))).astype(np.float32)
        shift = (beta - mean * scale).astype(np.float32)
        y = self.conv(x, (w * scale[:, None, None, None]).astype(np.float32), shift, 3)
        return self.op("Relu", [y], "relu")

    def pool(self, x):
        return self.op("MaxPool", [x], "pool", kernel_shape=[2, 2], strides=[2, 2])

    def add(self, a, b):
        return self.op("Add", [a, b], "add")


def build(header, tensors):
    arch = header["arch"]
    widths, convs, classes = arch["widths"], arch["convs_per_stage"], arch["classes"]
    stages = len(widths)
    g = Graph()
    x = ["rgb", "geometry"]
    cin = [arch["rgb_channels"], arch["geometry_channels"]]
    skips = []
    for s, width in enumerate(widths):
        for j in range(convs):
            for b in range(2):
                x[b] = g.module(x[b], tensors, f"encoder.{b}.{s}.{j}", cin[b], width)
                cin[b] = width
        x[0] = g.add(x[0], x[1])
        if s + 1 < stages:
            skips.append(x[0])
            x = [g.pool(x[0]), g.pool(x[1])]
    y = x[0]
    if arch.get("global_context", False):
        c = widths[-1]
        mean = g.op("ReduceMean", [y], "mean", axes=[2, 3], keepdims=0)
        hidden = g.op(
            "Gemm",
            [mean, g.const("w", tensors["context.hidden.weight"].reshape(c, c)), g.const("b", tensors["context.hidden.bias"])],
            "hidden",
            transB=1,
        )
        hidden = g.op("Relu", [hidden], "relu")
        z = g.op(
            "Gemm",
            [hidden, g.const("w", tensors["context.out.weight"].reshape(c, c)), g.const("b", tensors["context.out.bias"])],
            "shift",
            transB=1,
        )
        z = g.op("Unsqueeze", [z, g.const("axes", np.array([2, 3], np.int64))], "shift4")
        y = g.add(y, z)
    for d in range(stages - 1):
        s = stages - 2 - d
        y = g.op(
            "Resize",
            [y, "", g.const("scales", np.array([1, 1, 2, 2], np.float32))],
            "up",
            mode="nearest",
            coordinate_transformation_mode="asymmetric",
            nearest_mode="floor",
        )
        y = g.module(y, tensors, f"decoder.{d}.0", widths[s + 1], widths[s])
        y = g.add(y, skips[s])
        y = g.module(y, tensors, f"decoder.{d}.1", widths[s], widths[s])
    logits = g.conv(
        y,
        tensors["classifier.weight"].reshape(classes, widths[0], 1, 1),
        tensors["classifier.bias"],
        1,
    )
    g.nodes.append(helper.make_node("Softmax", [logits], ["probabilities"], name="softmax", axis=1))
    io = lambda name, c: helper.make_tensor_value_info(name, TensorProto.FLOAT, ["N", c, "H", "W"])
    graph = helper.make_graph(
        g.nodes,
        f"viewmap_{header['task']}",
        [io("rgb", arch["rgb_channels"]), io("geometry", arch["geometry_channels"])],
        [io("probabilities", classes)],
        initializer=g.inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="viewmap")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("model", help="a viewmap model file (.vmnet)")
    p.add_argument("out", help="the ONNX file to write")
    a = p.parse_args()
    header, tensors = read_vmnet(a.model)
    model = build(header, tensors)
    tmp = a.out + ".tmp"
    onnx.save(model, tmp)
    import os

    os.replace(tmp, a.out)
    arch = header["arch"]
    print(f"{a.model}: {header['task']} network, widths {arch['widths']} -> {a.out} ({len(model.graph.node)} nodes)")


if __name__ == "__main__":
    main()
