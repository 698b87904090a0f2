"""Tests of the post-export graph rewrites: folding SAME pads, and the RoI level merge by gather."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
import torchvision.ops.poolers
from onnx import TensorProto, helper, numpy_helper

from importance import detector as detector_model
from importance import graph_passes, onnx_export
from importance import model as im


def run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    return session.run(None, {"x": x})[0]


def pad_then(op: str, relu_first: bool, fill: float = 0.0, weight_seed: int = 0) -> onnx.ModelProto:
    """x [1,2,5,6] -> (Relu) -> Pad (1,0 | 2,1) -> Conv 3x3 or MaxPool 3x3 -> y."""
    nodes = []
    source = "x"
    if relu_first:
        nodes.append(helper.make_node("Relu", ["x"], ["r"]))
        source = "r"
    pads = numpy_helper.from_array(np.array([0, 0, 1, 0, 0, 0, 2, 1], np.int64), "pads")
    initializers = [pads]
    pad_inputs = [source, "pads"]
    if fill != 0.0:
        initializers.append(numpy_helper.from_array(np.array(fill, np.float32), "fill"))
        pad_inputs.append("fill")
    nodes.append(helper.make_node("Pad", pad_inputs, ["p"], mode="constant"))
    if op == "Conv":
        weight = np.random.default_rng(weight_seed).standard_normal((3, 2, 3, 3)).astype(np.float32)
        initializers.append(numpy_helper.from_array(weight, "w"))
        nodes.append(helper.make_node("Conv", ["p", "w"], ["y"], kernel_shape=[3, 3], strides=[2, 1]))
    else:
        nodes.append(helper.make_node("MaxPool", ["p"], ["y"], kernel_shape=[3, 3], strides=[2, 1]))
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2, 5, 6])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3 if op == "Conv" else 2, 2, 7])],
        initializers,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


@pytest.mark.parametrize(("op", "relu_first"), [("Conv", False), ("Conv", True), ("MaxPool", True)])
def test_zero_pads_fold_into_the_consumer_exactly(op: str, relu_first: bool) -> None:
    model = pad_then(op, relu_first)
    x = np.random.default_rng(1).standard_normal((1, 2, 5, 6)).astype(np.float32)
    expected = run(model, x)
    assert graph_passes.fold_same_pads(model) == 1
    assert [node.op_type for node in model.graph.node if node.op_type == "Pad"] == []
    consumer = next(node for node in model.graph.node if node.op_type == op)
    assert next(list(a.ints) for a in consumer.attribute if a.name == "pads") == [1, 0, 2, 1]
    assert not any(init.name == "pads" for init in model.graph.initializer)
    onnx.checker.check_model(model)
    np.testing.assert_array_equal(run(model, x), expected)


def test_max_pool_over_possibly_negative_data_keeps_its_pad() -> None:
    # MaxPool's own pads act as -inf, so folding a zero pad over negative values would change them.
    model = pad_then("MaxPool", relu_first=False)
    assert graph_passes.fold_same_pads(model) == 0
    assert sum(node.op_type == "Pad" for node in model.graph.node) == 1


def test_a_non_zero_fill_keeps_its_pad() -> None:
    model = pad_then("Conv", relu_first=True, fill=1.0)
    assert graph_passes.fold_same_pads(model) == 0


def test_the_exported_i3d_has_no_pad_left_and_matches_pytorch(tmp_path) -> None:
    model = im.build("tiny")
    im.random_init(model, 5)
    out = tmp_path / "tiny.onnx"
    assert onnx_export.export_importance(model, out, {"trained": False}) <= onnx_export.IMPORTANCE_TOLERANCE
    loaded = onnx.load(str(out))
    assert not any(node.op_type == "Pad" for node in loaded.graph.node)
    meta = json.loads({p.key: p.value for p in loaded.metadata_props}[onnx_export.METADATA_KEY])
    assert meta["folded_pads"] == 52  # every Unit3D and max pool of Inception-V1 I3D


def test_merge_by_gather_equals_torchvisions_scatter() -> None:
    generator = torch.Generator().manual_seed(0)
    levels = torch.randint(0, 4, (57,), generator=generator)
    levels[:3] = 2  # a level may come first, or stay empty below
    levels[levels == 1] = 3
    results = [torch.randn((int((levels == level).sum()), 5, 7, 7), generator=generator) for level in range(4)]
    expected = torchvision.ops.poolers._onnx_merge_levels(levels, results)
    torch.testing.assert_close(detector_model._merge_levels_by_gather(levels, results), expected, rtol=0, atol=0)


def test_the_merge_patch_is_undone_after_export() -> None:
    original = torchvision.ops.poolers._onnx_merge_levels
    with detector_model.export_friendly_roi_merge():
        assert torchvision.ops.poolers._onnx_merge_levels is not original
    assert torchvision.ops.poolers._onnx_merge_levels is original
