"""Two ONNX files are the same model up to float rounding: the graph (nodes, their attributes, inputs
and outputs), the metadata and every initializer's name, type and shape exactly, the initializers'
values within a tolerance.

Why not bytes: PyTorch promises no bit equality across instruction sets. A model re-exported on an AMD
CPU with AVX2 differed from the one committed on an Intel CPU with AMX in one weight's last bit (issue
33), which is a rounding difference, not another model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper


def _structure(model: onnx.ModelProto) -> tuple[object, ...]:
    graph = model.graph
    nodes = []
    for node in graph.node:
        attributes = []
        for a in node.attribute:
            # A tensor attribute (a Constant's value) is a weight: compared with the initializers.
            value = None if a.HasField("t") else onnx.helper.get_attribute_value(a)
            attributes.append((a.name, a.type, repr(value)))
        nodes.append((node.op_type, node.domain, tuple(node.input), tuple(node.output), tuple(attributes)))
    return (
        tuple(nodes),
        tuple(i.SerializeToString() for i in graph.input),
        tuple(o.SerializeToString() for o in graph.output),
        tuple((p.key, p.value) for p in model.metadata_props),
        tuple((o.domain, o.version) for o in model.opset_import),
    )


def _weights(model: onnx.ModelProto) -> dict[str, np.ndarray]:
    weights = {init.name: numpy_helper.to_array(init) for init in model.graph.initializer}
    for node in model.graph.node:
        for a in node.attribute:
            if a.HasField("t"):
                weights[f"{node.output[0]}/{a.name}"] = numpy_helper.to_array(a.t)
    return weights


def weight_difference(fresh: Path, committed: Path) -> float:
    """The largest absolute difference between the two models' weights, after checking that they
    are otherwise the same model (AssertionError naming what differs)."""
    a, b = onnx.load(str(fresh)), onnx.load(str(committed))
    sa, sb = _structure(a), _structure(b)
    for part, x, y in zip(("nodes", "inputs", "outputs", "metadata", "opsets"), sa, sb, strict=True):
        assert x == y, f"{fresh.name}: the {part} differ from {committed}"
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys(), f"{fresh.name}: other initializers than {committed}"
    worst = 0.0
    for name, x in wa.items():
        y = wb[name]
        assert (x.dtype, x.shape) == (y.dtype, y.shape), (
            f"{fresh.name}: {name} is {x.dtype}{x.shape}, not {y.dtype}{y.shape}"
        )
        if x.dtype.kind == "f":
            worst = max(worst, float(np.abs(x.astype(np.float64) - y.astype(np.float64)).max(initial=0.0)))
        else:
            assert np.array_equal(x, y), f"{fresh.name}: {name} differs from {committed}"
    return worst
