"""The Python reference pipeline, the oracle the Rust CLI is held to (docs/architecture.md: the
pipeline and the model contract): clip decoding with the ffmpeg CLI (the Rust decoder's swscale
conversion), the model contract's resize, detection and scoring with onnxruntime. Written for
clarity, not speed; scripts/reference.py is the command line over `score`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

METADATA_KEY = "importance-cli"
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}
FRAME_DIR_FPS = 30.0  # frame directories carry no timing; the Rust side assumes the same
# Must match the Rust decoder's YUV->RGB conversion (docs/architecture.md).
FFMPEG_RGB_ARGS = ["-f", "rawvideo", "-pix_fmt", "rgb24", "-sws_flags", "area", "-fps_mode", "passthrough"]


@dataclass
class Frame:
    index: int
    timestamp_s: float
    rgb: np.ndarray  # [H, W, 3] uint8


def natural_key(name: str) -> list[object]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def _probe(path: Path) -> tuple[int, int, list[float]]:
    """Width, height and every frame's presentation time (display order) of the first video stream."""
    out = subprocess.run(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries",
         "stream=width,height,time_base:frame=pts,best_effort_timestamp", "-of", "json", str(path)],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    info = json.loads(out)
    stream = info["streams"][0]
    numerator, denominator = (int(v) for v in stream["time_base"].split("/"))
    times = []
    for frame in info.get("frames", []):
        value = frame.get("pts", frame.get("best_effort_timestamp"))
        times.append(int(value) * numerator / denominator if value is not None else float("nan"))
    return int(stream["width"]), int(stream["height"]), sorted(times)


def decode_video(path: Path, frames: int, target: int | None) -> tuple[list[Frame], int]:
    """The last `frames` frames ending at `target` (None: the last frame); and the frames seen."""
    width, height, times = _probe(path)
    start = times[0] if times else 0.0
    size = width * height * 3
    process = subprocess.Popen(
        ["ffmpeg", "-v", "error", "-i", str(path), *FFMPEG_RGB_ARGS, "-"], stdout=subprocess.PIPE
    )
    assert process.stdout is not None
    ring: deque[Frame] = deque(maxlen=frames)
    index = 0
    while target is None or index <= target:
        data = process.stdout.read(size)
        if len(data) < size:
            break
        stamp = times[index] - start if index < len(times) else float("nan")
        ring.append(Frame(index, stamp, np.frombuffer(data, np.uint8).reshape(height, width, 3)))
        index += 1
    process.stdout.close()
    process.kill()
    process.wait()
    return list(ring), index


def decode_frame_dir(path: Path, frames: int, target: int | None) -> tuple[list[Frame], int]:
    from PIL import Image

    files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: natural_key(p.name))
    end = len(files) if target is None else min(target + 1, len(files))
    chosen = range(max(0, end - frames), end)
    window = [Frame(i, i / FRAME_DIR_FPS, np.asarray(Image.open(files[i]).convert("RGB"))) for i in chosen]
    return window, end


def read_window(path: Path, frames: int, target: int | None, pad_short: bool) -> tuple[list[Frame], bool]:
    window, seen = decode_frame_dir(path, frames, target) if path.is_dir() else decode_video(path, frames, target)
    if target is not None and seen <= target:
        raise SystemExit(f"reference.py: {path}: --frame {target} is past the last frame ({seen} frames)")
    padded = len(window) < frames
    if padded:
        if not pad_short or not window:
            raise SystemExit(f"reference.py: {path}: only {len(window)} frames, need {frames}")
        window = [window[0]] * (frames - len(window)) + window
    return window, padded


def resize_bilinear(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Half-pixel-centre bilinear without antialiasing, in float32 (the model contract's resize)."""
    src = image.astype(np.float32)

    def taps(out_size: int, in_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        scale = in_size / out_size
        coord = np.maximum((np.arange(out_size, dtype=np.float64) + 0.5) * scale - 0.5, 0.0)
        low = np.minimum(np.floor(coord).astype(np.int64), in_size - 1)
        high = np.minimum(low + 1, in_size - 1)
        frac = (coord - low).astype(np.float32)
        return low, high, frac

    y0, y1, fy = taps(height, src.shape[0])
    x0, x1, fx = taps(width, src.shape[1])
    rows = src[y0] * (1 - fy)[:, None, None] + src[y1] * fy[:, None, None]
    return rows[:, x0] * (1 - fx)[None, :, None] + rows[:, x1] * fx[None, :, None]


def read_metadata(session: ort.InferenceSession) -> dict[str, object]:
    raw = session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)
    return json.loads(raw) if raw else {}


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def detect(
    session: ort.InferenceSession, meta: dict[str, object], frame: np.ndarray, threshold: float, limit: int
) -> list[dict[str, object]]:
    image = (frame.astype(np.float32) / 255.0).transpose(2, 0, 1)
    boxes, labels, scores = session.run(["boxes", "labels", "scores"], {"image": np.ascontiguousarray(image)})
    keep = set(int(k) for k in meta["keep"])  # type: ignore[union-attr]
    names = meta.get("labels", {})
    chosen = [i for i in range(len(scores)) if int(labels[i]) in keep and float(scores[i]) >= threshold]
    chosen.sort(key=lambda i: -float(scores[i]))  # stable: ties keep detector order
    return [
        {"box": [float(v) for v in boxes[i]], "label_id": int(labels[i]),
         "label": names.get(str(int(labels[i])), str(int(labels[i]))), "detector_score": float(scores[i])}  # type: ignore[union-attr]
        for i in chosen[:limit]
    ]  # fmt: skip


def score(args: argparse.Namespace) -> dict[str, object]:
    importance_path, detector_path = Path(args.importance_model), Path(args.detector_model)
    options = ort.SessionOptions()
    options.log_severity_level = 3
    importance = ort.InferenceSession(str(importance_path), options, providers=["CPUExecutionProvider"])
    detector = ort.InferenceSession(str(detector_path), options, providers=["CPUExecutionProvider"])
    imeta, dmeta = read_metadata(importance), read_metadata(detector)
    frames, height, width, slots = (int(imeta[k]) for k in ("frames", "height", "width", "proposals"))  # type: ignore[call-overload]
    hood = [float(v) for v in imeta["hood_box"]]  # type: ignore[union-attr]

    clip = Path(args.clip)
    window, padded = read_window(clip, frames, args.frame, args.pad_short)
    target = window[-1]
    frame_h, frame_w = target.rgb.shape[:2]
    threshold = (
        args.detector_threshold if args.detector_threshold is not None else float(dmeta.get("score_threshold", 0.5))
    )  # type: ignore[arg-type]
    objects = detect(detector, dmeta, target.rgb, threshold, slots)
    # The importance threshold: the flag, else the model's metadata, else 0.5 (as the CLI decides it).
    important_at = args.threshold if args.threshold is not None else float(imeta.get("importance_threshold", 0.5))  # type: ignore[arg-type]

    boxes = np.tile(np.asarray(hood, np.float32), (1, slots, 1))
    for slot, obj in enumerate(objects):
        x1, y1, x2, y2 = obj["box"]  # type: ignore[misc]
        norm = [min(max(v, 0.0), 1.0) for v in (x1 / frame_w, y1 / frame_h, x2 / frame_w, y2 / frame_h)]
        obj["box_norm"] = norm
        boxes[0, slot] = norm
    packed = np.stack([resize_bilinear(f.rgb, height, width) for f in window])  # [T, H, W, 3]
    tensor = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None].astype(np.float32)
    (scores,) = importance.run(["scores"], {"clip": np.ascontiguousarray(tensor), "boxes": boxes})

    records = []
    for slot, obj in enumerate(objects):
        value = float(scores[0, slot])
        records.append({"box": obj["box"], "box_norm": obj["box_norm"], "label": obj["label"],
                        "label_id": obj["label_id"], "detector_score": obj["detector_score"],
                        "importance": value, "important": value >= important_at,
                        # One frame scored alone: each detection starts its own track, ids in slot order.
                        "track_id": slot + 1})  # fmt: skip
    records.sort(key=lambda r: -float(r["importance"]))  # type: ignore[arg-type]
    return {
        "schema_version": 2,
        "clip": args.clip,
        "frame": {"index": target.index, "timestamp_s": target.timestamp_s, "width": frame_w, "height": frame_h},
        "window": {"first_index": window[0].index, "frames": frames, "padded": padded},
        "models": {
            "importance": {
                "path": str(importance_path),
                "sha256": sha256_of(importance_path),
                "trained": imeta.get("trained"),
                "backend": "ort",
                "precision": "fp32",
            },
            "detector": {
                "path": str(detector_path),
                "sha256": sha256_of(detector_path),
                "backend": "ort",
                "precision": "fp32",
            },
        },  # fmt: skip
        "threshold": important_at,
        "objects": records,
    }
