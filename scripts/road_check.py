#!/usr/bin/env python3
"""What the road models say about one frame of a real clip: the detector and the boxes-only
importance model run with ONNX Runtime on the frame, the boxes packed as the CLI packs them
(road classes at the detector's score threshold, best first, at most N, normalised, padded with
the hood box). A sanity check of a model trained on KITTI geometry on another camera.

  road_check.py CLIP [CLIP...] [--frame K] [--detector models/road/detector.onnx]
                [--importance models/road/importance.onnx]

Prints, per clip, every kept detection (pixels, label, detector score) with its importance, most
important first, and whether it is marked (importance >= the model's importance_threshold).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

from importance.model import HOOD_BOX

ROOT = Path(__file__).resolve().parent.parent


def metadata(path: Path) -> dict[str, object]:
    props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return json.loads(props.get("importance-cli", "{}"))


def decode_frame(clip: Path, frame: int | None) -> np.ndarray:
    """Frame `frame` (default: the last) as RGB [h, w, 3] uint8, decoded by the ffmpeg CLI."""
    probe = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height",
                            "-of", "csv=p=0", str(clip)], check=True, capture_output=True, text=True)  # fmt: skip
    width, height = map(int, probe.stdout.strip().split(",")[:2])
    command = ["ffmpeg", "-v", "error", "-i", str(clip), "-f", "rawvideo", "-pix_fmt", "rgb24", "-sws_flags", "area",
               "-fps_mode", "passthrough", "-"]  # fmt: skip
    size, kept, index = width * height * 3, b"", 0
    with subprocess.Popen(command, stdout=subprocess.PIPE) as decoder:
        assert decoder.stdout is not None
        while len(chunk := decoder.stdout.read(size)) == size:  # one frame at a time: a clip can be long
            if frame is None or index == frame:
                kept = chunk
            index += 1
    if not kept:
        raise SystemExit(f"{clip}: no frame {frame} (it has {index})")
    return np.frombuffer(kept, np.uint8).reshape(height, width, 3)


def check(clip: Path, frame: int | None, detector: Path, importance: Path) -> list[dict[str, object]]:
    image = decode_frame(clip, frame)
    height, width = image.shape[:2]
    det_meta, imp_meta = metadata(detector), metadata(importance)
    tensor = (image.astype(np.float32) / 255.0).transpose(2, 0, 1).copy()
    boxes, labels, scores = ort.InferenceSession(str(detector), providers=["CPUExecutionProvider"]).run(
        ["boxes", "labels", "scores"], {"image": tensor}
    )
    keep = set(det_meta.get("keep", []))  # type: ignore[arg-type]
    threshold = float(det_meta.get("score_threshold", 0.5))  # type: ignore[arg-type]
    names = det_meta.get("labels", {})
    chosen = [i for i in np.argsort(-scores, kind="stable") if int(labels[i]) in keep and scores[i] >= threshold]
    proposals = int(imp_meta.get("proposals", 40))  # type: ignore[arg-type]
    chosen = chosen[:proposals]
    slots = np.tile(np.asarray(HOOD_BOX, np.float32), (1, proposals, 1))
    for slot, i in enumerate(chosen):
        slots[0, slot] = np.clip(boxes[i] / [width, height, width, height], 0.0, 1.0)
    (importances,) = ort.InferenceSession(str(importance), providers=["CPUExecutionProvider"]).run(
        ["scores"], {"boxes": slots}
    )
    mark = float(imp_meta.get("importance_threshold", 0.5))  # type: ignore[arg-type]
    rows = [{"box": [round(float(v)) for v in boxes[i]], "label": names.get(str(int(labels[i])), str(labels[i])),  # type: ignore[union-attr]
             "detector_score": round(float(scores[i]), 3), "importance": round(float(importances[0, slot]), 4),
             "important": bool(importances[0, slot] >= mark)} for slot, i in enumerate(chosen)]  # fmt: skip
    return sorted(rows, key=lambda r: -r["importance"])  # type: ignore[operator]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clips", nargs="+", type=Path)
    parser.add_argument("--frame", type=int, default=None, help="0-based frame (default: the last)")
    parser.add_argument("--detector", type=Path, default=ROOT / "models" / "road" / "detector.onnx")
    parser.add_argument("--importance", type=Path, default=ROOT / "models" / "road" / "importance.onnx")
    args = parser.parse_args(argv)
    for clip in args.clips:
        print(f"{clip} (frame {'last' if args.frame is None else args.frame}):")
        for row in check(clip, args.frame, args.detector, args.importance):
            print(f"  {row['label']:<6} {str(row['box']):<22} det {row['detector_score']:.2f}  "
                  f"importance {row['importance']:.4f}{'  important' if row['important'] else ''}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
