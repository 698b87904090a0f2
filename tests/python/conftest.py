"""Shared fixtures: the paper-size importance model, exported once per test session, torch's
thread count restored after every test, and a cache folder of the session's own for the
importance-cli runs (OpenVINO's compiled models go there, not into the home folder)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

import export


@pytest.fixture(scope="session", autouse=True)
def cache_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """XDG_CACHE_HOME of every importance-cli the tests run."""
    before = os.environ.get("XDG_CACHE_HOME")
    home = tmp_path_factory.mktemp("xdg-cache")
    os.environ["XDG_CACHE_HOME"] = str(home)
    yield home
    if before is None:
        del os.environ["XDG_CACHE_HOME"]
    else:
        os.environ["XDG_CACHE_HOME"] = before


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
