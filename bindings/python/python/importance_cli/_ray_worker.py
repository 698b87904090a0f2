"""The Ray actor of `importance_cli.ray`: one `Scorer` per worker process, models loaded once.

Kept apart from `importance_cli.ray` so that Ray pickles the class by reference (this module is
importable on every node), also when `importance_cli.ray` runs as `__main__`.
"""

from __future__ import annotations

import os
import signal
from typing import Any

import importance_cli


class ClipScorer:
    """Scores clips by name and returns batch's line for each (record or error record)."""

    def __init__(self, scorer_kwargs: dict[str, Any], cwd: str, crash_on: list[str]) -> None:
        # Clips are named relative to the driver's folder, as batch names them.
        os.chdir(cwd)
        self._crash_on = set(crash_on)
        self._scorer: importance_cli.Scorer | None = None
        self._error: importance_cli.ImportanceError | None = None
        try:
            self._scorer = importance_cli.Scorer(**scorer_kwargs)
        except importance_cli.ImportanceError as e:
            # Reported by `ready`, so that the driver prints the CLI's one line, not a traceback.
            self._error = e

    def ready(self) -> dict[str, Any]:
        """The worker's pid and its models, or the error that stopped it loading them."""
        if self._scorer is None:
            error = self._error
            return {
                "pid": os.getpid(),
                "error": str(error),
                "kind": type(error).__name__,
                "exit_code": getattr(error, "exit_code", 1),
            }
        return {
            "pid": os.getpid(),
            "models_json": self._scorer._native.models_json,
            "threshold": self._scorer.threshold,
            "notes": self._scorer.notes,
            "warnings": self._scorer.warnings,
        }

    def score(self, index: int, name: str, frame: int | None) -> tuple[int, str]:
        """Batch's line for clip `name` (never raises for a bad clip: that is an error record)."""
        if name in self._crash_on:
            # Test hook (IMPORTANCE_CLI_RAY_TEST_CRASH): a clip that kills its worker.
            os.kill(os.getpid(), signal.SIGKILL)
        if self._scorer is None:
            raise RuntimeError(f"the models did not load: {self._error}")
        return index, self._scorer.batch_line(name, name, frame)
