"""The broken-model fixtures of the CLI tests are what scripts/broken_models.py writes, and they
keep the contract's inputs, outputs and metadata (so that only what they compute is wrong)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

import broken_models

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures/models/broken"


def test_committed_fixtures_are_regenerated_exactly(tmp_path: Path) -> None:
    assert broken_models.main(["--out-dir", str(tmp_path)]) == 0
    for name in broken_models.build():
        fresh, committed = (tmp_path / name).read_bytes(), (FIXTURES / name).read_bytes()
        assert fresh == committed, f"{name} differs: rerun scripts/broken_models.py"


def run(name: str, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    return ort.InferenceSession(str(FIXTURES / name)).run(None, feeds)


def test_they_compute_what_they_claim() -> None:
    clip = {"clip": np.zeros((1, 3, 16, 64, 96), np.float32), "boxes": np.full((1, 40, 4), 0.5, np.float32)}
    (nan,) = run("importance-nan.onnx", clip)
    (above,) = run("importance-above.onnx", clip)
    assert nan.shape == (1, 40) and bool(np.isnan(nan).all())
    assert above.shape == (1, 40) and bool((above == 1.5).all())
    boxes, labels, scores = run("detector-nan.onnx", {"image": np.zeros((3, 90, 160), np.float32)})
    assert boxes.shape == (1, 4) and bool(np.isnan(boxes).all())
    assert labels.tolist() == [3] and scores.tolist() == [np.float32(0.9)]
