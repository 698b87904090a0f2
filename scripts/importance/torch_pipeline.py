"""The models of two exported ONNX files rebuilt in PyTorch (as scripts/export.py built them) and
run in eager mode, with scripts/importance/reference.py's decoding and resizing: `Pipeline` scores a
clip as `importance-cli score` does, and `Pipeline.check` compares torch with ONNX Runtime.
scripts/torch_pipeline.py is the command line over it (for the benchmark, scripts/bench.py).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import onnx
import torch

from importance import detector as detector_model
from importance import model as importance_model
from importance import onnx_export, reference


def onnx_metadata(path: Path) -> dict[str, object]:
    """The `importance-cli` metadata of an ONNX file (without loading its weights twice)."""
    model = onnx.load(str(path), load_external_data=False)
    for entry in model.metadata_props:
        if entry.key == reference.METADATA_KEY:
            return json.loads(entry.value)
    raise SystemExit(f"torch_pipeline.py: {path}: no {reference.METADATA_KEY} metadata")


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def build_importance(path: Path, checkpoint: str | None, cache: Path | None) -> importance_model.ImportanceModel:
    """The torch model `path` was exported from: same preset, ablation and weights."""
    meta = onnx_metadata(path)
    ablation = meta.get("ablation", {})
    assert isinstance(ablation, dict)
    seed = meta.get("random_init_seed")
    if checkpoint is None and (meta.get("trained") or seed is None or meta.get("i3d_weights")):
        raise SystemExit(f"torch_pipeline.py: {path}: not a --random-init export; pass the --checkpoint it came from")
    cached = cache / f"importance-{file_digest(path)[:16]}.pt" if cache and checkpoint is None else None
    if cached and cached.exists():
        # random_init's calibration pass is slow at paper size; its result is cached per file.
        model = importance_model.build(str(meta["preset"]), importance_model.Ablation(**ablation))
        model.load_state_dict(torch.load(cached, weights_only=True))
        return model.eval()
    args = argparse.Namespace(
        preset=meta["preset"], checkpoint=checkpoint, random_init=seed,
        random_init_version=meta.get("random_init_version", 1), i3d_weights=None,
        **importance_model.variant_arguments(importance_model.Ablation(**ablation)),
    )  # fmt: skip
    model, _ = onnx_export.build_importance(args)
    if cached:
        cached.parent.mkdir(parents=True, exist_ok=True)
        torch.save(model.state_dict(), cached)
    return model.eval()


def build_detector(path: Path, weights: str | None) -> detector_model.BoxOnlyDetector:
    meta = onnx_metadata(path)
    arch, named = str(meta.get("arch")), str(meta.get("weights"))
    if arch not in detector_model.ARCHS:
        raise SystemExit(f"torch_pipeline.py: {path}: detector arch {arch!r} cannot be rebuilt in torch here")
    if weights is None and named not in ("random", "coco"):
        raise SystemExit(f"torch_pipeline.py: {path}: exported from {named}; pass it as --detector-weights")
    model = detector_model.build_torchvision(arch, weights or named, int(meta.get("min_size", 800)))  # type: ignore[call-overload]
    return detector_model.BoxOnlyDetector(model).eval()


class Pipeline:
    """Both torch models and the settings of one run; `score` does one clip."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        cache = Path(args.cache) if args.cache else None
        self.importance_path, self.detector_path = Path(args.importance_model), Path(args.detector_model)
        self.importance = build_importance(self.importance_path, args.checkpoint, cache)
        self.detector = build_detector(self.detector_path, args.detector_weights)
        self.imeta, self.dmeta = onnx_metadata(self.importance_path), onnx_metadata(self.detector_path)
        self.threshold = (
            args.detector_threshold
            if args.detector_threshold is not None
            else float(self.dmeta.get("score_threshold", 0.5))  # type: ignore[arg-type]
        )
        self.digests = {p: file_digest(p) for p in (self.importance_path, self.detector_path)}

    def inputs(self, clip: Path) -> tuple[list[reference.Frame], bool, torch.Tensor, torch.Tensor, dict[str, float]]:
        """Decoded window, padded flag, detector image, clip tensor; and the milliseconds taken."""
        frames, height, width = (int(self.imeta[k]) for k in ("frames", "height", "width"))  # type: ignore[call-overload]
        started = time.perf_counter()
        window, padded = reference.read_window(clip, frames, self.args.frame, self.args.pad_short)
        decoded = time.perf_counter()
        # The decoded frame is a read-only view of ffmpeg's output: torch gets its own copy.
        image = torch.tensor(window[-1].rgb).permute(2, 0, 1).float().div(255.0)
        packed = np.stack([reference.resize_bilinear(f.rgb, height, width) for f in window])  # [T, H, W, 3]
        tensor = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None]
        clip_tensor = torch.from_numpy(np.ascontiguousarray(tensor, dtype=np.float32))
        done = time.perf_counter()
        ms = {"decode": (decoded - started) * 1e3, "preprocess": (done - decoded) * 1e3}
        return window, padded, image, clip_tensor, ms

    def detect(self, image: torch.Tensor, frame_w: int, frame_h: int) -> list[dict[str, object]]:
        """Detections kept as reference.detect keeps them (road classes, threshold, best first, N)."""
        with torch.inference_mode():
            boxes, labels, scores = (t.numpy() for t in self.detector(image))
        keep = {int(k) for k in self.dmeta["keep"]}  # type: ignore[union-attr]
        names = self.dmeta.get("labels", {})
        assert isinstance(names, dict)
        chosen = [i for i in range(len(scores)) if int(labels[i]) in keep and float(scores[i]) >= self.threshold]
        chosen.sort(key=lambda i: -float(scores[i]))  # stable: ties keep detector order
        slots = int(self.imeta["proposals"])  # type: ignore[call-overload]
        objects = []
        for i in chosen[:slots]:
            box = [float(v) for v in boxes[i]]
            norm = [
                min(max(v, 0.0), 1.0) for v in (box[0] / frame_w, box[1] / frame_h, box[2] / frame_w, box[3] / frame_h)
            ]
            label_id = int(labels[i])
            objects.append({"box": box, "box_norm": norm, "label": names.get(str(label_id), str(label_id)),
                            "label_id": label_id, "detector_score": float(scores[i])})  # fmt: skip
        return objects

    def slots(self, objects: list[dict[str, object]]) -> torch.Tensor:
        """[1, N, 4]: the objects' normalised boxes, then the hood box."""
        hood = [float(v) for v in self.imeta["hood_box"]]  # type: ignore[union-attr]
        boxes = np.tile(np.asarray(hood, np.float32), (1, int(self.imeta["proposals"]), 1))  # type: ignore[call-overload]
        for slot, obj in enumerate(objects):
            boxes[0, slot] = obj["box_norm"]
        return torch.from_numpy(boxes)

    def score(self, clip: Path) -> dict[str, object]:
        started = time.perf_counter()
        window, padded, image, clip_tensor, ms = self.inputs(clip)
        target = window[-1]
        frame_h, frame_w = target.rgb.shape[:2]
        t = time.perf_counter()
        objects = self.detect(image, frame_w, frame_h)
        ms["detect"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        with torch.inference_mode():
            scores = self.importance(clip_tensor, self.slots(objects)).numpy()
        ms["importance"] = (time.perf_counter() - t) * 1e3
        records = []
        for slot, obj in enumerate(objects):
            value = float(scores[0, slot])
            records.append(
                {**obj, "importance": value, "important": value >= self.args.threshold, "track_id": slot + 1}
            )
        records.sort(key=lambda r: -float(r["importance"]))  # type: ignore[arg-type]
        result: dict[str, object] = {
            "schema_version": 2,
            "clip": str(clip),
            "frame": {"index": target.index, "timestamp_s": target.timestamp_s, "width": frame_w, "height": frame_h},
            "window": {"first_index": window[0].index, "frames": len(window), "padded": padded},
            "models": {
                "importance": {
                    "path": str(self.importance_path),
                    "sha256": self.digests[self.importance_path],
                    "trained": self.imeta.get("trained"),
                    "runtime": "torch",
                },
                "detector": {
                    "path": str(self.detector_path),
                    "sha256": self.digests[self.detector_path],
                    "runtime": "torch",
                },
            },  # fmt: skip
            "threshold": self.args.threshold,
            "objects": records,
        }
        if self.args.timings:
            ms["total"] = (time.perf_counter() - started) * 1e3
            result["timings_ms"] = {k: ms[k] for k in ("decode", "detect", "preprocess", "importance", "total")}
        return result

    def check(self, clip: Path) -> str:
        """Torch against ONNX Runtime on this clip's inputs: importance over every slot (hood
        slots included, so it means something when nothing is detected) and the detections."""
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.log_severity_level = 3
        window, _, image, clip_tensor, _ = self.inputs(clip)
        frame_h, frame_w = window[-1].rgb.shape[:2]
        boxes = self.slots(self.detect(image, frame_w, frame_h))
        with torch.inference_mode():
            ours = self.importance(clip_tensor, boxes).numpy()
            ours_det = [t.numpy() for t in self.detector(image)]
        session = ort.InferenceSession(str(self.importance_path), options, providers=["CPUExecutionProvider"])
        (theirs,) = session.run(["scores"], {"clip": clip_tensor.numpy(), "boxes": boxes.numpy()})
        del session
        session = ort.InferenceSession(str(self.detector_path), options, providers=["CPUExecutionProvider"])
        theirs_det = session.run(["boxes", "labels", "scores"], {"image": image.numpy()})
        worst = float(np.abs(ours - theirs).max())
        matched = matched_detections(ours_det, theirs_det)
        return (
            f"importance max |torch - onnx| = {worst:.2e} over {ours.size} slots; detections: {len(ours_det[0])} "
            f"torch, {len(theirs_det[0])} ONNX Runtime, {matched} paired (same label, boxes within "
            f"{onnx_export.DETECTOR_BOX_TOLERANCE_PX} px)"
        )


def matched_detections(ours: list[np.ndarray], theirs: list[np.ndarray]) -> int:
    """Detections paired one to one, best score first: same label, boxes within tolerance.

    Near-degenerate boxes of an untrained detector can land on either side of the tolerance, so
    this counts instead of requiring all (export.py verified the file on its own inputs)."""
    free = list(range(len(theirs[0])))
    paired = 0
    for i in np.argsort(-ours[2], kind="stable"):
        candidates = [j for j in free if theirs[1][j] == ours[1][i]]
        distances = [float(np.abs(theirs[0][j] - ours[0][i]).max()) for j in candidates]
        if distances and min(distances) <= onnx_export.DETECTOR_BOX_TOLERANCE_PX:
            free.remove(candidates[int(np.argmin(distances))])
            paired += 1
    return paired
