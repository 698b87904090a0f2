"""The boxes-only importance model trained on TOI's annotations (issue 28): no KITTI video needed.

Every annotated frame of a TOI file (KITTI drive, 1242x375) is one sample: its boxes, normalised by
the frame size, largest first, at most N (40), padded with the hood box; a box is positive when the
annotators called it important. Zero-area boxes (objects cut at the image edge) are not inputs: a
detector never gives one, and eval leaves them out of the ground truth.

- Folds by drive (drive_folds): a drive is never split; drives are dealt largest important count
  first, each to the fold with the fewest important boxes so far (then fewest frames, then lowest
  index), so the folds' positives are balanced. Inside a fold's training drives the same rule
  deals them into VAL_PARTS parts and the first part validates (validation_drives).
- Training (train_run): the paper's loss with hard negative mining (training.hard_negative_loss),
  Adam (the paper's SGD at 3e-4 is for a pretrained backbone; this model starts from nothing),
  L2 on the kernels as the paper's; geometric augmentation for another camera (augment); the epoch
  with the best validation AP (all-point) is kept; the threshold with the best validation F1.
  Resumable bit for bit: after every epoch NAME.state.pt holds the weights, the optimizer, the RNG
  states, the epoch and the history, written through a rename.
- The metrics are those of `importance-cli eval` (importance.metrics): AP all-point and 11-point,
  F1 at the record's threshold, TOI's accuracy; eval records and ground truth are written beside
  (NAME.pred.jsonl, NAME.gt.jsonl) so that the binary can check them.
- Baselines (baseline_run): logistic regression and gradient boosting (scikit-learn) on the same
  per-box features (box_geometry and box_context_features), same folds, same validation drives.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from importance import metrics, training
from importance import model as importance_model
from importance.console import log
from importance.toi import read_annotations

FRAME_WIDTH, FRAME_HEIGHT = 1242, 375  # KITTI's image_02 in the 2011_09_26 drives
KITTI_ASPECT = FRAME_WIDTH / FRAME_HEIGHT
# Where the horizon lies in KITTI's normalised frame (the median top of boxes under 25 px high is 0.48).
KITTI_HORIZON = 0.48
VAL_PARTS = 4

# TOI's published rows, as `importance-cli eval --toi-table` prints them (AP, F1, Acc in percent; on
# TOI's test drives, not measured here). test_toi_boxes.py checks them against the binary.
PUBLISHED_ROWS = (
    ("TOI's re-implementation of this paper (Zhang et al. 2020)", 16.0, 0.0, 91.0),
    ("TOI's model (published)", 60.0, 54.0, 92.0),
    ("Goal baseline (published)", 50.0, 49.0, 90.0),
)


@dataclass(frozen=True)
class Augment:
    """Geometric augmentation of the normalised boxes for another camera (see augment)."""

    flip: float = 0.5  # probability of a horizontal flip
    camera: float = 0.7  # probability of a new camera (aspect, zoom, horizon)
    aspect: tuple[float, float] = (1.5, 3.5)  # the new frame's width / height
    zoom: tuple[float, float] = (0.85, 1.5)  # horizontal scale about the centre (narrower field of view > 1)
    horizon: tuple[float, float] = (0.38, 0.62)  # where KITTI's horizon lands in the new frame
    jitter: float = 0.03  # corner noise, fraction of the box's size, as a detector's boxes have
    drop: float = 0.1  # probability that a detector misses a box
    drop_small: float = 0.3  # ... one less than SMALL high (normalised height in the new frame)


SMALL = 0.05
NO_AUGMENT = Augment(flip=0.0, camera=0.0, jitter=0.0, drop=0.0, drop_small=0.0)


@dataclass
class Frame:
    """One annotated frame: its drive, frame number and every object (pixels), zero-area ones too."""

    drive: str
    frame: int
    boxes: np.ndarray  # [K, 4] float64, pixels
    important: np.ndarray  # [K] bool

    @property
    def clip(self) -> str:
        """The clip name of toi_to_gt.py's ground truth."""
        return f"{self.drive}/{self.frame:06d}"

    def inputs(self) -> np.ndarray:
        """Indices of the boxes the model sees: non-zero area, largest first (stable)."""
        w, h = self.boxes[:, 2] - self.boxes[:, 0], self.boxes[:, 3] - self.boxes[:, 1]
        keep = np.flatnonzero((w > 0) & (h > 0))
        return keep[np.argsort(-(w[keep] * h[keep]), kind="stable")]


def read_frames(paths: Sequence[Path]) -> list[Frame]:
    """The annotated frames of TOI files (drive = file stem), drives and frames in order."""
    frames = []
    for path in sorted(paths, key=lambda p: p.stem):
        for number, objects in read_annotations(path).items():
            boxes = np.asarray([o.box for o in objects], np.float64).reshape(-1, 4)
            frames.append(Frame(path.stem, number, boxes, np.asarray([o.important for o in objects], bool)))
    return frames


def annotation_files(where: Sequence[str]) -> list[Path]:
    """TOI files named directly or found (NNNN.txt) in the folders named."""
    files: list[Path] = []
    for entry in map(Path, where):
        files += sorted(entry.glob("[0-9]*.txt")) if entry.is_dir() else [entry]
    if not files:
        raise SystemExit(f"no TOI annotation files (NNNN.txt) in {', '.join(where)}")
    return files


# ---------------------------------------------------------------------------------------------
# Folds by drive


def deal(drives: dict[str, tuple[int, int]], parts: int) -> dict[str, int]:
    """drive -> part: drives (important boxes, frames) dealt largest important count first (then
    most frames, then name), each to the part with the fewest important boxes so far (then fewest
    frames, then lowest index). Deterministic; a drive is one unit."""
    if parts < 1:
        raise ValueError("need at least one part")
    load = [(0, 0)] * parts
    assignment = {}
    for drive in sorted(drives, key=lambda d: (-drives[d][0], -drives[d][1], d)):
        part = min(range(parts), key=lambda k: (load[k][0], load[k][1], k))
        assignment[drive] = part
        load[part] = (load[part][0] + drives[drive][0], load[part][1] + drives[drive][1])
    return assignment


def drive_counts(frames: Sequence[Frame]) -> dict[str, tuple[int, int]]:
    counts: dict[str, tuple[int, int]] = {}
    for f in frames:
        important, number = counts.get(f.drive, (0, 0))
        counts[f.drive] = (important + int(f.important.sum()), number + 1)
    return counts


def drive_folds(frames: Sequence[Frame], folds: int) -> dict[str, int]:
    """drive -> fold (see deal)."""
    return deal(drive_counts(frames), folds)


def validation_drives(frames: Sequence[Frame], drives: Sequence[str]) -> list[str]:
    """The validation drives among `drives` (a fold's training drives): of VAL_PARTS parts dealt by
    deal (each about a quarter of their important boxes), the one with the most drives that have
    an important box (then the most frames, then the lowest index), so that one drive's own
    quirks do not choose the epoch and the threshold."""
    counts = {d: c for d, c in drive_counts(frames).items() if d in set(drives)}
    assignment = deal(counts, VAL_PARTS)
    parts = [[d for d in sorted(counts) if assignment[d] == k] for k in range(VAL_PARTS)]

    def rank(k: int) -> tuple[int, int, int]:
        return (-sum(counts[d][0] > 0 for d in parts[k]), -sum(counts[d][1] for d in parts[k]), k)

    return parts[min(range(VAL_PARTS), key=rank)]


@dataclass(frozen=True)
class Split:
    train: list[str]
    val: list[str]
    test: list[str]


def split_of(frames: Sequence[Frame], folds: int, fold: int | None) -> Split:
    """Fold `fold` of `folds` (test: that fold's drives); with folds == 1 (fold None) no test drives
    and everything else as for a fold."""
    drives = sorted({f.drive for f in frames})
    if folds == 1:
        test: list[str] = []
    else:
        assert fold is not None and 0 <= fold < folds
        assignment = drive_folds(frames, folds)
        test = sorted(d for d in drives if assignment[d] == fold)
    rest = [d for d in drives if d not in test]
    val = validation_drives(frames, rest)
    return Split(sorted(d for d in rest if d not in val), val, test)


# ---------------------------------------------------------------------------------------------
# Slots and augmentation


def normalised(boxes_px: np.ndarray) -> np.ndarray:
    return boxes_px / np.asarray([FRAME_WIDTH, FRAME_HEIGHT, FRAME_WIDTH, FRAME_HEIGHT], np.float64)


def camera_view(boxes: np.ndarray, u: np.ndarray, aug: Augment) -> tuple[np.ndarray, np.ndarray]:
    """Normalised boxes [..., 4] seen through the new camera of the uniforms `u` (4: aspect, zoom,
    horizon) and whether each keeps at least half its width and height inside the new frame."""
    aspect = aug.aspect[0] + (aug.aspect[1] - aug.aspect[0]) * u[1]
    zoom = float(np.exp(np.log(aug.zoom[0]) + (np.log(aug.zoom[1]) - np.log(aug.zoom[0])) * u[2]))
    horizon = aug.horizon[0] + (aug.horizon[1] - aug.horizon[0]) * u[3]
    vertical = zoom * aspect / KITTI_ASPECT
    before, boxes = boxes, boxes.copy()
    boxes[..., [0, 2]] = 0.5 + (boxes[..., [0, 2]] - 0.5) * zoom
    boxes[..., [1, 3]] = horizon + (boxes[..., [1, 3]] - KITTI_HORIZON) * vertical
    boxes = boxes.clip(0.0, 1.0)
    kept_w = (boxes[..., 2] - boxes[..., 0]) / np.maximum((before[..., 2] - before[..., 0]) * zoom, 1e-9)
    kept_h = (boxes[..., 3] - boxes[..., 1]) / np.maximum((before[..., 3] - before[..., 1]) * vertical, 1e-9)
    return boxes, (kept_w >= 0.5) & (kept_h >= 0.5)


def flipped(boxes: np.ndarray) -> np.ndarray:
    """Normalised boxes [..., 4] mirrored left to right."""
    return np.stack([1.0 - boxes[..., 2], boxes[..., 1], 1.0 - boxes[..., 0], boxes[..., 3]], axis=-1)


def jittered(boxes: np.ndarray, noise: np.ndarray, jitter: float) -> np.ndarray:
    """Normalised boxes [..., 4] with each corner moved by `noise` (standard normal, the boxes'
    shape) times `jitter` of the box's size, corners reordered and clipped to the frame."""
    wh = boxes[..., 2:] - boxes[..., :2]
    boxes = boxes + noise * jitter * np.concatenate([wh, wh], axis=-1)
    boxes = np.concatenate([np.minimum(boxes[..., :2], boxes[..., 2:]), np.maximum(boxes[..., :2], boxes[..., 2:])],
                           axis=-1)  # fmt: skip
    return boxes.clip(0.0, 1.0)


def miss_rate(boxes: np.ndarray, aug: Augment) -> np.ndarray:
    """The probability that a detector misses each box [..., 4]: more for boxes under SMALL high."""
    return np.where((boxes[..., 3] - boxes[..., 1]) < SMALL, aug.drop_small, aug.drop)


def augment(boxes: np.ndarray, labels: np.ndarray, rng: np.random.Generator, aug: Augment
            ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Normalised boxes [K, 4] and labels as another camera and a detector would give them.

    A new camera (probability aug.camera) keeps KITTI's horizontal field of view up to a zoom
    about the centre and has another aspect A: the KITTI frame is a horizontal band of the new
    frame, of height A / 3.31 (a 16:9 frame, A = 1.78, makes boxes 0.54 as high in normalised
    units), with KITTI's horizon moved to a new height; boxes cut by the new frame's edges are
    clipped, and those left with under half their width or height are gone. Then a horizontal
    flip, corner jitter, and misses (more often for small boxes). A missed unimportant box is
    gone; a missed important box is kept, with its own (augmented) coordinates, as a positive
    (the paper's missing-detection rule: the important boxes no proposal covers are added to the
    slots), so misses only ever remove unimportant boxes. The rng draws the same numbers whatever
    the outcome, so a run is reproducible from the rng's state.
    """
    u = rng.random(4)
    if u[0] < aug.camera:
        boxes, keep = camera_view(boxes, u, aug)
        boxes, labels = boxes[keep], labels[keep]
    else:
        boxes = boxes.copy()
    flip, noise, miss = rng.random(), rng.standard_normal((len(boxes), 4)), rng.random(len(boxes))
    if flip < aug.flip:
        boxes = flipped(boxes)
    boxes = jittered(boxes, noise, aug.jitter)
    missed = miss < miss_rate(boxes, aug)
    # Missed unimportant boxes are gone; missed important ones stay where they are, as positives.
    order = np.concatenate([np.flatnonzero(~missed), np.flatnonzero(missed & labels)])
    return boxes[order], labels[order]


def slots(frame: Frame, proposals: int, rng: np.random.Generator | None = None, aug: Augment = NO_AUGMENT
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(boxes [N, 4] float32 normalised and padded with the hood box, targets [N] float32, real
    [N] bool) of one frame; augmented when `rng` is given."""
    index = frame.inputs()
    boxes, labels = normalised(frame.boxes[index]), frame.important[index]
    if rng is not None:
        boxes, labels = augment(boxes, labels, rng, aug)
        area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
        order = np.argsort(-area, kind="stable")
        boxes, labels = boxes[order], labels[order]
    boxes, labels = boxes[:proposals], labels[:proposals]
    out = np.tile(np.asarray(importance_model.HOOD_BOX, np.float32), (proposals, 1))
    out[: len(boxes)] = boxes
    targets = np.zeros(proposals, np.float32)
    targets[: len(labels)] = labels
    real = np.zeros(proposals, bool)
    real[: len(boxes)] = True
    return out, targets, real


def stacked(frames: Sequence[Frame], proposals: int, rng: np.random.Generator | None = None,
            aug: Augment = NO_AUGMENT) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
    parts = [slots(f, proposals, rng, aug) for f in frames]
    return tuple(torch.from_numpy(np.stack([p[i] for p in parts])) for i in range(3))  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# Scoring, as importance-cli eval scores


@dataclass
class Scored:
    """Predictions of some frames: per frame its input boxes (pixels) and their scores."""

    frames: list[Frame]
    scores: list[np.ndarray]

    def clips(self) -> list[tuple[np.ndarray, np.ndarray, list[list[float]]]]:
        """(predicted boxes, scores, important GT boxes) per frame, as metrics ranks them."""
        return [(f.boxes[f.inputs()][: len(s)], s, gt_boxes(f, True)) for f, s in zip(self.frames, self.scores,
                                                                                     strict=True)]  # fmt: skip

    def report(self, thresholds: Sequence[float]) -> dict[str, float]:
        """AP (all-point, 11-point), precision, recall and F1 at each frame's threshold, accuracy."""
        clips = self.clips()
        result = metrics.average_precision(clips) | metrics.f1_at(clips, thresholds)
        with_unimportant = [(*c, gt_boxes(f, False)) for c, f in zip(clips, self.frames, strict=True)]
        correct, objects = metrics.accuracy(with_unimportant, thresholds)
        positives = sum(len(c[2]) for c in clips)
        return result | {"accuracy": correct / objects if objects else float("nan"), "objects": objects,
                         "num_gt": positives, "frames": len(clips)}  # fmt: skip


def gt_boxes(frame: Frame, important: bool) -> list[list[float]]:
    """The frame's important (or unimportant) boxes of non-zero area, in file order, as toi_to_gt.py
    writes them."""
    w, h = frame.boxes[:, 2] - frame.boxes[:, 0], frame.boxes[:, 3] - frame.boxes[:, 1]
    keep = (frame.important == important) & (w > 0) & (h > 0)
    return frame.boxes[keep].tolist()


def best_f1_threshold(scored: Scored) -> tuple[float, float]:
    """(threshold, F1): the threshold of the best F1 among the scores themselves (ties: the higher
    threshold), chosen on validation data."""
    clips = scored.clips()
    ranked = metrics.ranking(clips)
    num_gt = sum(len(c[2]) for c in clips)
    best, best_f1, tp = 0.5, -1.0, 0
    for rank, (_, _, score, is_tp) in enumerate(ranked, start=1):
        tp += is_tp
        following = ranked[rank][2] if rank < len(ranked) else None
        if following == score:
            continue  # a threshold takes every prediction of the same score
        precision, recall = tp / rank, tp / num_gt if num_gt else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        if f1 > best_f1:
            best, best_f1 = score, f1
    return float(best), max(best_f1, 0.0)


def write_eval_files(scored: Scored, thresholds: Sequence[float], pred: Path, gt: Path) -> None:
    """Eval records (one per frame, the objects' boxes and importance, the record's threshold) and
    the ground truth (important and unimportant, zero-area left out) of `importance-cli eval`."""
    with open(pred, "w") as out:
        for frame, scores, threshold in zip(scored.frames, scored.scores, thresholds, strict=True):
            boxes = frame.boxes[frame.inputs()][: len(scores)]
            objects = [{"box": b.tolist(), "importance": float(s)} for b, s in zip(boxes, scores, strict=True)]
            out.write(json.dumps({"clip": frame.clip, "objects": objects, "threshold": float(threshold)}) + "\n")
    with open(gt, "w") as out:
        for frame in scored.frames:
            line = {"clip": frame.clip, "important": gt_boxes(frame, True), "unimportant": gt_boxes(frame, False)}
            out.write(json.dumps(line) + "\n")


def score_frames(model: torch.nn.Module, frames: Sequence[Frame], proposals: int, batch: int = 256) -> Scored:
    model.eval()
    scores = []
    with torch.no_grad():
        for start in range(0, len(frames), batch):
            chunk = frames[start : start + batch]
            boxes, _, real = stacked(chunk, proposals)
            out = model(boxes).numpy()
            scores += [row[mask] for row, mask in zip(out, real.numpy(), strict=True)]
    return Scored(list(frames), scores)


# ---------------------------------------------------------------------------------------------
# Training


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """train.py toi-boxes's options."""
    parser.add_argument("--annotations", nargs="+", default=None, metavar="PATH",
                        help="TOI annotation files or folders of them (NNNN.txt; fixtures/toi)")  # fmt: skip
    parser.add_argument("--out-dir", help="where checkpoints, logs, predictions and the summary go")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR (with its --fold)")
    parser.add_argument("--folds", type=int, default=3, help="folds by drive (1: no test drives)")
    parser.add_argument("--fold", type=int, default=None, help="train only this fold (0-based)")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=32, help="frames per step")
    parser.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate")
    parser.add_argument("--channels", type=int, default=importance_model.BOXES_CHANNELS,
                        help="node width C of the boxes-only model")  # fmt: skip
    parser.add_argument("--loss", choices=("hard-negative", "bce"), default="hard-negative",
                        help="the paper's (all positives and the max(5 N_pos, 10) hardest negatives, over N_pos), or "
                        "plain binary cross entropy over every real box (a variant, not the paper's)")  # fmt: skip
    parser.add_argument("--l2", type=float, default=5e-4, help="Keras L2 factor on the kernels (the paper's)")
    parser.add_argument("--no-augment", action="store_true", help="train on KITTI's geometry as it is")
    parser.add_argument("--all-drives", action="store_true",
                        help="with --folds 1: train on every drive, no validation drives; the last epoch is kept and "
                        "--threshold is recorded (choose both on the folds' validation)")  # fmt: skip
    parser.add_argument("--threshold", type=float, default=None,
                        help="with --all-drives: the importance threshold to record (e.g. the folds' validation F1 "
                        "thresholds' median)")  # fmt: skip
    parser.add_argument("--max-frames", type=int, default=None, help="first frames of each drive only (tests)")
    parser.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="tiny",
                        help="gives N (40) only: a boxes-only model has no clip")  # fmt: skip
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--seed", type=int, default=0, help="initialisation, batch order and augmentation")
    importance_model.add_variant_arguments(parser)
    parser.add_argument("--baseline", choices=("lr", "gb"), default=None,
                        help="instead of the model: logistic regression or gradient boosting on the same "
                        "per-box features (scikit-learn)")  # fmt: skip


def load_frames(args: argparse.Namespace) -> list[Frame]:
    frames = read_frames(annotation_files(args.annotations))
    if args.max_frames:
        first: dict[str, list[Frame]] = {}
        for f in frames:
            first.setdefault(f.drive, []).append(f)
        frames = [f for drive in first.values() for f in drive[: args.max_frames]]
    return frames


def run_name(args: argparse.Namespace) -> str:
    return "model" if args.folds == 1 else f"fold{args.fold}"


def save_atomically(obj: object, path: Path) -> None:
    training.save_atomically(obj, path)


class BoxesTrainer:
    """Adam with L2 on the kernels (Keras' l2 * sum(w^2) in the loss: weight_decay 2 * l2 on them)
    and the paper's hard-negative loss."""

    def __init__(self, model: torch.nn.Module, lr: float, l2: float, loss: str = "hard-negative") -> None:
        self.model = model
        self.loss = loss
        kernels, others = training.kernel_parameters(model)
        self.optimizer = torch.optim.Adam([{"params": kernels, "weight_decay": 2.0 * l2},
                                           {"params": others, "weight_decay": 0.0}], lr=lr)  # fmt: skip

    def step(self, boxes: torch.Tensor, targets: torch.Tensor) -> float:
        self.model.train()
        logits = self.model.logits(boxes)
        if self.loss == "bce":  # every real slot, as logistic regression weighs them (not the paper's)
            real = (~importance_model.padding_mask(boxes)).to(logits.dtype)
            losses = torch.nn.functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
            loss = (losses * real).sum() / real.sum().clamp_min(1.0)
        else:
            loss, _, _ = training.hard_negative_loss(logits, targets)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return float(loss.detach())


def model_args(args: argparse.Namespace) -> importance_model.Ablation:
    """The variant of the options, --boxes-only implied."""
    return importance_model.ablation_from_args(argparse.Namespace(**(vars(args) | {"boxes_only": True})))


def train_run(args: argparse.Namespace, frames: list[Frame], split: Split, out_dir: Path) -> dict[str, object]:
    """Train one fold (or the --folds 1 model) and report validation and test figures."""
    name = run_name(args)
    torch.manual_seed(args.seed)
    preset = importance_model.PRESETS[args.preset]
    model = importance_model.BoxesImportanceModel(preset, model_args(args), getattr(args, "channels", 64)).eval()
    proposals = model.preset.proposals
    trainer = BoxesTrainer(model, args.lr, args.l2, getattr(args, "loss", "hard-negative"))
    rng = np.random.default_rng(np.random.SeedSequence([args.seed, 28]))
    aug = NO_AUGMENT if args.no_augment else Augment()
    by_drive = {d: [f for f in frames if f.drive == d] for d in split.train + split.val + split.test}
    train_frames = [f for d in split.train for f in by_drive[d]]
    val_frames = [f for d in split.val for f in by_drive[d]]
    best, history, first_epoch = -1.0, [], 1
    saved = out_dir / f"{name}.state.pt"
    if args.resume and saved.exists():
        state = torch.load(saved, weights_only=False)
        model.load_state_dict(state["model"])
        trainer.optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        best, history, first_epoch = float(state["best"]), list(state["history"]), int(state["epoch"]) + 1
        log(f"{name}: resuming after epoch {state['epoch']} of {args.epochs}")
    log_path = out_dir / f"{name}.log.jsonl"
    log_path.write_text("".join(json.dumps(r) + "\n" for r in history))
    started = time.perf_counter()
    for epoch in range(first_epoch, args.epochs + 1):
        order = rng.permutation(len(train_frames))
        total, steps = 0.0, 0
        for start in range(0, len(order), args.batch_size):
            chunk = [train_frames[i] for i in order[start : start + args.batch_size]]
            boxes, targets, _ = stacked(chunk, proposals, None if args.no_augment else rng, aug)
            total += trainer.step(boxes, targets)
            steps += 1
        record: dict[str, float] = {"epoch": epoch, "loss": total / max(steps, 1)}
        if val_frames:
            val = score_frames(model, val_frames, proposals)
            threshold, val_f1 = best_f1_threshold(val)
            report = val.report([threshold] * len(val_frames))
            record |= {"val_ap_all": report["ap_all"], "val_ap11": report["ap11"], "val_f1": val_f1,
                       "threshold": threshold}  # fmt: skip
        history.append(record)
        with open(log_path, "a") as handle:
            handle.write(json.dumps(record) + "\n")
        shown = (f"  val AP {record['val_ap_all']:.4f}  F1 {record['val_f1']:.4f} at {record['threshold']:.3f}"
                 if val_frames else "")  # fmt: skip
        log(f"{name} epoch {epoch}/{args.epochs}  loss {record['loss']:.4f}{shown}")
        # Without validation drives (--all-drives) every epoch is the best so far: the last is kept.
        if record.get("val_ap_all", np.inf) > best:
            best = float(record.get("val_ap_all", epoch))
            save_atomically(model.state_dict(), out_dir / f"{name}.best.pt")
        save_atomically({"epoch": epoch, "model": model.state_dict(), "optimizer": trainer.optimizer.state_dict(),
                         "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "best": best,
                         "history": history}, saved)  # fmt: skip
    save_atomically(model.state_dict(), out_dir / f"{name}.pt")
    model.load_state_dict(torch.load(out_dir / f"{name}.best.pt", weights_only=True))
    result = evaluate(lambda chunk: score_frames(model, chunk, proposals), split, by_drive, out_dir, name,
                      args.threshold)  # fmt: skip
    best_epoch = max(history, key=lambda r: r.get("val_ap_all", r["epoch"])) if history else None
    return result | {"best_epoch": best_epoch, "seconds": round(time.perf_counter() - started, 1)}


def evaluate(score: Callable[[list[Frame]], Scored], split: Split, by_drive: dict[str, list[Frame]], out_dir: Path,
             name: str, fixed_threshold: float | None = None) -> dict[str, object]:  # fmt: skip
    """Validation figures, the best-F1 validation threshold (`fixed_threshold` without validation
    drives), and the test figures at it; the test predictions as eval records."""
    if not split.val:
        assert fixed_threshold is not None
        return {"threshold": fixed_threshold, "val": None}
    val = score([f for d in split.val for f in by_drive[d]])
    threshold, _ = best_f1_threshold(val)
    result: dict[str, object] = {"threshold": threshold, "val": val.report([threshold] * len(val.frames))}
    if split.test:
        test = score([f for d in split.test for f in by_drive[d]])
        result["test"] = test.report([threshold] * len(test.frames))
        write_eval_files(test, [threshold] * len(test.frames), out_dir / f"{name}.pred.jsonl",
                         out_dir / f"{name}.gt.jsonl")  # fmt: skip
    return result


# ---------------------------------------------------------------------------------------------
# Baselines


def per_box_features(frames: Sequence[Frame], proposals: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(features [boxes, F], labels, boxes per frame) of the real slots, the model's node input with
    --box-context (box_geometry and box_context_features), unaugmented."""
    boxes, targets, real = stacked(frames, proposals)
    geometry = importance_model.box_geometry(boxes)
    context = importance_model.box_context_features(boxes, real.to(boxes.dtype))
    features = torch.cat([geometry, context], dim=2)
    mask = real.numpy()
    return features.numpy()[mask], targets.numpy()[mask], mask.sum(axis=1).tolist()


def baseline_run(args: argparse.Namespace, frames: list[Frame], split: Split, out_dir: Path) -> dict[str, object]:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    started = time.perf_counter()
    proposals = importance_model.PRESETS[args.preset].proposals
    by_drive = {d: [f for f in frames if f.drive == d] for d in split.train + split.val + split.test}
    x, y, _ = per_box_features([f for d in split.train for f in by_drive[d]], proposals)
    if args.baseline == "lr":
        classifier = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000, C=1.0))
    else:
        classifier = HistGradientBoostingClassifier(max_iter=300, learning_rate=0.05, max_leaf_nodes=15,
                                                    l2_regularization=1.0, random_state=args.seed)  # fmt: skip
    classifier.fit(x, y)

    def score(chunk: list[Frame]) -> Scored:
        features, _, counts = per_box_features(chunk, proposals)
        probabilities = classifier.predict_proba(features)[:, 1].astype(np.float32)
        bounds = np.cumsum([0, *counts])
        return Scored(chunk, [probabilities[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)])

    result = evaluate(score, split, by_drive, out_dir, run_name(args), args.threshold)
    return result | {"seconds": round(time.perf_counter() - started, 1)}


# ---------------------------------------------------------------------------------------------
# The command


def resumed(args: argparse.Namespace) -> argparse.Namespace:
    run_dir = Path(args.resume)
    name = "model" if args.fold is None and (run_dir / "model.run.json").exists() else f"fold{args.fold}"
    path = run_dir / f"{name}.run.json"
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise SystemExit(f"train.py toi-boxes: --resume {run_dir}: cannot read {path.name} ({error})") from None
    merged = argparse.Namespace(**(vars(args) | saved))
    merged.threads, merged.resume, merged.out_dir, merged.func = args.threads, str(run_dir), str(run_dir), args.func
    return merged


def main(args: argparse.Namespace) -> int:
    """train.py toi-boxes: one fold (--fold K), every fold in turn, or --folds 1."""
    if args.resume:
        args = resumed(args)
    elif not (args.annotations and args.out_dir):
        raise SystemExit("train.py toi-boxes: need --annotations and --out-dir (or --resume RUN_DIR)")
    torch.set_num_threads(args.threads)
    if args.folds < 1 or (args.folds > 1 and args.fold is not None and not 0 <= args.fold < args.folds):
        raise SystemExit("train.py toi-boxes: need --folds >= 1 and 0 <= --fold < --folds")
    if getattr(args, "all_drives", False) and (args.folds != 1 or args.threshold is None):
        raise SystemExit("train.py toi-boxes: --all-drives needs --folds 1 and --threshold")
    frames = load_frames(args)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    folds = [None] if args.folds == 1 else ([args.fold] if args.fold is not None else list(range(args.folds)))
    for fold in folds:
        args.fold = fold
        name = run_name(args)
        saved = {k: v for k, v in vars(args).items() if k not in ("func", "resume")}
        (out_dir / f"{name}.run.json").write_text(json.dumps(saved, indent=2) + "\n")
        split = split_of(frames, args.folds, fold)
        if getattr(args, "all_drives", False):
            split = Split(sorted({f.drive for f in frames}), [], [])
        log(f"{name}: train {' '.join(split.train)} | val {' '.join(split.val)} | test {' '.join(split.test) or '-'}")
        run = baseline_run if args.baseline else train_run
        result = run(args, frames, split, out_dir)
        variant = [f"--baseline {args.baseline}"] if args.baseline else importance_model.variant_flags(model_args(args))
        summary = {"command": " ".join(sys.argv), "variant": variant, "split": split.__dict__,
                   "trained_on": {"data": "TOI", "drives": split.train, "validated_on": split.val}, **result,
                   "torch": torch.__version__}  # fmt: skip
        (out_dir / f"{name}.summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
        if "test" in result:
            t = result["test"]
            log(f"{name}: test AP {t['ap_all']:.4f} F1 {t['f1']:.4f} acc {t['accuracy']:.4f} "  # type: ignore[index]
                f"at threshold {result['threshold']:.3f}")  # fmt: skip
    return 0


# ---------------------------------------------------------------------------------------------
# The table


def read_eval_files(pred: Path, gt: Path) -> tuple[list[tuple[np.ndarray, np.ndarray, list, list]], list[float]]:
    """(boxes, scores, important, unimportant) per ground-truth clip and each clip's threshold,
    from write_eval_files's two files (a clip without a record has no predictions)."""
    records = {}
    for line in pred.read_text().splitlines():
        record = json.loads(line)
        records[record["clip"]] = record
    clips, thresholds = [], []
    for line in gt.read_text().splitlines():
        truth = json.loads(line)
        record = records.get(truth["clip"], {"objects": [], "threshold": 0.5})
        boxes = np.asarray([o["box"] for o in record["objects"]], np.float64).reshape(-1, 4)
        scores = np.asarray([o["importance"] for o in record["objects"]], np.float64)
        clips.append((boxes, scores, truth["important"], truth.get("unimportant", [])))
        thresholds.append(float(record.get("threshold", 0.5)))
    return clips, thresholds


def figures(clips: Sequence[tuple[np.ndarray, np.ndarray, list, list]], thresholds: Sequence[float]
            ) -> dict[str, float]:  # fmt: skip
    ranked = [c[:3] for c in clips]
    correct, objects = metrics.accuracy(clips, thresholds)
    return (metrics.average_precision(ranked) | metrics.f1_at(ranked, thresholds)
            | {"accuracy": correct / objects if objects else float("nan")})  # fmt: skip


def run_figures(run: Path) -> dict[str, object]:
    """Per fold and pooled test figures of one toi-boxes output folder, and the mean of the folds."""
    folds = sorted(run.glob("fold*.summary.json"), key=lambda p: int(p.name[4:].split(".")[0]))
    pooled_clips: list[tuple[np.ndarray, np.ndarray, list, list]] = []
    pooled_thresholds: list[float] = []
    per_fold, val = [], []
    for summary_path in folds:
        name = summary_path.name.split(".")[0]
        clips, thresholds = read_eval_files(run / f"{name}.pred.jsonl", run / f"{name}.gt.jsonl")
        per_fold.append(figures(clips, thresholds))
        pooled_clips += clips
        pooled_thresholds += thresholds
        val.append(json.loads(summary_path.read_text())["val"])
    mean = {k: float(np.mean([f[k] for f in per_fold])) for k in ("ap_all", "ap11", "f1", "accuracy")}
    return {"run": run.name, "folds": per_fold, "pooled": figures(pooled_clips, pooled_thresholds), "mean": mean,
            "val_ap_all": float(np.mean([v["ap_all"] for v in val])) if val else float("nan")}  # fmt: skip


def table(runs: Sequence[Path]) -> str:
    """Markdown: one row per run (pooled test AP/F1/Acc in percent, per-fold AP, mean of the folds,
    mean validation AP), then TOI's published rows."""
    lines = ["| variant | pooled AP | pooled F1 | pooled Acc | AP per fold | mean AP | mean F1 | mean Acc | val AP |",
             "|---|---:|---:|---:|---|---:|---:|---:|---:|"]  # fmt: skip
    for run in runs:
        r = run_figures(run)
        p, m = r["pooled"], r["mean"]
        per_fold = " / ".join(f"{100 * f['ap_all']:.1f}" for f in r["folds"])  # type: ignore[attr-defined]
        lines.append(f"| {r['run']} | {100 * p['ap_all']:.1f} | {100 * p['f1']:.1f} | {100 * p['accuracy']:.1f} | "  # type: ignore[index]
                     f"{per_fold} | {100 * m['ap_all']:.1f} | {100 * m['f1']:.1f} | {100 * m['accuracy']:.1f} | "  # type: ignore[index]
                     f"{100 * r['val_ap_all']:.1f} |")  # type: ignore[operator]  # fmt: skip
    for name, ap, f1, acc in PUBLISHED_ROWS:
        lines.append(f"| {name}, TOI's test drives, not measured here | {ap:.0f} | {f1:.0f} | {acc:.0f} | | | | | |")
    return "\n".join(lines) + "\n"


def table_command(args: argparse.Namespace) -> int:
    return print_table(table([Path(r) for r in args.runs]), args.out)


def print_table(text: str, out: str | None) -> int:
    """A table to stdout and, with `out`, to that file too."""
    if out:
        Path(out).write_text(text)
    sys.stdout.write(text)
    return 0
