"""The motion-aware boxes-only road importance model (issue 34 item 3), trained on TOI's tracks.

TOI's object ids follow each object across KITTI's frames at 10 Hz, so every annotated box has a
history: the same object's box 1, 2, ... frames earlier. The model reads it through the contract's
`tracks` input (docs/architecture.md): tracks[b, n, h] = (x1, y1, x2, y2, valid) of slot n's object
at t - (H - h) * 0.1 s (h = 0 the oldest, h = H - 1 one step before the target), normalised like
`boxes`, invalid entries all zero, padding slots all invalid. At TOI's 10 Hz that is the object's
box H - h frames earlier; a frame where the object is absent (or of zero area) is invalid.

- Features, all inside the graph (so the CLI feeds boxes and tracks only): the static road model's
  19 per-box numbers (model.box_geometry, model.box_context_features) and, from the track, a
  least-squares fit over the valid past boxes and the target box of the centre, the bottom edge
  and the log width and height against time: lateral speed in box widths per second, speed toward
  the image's centre line, expansion rates of width and height (the inverse of a time to contact),
  the bottom edge's speed in box heights per second, the same lateral speed and expansion relative
  to the frame's other tracked boxes (the ego vehicle's own turning and speed move every box), the
  change of the distance to the centre line that the fit predicts 1 s ahead, and the lateral speed
  that a still object would not have. `raw`: the issue's simple offsets (1, 3 and 6 steps back).
- Models (MotionImportanceModel): the features standardised (mean and scale fitted on the training
  drives, buffers of the graph), then `mlp` (two layers, a global descriptor of the frame's real
  boxes, the shared head), `linear` (logistic regression as a torch module) or `mlp+linear`.
  Plain binary cross entropy over every real box (the static model's hard-negative loss leaves the
  scale across frames free, which pooled AP over drives punishes: docs/training.md), Adam, L2 on
  the kernels, a fixed number of epochs, the last kept. Seeds are averaged into one graph
  (MotionEnsemble).
- Augmentation: the static model's (toi_boxes.augment's new camera, flip, jitter, misses) applied
  to the whole track at once (one camera, one flip per frame; jitter and misses per box and step,
  a missed past box is an invalid step), and with probability HistoryAugment.cut a younger track
  (its oldest steps invalid), as the CLI's first frames of a stream have.
- Evaluation: leave one drive out (each drive scored by a model trained on the 14 others), every
  method (this model, the scikit-learn baselines on the same features, the static road recipe)
  writing the same eval files (toi_boxes.write_eval_files), which one function scores
  (lodo_report): per-drive AP, their mean over the drives with an important box, pooled AP, F1
  and accuracy. A fold's threshold is the best-F1 threshold on its own training drives' scores.
- Resumable bit for bit: after every epoch DRIVE.sSEED.state.pt holds the weights, the optimizer,
  the RNG states, the epoch and the history.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from importance import metrics, onnx_export, toi_boxes, training
from importance import model as importance_model
from importance.console import log
from importance.toi import read_annotations, zero_area

HISTORY_STEP_S = 0.1  # the model's time step; TOI's KITTI frames are 0.1 s apart
MAX_STEPS = 10  # past frames read per box (the largest H)
DEFAULT_STEPS = 10
RAW_LAGS = (1, 3, 6)  # the simple motion features: the box 1, 3 and 6 steps earlier
STATIC_FEATURES = importance_model.BOX_FEATURES + importance_model.CONTEXT_FEATURES
MOTION_FEATURES = 9
RAW_FEATURES = 6 * len(RAW_LAGS)
FEATURE_SETS = ("static", "motion", "raw")
HEADS = ("mlp", "linear", "mlp+linear")
METHODS = ("net", "lr", "gb", "static-road")
LOOKAHEAD_S = 1.0  # how far ahead the lane offset is extrapolated
# The static road recipe (models/road/importance-static.onnx): train.py toi-boxes --no-graph --box-context,
# 4 epochs, the last kept, importance_threshold 0.217.
STATIC_ROAD = {"epochs": 4, "threshold": 0.217, "flags": ["--no-graph", "--box-context"]}


@dataclass(frozen=True)
class HistoryAugment:
    cut: float = 0.15  # probability that a track is younger: its oldest steps (a uniform count) invalid


NO_HISTORY_AUGMENT = HistoryAugment(cut=0.0)


# ---------------------------------------------------------------------------------------------
# Data: each annotated box and the same object's boxes in the frames before


@dataclass
class MotionFrame:
    """An annotated frame and, per object (file order), its box lag 1..MAX_STEPS frames earlier."""

    frame: toi_boxes.Frame
    past: np.ndarray  # [K, MAX_STEPS, 4] float64 pixels, index lag - 1; zero where not seen
    seen: np.ndarray  # [K, MAX_STEPS] bool: the object is annotated there with a non-zero area

    @property
    def drive(self) -> str:
        return self.frame.drive


def read_motion_frames(paths: Sequence[Path]) -> list[MotionFrame]:
    """The annotated frames of TOI files (as toi_boxes.read_frames) with their objects' pasts."""
    frames = []
    for path in sorted(paths, key=lambda p: p.stem):
        annotations = read_annotations(path)
        by_frame = {n: {o.track_id: o.box for o in objects if not zero_area(o.box)}
                    for n, objects in annotations.items()}  # fmt: skip
        for number, objects in annotations.items():
            boxes = np.asarray([o.box for o in objects], np.float64).reshape(-1, 4)
            past = np.zeros((len(objects), MAX_STEPS, 4))
            seen = np.zeros((len(objects), MAX_STEPS), bool)
            for k, o in enumerate(objects):
                for lag in range(1, MAX_STEPS + 1):
                    box = by_frame.get(number - lag, {}).get(o.track_id)
                    if box is not None:
                        past[k, lag - 1], seen[k, lag - 1] = box, True
            frame = toi_boxes.Frame(path.stem, number, boxes, np.asarray([o.important for o in objects], bool))
            frames.append(MotionFrame(frame, past, seen))
    return frames


def augment_tracks(seq: np.ndarray, valid: np.ndarray, labels: np.ndarray, rng: np.random.Generator,
                   aug: toi_boxes.Augment, history: HistoryAugment
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Normalised tracks [K, T, 4] (the last step the target frame), their validity [K, T] and the
    labels as another camera, a detector and a tracker would give them: toi_boxes.augment's camera
    and flip for the whole track, jitter and misses per box and step (a missed target box is gone
    unless important, as in toi_boxes.augment; a missed past box is an invalid step), then with
    probability history.cut a younger track. The rng draws the same numbers whatever the outcome."""
    u = rng.random(4)
    valid = valid.copy()
    if u[0] < aug.camera:
        seq, keep = toi_boxes.camera_view(seq, u, aug)
        valid &= keep
    flip, noise, miss = rng.random(), rng.standard_normal(seq.shape), rng.random(valid.shape)
    young = rng.random((len(seq), 2))
    if flip < aug.flip:
        seq = toi_boxes.flipped(seq)
    seq = toi_boxes.jittered(seq, noise, aug.jitter)
    missed = miss < toi_boxes.miss_rate(seq, aug)
    missed[:, -1] &= ~labels
    valid &= ~missed
    steps = seq.shape[1] - 1
    dropped = np.where(young[:, 0] < history.cut, np.floor(young[:, 1] * (steps + 1)).astype(int), 0)
    valid[:, :-1] &= np.arange(steps)[None, :] >= dropped[:, None]
    keep = valid[:, -1]
    return seq[keep], valid[keep], labels[keep]


def motion_slots(mf: MotionFrame, proposals: int, steps: int, rng: np.random.Generator | None = None,
                 aug: toi_boxes.Augment = toi_boxes.NO_AUGMENT, history: HistoryAugment = NO_HISTORY_AUGMENT
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(boxes [N, 4], tracks [N, H, 5] float32 as the contract defines them, targets [N] float32,
    real [N] bool) of one frame, slots largest first as toi_boxes.slots; augmented when `rng` is given."""
    if not 1 <= steps <= MAX_STEPS:
        raise ValueError(f"history steps {steps} not in 1..{MAX_STEPS}")
    index = mf.frame.inputs()
    lags = np.arange(steps, 0, -1) - 1  # h = 0 is lag `steps`
    seq = toi_boxes.normalised(np.concatenate([mf.past[index][:, lags], mf.frame.boxes[index][:, None]], axis=1))
    valid = np.concatenate([mf.seen[index][:, lags], np.ones((len(index), 1), bool)], axis=1)
    labels = mf.frame.important[index]
    if rng is not None:
        seq, valid, labels = augment_tracks(seq, valid, labels, rng, aug, history)
        area = (seq[:, -1, 2] - seq[:, -1, 0]) * (seq[:, -1, 3] - seq[:, -1, 1])
        order = np.argsort(-area, kind="stable")
        seq, valid, labels = seq[order], valid[order], labels[order]
    seq, valid, labels = seq[:proposals], valid[:proposals], labels[:proposals]
    count = len(seq)
    boxes = np.tile(np.asarray(importance_model.HOOD_BOX, np.float32), (proposals, 1))
    boxes[:count] = seq[:, -1]
    tracks = np.zeros((proposals, steps, 5), np.float32)
    tracks[:count, :, :4] = np.where(valid[:, :-1, None], seq[:, :-1], 0.0)
    tracks[:count, :, 4] = valid[:, :-1]
    targets = np.zeros(proposals, np.float32)
    targets[:count] = labels
    real = np.zeros(proposals, bool)
    real[:count] = True
    return boxes, tracks, targets, real


def stacked(frames: Sequence[MotionFrame], proposals: int, steps: int, rng: np.random.Generator | None = None,
            aug: toi_boxes.Augment = toi_boxes.NO_AUGMENT, history: HistoryAugment = NO_HISTORY_AUGMENT
            ) -> tuple[torch.Tensor, ...]:  # fmt: skip
    """motion_slots of each frame, stacked: boxes, tracks, targets, real."""
    parts = [motion_slots(f, proposals, steps, rng, aug, history) for f in frames]
    return tuple(torch.from_numpy(np.stack([p[i] for p in parts])) for i in range(4))


# ---------------------------------------------------------------------------------------------
# Features (inside the graph)


def static_features(boxes: torch.Tensor) -> torch.Tensor:
    """[B, N, 19]: the static road model's node input (box_geometry and box_context_features)."""
    real = (~importance_model.padding_mask(boxes)).to(boxes.dtype)
    return torch.cat([importance_model.box_geometry(boxes), importance_model.box_context_features(boxes, real)], 2)


def _sizes(boxes: torch.Tensor) -> tuple[torch.Tensor, ...]:
    x1, y1, x2, y2 = boxes.unbind(dim=-1)
    w, h = (x2 - x1).clamp_min(1e-3), (y2 - y1).clamp_min(1e-3)
    return (x1 + x2) / 2, (y1 + y2) / 2, y2, w, h


def motion_features(boxes: torch.Tensor, tracks: torch.Tensor, step_s: float = HISTORY_STEP_S) -> torch.Tensor:
    """[B, N, MOTION_FEATURES] from boxes [B, N, 4] and tracks [B, N, H, 5]: a least-squares line
    through the valid past boxes and the target box (time in seconds, the target at 0) of the
    centre x, the bottom edge and the log width and height, read as: lateral speed in box widths/s,
    speed toward the centre line (image widths/s), expansion rates of the width and the height
    (1/s, the inverse of a time to contact), the bottom edge's speed in box heights/s, the lateral
    speed and the height expansion minus the mean of the frame's other real boxes with a history,
    the change of the distance to the centre line extrapolated LOOKAHEAD_S ahead, and the lateral
    speed a still object would not have (in box widths/s: a still object's image moves out from
    the centre as it grows). A box without a valid past step gets zeros. Each feature is clamped to
    a plausible range, so that one jittered tiny box cannot dominate. Neither the track's age nor
    the count of valid steps is a feature: on TOI they tell how continuously a drive was annotated
    (drive 0028's frames come in short runs), which would rank whole frames, not objects."""
    steps = tracks.shape[2]
    real = (~importance_model.padding_mask(boxes)).to(boxes.dtype)  # [B, N]
    weight = torch.cat([tracks[..., 4] * real.unsqueeze(2), real.unsqueeze(2)], dim=2)  # [B, N, H + 1]
    everything = torch.cat([tracks[..., :4], boxes.unsqueeze(2)], dim=2)  # [B, N, H + 1, 4]
    cx, _, bottom, w, h = _sizes(everything)
    values = torch.stack([cx, bottom, torch.log(w), torch.log(h)], dim=3)  # [B, N, H + 1, 4]
    time_s = torch.arange(-steps, 1, dtype=boxes.dtype, device=boxes.device) * step_s  # [H + 1]
    total = weight.sum(dim=2).clamp_min(1e-6)  # [B, N]
    mean_t = (weight * time_s).sum(dim=2) / total
    dt = time_s - mean_t.unsqueeze(2)  # [B, N, H + 1]
    sxx = (weight * dt * dt).sum(dim=2)  # 0 without a valid past step
    mean_v = (weight.unsqueeze(3) * values).sum(dim=2) / total.unsqueeze(2)
    sxy = ((weight * dt).unsqueeze(3) * (values - mean_v.unsqueeze(2))).sum(dim=2)
    slope = sxy / sxx.clamp_min(1e-9).unsqueeze(2)  # [B, N, 4] per second
    has = (sxx > 1e-9).to(boxes.dtype)
    slope = slope * has.unsqueeze(2)
    v_cx, v_bottom, grow_w, grow_h = slope.unbind(dim=2)
    cx_now, _, _, w_now, h_now = _sizes(boxes)
    side = torch.sign(cx_now - 0.5)
    others = has.unsqueeze(1) * (1.0 - torch.eye(boxes.shape[1], dtype=boxes.dtype, device=boxes.device))

    def relative(v: torch.Tensor) -> torch.Tensor:  # v minus the mean of the frame's other tracked boxes
        return (v - (others * v.unsqueeze(1)).sum(dim=2) / others.sum(dim=2).clamp_min(1.0)) * has

    ahead = ((cx_now + LOOKAHEAD_S * v_cx - 0.5).abs() - (cx_now - 0.5).abs()) * has
    # A still object's image moves out from the centre as it grows: v_cx = (cx - 0.5) * growth.
    own = (v_cx - (cx_now - 0.5) * grow_w) / w_now
    features = [
        (v_cx / w_now).clamp(-5.0, 5.0),
        (-side * v_cx).clamp(-1.0, 1.0),
        grow_w.clamp(-3.0, 3.0),
        grow_h.clamp(-3.0, 3.0),
        (v_bottom / h_now).clamp(-5.0, 5.0),
        relative(v_cx).clamp(-1.0, 1.0),
        relative(grow_h).clamp(-3.0, 3.0),
        ahead.clamp(-0.5, 0.5),
        own.clamp(-5.0, 5.0),
    ]
    return torch.stack(features, dim=2) * real.unsqueeze(2)


def raw_features(boxes: torch.Tensor, tracks: torch.Tensor) -> torch.Tensor:
    """[B, N, RAW_FEATURES]: per lag of RAW_LAGS (steps back; the oldest step when H is shorter)
    whether the past box is valid, and the target's centre shift (x, y), bottom-edge shift and log
    growth of width and height since it (zeros when invalid): the issue's simple motion features."""
    steps = tracks.shape[2]
    cx, cy, bottom, w, h = _sizes(boxes)
    parts = []
    for lag in RAW_LAGS:
        past = tracks[:, :, steps - min(lag, steps)]
        pcx, pcy, pbottom, pw, ph = _sizes(past[..., :4])
        valid = past[..., 4]
        shifts = [cx - pcx, cy - pcy, bottom - pbottom, torch.log(w / pw), torch.log(h / ph)]
        parts += [valid, *(s * valid for s in shifts)]
    return torch.stack(parts, dim=2)


def feature_count(sets: Sequence[str]) -> int:
    sizes = {"static": STATIC_FEATURES, "motion": MOTION_FEATURES, "raw": RAW_FEATURES}
    return sum(sizes[s] for s in sets)


def all_features(boxes: torch.Tensor, tracks: torch.Tensor, sets: Sequence[str]) -> torch.Tensor:
    """The feature sets named (static always first), concatenated: [B, N, feature_count(sets)]."""
    make: dict[str, Callable[[], torch.Tensor]] = {
        "static": lambda: static_features(boxes),
        "motion": lambda: motion_features(boxes, tracks),
        "raw": lambda: raw_features(boxes, tracks),
    }
    return torch.cat([make[s]() for s in sets], dim=2)


# ---------------------------------------------------------------------------------------------
# The model


@dataclass(frozen=True)
class MotionConfig:
    steps: int = DEFAULT_STEPS
    features: tuple[str, ...] = ("static", "motion")
    head: str = "mlp+linear"
    channels: int = 64
    proposals: int = 40

    @staticmethod
    def of(d: dict[str, object]) -> MotionConfig:
        return MotionConfig(**(d | {"features": tuple(d["features"])}))  # type: ignore[arg-type]


class MotionImportanceModel(nn.Module):
    """boxes [B, N, 4] and tracks [B, N, H, 5] -> scores [B, N]: the features of `config.features`,
    standardised by the buffers `mean` and `scale` (fit_scaling), then an MLP with a global
    descriptor of the frame's real boxes (`mlp`), a linear score (`linear`), or their sum."""

    def __init__(self, config: MotionConfig) -> None:
        super().__init__()
        if config.head not in HEADS or not set(config.features) <= set(FEATURE_SETS):
            raise ValueError(f"unknown head {config.head!r} or feature sets {config.features!r}")
        self.config = config
        count, c = feature_count(config.features), config.channels
        self.register_buffer("mean", torch.zeros(count))
        self.register_buffer("scale", torch.ones(count))
        if "mlp" in config.head:
            self.encoder = nn.Sequential(nn.Linear(count, c), nn.ReLU(), nn.Linear(c, c), nn.ReLU())
            self.descriptor = nn.Linear(2 * c + 1, c)
            self.head = nn.Sequential(nn.Linear(2 * c, c), nn.ReLU(), nn.Linear(c, 1))
        if "linear" in config.head:
            self.linear = nn.Linear(count, 1)

    def logits(self, boxes: torch.Tensor, tracks: torch.Tensor) -> torch.Tensor:
        """The pre-sigmoid scores [B, N]."""
        real = ~importance_model.padding_mask(boxes)
        return self.feature_logits(all_features(boxes, tracks, self.config.features), real)

    def feature_logits(self, features: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        """logits from the unstandardised features [B, M, F] of M slots (real [B, M] bool): the
        slots after the last real one may be left out (training does), as none of them counts."""
        x = (features - self.mean) / self.scale
        logits = torch.zeros(x.shape[:2], dtype=x.dtype, device=x.device)
        if "mlp" in self.config.head:
            nodes = self.encoder(x)
            mask = real.to(x.dtype).unsqueeze(2)
            count = mask.sum(dim=1)
            # The nodes are ReLU outputs (>= 0), so zeroed padding never wins the max.
            pooled = torch.cat([(nodes * mask).sum(dim=1) / count.clamp_min(1.0), (nodes * mask).amax(dim=1),
                                count / self.config.proposals], dim=1)  # fmt: skip
            descriptor = F.relu(self.descriptor(pooled)).unsqueeze(1).expand(-1, nodes.shape[1], -1)
            logits = logits + self.head(torch.cat([nodes, descriptor], dim=2)).squeeze(2)
        if "linear" in self.config.head:
            logits = logits + self.linear(x).squeeze(2)
        return logits

    def forward(self, boxes: torch.Tensor, tracks: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.logits(boxes, tracks))

    def feature_scores(self, features: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.feature_logits(features, real))


class MotionEnsemble(nn.Module):
    """The mean of its members' scores: several seeds as one graph."""

    def __init__(self, members: Sequence[MotionImportanceModel]) -> None:
        super().__init__()
        if not members or len({m.config.steps for m in members}) != 1:
            raise ValueError("an ensemble needs members of one history length")
        self.members = nn.ModuleList(members)
        self.config = members[0].config

    def forward(self, boxes: torch.Tensor, tracks: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(boxes, tracks) for m in self.members]).mean(dim=0)

    def feature_scores(self, features: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        return torch.stack([m.feature_scores(features, real) for m in self.members]).mean(dim=0)  # type: ignore[operator]


_FEATURES: dict[tuple[int, tuple[str, ...], int], tuple[np.ndarray, np.ndarray]] = {}


class BoostedTrees(nn.Module):
    """A fitted scikit-learn HistGradientBoostingClassifier over all_features as a graph: every
    tree walked `depth` times at once (Gather and Where), the leaves' values summed, a sigmoid.
    Thresholds are rounded down to float32, so a float32 feature goes the way it goes in
    scikit-learn (x <= t in float64 exactly when x <= the largest float32 <= t)."""

    def __init__(self, config: MotionConfig, trees: int, size: int, depth: int) -> None:
        super().__init__()
        self.config, self.depth = config, depth
        self.register_buffer("feature", torch.zeros((trees, size), dtype=torch.int64))
        self.register_buffer("threshold", torch.zeros((trees, size)))
        self.register_buffer("left", torch.zeros((trees, size), dtype=torch.int64))
        self.register_buffer("right", torch.zeros((trees, size), dtype=torch.int64))
        self.register_buffer("value", torch.zeros((trees, size)))
        self.register_buffer("baseline", torch.zeros(()))

    @staticmethod
    def of(config: MotionConfig, classifier: object) -> BoostedTrees:
        nodes = [p[0].nodes for p in classifier._predictors]  # type: ignore[attr-defined]
        size = max(len(n) for n in nodes)
        config = MotionConfig(**(asdict(config) | {"head": "trees"}))
        model = BoostedTrees(config, len(nodes), size, int(max(n["depth"].max() for n in nodes)))
        offset = torch.arange(len(nodes)).unsqueeze(1) * size  # the flattened node index of each tree's root
        with torch.no_grad():
            for t, n in enumerate(nodes):
                k, leaf, own = len(n), n["is_leaf"].astype(bool), np.arange(len(n))
                low = n["num_threshold"].astype(np.float32)
                low = np.where(low.astype(np.float64) > n["num_threshold"], np.nextafter(low, np.float32(-np.inf)), low)
                model.feature[t, :k] = torch.from_numpy(n["feature_idx"].astype(np.int64))
                model.threshold[t, :k] = torch.from_numpy(low)
                model.left[t, :k] = torch.from_numpy(np.where(leaf, own, n["left"]).astype(np.int64)) + offset[t]
                model.right[t, :k] = torch.from_numpy(np.where(leaf, own, n["right"]).astype(np.int64)) + offset[t]
                model.value[t, :k] = torch.from_numpy(np.where(leaf, n["value"], 0.0).astype(np.float32))
            model.baseline.fill_(float(np.ravel(classifier._baseline_prediction)[0]))  # type: ignore[attr-defined]
        return model.eval()

    def feature_scores(self, features: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        """Scores of the real slots; a padding slot (the hood box) gets 0. Only the real rows are walked,
        and each level looks its nodes up once in one table of (feature, threshold, left, right), held
        as float32 (node and feature indices are far below 2**24, so exact): in ONNX Runtime that is a
        fifth of the Gathers of a lookup per array, over a few rows instead of all N."""
        rows = features.reshape(-1, features.shape[-1])  # [R, F]
        keep = real.reshape(-1).nonzero().squeeze(1)  # [r]
        picked = rows.index_select(0, keep)  # [r, F]
        trees, size = self.feature.shape
        columns = (self.feature, self.threshold, self.left, self.right)
        table = torch.stack([c.reshape(-1).to(rows.dtype) for c in columns], dim=1)  # [nodes, 4]
        node = (torch.arange(trees, device=rows.device) * size).unsqueeze(0).expand(picked.shape[0], -1)
        for _ in range(self.depth):
            entry = table[node]  # [r, T, 4]
            value = picked.gather(1, entry[..., 0].long())
            node = torch.where(value <= entry[..., 1], entry[..., 2], entry[..., 3]).long()
        scores = torch.sigmoid(self.value.reshape(-1)[node].sum(dim=1) + self.baseline)
        out = torch.zeros(rows.shape[0], dtype=rows.dtype, device=rows.device).scatter(0, keep, scores)
        return out.reshape(features.shape[:-1])

    def forward(self, boxes: torch.Tensor, tracks: torch.Tensor) -> torch.Tensor:
        real = ~importance_model.padding_mask(boxes)
        return self.feature_scores(all_features(boxes, tracks, self.config.features), real)


def real_features(frames: Sequence[MotionFrame], config: MotionConfig) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(features [boxes, F] unstandardised, labels, boxes per frame) of the real slots, unaugmented;
    each frame's computed once per feature sets and H (a run's folds share them)."""
    key = (config.features, config.steps)
    missing = [f for f in frames if (id(f), *key) not in _FEATURES]
    for start in range(0, len(missing), 512):
        chunk = missing[start : start + 512]
        boxes, tracks, targets, real = stacked(chunk, config.proposals, config.steps)
        with torch.no_grad():
            x = all_features(boxes, tracks, config.features).numpy()
        for f, row, labels, mask in zip(chunk, x, targets.numpy(), real.numpy(), strict=True):
            _FEATURES[(id(f), *key)] = (row[mask], labels[mask])
    parts = [_FEATURES[(id(f), *key)] for f in frames]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            [len(p[1]) for p in parts])  # fmt: skip


def fit_scaling(model: MotionImportanceModel, frames: Sequence[MotionFrame]) -> None:
    """The buffers `mean` and `scale`: the features' mean and standard deviation over the real
    boxes of `frames` (a constant feature keeps scale 1)."""
    x, _, _ = real_features(frames, model.config)
    std = x.std(axis=0)
    model.mean.copy_(torch.from_numpy(x.mean(axis=0)))
    model.scale.copy_(torch.from_numpy(np.where(std > 1e-6, std, 1.0)))


def linear_from_sklearn(config: MotionConfig, scaler: object, classifier: object) -> MotionImportanceModel:
    """A fitted StandardScaler + LogisticRegression as a MotionImportanceModel with the linear head
    (same scores to float rounding), so that a logistic regression exports under the contract."""
    model = MotionImportanceModel(MotionConfig(**(asdict(config) | {"head": "linear"}))).eval()
    with torch.no_grad():
        model.mean.copy_(torch.as_tensor(scaler.mean_, dtype=torch.float32))  # type: ignore[attr-defined]
        model.scale.copy_(torch.as_tensor(scaler.scale_, dtype=torch.float32))  # type: ignore[attr-defined]
        model.linear.weight.copy_(torch.as_tensor(classifier.coef_, dtype=torch.float32))  # type: ignore[attr-defined]
        model.linear.bias.copy_(torch.as_tensor(classifier.intercept_, dtype=torch.float32))  # type: ignore[attr-defined]
    return model


def score_frames(model: nn.Module, frames: Sequence[MotionFrame], config: MotionConfig, batch: int = 512
                 ) -> toi_boxes.Scored:  # fmt: skip
    """The model's scores of each frame's real boxes, from the features real_features computed
    (once per frame) through feature_scores: what the graph computes from boxes and tracks."""
    model.eval()
    _, _, counts = real_features(frames, config)
    key = (config.features, config.steps)
    scores = []
    with torch.no_grad():
        for start in range(0, len(frames), batch):
            chunk = frames[start : start + batch]
            width = max(max(counts[start : start + batch]), 1)
            x = torch.zeros((len(chunk), width, feature_count(config.features)))
            real = torch.zeros((len(chunk), width), dtype=torch.bool)
            for row, f in enumerate(chunk):
                features = _FEATURES[(id(f), *key)][0]
                x[row, : len(features)] = torch.from_numpy(features)
                real[row, : len(features)] = True
            out = model.feature_scores(x, real).numpy()  # type: ignore[operator]
            scores += [out[row, : int(real[row].sum())] for row in range(len(chunk))]
    return toi_boxes.Scored([f.frame for f in frames], scores)


# ---------------------------------------------------------------------------------------------
# Training


@dataclass(frozen=True)
class Recipe:
    epochs: int = 20
    batch_size: int = 32
    lr: float = 1e-3
    l2: float = 5e-4
    views: int = 8  # augmented views of each frame (0: train on the frames as they are)


BANK_SEED = 34


@dataclass
class Bank:
    """Augmented views of every frame's features: x [V, frames, M, F] unstandardised, targets and
    real [V, frames, M] (M the most real slots of any view)."""

    x: torch.Tensor
    targets: torch.Tensor
    real: torch.Tensor


_BANKS: dict[tuple[object, ...], Bank] = {}


def feature_bank(frames: Sequence[MotionFrame], config: MotionConfig, views: int) -> Bank:
    """`views` augmented views of each frame (toi_boxes.Augment and HistoryAugment, from BANK_SEED
    alone, so every fold and seed of a run shares them), or with views 0 the frames as they are:
    a frame's features depend on that frame only, so they are computed once (per process)."""
    key = (tuple(id(f) for f in frames), config.features, config.steps, config.proposals, views)
    if key in _BANKS:
        return _BANKS[key]
    rng = np.random.default_rng(BANK_SEED)
    xs, ts, rs = [], [], []
    for _ in range(max(views, 1)):
        for start in range(0, len(frames), 512):
            chunk = frames[start : start + 512]
            boxes, tracks, targets, real = stacked(chunk, config.proposals, config.steps, rng if views else None,
                                                   toi_boxes.Augment(), HistoryAugment())  # fmt: skip
            with torch.no_grad():
                xs.append(all_features(boxes, tracks, config.features))
            ts.append(targets)
            rs.append(real)
    width = int(torch.cat(rs).sum(dim=1).max())
    shape = (max(views, 1), len(frames))
    bank = Bank(torch.cat(xs)[:, :width].reshape(*shape, width, -1), torch.cat(ts)[:, :width].reshape(*shape, width),
                torch.cat(rs)[:, :width].reshape(*shape, width))  # fmt: skip
    _BANKS[key] = bank
    return bank


def train_model(config: MotionConfig, recipe: Recipe, frames: Sequence[MotionFrame], train: Sequence[int], seed: int,
                state_path: Path, resume: bool = False
                ) -> tuple[MotionImportanceModel, list[dict[str, float]]]:  # fmt: skip
    """Train on frames[i] for i in `train` for recipe.epochs (the last epoch kept), each epoch
    drawing one of the bank's views per frame; plain cross entropy over every real box. After
    every epoch `state_path` holds everything a resumed run needs to end with the same weights
    (bit for bit, on the same machine)."""
    torch.manual_seed(seed)
    model = MotionImportanceModel(config)
    fit_scaling(model, [frames[i] for i in train])
    bank = feature_bank(frames, config, recipe.views)
    kernels, others = training.kernel_parameters(model)
    optimizer = torch.optim.Adam([{"params": kernels, "weight_decay": 2.0 * recipe.l2},
                                  {"params": others, "weight_decay": 0.0}], lr=recipe.lr)  # fmt: skip
    rng = np.random.default_rng(np.random.SeedSequence([seed, 34]))
    index = torch.as_tensor(np.asarray(train, np.int64))
    history: list[dict[str, float]] = []
    first = 1
    if resume and state_path.exists():
        state = torch.load(state_path, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        history, first = list(state["history"]), int(state["epoch"]) + 1
        log(f"{state_path.name}: resuming after epoch {state['epoch']} of {recipe.epochs}")
    model.train()
    for epoch in range(first, recipe.epochs + 1):
        order = torch.as_tensor(rng.permutation(len(index)))
        view = torch.as_tensor(rng.integers(0, bank.x.shape[0], len(index)))
        total, steps = 0.0, 0
        for start in range(0, len(order), recipe.batch_size):
            pick = order[start : start + recipe.batch_size]
            v, i = view[pick], index[pick]
            real = bank.real[v, i]
            logits = model.feature_logits(bank.x[v, i], real)
            losses = F.binary_cross_entropy_with_logits(logits, bank.targets[v, i], reduction="none")
            weight = real.to(losses.dtype)
            loss = (losses * weight).sum() / weight.sum().clamp_min(1.0)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total, steps = total + float(loss.detach()), steps + 1
        history.append({"epoch": epoch, "loss": total / max(steps, 1)})
        training.save_atomically({"epoch": epoch, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                                  "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                                  "history": history}, state_path)  # fmt: skip
    return model.eval(), history


def save_checkpoint(model: MotionImportanceModel | BoostedTrees, path: Path) -> None:
    saved: dict[str, object] = {"config": asdict(model.config), "state_dict": model.state_dict()}
    if isinstance(model, BoostedTrees):
        saved["trees"] = [*model.feature.shape, model.depth]
    training.save_atomically(saved, path)


def load_checkpoint(path: Path) -> MotionImportanceModel | BoostedTrees:
    saved = torch.load(path, weights_only=True)
    config = MotionConfig.of(saved["config"])
    model = BoostedTrees(config, *saved["trees"]) if "trees" in saved else MotionImportanceModel(config)
    model.load_state_dict(saved["state_dict"])
    return model.eval()


# ---------------------------------------------------------------------------------------------
# Leave one drive out: every method writes the same files


def fit_baseline(method: str, x: np.ndarray, y: np.ndarray, seed: int) -> object:
    """Logistic regression (standardised) or gradient boosting, as toi_boxes' baselines, fitted."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if method == "lr":
        classifier = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000, C=1.0))
    else:
        classifier = HistGradientBoostingClassifier(max_iter=300, learning_rate=0.05, max_leaf_nodes=15,
                                                    l2_regularization=1.0, random_state=seed)  # fmt: skip
    return classifier.fit(x, y)


Scorer = Callable[[Sequence[MotionFrame]], toi_boxes.Scored]


def baseline_scorer(method: str, config: MotionConfig, train: Sequence[MotionFrame], seed: int
                    ) -> tuple[Scorer, MotionImportanceModel | BoostedTrees]:  # fmt: skip
    """The fitted baseline's scorer and the same as a torch module (linear_from_sklearn,
    BoostedTrees), which exports under the contract."""
    x, y, _ = real_features(train, config)
    classifier = fit_baseline(method, x, y, seed)

    def score(frames: Sequence[MotionFrame]) -> toi_boxes.Scored:
        features, _, counts = real_features(frames, config)
        p = classifier.predict_proba(features)[:, 1].astype(np.float32)  # type: ignore[attr-defined]
        bounds = np.cumsum([0, *counts])
        return toi_boxes.Scored([f.frame for f in frames], [p[a:b] for a, b in zip(bounds[:-1], bounds[1:],
                                                                                    strict=True)])  # fmt: skip

    steps = getattr(classifier, "named_steps", None)
    module = (linear_from_sklearn(config, steps["standardscaler"], steps["logisticregression"])
              if steps is not None else BoostedTrees.of(config, classifier))  # fmt: skip
    return score, module


def static_road_scorer(train: Sequence[MotionFrame], seed: int, work: Path
                       ) -> tuple[Callable[[Sequence[MotionFrame]], toi_boxes.Scored], float]:  # fmt: skip
    """The bundled static model's recipe (STATIC_ROAD) trained by toi_boxes.train_run on `train`;
    its scorer and its recorded threshold."""
    parser = argparse.ArgumentParser()
    toi_boxes.add_arguments(parser)
    args = parser.parse_args(["--folds", "1", "--all-drives", "--epochs", str(STATIC_ROAD["epochs"]), "--threshold",
                              str(STATIC_ROAD["threshold"]), "--seed", str(seed), *STATIC_ROAD["flags"]])  # type: ignore[list-item]  # fmt: skip
    drives = sorted({f.drive for f in train})
    work.mkdir(parents=True, exist_ok=True)
    toi_boxes.train_run(args, [f.frame for f in train], toi_boxes.Split(drives, [], []), work)
    model = importance_model.BoxesImportanceModel(importance_model.PRESETS["tiny"], toi_boxes.model_args(args))
    model.load_state_dict(torch.load(work / "model.pt", weights_only=True))
    model.eval()
    return (lambda frames: toi_boxes.score_frames(model, [f.frame for f in frames], 40)), float(args.threshold)


def run_fold(args: argparse.Namespace, frames: list[MotionFrame], held_out: str | None, out_dir: Path, seed: int
             ) -> toi_boxes.Scored | None:  # fmt: skip
    """Train `args.method` on every drive but `held_out` (all with None), write DRIVE.sSEED.* and
    return the held-out drive's scores (for the ensemble)."""
    tag = f"{held_out or 'model'}.s{seed}"
    config = config_of(args)
    train = [f for f in frames if f.drive != held_out]
    test = [f for f in frames if f.drive == held_out]
    started = time.perf_counter()
    threshold = None
    history: list[dict[str, float]] = []
    if args.method == "net":
        chosen = [i for i, f in enumerate(frames) if f.drive != held_out]
        model, history = train_model(config, recipe_of(args), frames, chosen, seed, out_dir / f"{tag}.state.pt",
                                     args.resume)  # fmt: skip
        save_checkpoint(model, out_dir / f"{tag}.pt")

        def score(chosen: Sequence[MotionFrame]) -> toi_boxes.Scored:
            return score_frames(model, chosen, config)

    elif args.method == "static-road":
        score, threshold = static_road_scorer(train, seed, out_dir / f"{tag}.work")
    else:
        score, module = baseline_scorer(args.method, config, train, seed)
        save_checkpoint(module, out_dir / f"{tag}.pt")
    if threshold is None:
        threshold, _ = toi_boxes.best_f1_threshold(score(train))
    summary: dict[str, object] = {
        "command": " ".join(sys.argv), "method": args.method, "config": asdict(config), "seed": seed,
        "recipe": asdict(recipe_of(args)) if args.method == "net" else None, "threshold": threshold,
        "trained_on": {"data": "TOI", "drives": sorted({f.drive for f in train}), "validated_on": []},
        "held_out": held_out, "history": history, "seconds": round(time.perf_counter() - started, 1),
    }  # fmt: skip
    scored = None
    if held_out is not None:
        scored = score(test)
        toi_boxes.write_eval_files(scored, [threshold] * len(test), out_dir / f"{tag}.pred.jsonl",
                                   out_dir / f"{held_out}.gt.jsonl")  # fmt: skip
        summary["test"] = scored.report([threshold] * len(test))
    (out_dir / f"{tag}.summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    shown = f" AP {summary['test']['ap_all']:.4f}" if held_out is not None else ""  # type: ignore[index]
    log(f"{args.method} {'+'.join(config.features)} {tag}: threshold {threshold:.3f}{shown} "
        f"({summary['seconds']} s)")  # fmt: skip
    return scored


def write_ensemble(args: argparse.Namespace, frames: list[MotionFrame], held_out: str, out_dir: Path,
                   members: list[toi_boxes.Scored]) -> None:  # fmt: skip
    """DRIVE.ens.*: the mean of the seeds' held-out scores (what MotionEnsemble computes), at the
    best-F1 threshold of the members' mean on the training drives."""
    config = config_of(args)
    train = [f for f in frames if f.drive != held_out]
    models = [load_checkpoint(out_dir / f"{held_out}.s{s}.pt") for s in args.seeds] if args.method == "net" else []
    if not models:
        return
    ensemble = MotionEnsemble(models)
    threshold, _ = toi_boxes.best_f1_threshold(score_frames(ensemble, train, config))
    test = [f for f in frames if f.drive == held_out]
    scored = score_frames(ensemble, test, config)
    toi_boxes.write_eval_files(scored, [threshold] * len(test), out_dir / f"{held_out}.ens.pred.jsonl",
                               out_dir / f"{held_out}.gt.jsonl")  # fmt: skip
    summary = {"method": "net", "ensemble": list(args.seeds), "threshold": threshold,
               "test": scored.report([threshold] * len(test))}  # fmt: skip
    (out_dir / f"{held_out}.ens.summary.json").write_text(json.dumps(summary, indent=2) + "\n")


def config_of(args: argparse.Namespace) -> MotionConfig:
    return MotionConfig(steps=args.steps, features=tuple(args.features), head=args.head, channels=args.channels)


def recipe_of(args: argparse.Namespace) -> Recipe:
    return Recipe(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, l2=args.l2,
                  views=0 if args.no_augment else args.views)  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """train.py toi-motion's options."""
    parser.add_argument("--annotations", nargs="+", default=None, metavar="PATH",
                        help="TOI annotation files or folders of them (NNNN.txt; fixtures/toi)")  # fmt: skip
    parser.add_argument("--out-dir", help="where checkpoints, predictions and summaries go")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR (finished folds are kept)")
    parser.add_argument("--method", choices=METHODS, default="net",
                        help="net: the motion model; lr/gb: scikit-learn on the same features; static-road: the "
                        "bundled static model's recipe (toi-boxes --no-graph --box-context, 4 epochs)")  # fmt: skip
    parser.add_argument("--features", nargs="+", choices=FEATURE_SETS, default=["static", "motion"])
    parser.add_argument("--head", choices=HEADS, default="mlp+linear")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="history steps H (0.1 s each)")
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--epochs", type=int, default=20, help="a fixed count; the last epoch is kept")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--l2", type=float, default=5e-4)
    parser.add_argument("--no-augment", action="store_true", help="train on the frames as they are")
    parser.add_argument("--views", type=int, default=8, help="augmented views of each frame (drawn once)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--drives", nargs="+", default=None, help="held-out drives (default: every drive, LODO)")
    parser.add_argument("--all-drives", action="store_true",
                        help="train on every drive (model.sSEED.pt, for the export), no held-out drive")  # fmt: skip
    parser.add_argument("--max-frames", type=int, default=None, help="first frames of each drive only (tests)")
    parser.add_argument("--threads", type=int, default=1)


def main(args: argparse.Namespace) -> int:
    """train.py toi-motion: leave one drive out (or --all-drives), each seed in turn."""
    if args.resume:
        run_dir = Path(args.resume)
        try:
            saved = json.loads((run_dir / "run.json").read_text())
        except (OSError, ValueError) as error:
            raise SystemExit(f"train.py toi-motion: --resume {run_dir}: cannot read run.json ({error})") from None
        args = argparse.Namespace(**(vars(args) | saved | {"threads": args.threads, "resume": True,
                                                            "out_dir": str(run_dir), "func": args.func}))  # fmt: skip
    elif not (args.annotations and args.out_dir):
        raise SystemExit("train.py toi-motion: need --annotations and --out-dir (or --resume RUN_DIR)")
    if not 1 <= args.steps <= MAX_STEPS:
        raise SystemExit(f"train.py toi-motion: --steps {args.steps} not in 1..{MAX_STEPS}")
    torch.set_num_threads(args.threads)
    frames = read_motion_frames(toi_boxes.annotation_files(args.annotations))
    if args.max_frames:
        frames = [f for f in frames if f.frame.frame < args.max_frames]
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not args.resume:
        saved = {k: v for k, v in vars(args).items() if k not in ("func", "resume", "threads")}
        (out_dir / "run.json").write_text(json.dumps(saved, indent=2) + "\n")
    drives = sorted({f.drive for f in frames})
    held_outs: list[str | None] = [None] if args.all_drives else list(args.drives or drives)
    for held_out in held_outs:
        members = []
        for seed in args.seeds:
            tag = f"{held_out or 'model'}.s{seed}"
            if (out_dir / f"{tag}.summary.json").exists():
                continue
            scored = run_fold(args, frames, held_out, out_dir, seed)
            if scored is not None:
                members.append(scored)
        if held_out is not None and len(args.seeds) > 1 and not (out_dir / f"{held_out}.ens.summary.json").exists():
            write_ensemble(args, frames, held_out, out_dir, members)
    return 0


# ---------------------------------------------------------------------------------------------
# A blend of two baselines, its weight chosen inside the training drives (nested leave one drive out)

# w * the first member's probability + (1 - w) * the second's. Gradient boosting with motion is the
# best row of the table; the static logistic regression is strong where the trees are weak (0020, 0028).
BLEND_MEMBERS = (("gb", ("static", "motion")), ("lr", ("static",)))
BLEND_WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)
_BLEND_FRAMES: list[MotionFrame] = []  # the frames of the inner folds, in each worker


def blend_tag(weight: float | None) -> str:
    """The eval files' tag: w050 for the first member at weight 0.5, `nested` for the chosen weight."""
    return "nested" if weight is None else f"w{round(100 * weight):03d}"


def member_scores(frames: Sequence[MotionFrame], train_drives: Sequence[str], test_drives: Sequence[str], steps: int,
                  seed: int) -> list[tuple[toi_boxes.Scored, toi_boxes.Scored]]:  # fmt: skip
    """Each member of the blend fitted on `train_drives`: its (test, train) scores."""
    train = [f for f in frames if f.drive in train_drives]
    test = [f for f in frames if f.drive in test_drives]
    scored = []
    for method, features in BLEND_MEMBERS:
        score, _ = baseline_scorer(method, MotionConfig(steps=steps, features=features), train, seed)
        scored.append((score(test), score(train)))
    return scored


def blended(first: toi_boxes.Scored, second: toi_boxes.Scored, weight: float) -> toi_boxes.Scored:
    return toi_boxes.Scored(first.frames, [weight * a + (1 - weight) * b
                                           for a, b in zip(first.scores, second.scores, strict=True)])  # fmt: skip


def drive_ap(scored: toi_boxes.Scored) -> float | None:
    """A drive's AP (all-point, the metric of lodo_report); None without an important box."""
    clips = scored.clips()
    return metrics.average_precision(clips)["ap_all"] if any(c[2] for c in clips) else None


def _inner_fold(job: tuple[str, str, int, int]) -> tuple[str, list[float] | None]:
    """Outer drive `outer`, inner drive `inner`: the blend's AP on `inner` at each weight, the members
    fitted on the other drives (neither `outer` nor `inner`)."""
    outer, inner, steps, seed = job
    drives = sorted({f.drive for f in _BLEND_FRAMES})
    (first, _), (second, _) = member_scores(_BLEND_FRAMES, [d for d in drives if d not in (outer, inner)], [inner],
                                            steps, seed)  # fmt: skip
    aps = [drive_ap(blended(first, second, w)) for w in BLEND_WEIGHTS]
    return outer, None if aps[0] is None else aps  # type: ignore[return-value]


def blend_frames(files: Sequence[Path], max_frames: int | None) -> list[MotionFrame]:
    frames = read_motion_frames(files)
    return [f for f in frames if f.frame.frame < max_frames] if max_frames else frames


def _start_blend_worker(files: Sequence[Path], max_frames: int | None, threads: int | None = None) -> None:
    global _BLEND_FRAMES
    if threads is not None:  # one OpenMP thread per worker: more than the cores makes them spin against each other
        from threadpoolctl import threadpool_limits

        threadpool_limits(threads)
        torch.set_num_threads(threads)
    _BLEND_FRAMES = blend_frames(files, max_frames)


def nested_blend(files: Sequence[Path], max_frames: int | None, out_dir: Path, steps: int, seed: int, jobs: int
                 ) -> dict[str, object]:  # fmt: skip
    """For each drive of `files` (their first `max_frames` frames): the weight whose blend has the
    best mean per-drive AP in a leave-one-drive-out over the other drives alone, then the members
    fitted on those and blended at that weight score the drive (DRIVE.nested.*), at the best-F1
    threshold on the others; every fixed weight beside it (DRIVE.wNNN.*). The inner folds run in
    `jobs` processes. Writes blend.json (the weights chosen and the inner means) and returns it."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    _start_blend_worker(files, max_frames)
    frames = _BLEND_FRAMES
    drives = sorted({f.drive for f in frames})
    inner_jobs = [(d, e, steps, seed) for d in drives for e in drives if e != d]
    if jobs > 1:
        # Spawned, not forked: a fork after torch's or scikit-learn's OpenMP threads have run can hang.
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_start_blend_worker,
                                 initargs=(list(files), max_frames, 1)) as pool:  # fmt: skip
            results = list(pool.map(_inner_fold, inner_jobs, chunksize=4))
    else:
        results = [_inner_fold(job) for job in inner_jobs]
    inner: dict[str, list[list[float]]] = {}
    for outer, aps in results:
        if aps is not None:
            inner.setdefault(outer, []).append(aps)
    chosen: dict[str, float] = {}
    inner_means: dict[str, list[float]] = {}
    for d in drives:
        if d not in inner:
            raise SystemExit(f"train.py toi-motion-blend: no drive but {d} has an important box to choose a weight on")
        inner_means[d] = [float(m) for m in np.mean(inner[d], axis=0)]
        chosen[d] = BLEND_WEIGHTS[int(np.argmax(inner_means[d]))]  # ties: the lower weight
        (first, first_train), (second, second_train) = member_scores(frames, [x for x in drives if x != d], [d],
                                                                     steps, seed)  # fmt: skip
        for weight in (*BLEND_WEIGHTS, None):
            w = chosen[d] if weight is None else weight
            threshold, _ = toi_boxes.best_f1_threshold(blended(first_train, second_train, w))
            test = blended(first, second, w)
            pred = out_dir / f"{d}.{blend_tag(weight)}.pred.jsonl"
            toi_boxes.write_eval_files(test, [threshold] * len(test.frames), pred, out_dir / f"{d}.gt.jsonl")
        log(f"blend {d}: weight {chosen[d]} (inner means {', '.join(f'{m:.3f}' for m in inner_means[d])})")
    summary: dict[str, object] = {"members": [list(m) for m in BLEND_MEMBERS], "weights": list(BLEND_WEIGHTS),
                                  "steps": steps, "seed": seed, "chosen": chosen,
                                  "inner_mean_ap": inner_means}  # fmt: skip
    (out_dir / "blend.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def blend_table(run: Path) -> str:
    """Markdown: each fixed weight's row and the nested one, by lodo_report."""
    rows, per_drive_rows = [], []
    for weight in (*BLEND_WEIGHTS, None):
        report = lodo_report(run, blend_tag(weight))
        name = "weight chosen inside the training drives" if weight is None else f"weight {weight}"
        rows.append((name, report["mean_drive_ap"], "", report["pooled"], report["drives"]))
        per_drive_rows.append((name, report["per_drive"]))
    return markdown_table(rows, per_drive_rows)  # type: ignore[arg-type]


def blend_command(args: argparse.Namespace) -> int:
    """train.py toi-motion-blend."""
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    nested_blend(toi_boxes.annotation_files(args.annotations), args.max_frames, out_dir, args.steps, args.seed,
                 args.jobs)  # fmt: skip
    return toi_boxes.print_table(blend_table(out_dir), args.out)


# ---------------------------------------------------------------------------------------------
# The table: one metric code for every row


def lodo_report(run: Path, tag: str) -> dict[str, object]:
    """The figures of one method's held-out predictions (RUN/DRIVE.TAG.pred.jsonl, each drive's own
    threshold): per-drive AP (all-point) and its mean over the drives with an important box, and
    pooled AP, F1 and accuracy over every drive, by toi_boxes.figures (eval's metric code)."""
    per_drive: dict[str, float] = {}
    pooled_clips: list[tuple[np.ndarray, np.ndarray, list, list]] = []
    pooled_thresholds: list[float] = []
    for pred in sorted(run.glob(f"*.{tag}.pred.jsonl")):
        drive = pred.name.split(".")[0]
        clips, thresholds = toi_boxes.read_eval_files(pred, run / f"{drive}.gt.jsonl")
        if any(c[2] for c in clips):
            per_drive[drive] = toi_boxes.figures(clips, thresholds)["ap_all"]
        pooled_clips += clips
        pooled_thresholds += thresholds
    pooled = toi_boxes.figures(pooled_clips, pooled_thresholds)
    return {"per_drive": per_drive, "mean_drive_ap": float(np.mean(list(per_drive.values()))), "pooled": pooled,
            "drives": len(list(run.glob(f"*.{tag}.pred.jsonl")))}  # fmt: skip


def run_tags(run: Path) -> list[str]:
    """The prediction tags of a run folder: each seed (s0, s1, ...) and the ensemble (ens)."""
    tags = {p.name.split(".")[1] for p in run.glob("*.pred.jsonl")}
    return sorted(tags, key=lambda t: (t == "ens", int(t[1:]) if t[1:].isdigit() else 0))


def table(runs: Sequence[Path]) -> str:
    """Markdown: per run, the mean over its seeds (and their spread) of the mean per-drive AP and
    the pooled figures, the ensemble's row, then the per-drive AP of every row."""
    rows, per_drive_rows = [], []
    for run in runs:
        tags = run_tags(run)
        seeds = [t for t in tags if t != "ens"]
        reports = {t: lodo_report(run, t) for t in tags}
        if seeds:
            means = [reports[t]["mean_drive_ap"] for t in seeds]
            spread = f"{100 * min(means):.1f}–{100 * max(means):.1f}" if len(seeds) > 1 else ""  # type: ignore[type-var]
            pooled = {k: float(np.mean([reports[t]["pooled"][k] for t in seeds])) for k in ("ap_all", "f1", "accuracy")}  # type: ignore[index]
            name = run.name + (f" (mean of {len(seeds)} seeds)" if len(seeds) > 1 else "")
            rows.append((name, float(np.mean(means)), spread, pooled, reports[seeds[0]]["drives"]))  # type: ignore[arg-type]
            drives = reports[seeds[0]]["per_drive"]
            per_drive_rows.append((name, {d: float(np.mean([reports[t]["per_drive"][d] for t in seeds]))  # type: ignore[index]
                                          for d in drives}))  # type: ignore[union-attr]  # fmt: skip
        if "ens" in reports:
            ens = reports["ens"]
            rows.append((f"{run.name} (ensemble of {len(seeds)})", ens["mean_drive_ap"], "", ens["pooled"],
                         ens["drives"]))  # type: ignore[arg-type]  # fmt: skip
            per_drive_rows.append((f"{run.name} (ensemble)", ens["per_drive"]))  # type: ignore[arg-type]
    return markdown_table(rows, per_drive_rows)  # type: ignore[arg-type]


def markdown_table(rows: Sequence[tuple[str, float, str, dict[str, float], int]],
                   per_drive_rows: Sequence[tuple[str, dict[str, float]]]) -> str:  # fmt: skip
    """The summary rows (name, mean per-drive AP, seeds' range, pooled figures, drives), then the
    per-drive AP of each row."""
    lines = ["| variant | mean per-drive AP | seeds' range | pooled AP | pooled F1 | pooled Acc | drives |",
             "|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for name, mean, spread, pooled, drives in rows:
        lines.append(f"| {name} | {100 * mean:.1f} | {spread} | {100 * pooled['ap_all']:.1f} | "  # type: ignore[index]
                     f"{100 * pooled['f1']:.1f} | {100 * pooled['accuracy']:.1f} | {drives} |")  # type: ignore[index]  # fmt: skip
    drives = sorted({d for _, p in per_drive_rows for d in p})
    lines += ["", "| variant | " + " | ".join(drives) + " |", "|---|" + "---:|" * len(drives)]
    for name, p in per_drive_rows:
        lines.append(f"| {name} | " + " | ".join(f"{100 * p[d]:.1f}" if d in p else "" for d in drives) + " |")
    return "\n".join(lines) + "\n"


def table_command(args: argparse.Namespace) -> int:
    return toi_boxes.print_table(table([Path(r) for r in args.runs]), args.out)


# ---------------------------------------------------------------------------------------------
# Export under the contract's `tracks` input


def random_tracks(boxes: torch.Tensor, steps: int, seed: int) -> torch.Tensor:
    """[B, N, H, 5] tracks for `boxes` as a tracker gives them: each real box moved back along a
    random velocity and growth, random steps invalid (some tracks without any past), padding slots
    all invalid, invalid entries all zero."""
    generator = torch.Generator().manual_seed(seed)
    b, n = boxes.shape[:2]
    real = ~importance_model.padding_mask(boxes)
    lag = torch.arange(steps, 0, -1, dtype=boxes.dtype).view(1, 1, steps, 1)
    shift = 0.02 * torch.randn((b, n, 1, 2), generator=generator)
    growth = 1.0 + 0.05 * torch.randn((b, n, 1, 1), generator=generator)
    centre = (boxes[..., :2] + boxes[..., 2:]).unsqueeze(2) / 2 - lag * shift
    half = (boxes[..., 2:] - boxes[..., :2]).unsqueeze(2) / 2 * growth ** (-lag)
    past = torch.cat([centre - half, centre + half], dim=3).clamp(0.0, 1.0)
    valid = (torch.rand((b, n, steps, 1), generator=generator) > 0.3) & real.view(b, n, 1, 1)
    valid[:, ::3] = False  # every third slot without a past
    return torch.cat([past * valid, valid.to(boxes.dtype)], dim=3)


def export_motion(model: nn.Module, out: Path, provenance: dict[str, object], opset: int = onnx_export.OPSET,
                  verify_seed: int = 1234) -> float:  # fmt: skip
    """Inputs `boxes` [B, N, 4] and `tracks` [B, N, H, 5] (N and H static, the batch dynamic),
    output `scores` [B, N]; verified against PyTorch at batch 1, 2 and 3 (a third of the slots
    real, one item all padding); returns max |delta|. An ExportError leaves no file."""
    config: MotionConfig = model.config  # type: ignore[assignment]
    model = model.eval()
    boxes = importance_model.random_boxes(1, config.proposals, verify_seed)
    tracks = random_tracks(boxes, config.steps, verify_seed)
    data = onnx_export._onnx_bytes(model, (boxes, tracks), input_names=["boxes", "tracks"], output_names=["scores"],
                                   dynamic_axes={"boxes": {0: "batch"}, "tracks": {0: "batch"},
                                                 "scores": {0: "batch"}}, opset=opset)  # fmt: skip
    metadata: dict[str, object] = {
        "contract": 1, "kind": "importance", "inputs": ["boxes", "tracks"], "history_steps": config.steps,
        "history_step_s": HISTORY_STEP_S, "proposals": config.proposals, "hood_box": list(importance_model.HOOD_BOX),
        "motion": asdict(config) | {"features": list(config.features)},
        "exporter_version": onnx_export.EXPORTER_VERSION, "opset": opset, "torch": torch.__version__,
    } | provenance  # fmt: skip
    onnx_export.write_with_metadata(data, metadata, out)
    session = onnx_export._session(out)
    worst = 0.0
    for batch in (1, 2, 3):
        boxes = importance_model.random_boxes(batch, config.proposals, verify_seed + batch,
                                              real=config.proposals // 3 if batch == 3 else None)  # fmt: skip
        if batch == 3:
            boxes[2] = torch.tensor(importance_model.HOOD_BOX)
        tracks = random_tracks(boxes, config.steps, verify_seed + batch)
        with torch.no_grad():
            expected = model(boxes, tracks).numpy()
        (got,) = session.run(["scores"], {"boxes": boxes.numpy(), "tracks": tracks.numpy()})
        worst = max(worst, float(np.abs(got - expected).max()) if np.isfinite(got).all() else float("inf"))
    if worst > onnx_export.IMPORTANCE_TOLERANCE:
        out.unlink(missing_ok=True)
        raise onnx_export.ExportError(f"ONNX Runtime differs from PyTorch by {worst:.3g} > "
                                      f"{onnx_export.IMPORTANCE_TOLERANCE}")  # fmt: skip
    return worst


def export_command(args: argparse.Namespace) -> None:
    """export.py motion: one checkpoint, or several (seeds) averaged into one graph."""
    paths = [Path(p) for p in args.checkpoint]
    try:
        models = [load_checkpoint(p) for p in paths]
    except (OSError, KeyError, RuntimeError, TypeError) as error:
        raise onnx_export.ExportError(f"--checkpoint: cannot load ({error})") from None
    model: nn.Module = models[0] if len(models) == 1 else MotionEnsemble(models)
    provenance: dict[str, object] = {"trained": True, "checkpoint": [p.name for p in paths],
                                     "checkpoint_sha256": [onnx_export.sha256_of(p) for p in paths]}  # fmt: skip
    try:  # train.py toi-motion's summary beside the checkpoint (DRIVE.sSEED.summary.json)
        summary = json.loads(paths[0].with_name(paths[0].name.removesuffix(".pt") + ".summary.json").read_text())
    except (OSError, ValueError):
        summary = {}
    for key, summary_key in (("training_command", "command"), ("trained_on", "trained_on")):
        if summary_key in summary:
            provenance[key] = summary[summary_key]
    if args.importance_threshold is not None:
        if not 0.0 <= args.importance_threshold <= 1.0:
            raise onnx_export.ExportError(f"--importance-threshold {args.importance_threshold} is not in [0, 1]")
        provenance["importance_threshold"] = args.importance_threshold
    provenance |= onnx_export.extra_provenance(args.provenance)
    started = time.perf_counter()
    worst = export_motion(model, Path(args.out), provenance)
    digest = hashlib.sha256(Path(args.out).read_bytes()).hexdigest()[:12]
    print(f"{args.out}: {Path(args.out).stat().st_size / 1e6:.2f} MB, {len(models)} member(s), max |ONNX - PyTorch| "
          f"= {worst:.2e}, sha256 {digest}…, {time.perf_counter() - started:.1f} s", file=sys.stderr)  # fmt: skip


def median_threshold(run: Path) -> float:
    """The median of a LODO run's fold thresholds (ensemble rows when there are, else seed 0)."""
    tag = "ens" if any(run.glob("*.ens.summary.json")) else "s0"
    values = [json.loads(p.read_text())["threshold"] for p in sorted(run.glob(f"*.{tag}.summary.json"))]
    return float(statistics.median(values))
