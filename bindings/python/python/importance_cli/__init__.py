"""importance_cli: object importance for on-road driving clips, from Python.

The Rust library of importance-cli, loaded in-process (PyO3): a `Scorer` loads the runtime and
both models once, with the defaults the CLI finds (the default models folder and the model set
`models="road"` or `"synth"`), then scores clips, windows of frames in a numpy array, or a whole
video window by window. Every record is the CLI's own JSON parsed into a dict, so it has the
fields and values `importance-cli score` prints. The GIL is released while a clip is decoded and
scored. Errors are exceptions by kind (`UsageError`, `ClipError`, `ProposalsError`, `ModelError`,
all `ImportanceError`) carrying the CLI's message, `stage` and `exit_code`.

`python -m importance_cli.ray score-dataset ...` scores many clips on a Ray cluster
(docs/many-machines.md); docs/python.md has the API with examples.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from importance_cli import _native
from importance_cli._native import (
    FRAME_DIR_FPS,
    ClipError,
    ImportanceError,
    ModelError,
    ProposalsError,
    UsageError,
)

__all__ = [
    "FRAME_DIR_FPS",
    "ClipError",
    "ImportanceError",
    "ModelError",
    "ProposalsError",
    "Record",
    "Scorer",
    "UsageError",
    "default_models_dir",
    "expand_inputs",
]

Record = dict[str, Any]
"""One scored clip (or window): `importance-cli score`'s JSON object."""

StrPath = str | os.PathLike[str]


def _path(p: StrPath | None) -> str | None:
    return None if p is None else os.fspath(p)


def _usage(message: str) -> UsageError:
    """A bad argument of `score_frames`, ending as the CLI's usage errors do (the bindings' own)."""
    error = UsageError(f"usage: settings: {message} (see help(importance_cli.Scorer.score_frames))")
    error.stage = "settings"
    error.exit_code = 2
    return error


class Scorer:
    """Models loaded once, then clips scored, as `importance-cli score` would score them.

    The arguments are the CLI's flags: `importance_model`/`detector_model` (default: the chosen
    set's models in the default models folder, as `importance-cli --version` shows it),
    `proposals` (a proposals file in place of the detector), `models` (`"road"` or `"synth"`),
    `backend` (`"ort"` or `"openvino"`), `precision` (`"fp32"`, `"bf16"`, `"int8"`), `threads`
    (per session; default: the runtime's choice), `threshold`, `detector_threshold`,
    `pad_short`, `ort_lib`, `openvino_lib`, `cache_dir`, `no_cache`, `timings`. ONNX Runtime is
    found as the CLI finds it (`ort_lib`, `$ORT_DYLIB_PATH`, the checkout's `.ort/lib`).

    Raises `ModelError` for a missing or broken model (or runtime), `ProposalsError` for a bad
    proposals file, `UsageError` for a bad argument. `notes` and `warnings` are the lines the
    CLI prints on stderr. One scorer runs one call at a time (calls from several threads take
    turns, except while a `stream` is open: then they raise `UsageError`); use one scorer per
    thread for parallel work.
    """

    def __init__(
        self,
        importance_model: StrPath | None = None,
        detector_model: StrPath | None = None,
        *,
        proposals: StrPath | None = None,
        models: str = "road",
        backend: str = "ort",
        precision: str = "fp32",
        threads: int | None = None,
        threshold: float | None = None,
        detector_threshold: float | None = None,
        pad_short: bool = False,
        ort_lib: StrPath | None = None,
        openvino_lib: StrPath | None = None,
        cache_dir: StrPath | None = None,
        no_cache: bool = False,
        timings: bool = False,
    ) -> None:
        self._native = _native.Scorer(
            _path(importance_model),
            _path(detector_model),
            proposals=_path(proposals),
            models=models,
            backend=backend,
            precision=precision,
            threads=threads,
            threshold=threshold,
            detector_threshold=detector_threshold,
            pad_short=pad_short,
            ort_lib=_path(ort_lib),
            openvino_lib=_path(openvino_lib),
            cache_dir=_path(cache_dir),
            no_cache=no_cache,
            timings=timings,
        )

    @property
    def notes(self) -> list[str]:
        """What the CLI prints as `note: ...` lines (defaults used, options without effect)."""
        return self._native.notes

    @property
    def warnings(self) -> list[str]:
        """What the CLI prints as `warning: ...` lines."""
        return self._native.warnings

    @property
    def reads_clip(self) -> bool:
        """False for a clip-free importance model (metadata `"inputs":["boxes"]`): it reads only
        the target frame's boxes, so only that frame is decoded (and `score_frames` needs one)."""
        return self._native.reads_clip

    @property
    def frames(self) -> int:
        """Frames in a window, T (1 for a clip-free model)."""
        return self._native.frames

    @property
    def threshold(self) -> float:
        """The importance threshold of `important`."""
        return self._native.threshold

    @property
    def models(self) -> dict[str, Any]:
        """The `models` object of every record (paths, sha256, backend, precision)."""
        return json.loads(self._native.models_json)

    def score(self, path: StrPath, frame: int | None = None) -> Record:
        """`importance-cli score PATH [--frame FRAME]`: the window ending at the last frame (or at
        frame `frame`) of a video file or frame directory, as the CLI's record.

        Raises `ClipError` (missing, unreadable, corrupt, too short), `ModelError` (inference).
        """
        return json.loads(self.score_json(path, frame))

    def score_json(self, path: StrPath, frame: int | None = None) -> str:
        """`score` as the CLI's JSON text (one line and its newline), byte for byte."""
        return self._native.score_json(os.fspath(path), frame)

    def score_frames(
        self,
        frames: npt.ArrayLike,
        boxes: Sequence[Mapping[str, Any]] | str | None = None,
        *,
        clip: str = "<frames>",
        first_index: int = 0,
        fps: float = FRAME_DIR_FPS,
    ) -> Record:
        """Score a window given as frames in memory: a uint8 array T×H×W×3, RGB, the target
        frame last (no file is written or read).

        The model's window is the last T frames (fewer: `ClipError`, unless the scorer was made
        with `pad_short=True`); a clip-free model takes the last frame only. `boxes`, in the
        proposals format (a list of `{"box": [x1, y1, x2, y2], "label": name or id, "score": s}`
        in pixels, or that list as JSON text), replaces the detector; the record's
        `models.detector` is then `{"proposals": "boxes"}`. The frames are numbered from
        `first_index` at `fps` frames per second (the record's `frame` and `window`), and the
        record's `clip` is `clip`.
        """
        array = np.asarray(frames)
        if array.dtype != np.uint8:
            raise _usage(f"frames must be uint8 RGB, got {array.dtype}")
        if array.ndim != 4:
            raise _usage(f"frames must be T×H×W×3, got {array.ndim} axes (shape {array.shape})")
        if boxes is None or isinstance(boxes, str):
            boxes_json = boxes
        else:
            boxes_json = json.dumps(list(boxes))
        text = self._native.score_frames_json(
            np.ascontiguousarray(array), boxes_json, clip=clip, first_index=first_index, fps=fps
        )
        return json.loads(text)

    def stream(
        self,
        path: StrPath,
        stride: int | None = None,
        start: float | None = None,
        end: float | None = None,
    ) -> Iterator[Record]:
        """`importance-cli stream PATH`: the window slid along the whole video, one record per
        target frame k = T-1 + j*stride (default stride: once a second) with its timestamp in
        [start, end] seconds; each record is what `score(path, frame=k)` gives.

        The video is decoded once, in order, on a thread of its own, one window ahead of the
        consumer. While the stream is open, other calls on this scorer raise `UsageError` (from
        inside the loop they could never proceed); exhaust it or `close()` it first, or use
        another scorer.
        """
        return _Stream(self._native.stream_json(os.fspath(path), stride, start, end))

    def batch_line(self, path: StrPath, name: str | None = None, frame: int | None = None) -> str:
        """The line `importance-cli batch` writes for one clip (no newline): its record plus
        `source` (size and modification time), or its error record if it fails; `name` is the
        record's `clip` (default: `path`). Never raises for a bad clip."""
        return self._native.batch_line(os.fspath(path), name, frame)


class _Stream(Iterator[Record]):
    """The records of `Scorer.stream`; `close()` stops decoding."""

    def __init__(self, native: _native.Stream) -> None:
        self._native = native

    def __iter__(self) -> _Stream:
        return self

    def __next__(self) -> Record:
        return json.loads(next(self._native))

    def close(self) -> None:
        """Stop decoding; returns once the window being scored is done and the scorer is free."""
        self._native.close()


def expand_inputs(inputs: Sequence[StrPath]) -> list[str]:
    """`importance-cli batch`'s INPUTs (clips, directories, globs, list files) as the clips it
    would score, by their records' names, in natural order, each once."""
    return _native.expand_inputs([os.fspath(p) for p in inputs])


def default_models_dir() -> tuple[str, str, bool]:
    """The default models folder as the CLI finds it: (folder, where it came from, whether it
    exists)."""
    return _native.default_models_dir()
