"""ONNX graph rewrites applied after export: exact, and checked by the exporter's verification.

`fold_same_pads` removes the explicit zero Pad nodes that TensorFlow "SAME" padding leaves in front
of every I3D convolution and max pool. ONNX Conv and MaxPool take asymmetric `pads` themselves, so
the padded copy of each activation (and the chain of Shape/Slice/Concat ops that computes the pads)
disappears; ONNX Runtime then runs the padding inside its convolution kernels.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import onnx
from onnx import helper
from onnx.reference import ReferenceEvaluator

# Ops whose output is never negative when their (data) inputs are not.
_SIGN_PRESERVING = {"MaxPool", "Concat", "Pad"}


def constant_value(model: onnx.ModelProto, name: str, producers: dict[str, onnx.NodeProto]) -> np.ndarray | None:
    """Evaluate `name` if it depends on initializers and constant-producing nodes only, else None."""
    graph = model.graph
    initializers = {init.name: init for init in graph.initializer}
    graph_inputs = {value.name for value in graph.input}
    needed: list[onnx.NodeProto] = []
    used_initializers: set[str] = set()
    seen: set[str] = set()
    stack = [name]
    while stack:
        tensor = stack.pop()
        if tensor in seen or tensor == "":
            continue
        seen.add(tensor)
        if tensor in initializers:
            used_initializers.add(tensor)
            continue
        if tensor in graph_inputs or tensor not in producers:
            return None
        node = producers[tensor]
        if any(attr.type == onnx.AttributeProto.GRAPH for attr in node.attribute):
            return None  # control flow: not a plain constant chain
        if node not in needed:
            needed.append(node)
        stack.extend(node.input)
    order = {id(node): index for index, node in enumerate(graph.node)}
    needed.sort(key=lambda node: order[id(node)])
    subgraph = helper.make_graph(
        needed,
        "constant_chain",
        inputs=[],
        outputs=[helper.make_tensor_value_info(name, onnx.TensorProto.UNDEFINED, None)],
        initializer=[initializers[i] for i in sorted(used_initializers)],
    )
    (value,) = ReferenceEvaluator(helper.make_model(subgraph, opset_imports=model.opset_import)).run(None, {})
    return np.asarray(value)


def _non_negative(name: str, producers: dict[str, onnx.NodeProto], memo: dict[str, bool]) -> bool:
    """Whether `name` is provably >= 0: a Relu, or sign-preserving ops over such tensors."""
    if name in memo:
        return memo[name]
    node = producers.get(name)
    if node is None:
        result = False
    elif node.op_type == "Relu":
        result = True
    elif node.op_type in _SIGN_PRESERVING:
        data = node.input if node.op_type == "Concat" else node.input[:1]
        result = all(_non_negative(i, producers, memo) for i in data)
    else:
        result = False
    memo[name] = result
    return result


def _ints(node: onnx.NodeProto, attribute: str) -> list[int] | None:
    for attr in node.attribute:
        if attr.name == attribute:
            return list(attr.ints)
    return None


def _set_ints(node: onnx.NodeProto, attribute: str, values: list[int]) -> None:
    for attr in list(node.attribute):
        if attr.name == attribute:
            node.attribute.remove(attr)
    node.attribute.append(helper.make_attribute(attribute, values))


def _foldable_into(consumer: onnx.NodeProto, pad_output: str, non_negative_input: bool) -> bool:
    if consumer.input[:1] != [pad_output] or pad_output in consumer.input[1:]:
        return False
    auto_pad = next((attr.s for attr in consumer.attribute if attr.name == "auto_pad"), b"NOTSET")
    if auto_pad not in (b"NOTSET", b""):
        return False
    if consumer.op_type == "Conv":
        return True
    # MaxPool ignores its pads (as if -inf); that equals zero padding only over non-negative data.
    return consumer.op_type == "MaxPool" and non_negative_input and len(consumer.output) == 1


def fold_same_pads(model: onnx.ModelProto) -> int:
    """Fold constant zero Pad nodes into the Conv/MaxPool nodes they feed; returns how many went.

    A Pad is folded only when its pads are constant, its mode is "constant" with value 0, it pads
    the spatial axes only, and every consumer can absorb it exactly.
    """
    graph = model.graph
    producers = {output: node for node in graph.node for output in node.output}
    consumers: dict[str, list[onnx.NodeProto]] = defaultdict(list)
    for node in graph.node:
        for name in node.input:
            consumers[name].append(node)
    graph_outputs = {value.name for value in graph.output}
    memo: dict[str, bool] = {}
    folded: list[onnx.NodeProto] = []
    for pad in [node for node in graph.node if node.op_type == "Pad"]:
        mode = next((attr.s for attr in pad.attribute if attr.name == "mode"), b"constant")
        if mode != b"constant" or len(pad.input) < 2 or pad.output[0] in graph_outputs:
            continue
        if len(pad.input) > 3 and pad.input[3]:
            continue  # explicit axes: not produced by torch's exporter, not handled
        if len(pad.input) > 2 and pad.input[2]:
            fill = constant_value(model, pad.input[2], producers)
            if fill is None or np.any(fill != 0):
                continue
        pads = constant_value(model, pad.input[1], producers)
        if pads is None:
            continue
        pads = [int(p) for p in pads.reshape(-1)]
        rank = len(pads) // 2
        begins, ends = pads[:rank], pads[rank:]
        if rank < 3 or any(p < 0 for p in pads) or begins[:2] != [0, 0] or ends[:2] != [0, 0]:
            continue
        users = consumers[pad.output[0]]
        non_negative = _non_negative(pad.input[0], producers, memo)
        if not users or not all(_foldable_into(user, pad.output[0], non_negative) for user in users):
            continue
        spatial = begins[2:] + ends[2:]
        for user in users:
            current = _ints(user, "pads") or [0] * len(spatial)
            _set_ints(user, "pads", [a + b for a, b in zip(current, spatial, strict=True)])
            user.input[0] = pad.input[0]
        folded.append(pad)
    for pad in folded:
        graph.node.remove(pad)
    _remove_dead_nodes(graph)
    return len(folded)


def _subgraph_inputs(node: onnx.NodeProto) -> set[str]:
    """Outer-scope names that a node's subgraphs (If/Loop bodies) read."""
    names: set[str] = set()
    for attr in node.attribute:
        graphs = [attr.g] if attr.type == onnx.AttributeProto.GRAPH else list(attr.graphs)
        for body in graphs:
            for inner in body.node:
                names.update(inner.input)
                names |= _subgraph_inputs(inner)
    return names


def _remove_dead_nodes(graph: onnx.GraphProto) -> None:
    live = {value.name for value in graph.output}
    kept: list[onnx.NodeProto] = []
    for node in reversed(graph.node):
        if any(output in live for output in node.output):
            kept.append(node)
            live.update(node.input)
            live |= _subgraph_inputs(node)
    kept.reverse()
    del graph.node[:]
    graph.node.extend(kept)
    unused = [init for init in graph.initializer if init.name not in live]
    for init in unused:
        graph.initializer.remove(init)
