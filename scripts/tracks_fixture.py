#!/usr/bin/env python3
"""Write the fixture models of the importance contract's motion input `tracks` (docs/architecture.md,
"The model contract"), for the CLI tests:

  importance-tracks-tiny.onnx         inputs `boxes` [B,40,4] and `tracks` [B,40,4,5], metadata
                                      "inputs":["boxes","tracks"], history_steps 4, history_step_s 0.1;
                                      scores = sigmoid(A * d + B * v + C * x1 + D) per slot, where
                                      d = sum_h valid_h * (cx - cx_h) (how far the box's centre moved right
                                      since each valid past row), v = sum_h valid_h, x1 the box's left edge:
                                      the history changes the score, and an invalid row counts for nothing
                                      whatever it holds (masked by `valid`)
  broken/importance-tracks-steps.onnx the same graph whose metadata says history_steps 6 (the graph's H is
                                      4): the CLI must refuse it (exit 4)

    scripts/tracks_fixture.py [--out-dir fixtures/models]

tests/python/test_tracks_fixture.py checks that the committed files are what this writes and that they
compute `expected_scores`, the formula the Rust tests hold the CLI to.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

REPO = Path(__file__).resolve().parents[1]
OPSET = 17
PROPOSALS, STEPS, STEP_S = 40, 4, 0.1
HOOD_BOX = [0.07, 0.91, 0.97, 1.0]
# score = sigmoid(A * d + B * v + C * x1 + D)
A, B, C, D = 5.0, 0.25, 1.0, -1.0
FORMULA = (
    f"scores = sigmoid({A} * sum_h valid_h * (cx - cx_h) + {B} * sum_h valid_h + {C} * x1 + {D}), "
    "cx = (x1 + x2) / 2 of `boxes`, cx_h the same of row h of `tracks`"
)


def expected_scores(boxes: np.ndarray, tracks: np.ndarray) -> np.ndarray:
    """The formula in numpy (float64): boxes [B,N,4], tracks [B,N,H,5] -> [B,N]."""
    boxes, tracks = boxes.astype(np.float64), tracks.astype(np.float64)
    cx = (boxes[..., 0] + boxes[..., 2]) / 2
    cx_h = (tracks[..., 0] + tracks[..., 2]) / 2
    valid = tracks[..., 4]
    d = (valid * (cx[..., None] - cx_h)).sum(axis=-1)
    z = A * d + B * valid.sum(axis=-1) + C * boxes[..., 0] + D
    return 1 / (1 + np.exp(-z))


def _constant(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))


def _scalar(name: str, value: float) -> onnx.NodeProto:
    return _constant(name, np.array(value, dtype=np.float32))


def tracks_model(history_steps: int = STEPS) -> onnx.ModelProto:
    """The graph of `expected_scores` for H = STEPS, with `history_steps` in its metadata."""
    boxes = helper.make_tensor_value_info("boxes", TensorProto.FLOAT, ["batch", PROPOSALS, 4])
    tracks = helper.make_tensor_value_info("tracks", TensorProto.FLOAT, ["batch", PROPOSALS, STEPS, 5])
    scores = helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["batch", PROPOSALS])
    nodes = [
        _constant("i0", np.array(0, dtype=np.int64)),
        _constant("i2", np.array(2, dtype=np.int64)),
        _constant("i4", np.array(4, dtype=np.int64)),
        _constant("last", np.array([-1], dtype=np.int64)),
        _scalar("half", 0.5),
        _scalar("a", A),
        _scalar("b", B),
        _scalar("c", C),
        _scalar("d", D),
        # The box now: left edge x1 and centre cx, [B,N].
        helper.make_node("Gather", ["boxes", "i0"], ["x1"], axis=2),
        helper.make_node("Gather", ["boxes", "i2"], ["x2"], axis=2),
        helper.make_node("Add", ["x1", "x2"], ["x1_plus_x2"]),
        helper.make_node("Mul", ["x1_plus_x2", "half"], ["cx"]),
        helper.make_node("Unsqueeze", ["cx", "last"], ["cx_now"]),  # [B,N,1]
        # Its past: centre cx_h and valid_h per row, [B,N,H].
        helper.make_node("Gather", ["tracks", "i0"], ["x1_h"], axis=3),
        helper.make_node("Gather", ["tracks", "i2"], ["x2_h"], axis=3),
        helper.make_node("Gather", ["tracks", "i4"], ["valid"], axis=3),
        helper.make_node("Add", ["x1_h", "x2_h"], ["x1_plus_x2_h"]),
        helper.make_node("Mul", ["x1_plus_x2_h", "half"], ["cx_h"]),
        helper.make_node("Sub", ["cx_now", "cx_h"], ["moved"]),
        helper.make_node("Mul", ["moved", "valid"], ["moved_valid"]),
        helper.make_node("ReduceSum", ["moved_valid", "last"], ["displacement"], keepdims=0),  # [B,N]
        helper.make_node("ReduceSum", ["valid", "last"], ["seen"], keepdims=0),  # [B,N]
        helper.make_node("Mul", ["displacement", "a"], ["za"]),
        helper.make_node("Mul", ["seen", "b"], ["zb"]),
        helper.make_node("Mul", ["x1", "c"], ["zc"]),
        helper.make_node("Add", ["za", "zb"], ["zab"]),
        helper.make_node("Add", ["zab", "zc"], ["zabc"]),
        helper.make_node("Add", ["zabc", "d"], ["z"]),
        helper.make_node("Sigmoid", ["z"], ["scores"]),
    ]
    graph = helper.make_graph(nodes, "importance_tracks", [boxes, tracks], [scores])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="tracks_fixture")
    metadata = {
        "contract": 1,
        "kind": "importance",
        "inputs": ["boxes", "tracks"],
        "proposals": PROPOSALS,
        "hood_box": HOOD_BOX,
        "history_steps": history_steps,
        "history_step_s": STEP_S,
        "trained": False,
        "fixture": f"scripts/tracks_fixture.py: {FORMULA}",
    }
    model.metadata_props.add(key="importance-cli", value=json.dumps(metadata, sort_keys=True))
    onnx.checker.check_model(model, full_check=True)
    return model


def build() -> dict[str, onnx.ModelProto]:
    return {
        "importance-tracks-tiny.onnx": tracks_model(),
        "broken/importance-tracks-steps.onnx": tracks_model(history_steps=6),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out-dir", type=Path, default=REPO / "fixtures/models")
    args = parser.parse_args(argv)
    for name, model in build().items():
        path = args.out_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(model.SerializeToString())
        print(f"tracks_fixture: wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
