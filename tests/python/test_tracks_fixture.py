"""The `tracks` fixture models are what scripts/tracks_fixture.py writes, and the tiny one computes the
formula the Rust tests hold the CLI to (tests/tracks.rs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

import tracks_fixture

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures/models"


def test_committed_fixtures_are_regenerated_exactly(tmp_path: Path) -> None:
    assert tracks_fixture.main(["--out-dir", str(tmp_path)]) == 0
    for name in tracks_fixture.build():
        fresh, committed = (tmp_path / name).read_bytes(), (FIXTURES / name).read_bytes()
        assert fresh == committed, f"{name} differs: rerun scripts/tracks_fixture.py"


def test_the_tiny_model_computes_the_formula_and_masks_invalid_rows() -> None:
    rng = np.random.default_rng(0)
    n, h = tracks_fixture.PROPOSALS, tracks_fixture.STEPS
    boxes = rng.uniform(0, 1, (2, n, 4)).astype(np.float32)
    tracks = rng.uniform(0, 1, (2, n, h, 5)).astype(np.float32)
    tracks[..., 4] = rng.integers(0, 2, (2, n, h))
    session = ort.InferenceSession(str(FIXTURES / "importance-tracks-tiny.onnx"))
    (scores,) = session.run(None, {"boxes": boxes, "tracks": tracks})
    np.testing.assert_allclose(scores, tracks_fixture.expected_scores(boxes, tracks), atol=1e-6)
    # An invalid row counts for nothing, whatever it holds.
    garbage = tracks.copy()
    invalid = garbage[..., 4] == 0
    garbage[invalid] = rng.uniform(0, 1, (int(invalid.sum()), 5)).astype(np.float32) * [1, 1, 1, 1, 0]
    (again,) = session.run(None, {"boxes": boxes, "tracks": garbage})
    np.testing.assert_allclose(again, scores, atol=1e-6)
    # And the history matters.
    (no_history,) = session.run(None, {"boxes": boxes, "tracks": np.zeros_like(tracks)})
    assert float(np.abs(no_history - scores).max()) > 0.1
