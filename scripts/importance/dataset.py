"""The importance model's data set (its JSON-lines format: scripts/train.py's help): reading it,
decoding and preprocessing the clips as the CLI does (cached on disk), packing the slots with the
paper's missing-detection rule, batches and folds; and making a data set from synth.py's labels
(jittered true boxes) or from the CLI's predictions (a real detector's boxes)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from importance import model as importance_model
from importance import reference
from importance.console import log, progress
from importance.metrics import IOU_THRESHOLD, Box, iou

CACHE_VERSION = "1"


# ---------------------------------------------------------------------------------------------
# Slots and targets


def is_positive(box: Box, important: Sequence[Box]) -> bool:
    return any(iou(box, g) > IOU_THRESHOLD for g in important)


def missed_important(proposals: Sequence[Box], important: Sequence[Box]) -> list[Box]:
    """The important boxes that no proposal covers (IoU <= 0.5 with every proposal)."""
    return [g for g in important if all(iou(p, g) <= IOU_THRESHOLD for p in proposals)]


@dataclass
class Slots:
    """The N boxes fed to the model for one clip."""

    boxes: np.ndarray  # [N, 4] float32, normalised by the frame size, clamped to [0, 1]
    targets: np.ndarray  # [N] float32, 1 for a positive node
    real: np.ndarray  # [N] bool, the slot holds a detector proposal (a prediction at test time)


def pack_slots(
    proposals: Sequence[Box], important: Sequence[Box], frame_w: int, frame_h: int, slots: int, training: bool
) -> Slots:
    """Proposals first (at most `slots`), then, for training only, the missed important boxes in
    the hood slots, then the hood box up to `slots`."""
    chosen = [list(map(float, b)) for b in proposals[:slots]]
    real = [True] * len(chosen)
    targets = [float(is_positive(b, important)) for b in chosen]
    if training:
        for g in missed_important(chosen, important)[: slots - len(chosen)]:
            chosen.append(list(map(float, g)))
            real.append(False)
            targets.append(1.0)
    boxes = np.tile(np.asarray(importance_model.HOOD_BOX, np.float32), (slots, 1))
    scale = np.asarray([frame_w, frame_h, frame_w, frame_h], np.float64)
    for i, b in enumerate(chosen):
        boxes[i] = np.clip(np.asarray(b, np.float64) / scale, 0.0, 1.0)
    pad = slots - len(chosen)
    return Slots(boxes, np.asarray(targets + [0.0] * pad, np.float32), np.asarray(real + [False] * pad, bool))


# ---------------------------------------------------------------------------------------------
# Data


@dataclass
class Sample:
    clip: Path
    frame: int | None
    proposals: list[list[float]]
    important: list[list[float]]
    # Every labelled object of the target frame (a perfect detector's boxes), when the data set has them.
    objects: list[list[float]] | None = None
    scenario: str | None = None
    # The record's other scalar fields (e.g. `drive`), for folds by group.
    fields: dict[str, object] = field(default_factory=dict)


def read_dataset(path: Path) -> list[Sample]:
    samples = []
    with open(path) as handle:
        for number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                clip = Path(record["clip"])
                proposals = [list(map(float, p["box"])) for p in record.get("proposals", [])]
                important = [list(map(float, b)) for b in record.get("important", [])]
                frame = record.get("frame")
                objects = [list(map(float, b)) for b in record["objects"]] if "objects" in record else None
                scenario = str(record["scenario"]) if record.get("scenario") is not None else None
                fields = {k: v for k, v in record.items() if isinstance(v, (str, int, float)) and v is not True
                          and v is not False}  # fmt: skip
            except (ValueError, KeyError, TypeError) as error:
                raise SystemExit(f"train.py: {path}:{number}: bad record ({error})") from error
            for box in proposals + important + (objects or []):
                if len(box) != 4 or box[2] < box[0] or box[3] < box[1]:
                    raise SystemExit(f"train.py: {path}:{number}: bad box {box}")
            clip = clip if clip.is_absolute() else path.parent / clip
            samples.append(Sample(clip, frame, proposals, important, objects, scenario, fields))
    if not samples:
        raise SystemExit(f"train.py: {path}: no records")
    return samples


def preprocess(frames: Sequence[np.ndarray], height: int, width: int) -> np.ndarray:
    """[3, T, H, W] float32 in [-1, 1], as the CLI packs its input."""
    packed = np.stack([reference.resize_bilinear(f, height, width) for f in frames])  # [T, H, W, 3]
    return (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2).astype(np.float32)


def _clip_key(sample: Sample, preset: importance_model.Preset) -> str:
    digest = hashlib.sha256(f"{CACHE_VERSION}:{preset.frames}x{preset.height}x{preset.width}:{sample.frame}".encode())
    if sample.clip.is_dir():
        for entry in sorted(sample.clip.iterdir()):
            stat = entry.stat()
            digest.update(f"{entry.name}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    else:
        with open(sample.clip, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()[:32]


def load_clip(sample: Sample, preset: importance_model.Preset, cache_dir: Path | None) -> tuple[np.ndarray, int, int]:
    """The preprocessed window (float16 [3, T, H, W]) and the target frame's width and height."""
    cached = None
    if cache_dir is not None:
        cached = cache_dir / f"{_clip_key(sample, preset)}.npz"
        if cached.exists():
            with np.load(cached) as data:
                return data["clip"], int(data["size"][0]), int(data["size"][1])
    window, _ = reference.read_window(sample.clip, preset.frames, sample.frame, pad_short=False)
    frame_h, frame_w = window[-1].rgb.shape[:2]
    tensor = preprocess([f.rgb for f in window], preset.height, preset.width).astype(np.float16)
    if cached is not None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_name(cached.name + f".{os.getpid()}.tmp.npz")
        np.savez(tmp, clip=tensor, size=np.asarray([frame_w, frame_h]))
        tmp.replace(cached)
    return tensor, frame_w, frame_h


@dataclass
class Packed:
    """Everything the model sees of one sample, for training and for testing."""

    clip: np.ndarray  # float16 [3, T, H, W]
    train: Slots
    test: Slots
    proposals: np.ndarray  # [K, 4] pixels of the proposals in the test slots
    important: list[list[float]]
    # The labelled objects as the proposals (perfect boxes), packed for testing, when known.
    labelled: Slots | None = None
    objects: np.ndarray | None = None  # [K, 4] pixels of the labelled boxes in those slots
    scenario: str | None = None


def pack_dataset(
    samples: Sequence[Sample], preset: importance_model.Preset, cache_dir: Path | None, workers: int, label: str
) -> list[Packed]:
    def one(sample: Sample) -> Packed:
        clip, frame_w, frame_h = load_clip(sample, preset, cache_dir)
        slots = preset.proposals
        return Packed(
            clip=clip,
            train=pack_slots(sample.proposals, sample.important, frame_w, frame_h, slots, training=True),
            test=pack_slots(sample.proposals, sample.important, frame_w, frame_h, slots, training=False),
            proposals=np.asarray(sample.proposals[:slots], np.float64).reshape(-1, 4),
            important=sample.important,
            labelled=None
            if sample.objects is None
            else pack_slots(sample.objects, sample.important, frame_w, frame_h, slots, training=False),
            objects=None if sample.objects is None else np.asarray(sample.objects[:slots], np.float64).reshape(-1, 4),
            scenario=sample.scenario,
        )

    started = time.perf_counter()
    packed: list[Packed] = []
    with ThreadPoolExecutor(max(1, workers)) as pool:
        for i, item in enumerate(pool.map(one, samples), start=1):
            packed.append(item)
            progress(f"loading {label}", i, len(samples))
    log(f"loaded {len(packed)} {label} clips in {time.perf_counter() - started:.1f} s")
    return packed


BOX_SOURCES = ("proposals", "labelled")


def slots_of(item: Packed, training: bool, boxes: str = "proposals") -> Slots:
    """The slots the model sees: training slots, or test slots with the data set's proposals or,
    for boxes="labelled", with every labelled object as a proposal (a perfect detector)."""
    if training:
        return item.train
    if boxes == "labelled":
        if item.labelled is None:
            raise SystemExit("train.py: the data set has no `objects` (labelled boxes): remake it (train.py dataset)")
        return item.labelled
    return item.test


def clip_batch(chunk: Sequence[Packed]) -> torch.Tensor:
    """The clips of `chunk` as one float32 batch [B, 3, T, H, W] (they are kept as float16)."""
    return torch.from_numpy(np.stack([p.clip for p in chunk]).astype(np.float32))


def batches(
    items: Sequence[Packed], size: int, training: bool, boxes: str = "proposals"
) -> Iterator[tuple[torch.Tensor, ...]]:
    for start in range(0, len(items), size):
        chunk = items[start : start + size]
        slots = [slots_of(p, training, boxes) for p in chunk]
        yield (
            clip_batch(chunk),
            torch.from_numpy(np.stack([s.boxes for s in slots])),
            torch.from_numpy(np.stack([s.targets for s in slots])),
        )


def fold_indices(count: int, folds: int, fold: int) -> tuple[list[int], list[int]]:
    """(training, validation) indices: fold K holds the K-th contiguous block of the data set."""
    low, high = fold * count // folds, (fold + 1) * count // folds
    return [i for i in range(count) if not low <= i < high], list(range(low, high))


def group_of(sample: Sample, name: str) -> str:
    """The sample's group under `--group NAME`: the record's field NAME; for `drive` without such
    a field, the clip's parent directory (TOI clips are laid out as CLIPS/<drive>/<frame>)."""
    if name in sample.fields:
        return str(sample.fields[name])
    if name == "drive":
        return sample.clip.parent.name
    raise SystemExit(f"train.py: --group {name}: the record of {sample.clip} has no field {name!r}")


def group_folds(groups: Sequence[str], folds: int) -> dict[str, int]:
    """Each group's fold: groups taken largest first (ties: first seen first), each to the fold
    with the fewest items so far (ties: the lowest fold), so that folds are near equal in size
    and no group is split."""
    sizes: dict[str, int] = {}
    for g in groups:
        sizes[g] = sizes.get(g, 0) + 1
    if len(sizes) < folds:
        raise SystemExit(f"train.py: {len(sizes)} groups cannot make {folds} folds (each fold needs a group)")
    first_seen = {g: i for i, g in reversed(list(enumerate(groups)))}
    totals = [0] * folds
    assignment: dict[str, int] = {}
    for g in sorted(sizes, key=lambda g: (-sizes[g], first_seen[g])):
        target = min(range(folds), key=lambda k: (totals[k], k))
        assignment[g] = target
        totals[target] += sizes[g]
    return assignment


def group_fold_indices(groups: Sequence[str], folds: int, fold: int) -> tuple[list[int], list[int]]:
    """(training, validation) indices with fold K validating on the groups group_folds gives it."""
    assignment = group_folds(groups, folds)
    val = [i for i, g in enumerate(groups) if assignment[g] == fold]
    return [i for i, g in enumerate(groups) if assignment[g] != fold], val


# ---------------------------------------------------------------------------------------------
# Data set from synth.py labels


def make_dataset(labels: Path | Sequence[Path], out: Path, jitter: float, miss: float, seed: int) -> int:
    """A training set from synth.py's labels.jsonl (or several, their clips in turn) with the true
    boxes standing in for detections: each box jittered (corner offsets ~ N(0, jitter * box
    size)), each dropped with probability `miss` (a missed detection), in a random score order."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))
    lines = []
    for labels_file in [labels] if isinstance(labels, Path) else labels:
        lines += _jittered_lines(labels_file, out, jitter, miss, rng)
    return write_dataset(lines, out)


def _jittered_lines(labels: Path, out: Path, jitter: float, miss: float, rng: np.random.Generator) -> list[str]:
    lines = []
    with open(labels) as handle:
        for line in handle:
            if not line.strip():
                continue
            record = json.loads(line)
            width, height = float(record["width"]), float(record["height"])
            proposals = []
            for obj in record["objects"]:
                if rng.random() < miss:
                    continue
                x1, y1, x2, y2 = obj["box"]
                w, h = x2 - x1, y2 - y1
                offsets = rng.normal(0.0, jitter, size=4) * np.asarray([w, h, w, h])
                limits = (width, height, width, height)
                box = [
                    min(max(float(v), 0.0), lim)
                    for v, lim in zip(np.asarray(obj["box"]) + offsets, limits, strict=True)
                ]
                if box[2] - box[0] < 1 or box[3] - box[1] < 1:
                    box = list(obj["box"])
                proposals.append({"box": [round(float(v), 2) for v in box], "label_id": obj["label_id"],
                                  "score": round(float(rng.uniform(0.5, 1.0)), 4)})  # fmt: skip
            proposals.sort(key=lambda p: -p["score"])
            lines.append(dataset_line(record, proposals, labels, out))
    return lines


def dataset_line(record: dict, proposals: list[dict[str, object]], labels: Path, out: Path) -> str:
    """One data-set line for a synth.py labels record: its clip relative to `out`, the proposals,
    the important boxes."""
    clip = os.path.relpath(labels.parent / record["clip"], out.parent)
    important = [o["box"] for o in record["objects"] if o["important"]]
    objects = [o["box"] for o in record["objects"]]
    line = {"clip": clip, "scenario": record.get("scenario"), "proposals": proposals, "important": important,
            "objects": objects}  # fmt: skip
    if "drive" in record:  # TOI labels: the group of folds by drive
        line["drive"] = record["drive"]
    return json.dumps(line)


def write_dataset(lines: list[str], out: Path) -> int:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(line + "\n" for line in lines))
    return len(lines)


def dataset_from_predictions(predictions: Path, labels: Path, out: Path, min_score: float = 0.0) -> int:
    """A data set whose proposals are a real detector's: the objects of `importance-cli score` /
    `batch` JSON lines (by descending detector_score), the important boxes from synth.py's
    labels.jsonl. Clips are matched by path (a prediction's clip as written, relative to the
    working directory, against a label's clip relative to the labels file), else by file name
    where that name is unique; every clip of the labels must have a record."""
    by_path: dict[str, list[dict[str, object]]] = {}
    by_name: dict[str, list[dict[str, object]] | None] = {}
    with open(predictions) as handle:
        for line in handle:
            if line.strip():
                record = json.loads(line)
                objects = record.get("objects", [])
                by_path[os.path.realpath(record["clip"])] = objects
                name = Path(record["clip"]).name
                by_name[name] = None if name in by_name else objects  # None: the name is ambiguous
    lines = []
    with open(labels) as handle:
        for number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            record = json.loads(line)
            name = Path(record["clip"]).name
            found = by_path.get(os.path.realpath(labels.parent / record["clip"]))
            if found is None:
                found = by_name.get(name)
            if found is None:
                why = "several records share its name" if name in by_name else "none"
                raise SystemExit(f"train.py: {labels}:{number}: no prediction record for {record['clip']} in "
                                 f"{predictions} ({why})")  # fmt: skip
            objects = sorted(found, key=lambda o: -float(o.get("detector_score", 1.0)))  # type: ignore[arg-type]
            proposals = [{"box": o["box"], "label_id": o.get("label_id"), "score": o.get("detector_score")}
                         for o in objects if float(o.get("detector_score", 1.0)) >= min_score]  # type: ignore[arg-type]  # fmt: skip
            lines.append(dataset_line(record, proposals, labels, out))
    return write_dataset(lines, out)
