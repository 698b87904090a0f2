"""Type stubs of the compiled module `importance_cli._native` (bindings/python/src/lib.rs).

Records cross the boundary as the library's own JSON text; `importance_cli` parses them.
"""

from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

FRAME_DIR_FPS: float

class ImportanceError(Exception):
    """Any error of importance_cli."""

    stage: str
    exit_code: int

class UsageError(ImportanceError):
    """A bad argument or setting (exit code 2)."""

class ClipError(ImportanceError):
    """The clip or the frames (exit code 3)."""

class ProposalsError(ImportanceError):
    """The proposals file or `boxes` (exit code 3)."""

class ModelError(ImportanceError):
    """A model or the runtime (exit code 4)."""

class Scorer:
    def __init__(
        self,
        importance_model: str | None = None,
        detector_model: str | None = None,
        *,
        proposals: str | None = None,
        models: str = "road",
        backend: str = "ort",
        precision: str = "fp32",
        threads: int | None = None,
        threshold: float | None = None,
        detector_threshold: float | None = None,
        pad_short: bool = False,
        ort_lib: str | None = None,
        openvino_lib: str | None = None,
        cache_dir: str | None = None,
        no_cache: bool = False,
        timings: bool = False,
    ) -> None: ...
    @property
    def notes(self) -> list[str]: ...
    @property
    def warnings(self) -> list[str]: ...
    @property
    def reads_clip(self) -> bool: ...
    @property
    def frames(self) -> int: ...
    @property
    def threshold(self) -> float: ...
    @property
    def models_json(self) -> str: ...
    def score_json(self, path: str, frame: int | None = None) -> str: ...
    def batch_line(self, path: str, name: str | None = None, frame: int | None = None) -> str: ...
    def score_frames_json(
        self,
        frames: npt.NDArray[np.uint8],
        boxes_json: str | None = None,
        clip: str = "<frames>",
        first_index: int = 0,
        fps: float = 30.0,
    ) -> str: ...
    def stream_json(
        self, path: str, stride: int | None = None, start: float | None = None, end: float | None = None
    ) -> Stream: ...

class Stream(Iterator[str]):
    def __iter__(self) -> Stream: ...
    def __next__(self) -> str: ...
    def close(self) -> None: ...

class BatchOutput:
    """A `batch --out FILE` output, written by the library's own code."""

    def __init__(self, inputs: list[str], out: str) -> None: ...
    def clips(self) -> list[str]: ...
    def plan(self, models_json: str, threshold: float) -> list[int]: ...
    @property
    def skipped(self) -> int: ...
    def write(self, index: int, line: str) -> None: ...
    def finish(self) -> None: ...
    def close(self) -> None: ...

def expand_inputs(inputs: list[str]) -> list[str]: ...
def default_models_dir() -> tuple[str, str, bool]: ...
