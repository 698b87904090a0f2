"""Progress messages on stderr, as scripts/train.py writes them (`train.py: ...`)."""

from __future__ import annotations

import sys


def log(message: str) -> None:
    if sys.stderr.isatty():
        sys.stderr.write("\r\x1b[K")
    print(f"train.py: {message}", file=sys.stderr, flush=True)


def progress(label: str, done: int, total: int) -> None:
    """A one-line progress bar on stderr, only when stderr is a terminal."""
    if not sys.stderr.isatty():
        return
    filled = 30 * done // max(total, 1)
    sys.stderr.write(f"\r\x1b[K{label} [{'#' * filled}{'.' * (30 - filled)}] {done}/{total}")
    if done >= total:
        sys.stderr.write("\r\x1b[K")
    sys.stderr.flush()
