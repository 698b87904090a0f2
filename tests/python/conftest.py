"""Shared fixtures: the paper-size importance model, exported once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

import export


@pytest.fixture(scope="session")
def paper_importance(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`export.py importance --preset paper --random-init 0` (verified against PyTorch), once."""
    out = tmp_path_factory.mktemp("paper") / "paper.onnx"
    assert export.main(["importance", "--preset", "paper", "--random-init", "0", "--out", str(out)]) == 0
    return out
