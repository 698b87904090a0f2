#!/usr/bin/env python3
"""Train the importance model with the paper's recipe (model.tex, "Other implementation and
training details"), with k-fold cross-validation.

  train.py dataset --labels DIR/labels.jsonl --out DATA.jsonl [--jitter 0.03] [--miss 0.1] [--seed 0]
                   [--predictions BATCH.jsonl]
  train.py train --data DATA.jsonl --out-dir DIR [--preset tiny|paper] [--epochs 10] [--batch-size 8]
                 [--folds 3] [--fold K] [--val DATA.jsonl] [--lr 3e-4] [--momentum 0.9] [--decay 1e-4]
                 [--l2 5e-4] [--init-seed S] [--i3d-weights rgb_imagenet.pt]
                 [--no-graph] [--no-global] [--no-self] [--threads N] [--workers 2]
                 [--cache-dir .cache/train/frames] [--seed 0]

Data set (JSON lines, one clip per line; `train.py dataset` makes one from synth.py's labels, the
proposals being the true boxes jittered and some dropped, or, with --predictions, the boxes that
`importance-cli batch` reported with a real detector):

  {"clip": "clips/clip_00000.mp4", "frame": 29,
   "proposals": [{"box": [x1, y1, x2, y2], "label_id": 3, "score": 0.97}, ...],
   "important": [[x1, y1, x2, y2], ...]}

- `clip`: a video file or a frame directory, as `importance-cli score` takes it; a relative path is
  relative to the directory of the data-set file. `frame` (optional): the target frame, 0-based
  (default: the last frame); the model sees the T frames ending there.
- `proposals`: the detector's boxes on the target frame (pixels), in the detector's order
  (descending score); the first N (40) are used, the others dropped, as the CLI does. `label_id`
  and `score` are informational.
- `important`: the ground-truth important boxes of the target frame (pixels), detected or not.

A slot is positive when its box has IoU > 0.5 with an important box. At test (validation) time
the slots are the proposals padded with the hood box (0.07, 0.91, 0.97, 1.0) to N, as the CLI
packs them. For TRAINING the paper's "missing detections" rule applies: the hood (padding) slots
are first filled with the important boxes that no proposal covers (IoU <= 0.5 with every
proposal), which are positives; the remaining hood slots are negatives like every other node.

Loss: per-node binary cross entropy with hard negative mining over the batch: all positive nodes
plus the N_neg = max(5 N_pos, 10) negatives with the highest loss, summed and divided by N_pos
(by 1 when the batch has no positive). Optimiser: SGD, learning rate 3e-4, momentum 0.9, Keras
decay 1e-4 (lr_t = lr_0 / (1 + 1e-4 t), t = iteration), L2 5e-4 on the kernels (conv and linear
weights; Keras adds 5e-4 * sum(w^2) to the loss, i.e. weight_decay 1e-3 on those parameters, no
decay on biases and BatchNorm); BatchNorm momentum 0.2 (Keras 0.8). Validation: the 11-point AP of
`importance-cli eval` over the proposals' scores (hood slots are not predictions).

Initialisation: PyTorch's default (seeded by --seed), the backbone optionally from the I3D port's
checkpoint (--i3d-weights). `--init-seed S` starts from importance_model.random_init(S) instead,
but that initialisation (He init through the deep backbone and the graph layers, the last layer
rescaled) gives gradient norms in the hundreds or thousands and SGD diverges at the paper's rate;
the default init trains stably. The paper's rate was for a pretrained backbone: the tiny preset
from scratch on synth.py clips learned about twice as fast at --lr 3e-3 (and unstably at 1e-2).

Cross-validation: fold K validates on the K-th contiguous block of the data set (in file order)
and trains on the rest; `--fold K` trains that fold only, else all folds in turn.

Clips are decoded with the ffmpeg CLI and preprocessed exactly as the CLI does (the last T frames,
half-pixel bilinear resize to H x W, pixel/127.5 - 1), through scripts/reference.py; the packed
tensors are kept in memory (float16) and cached on disk under --cache-dir.

Writes to --out-dir: `fold{K}.pt` (the state_dict after the last epoch; `model.pt` with
--folds 1), `fold{K}.best.pt` (the epoch with the best validation AP), `fold{K}.log.jsonl` (one
line per epoch) and `summary.json` (`fold{K}.summary.json` with --fold K, so folds can be trained
in parallel into one directory). Export a checkpoint with
`scripts/export.py importance --preset tiny --checkpoint DIR/fold0.pt --out model.onnx`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import importance_model
import reference

IOU_THRESHOLD = 0.5
NEG_PER_POS = 5
MIN_NEG = 10
CACHE_VERSION = "1"

Box = Sequence[float]


# ---------------------------------------------------------------------------------------------
# Boxes, slots and targets


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two pixel boxes, as `importance-cli eval` computes it."""
    iw = max(min(a[2], b[2]) - max(a[0], b[0]), 0.0)
    ih = max(min(a[3], b[3]) - max(a[1], b[1]), 0.0)
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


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
# Loss, schedule, metric


def hard_negative_loss(logits: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, int, int]:
    """The paper's total loss over a batch: (sum of all positive node losses + sum of the
    N_neg = max(5 N_pos, 10) largest negative node losses) / N_pos; returns it, N_pos, N_neg used."""
    losses = F.binary_cross_entropy_with_logits(logits.reshape(-1), targets.reshape(-1), reduction="none")
    positive = targets.reshape(-1) > 0.5
    n_pos = int(positive.sum())
    negatives = losses[~positive]
    n_neg = min(max(NEG_PER_POS * n_pos, MIN_NEG), int(negatives.numel()))
    hardest = torch.topk(negatives, n_neg).values if n_neg else negatives[:0]
    # The paper divides by N_pos; a batch without positives would divide by zero, so divide by 1.
    total = (losses[positive].sum() + hardest.sum()) / max(n_pos, 1)
    return total, n_pos, n_neg


def keras_decay(decay: float) -> Callable[[int], float]:
    """Keras' SGD learning-rate decay as a LambdaLR factor: lr_t = lr_0 / (1 + decay * t)."""
    return lambda step: 1.0 / (1.0 + decay * step)


def kernel_parameters(model: nn.Module) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
    """(conv/linear weights, everything else): the L2 penalty applies to the first only."""
    kernels, others = [], []
    kernel_ids = set()
    for module in model.modules():
        if isinstance(module, (nn.Conv3d, nn.Conv2d, nn.Linear)):
            kernel_ids.add(id(module.weight))
    for param in model.parameters():
        (kernels if id(param) in kernel_ids else others).append(param)
    return kernels, others


def precision_recall(
    clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box]]], iou_threshold: float = IOU_THRESHOLD
) -> tuple[list[float], list[float]]:
    """The ranking of `importance-cli eval`: all (boxes [K,4], scores [K], gt boxes) predictions
    ranked by score (stable), each a TP when the best-IoU still-unmatched GT box of its clip has
    IoU > threshold (first such box on a tie). Returns precision and recall after each rank."""
    preds = [(float(s), c, k) for c, (_, scores, _) in enumerate(clips) for k, s in enumerate(scores)]
    order = sorted(range(len(preds)), key=lambda i: -preds[i][0])  # sorted() is stable
    taken = [[False] * len(gt) for _, _, gt in clips]
    num_gt = sum(len(gt) for _, _, gt in clips)
    tp = 0
    precision, recall = [], []
    for rank, i in enumerate(order, start=1):
        _, c, k = preds[i]
        box, gt = clips[c][0][k], clips[c][2]
        best, best_iou = -1, -1.0
        for j, g in enumerate(gt):
            if not taken[c][j]:
                overlap = iou(box, g)
                if overlap > best_iou:
                    best, best_iou = j, overlap
        if best >= 0 and best_iou > iou_threshold:
            taken[c][best] = True
            tp += 1
        precision.append(tp / rank)
        recall.append(tp / num_gt if num_gt else 0.0)
    return precision, recall


def ap11(precision: Sequence[float], recall: Sequence[float]) -> float:
    """PASCAL VOC 2007 11-point AP: mean over t in {0, 0.1, ..., 1} of the best precision at recall >= t."""
    total = 0.0
    for i in range(11):
        t = i / 10.0
        total += max((p for p, r in zip(precision, recall, strict=True) if r >= t), default=0.0)
    return total / 11.0


def ap_all(precision: Sequence[float], recall: Sequence[float]) -> float:
    """All-point AP: the area under the precision envelope."""
    envelope = list(precision)
    for i in range(len(envelope) - 2, -1, -1):
        envelope[i] = max(envelope[i], envelope[i + 1])
    area, last = 0.0, 0.0
    for p, r in zip(envelope, recall, strict=True):
        area += (r - last) * p
        last = r
    return area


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
                scenario = str(record["scenario"]) if "scenario" in record else None
            except (ValueError, KeyError, TypeError) as error:
                raise SystemExit(f"train.py: {path}:{number}: bad record ({error})") from error
            for box in proposals + important + (objects or []):
                if len(box) != 4 or box[2] < box[0] or box[3] < box[1]:
                    raise SystemExit(f"train.py: {path}:{number}: bad box {box}")
            clip = clip if clip.is_absolute() else path.parent / clip
            samples.append(Sample(clip, frame, proposals, important, objects, scenario))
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


def batches(
    items: Sequence[Packed], size: int, training: bool, boxes: str = "proposals"
) -> Iterator[tuple[torch.Tensor, ...]]:
    for start in range(0, len(items), size):
        chunk = items[start : start + size]
        slots = [slots_of(p, training, boxes) for p in chunk]
        yield (
            torch.from_numpy(np.stack([p.clip for p in chunk]).astype(np.float32)),
            torch.from_numpy(np.stack([s.boxes for s in slots])),
            torch.from_numpy(np.stack([s.targets for s in slots])),
        )


def fold_indices(count: int, folds: int, fold: int) -> tuple[list[int], list[int]]:
    """(training, validation) indices: fold K holds the K-th contiguous block of the data set."""
    low, high = fold * count // folds, (fold + 1) * count // folds
    return [i for i in range(count) if not low <= i < high], list(range(low, high))


# ---------------------------------------------------------------------------------------------
# Model and training


def forward_logits(model: importance_model.ImportanceModel, clip: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """The pre-sigmoid scores [B, N] (captured at the MLP's output), for a stable BCE."""
    captured: list[torch.Tensor] = []
    handle = model.mlp.register_forward_hook(lambda _m, _i, out: captured.append(out))
    try:
        model(clip, boxes)
    finally:
        handle.remove()
    return captured[0].squeeze(2)


def build_model(args: argparse.Namespace) -> importance_model.ImportanceModel:
    ablation = importance_model.ablation_from_args(args)
    torch.manual_seed(args.seed)
    model = importance_model.build(args.preset, ablation)
    if args.init_seed is not None:
        importance_model.random_init(model, args.init_seed)
    if args.i3d_weights:
        importance_model.load_i3d_backbone(model, args.i3d_weights)
    return model


class Trainer:
    def __init__(self, model: importance_model.ImportanceModel, lr: float, momentum: float, decay: float,
                 l2: float) -> None:  # fmt: skip
        self.model = model
        kernels, others = kernel_parameters(model)
        # Keras' L2(l2) adds l2 * sum(w^2) to the loss: its gradient is 2 * l2 * w.
        self.optimizer = torch.optim.SGD(
            [{"params": kernels, "weight_decay": 2.0 * l2}, {"params": others, "weight_decay": 0.0}],
            lr=lr, momentum=momentum,
        )  # fmt: skip
        self.schedule = torch.optim.lr_scheduler.LambdaLR(self.optimizer, keras_decay(decay))
        self.iteration = 0

    def step(self, clip: torch.Tensor, boxes: torch.Tensor, targets: torch.Tensor) -> float:
        self.model.train()
        loss, _, _ = hard_negative_loss(forward_logits(self.model, clip, boxes), targets)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.schedule.step()
        self.iteration += 1
        return float(loss.detach())

    @property
    def lr(self) -> float:
        return float(self.optimizer.param_groups[0]["lr"])


def predict_logits(
    model: importance_model.ImportanceModel, items: Sequence[Packed], batch_size: int, boxes: str = "proposals"
) -> torch.Tensor:
    """Test-time (proposals + hood) logits [len(items), N]; the scores are their sigmoid."""
    model.eval()
    out: list[torch.Tensor] = []
    with torch.no_grad():
        for clip, boxes_in, _ in batches(items, batch_size, training=False, boxes=boxes):
            out.append(forward_logits(model, clip, boxes_in))
    return torch.cat(out)


def score_clips(
    model: importance_model.ImportanceModel, items: Sequence[Packed], batch_size: int, boxes: str = "proposals"
) -> tuple[list[tuple[np.ndarray, np.ndarray, Sequence[Box]]], torch.Tensor]:
    """Per clip (predicted boxes in pixels, their scores, the important boxes) as eval ranks them,
    and the logits [len(items), N]."""
    logits = predict_logits(model, items, batch_size, boxes)
    scores = torch.sigmoid(logits).numpy()
    clips = []
    for item, row in zip(items, scores, strict=True):
        predicted = item.objects if boxes == "labelled" else item.proposals
        assert predicted is not None  # slots_of has refused a data set without objects
        clips.append((predicted, row[: len(predicted)], item.important))
    return clips, logits


def average_precision(clips: Sequence[tuple[np.ndarray, np.ndarray, Sequence[Box]]]) -> dict[str, float]:
    precision, recall = precision_recall(clips)
    return {"ap11": ap11(precision, recall), "ap_all": ap_all(precision, recall)}


def validate(model: importance_model.ImportanceModel, items: Sequence[Packed], batch_size: int) -> dict[str, float]:
    """Test-time AP (11-point and all-point) over the proposals, and the mean per-clip loss; with
    the labelled boxes as proposals too (`labelled_ap11`) when the data set has them."""
    clips, logits = score_clips(model, items, batch_size)
    targets = torch.from_numpy(np.stack([p.test.targets for p in items]))
    loss = sum(float(hard_negative_loss(row, t)[0]) for row, t in zip(logits, targets, strict=True))
    result = average_precision(clips) | {"loss": loss / max(len(items), 1)}
    if all(p.labelled is not None for p in items):
        labelled, _ = score_clips(model, items, batch_size, boxes="labelled")
        result |= {f"labelled_{k}": v for k, v in average_precision(labelled).items()}
    return result


def train_fold(
    args: argparse.Namespace, train_items: list[Packed], val_items: list[Packed], name: str, out_dir: Path
) -> dict[str, object]:
    model = build_model(args)
    trainer = Trainer(model, args.lr, args.momentum, args.decay, args.l2)
    order_rng = np.random.default_rng(np.random.SeedSequence([args.seed, 1]))
    best = -1.0
    history = []
    started = time.perf_counter()
    log_path = out_dir / f"{name}.log.jsonl"
    log_path.unlink(missing_ok=True)
    steps = math.ceil(len(train_items) / args.batch_size)
    for epoch in range(1, args.epochs + 1):
        epoch_start = time.perf_counter()
        order = order_rng.permutation(len(train_items))
        shuffled = [train_items[i] for i in order]
        total = 0.0
        for step, (clip, boxes, targets) in enumerate(batches(shuffled, args.batch_size, training=True), start=1):
            total += trainer.step(clip, boxes, targets)
            progress(f"{name} epoch {epoch}/{args.epochs} loss {total / step:.4f}", step, steps)
        record: dict[str, object] = {"fold": name, "epoch": epoch, "loss": total / steps, "lr": trainer.lr,
                                     "iteration": trainer.iteration}  # fmt: skip
        if val_items:
            record.update({f"val_{k}": v for k, v in validate(model, val_items, args.batch_size).items()})
        record["seconds"] = round(time.perf_counter() - epoch_start, 1)
        history.append(record)
        with open(log_path, "a") as handle:
            handle.write(json.dumps(record) + "\n")
        val = (f"  val loss {record['val_loss']:.4f}  val AP11 {record['val_ap11']:.4f}  AP {record['val_ap_all']:.4f}"
               if val_items else "")  # fmt: skip
        if "val_labelled_ap11" in record:
            val += f"  labelled-box AP11 {record['val_labelled_ap11']:.4f}"
        log(f"{name} epoch {epoch}/{args.epochs}  loss {record['loss']:.4f}{val}  lr {trainer.lr:.3g}  "
            f"{record['seconds']} s")  # fmt: skip
        if val_items and float(record["val_ap11"]) > best:  # type: ignore[arg-type]
            best = float(record["val_ap11"])  # type: ignore[arg-type]
            torch.save(model.state_dict(), out_dir / f"{name}.best.pt")
    torch.save(model.state_dict(), out_dir / f"{name}.pt")
    return {"fold": name, "train_clips": len(train_items), "val_clips": len(val_items), "best_val_ap11": best,
            "final": history[-1] if history else None, "seconds": round(time.perf_counter() - started, 1)}  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Data set from synth.py labels


def make_dataset(labels: Path, out: Path, jitter: float, miss: float, seed: int) -> int:
    """A training set from synth.py's labels.jsonl with the true boxes standing in for detections:
    each box jittered (corner offsets ~ N(0, jitter * box size)), each dropped with probability
    `miss` (a missed detection), in a random score order."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))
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
    return write_dataset(lines, out)


def dataset_line(record: dict, proposals: list[dict[str, object]], labels: Path, out: Path) -> str:
    """One data-set line for a synth.py labels record: its clip relative to `out`, the proposals,
    the important boxes."""
    clip = os.path.relpath(labels.parent / record["clip"], out.parent)
    important = [o["box"] for o in record["objects"] if o["important"]]
    objects = [o["box"] for o in record["objects"]]
    return json.dumps({"clip": clip, "scenario": record.get("scenario"), "proposals": proposals,
                       "important": important, "objects": objects})  # fmt: skip


def write_dataset(lines: list[str], out: Path) -> int:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(line + "\n" for line in lines))
    return len(lines)


def dataset_from_predictions(predictions: Path, labels: Path, out: Path, min_score: float = 0.0) -> int:
    """A data set whose proposals are a real detector's: the objects of `importance-cli score` /
    `batch` JSON lines (by descending detector_score), the important boxes from synth.py's
    labels.jsonl. Clips are matched by file name; every clip of the labels must have a record."""
    by_name: dict[str, list[dict[str, object]]] = {}
    with open(predictions) as handle:
        for line in handle:
            if line.strip():
                record = json.loads(line)
                by_name[Path(record["clip"]).name] = record.get("objects", [])
    lines = []
    with open(labels) as handle:
        for number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            record = json.loads(line)
            name = Path(record["clip"]).name
            if name not in by_name:
                raise SystemExit(f"train.py: {labels}:{number}: no prediction record for {name} in {predictions}")
            objects = sorted(by_name[name], key=lambda o: -float(o.get("detector_score", 1.0)))  # type: ignore[arg-type]
            proposals = [{"box": o["box"], "label_id": o.get("label_id"), "score": o.get("detector_score")}
                         for o in objects if float(o.get("detector_score", 1.0)) >= min_score]  # type: ignore[arg-type]  # fmt: skip
            lines.append(dataset_line(record, proposals, labels, out))
    return write_dataset(lines, out)


# ---------------------------------------------------------------------------------------------
# Command line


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


def cmd_dataset(args: argparse.Namespace) -> int:
    if args.predictions:
        count = dataset_from_predictions(Path(args.predictions), Path(args.labels), Path(args.out))
    else:
        count = make_dataset(Path(args.labels), Path(args.out), args.jitter, args.miss, args.seed)
    log(f"{args.out}: {count} clips")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    preset = importance_model.PRESETS[args.preset]
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(args.cache_dir) if args.cache_dir else None
    samples = read_dataset(Path(args.data))
    items = pack_dataset(samples, preset, cache_dir, args.workers, "training")
    extra_val = (
        pack_dataset(read_dataset(Path(args.val)), preset, cache_dir, args.workers, "validation") if args.val else []
    )
    if args.folds < 1 or (args.fold is not None and not 0 <= args.fold < args.folds):
        raise SystemExit("train.py: need --folds >= 1 and 0 <= --fold < --folds")
    started = time.perf_counter()
    results = []
    if args.folds == 1:
        results.append(train_fold(args, items, extra_val, "model", out_dir))
    else:
        for fold in [args.fold] if args.fold is not None else range(args.folds):
            train_idx, val_idx = fold_indices(len(items), args.folds, fold)
            val = [items[i] for i in val_idx] + extra_val
            results.append(train_fold(args, [items[i] for i in train_idx], val, f"fold{fold}", out_dir))
    aps = [float(r["final"]["val_ap11"]) for r in results if r["final"] and "val_ap11" in r["final"]]  # type: ignore[index, operator]
    summary = {"command": " ".join(sys.argv), "args": vars(args) | {"func": None}, "folds": results,
               "mean_final_val_ap11": sum(aps) / len(aps) if aps else None,
               "seconds": round(time.perf_counter() - started, 1), "torch": torch.__version__}  # fmt: skip
    summary_name = "summary.json" if args.fold is None else f"fold{args.fold}.summary.json"
    (out_dir / summary_name).write_text(json.dumps(summary, indent=2, default=str) + "\n")
    if aps:
        log(f"mean final validation AP11 over {len(aps)} fold(s): {summary['mean_final_val_ap11']:.4f}")
    return 0


def attention_statistics(
    model: importance_model.ImportanceModel, items: Sequence[Packed], batch_size: int, boxes: str
) -> dict[str, float] | None:
    """Where the graph's attention (row-softmax of IS, without I) goes, over the rows of real
    (non-padding) slots: the mean and largest share on hood-box padding slots, and how much rows of
    one clip differ (max |A_ij - A_kj| over real rows i, k), as mean and max over clips."""
    if not model.ablation.interaction_graph:
        return None
    model.eval()
    pad_mass: list[float] = []
    spread: list[float] = []
    with torch.no_grad():
        for clip, boxes_in, _ in batches(items, batch_size, training=False, boxes=boxes):
            nodes = model.node_features(model.backbone(clip), boxes_in)
            attention = model.graph.attention(nodes, boxes_in)
            padding = importance_model.padding_mask(boxes_in)
            for a, pad in zip(attention, padding, strict=True):
                real = a[~pad]  # rows of real slots
                if len(real) == 0:
                    continue
                pad_mass += real[:, pad].sum(dim=1).tolist()
                spread.append(float((real.max(dim=0).values - real.min(dim=0).values).max()))
    if not pad_mass:
        return None
    return {"padding_mass_mean": float(np.mean(pad_mass)), "padding_mass_max": float(np.max(pad_mass)),
            "row_spread_mean": float(np.mean(spread)), "row_spread_max": float(np.max(spread))}  # fmt: skip


def test_report(model: importance_model.ImportanceModel, items: Sequence[Packed], batch_size: int) -> dict[str, object]:
    """AP11/AP per box source (the data set's proposals; the labelled boxes when known), over all
    clips and per scenario family, and the attention statistics."""
    sources = [b for b in BOX_SOURCES if b == "proposals" or all(p.labelled is not None for p in items)]
    report: dict[str, object] = {"clips": len(items)}
    for source in sources:
        clips, _ = score_clips(model, items, batch_size, boxes=source)
        families: dict[str, list[int]] = {}
        for i, item in enumerate(items):
            families.setdefault(item.scenario or "unknown", []).append(i)
        report[source] = {
            "all": average_precision(clips),
            "by_scenario": {
                name: average_precision([clips[i] for i in idx]) | {"clips": len(idx),
                                                                    "important": sum(len(clips[i][2]) for i in idx)}
                for name, idx in sorted(families.items())
            },
        }  # fmt: skip
        stats = attention_statistics(model, items, batch_size, source)
        if stats:
            report[f"{source}_attention"] = stats
    return report


def cmd_test(args: argparse.Namespace) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    preset = importance_model.PRESETS[args.preset]
    model = importance_model.build(args.preset, importance_model.ablation_from_args(args))
    try:
        importance_model.load_checkpoint(model, args.checkpoint)
    except importance_model.CheckpointError as error:
        message = f"train.py: {args.checkpoint}: {error} (are the variant flags those of the training?)"
        raise SystemExit(message) from error
    cache_dir = Path(args.cache_dir) if args.cache_dir else None
    items = pack_dataset(read_dataset(Path(args.data)), preset, cache_dir, args.workers, "test")
    variant = importance_model.variant_flags(model.ablation)
    report = {"checkpoint": args.checkpoint, "data": args.data, "variant": variant}
    report |= test_report(model, items, args.batch_size)
    text = json.dumps(report, indent=2) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    sys.stdout.write(text)
    return 0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    data = sub.add_parser("dataset", help="a data set from synth.py's labels.jsonl (true boxes as detections)")
    data.add_argument("--labels", required=True)
    data.add_argument("--out", required=True)
    data.add_argument("--jitter", type=float, default=0.03, help="box corner noise, fraction of the box size")
    data.add_argument("--miss", type=float, default=0.1, help="probability that an object is not detected")
    data.add_argument("--seed", type=int, default=0)
    data.add_argument("--predictions", help="take the proposals from `importance-cli score`/`batch` JSON lines "
                      "(a real detector's boxes) instead of jittered true boxes")  # fmt: skip
    data.set_defaults(func=cmd_dataset)

    train = sub.add_parser("train", help="train the importance model")
    train.add_argument("--data", required=True, help="data set (JSON lines, see above)")
    train.add_argument("--out-dir", required=True)
    train.add_argument("--val", help="an extra validation data set (the only one with --folds 1)")
    train.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="tiny")
    train.add_argument("--epochs", type=int, default=10)
    train.add_argument("--batch-size", type=int, default=8)
    train.add_argument("--folds", type=int, default=3, help="k-fold cross-validation (1: train on everything)")
    train.add_argument("--fold", type=int, default=None, help="train only this fold (0-based)")
    train.add_argument("--lr", type=float, default=3e-4)
    train.add_argument("--momentum", type=float, default=0.9)
    train.add_argument("--decay", type=float, default=1e-4, help="Keras learning-rate decay per iteration")
    train.add_argument("--l2", type=float, default=5e-4, help="Keras L2 factor on conv/linear kernels")
    train.add_argument("--init-seed", type=int, default=None,
                       help="start from importance_model.random_init(SEED) instead of PyTorch's default init "
                       "(seeded by --seed); its gradients are far larger, see the module docstring")  # fmt: skip
    train.add_argument("--i3d-weights", help="backbone init from the PyTorch I3D port (rgb_imagenet.pt)")
    importance_model.add_variant_arguments(train)
    train.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    train.add_argument("--workers", type=int, default=2, help="clips decoded in parallel")
    train.add_argument("--cache-dir", default=".cache/train/frames", help="preprocessed clips ('' for none)")
    train.add_argument("--seed", type=int, default=0, help="torch seed and batch order")
    train.set_defaults(func=cmd_train)

    test = sub.add_parser("test", help="AP of a checkpoint on a data set, per box source and scenario family")
    test.add_argument("--data", required=True, help="data set (JSON lines, see above)")
    test.add_argument("--checkpoint", required=True, help="a state_dict saved by train.py")
    test.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="tiny")
    importance_model.add_variant_arguments(test)
    test.add_argument("--batch-size", type=int, default=8)
    test.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    test.add_argument("--workers", type=int, default=2, help="clips decoded in parallel")
    test.add_argument("--cache-dir", default=".cache/train/frames", help="preprocessed clips ('' for none)")
    test.add_argument("--out", help="also write the report (JSON) here")
    test.set_defaults(func=cmd_test)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
