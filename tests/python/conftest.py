"""Shared fixtures: the paper-size importance model, exported once per test session, and torch's
thread count restored after every test."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

import export


@pytest.fixture(autouse=True)
def torch_threads_restored() -> Iterator[None]:
    """`--threads N` of the programs sets torch's global thread count; a test that runs one must
    not change the float summation order (and so the exact numbers) of the tests after it."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def paper_importance(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`export.py importance --preset paper --random-init 0` (verified against PyTorch), once."""
    out = tmp_path_factory.mktemp("paper") / "paper.onnx"
    assert export.main(["importance", "--preset", "paper", "--random-init", "0", "--out", str(out)]) == 0
    return out
