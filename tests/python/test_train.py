"""scripts/train.py: the paper's loss, the missing-detection rule, the metric, training, export."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import export
import train
import train_detector
from importance import dataset, detector_training, metrics, onnx_export, reference, synth, training
from importance import model as im

HOOD = list(im.HOOD_BOX)


def logit_for_negative_loss(k: float) -> float:
    # BCE of a negative with logit x is softplus(x) = ln(1 + e^x); it equals k at x = ln(e^k - 1).
    return math.log(math.expm1(k))


def test_hard_negative_mining_loss_hand_computed() -> None:
    # One positive with logit 0: loss ln 2. Thirteen negatives with losses exactly 1, 2, ..., 13.
    # N_pos = 1, so N_neg = max(5 * 1, 10) = 10: the negatives 4..13 are kept, 4 + 5 + ... + 13 = 85.
    # Total = (ln 2 + 85) / N_pos = 85.693147...
    negatives = [logit_for_negative_loss(k) for k in range(1, 14)]
    logits = torch.tensor([[0.0, *negatives]], dtype=torch.float64)
    targets = torch.tensor([[1.0] + [0.0] * 13], dtype=torch.float64)
    loss, n_pos, n_neg = training.hard_negative_loss(logits, targets)
    assert (n_pos, n_neg) == (1, 10)
    assert float(loss) == pytest.approx(math.log(2) + 85, abs=1e-9)

    # Three positives (logit 0 each, 3 ln 2): N_neg = max(15, 10) = 15 > 11 negatives -> all of them.
    # Negative losses 1..11 sum to 66. Total = (3 ln 2 + 66) / 3 = 22.693147...; shape [B, N] = [2, 7].
    logits = torch.tensor([[0.0, 0.0, *negatives[:5]], [0.0, *negatives[5:11]]], dtype=torch.float64)
    targets = torch.tensor([[1.0, 1.0] + [0.0] * 5, [1.0] + [0.0] * 6], dtype=torch.float64)
    loss, n_pos, n_neg = training.hard_negative_loss(logits, targets)
    assert (n_pos, n_neg) == (3, 11)
    assert float(loss) == pytest.approx((3 * math.log(2) + 66) / 3, abs=1e-9)

    # No positive: the 10 largest negatives (4..13, sum 85) divided by 1, not by 0.
    loss, n_pos, n_neg = training.hard_negative_loss(torch.tensor(negatives, dtype=torch.float64), torch.zeros(13))
    assert (n_pos, n_neg) == (0, 10)
    assert float(loss) == pytest.approx(85, abs=1e-9)


def test_hard_negative_loss_gradient_reaches_only_the_chosen_nodes() -> None:
    logits = torch.tensor([0.0] + [logit_for_negative_loss(k) for k in range(1, 14)], requires_grad=True)
    targets = torch.tensor([1.0] + [0.0] * 13)
    training.hard_negative_loss(logits, targets)[0].backward()
    assert logits.grad is not None
    assert (logits.grad[1:4] == 0).all() and (logits.grad[4:] > 0).all() and logits.grad[0] < 0


def test_missing_detections_fill_the_hood_slots_for_training_only() -> None:
    a, b = [0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 60.0, 60.0]
    a_gt = [1.0, 0.0, 11.0, 10.0]  # IoU with a = 90/110 > 0.5: detected
    c_gt = [100.0, 0.0, 120.0, 20.0]  # no proposal near: missed
    half = [0.0, 0.0, 20.0, 10.0]  # IoU with a exactly 0.5: counts as missed (IoU <= 0.5)
    assert dataset.missed_important([a, b], [a_gt, c_gt, half]) == [c_gt, half]

    slots = dataset.pack_slots([a, b], [a_gt, c_gt], 200, 100, slots=5, training=True)
    assert slots.targets.tolist() == [1, 0, 1, 0, 0]
    assert slots.real.tolist() == [True, True, False, False, False]
    np.testing.assert_allclose(slots.boxes[2], [0.5, 0.0, 0.6, 0.2])
    np.testing.assert_allclose(slots.boxes[3:], [HOOD, HOOD])

    test = dataset.pack_slots([a, b], [a_gt, c_gt], 200, 100, slots=5, training=False)
    assert test.targets.tolist() == [1, 0, 0, 0, 0]
    assert test.real.tolist() == [True, True, False, False, False]
    np.testing.assert_allclose(test.boxes[2:], [HOOD, HOOD, HOOD])

    # No free slot: nothing is replaced; more proposals than slots: the first ones are kept.
    full = dataset.pack_slots([a, b, b], [a_gt, c_gt], 200, 100, slots=2, training=True)
    assert full.targets.tolist() == [1, 0] and full.real.all()


def test_ap_matches_the_eval_commands_hand_worked_example() -> None:
    # src/commands/eval/metric.rs `hand_worked_example`: AP11 = 31/55, all-point AP = 17/30.
    a = [0.0, 0.0, 10.0, 10.0]
    clips = [
        (np.array([a, [21.0, 0.0, 31.0, 10.0], a]), np.array([0.9, 0.5, 0.8]), [a, [20.0, 0.0, 30.0, 10.0]]),
        (np.array([[1.0, 0.0, 11.0, 10.0], [100.0, 100.0, 110.0, 110.0]]), np.array([0.7, 0.6]),
         [a, [50.0, 50.0, 60.0, 60.0]]),
    ]  # fmt: skip
    precision, recall = metrics.precision_recall(clips)
    assert precision == pytest.approx([1, 1 / 2, 2 / 3, 1 / 2, 3 / 5])
    assert recall == pytest.approx([1 / 4, 1 / 4, 1 / 2, 1 / 2, 3 / 4])
    assert metrics.ap11(precision, recall) == pytest.approx(31 / 55)
    assert metrics.ap_all(precision, recall) == pytest.approx(17 / 30)
    # A perfect ranking, and IoU exactly 0.5 is no match.
    perfect = metrics.precision_recall([(np.array([a]), np.array([0.3]), [a])])
    assert metrics.ap11(*perfect) == 1.0
    assert metrics.ap11(*metrics.precision_recall([(np.array([[0.0, 0.0, 20.0, 10.0]]), np.array([0.9]), [a])])) == 0.0


def test_keras_decay_and_l2_on_kernels_only() -> None:
    model = im.build("tiny")
    trainer = training.Trainer(model, lr=3e-4, momentum=0.9, decay=1e-4, l2=5e-4)
    kernels, others = trainer.optimizer.param_groups
    assert kernels["weight_decay"] == pytest.approx(1e-3) and others["weight_decay"] == 0.0
    assert all(p.ndim >= 2 for p in kernels["params"])
    assert all(p.ndim == 1 for p in others["params"])  # biases and BatchNorm
    assert model.backbone.Conv3d_1a_7x7.bn.momentum == pytest.approx(0.2)
    for _ in range(5):
        trainer.optimizer.step()
        trainer.schedule.step()
    assert trainer.lr == pytest.approx(3e-4 / (1 + 1e-4 * 5))


def test_folds_partition_the_data() -> None:
    seen = []
    for fold in range(3):
        training, validation = dataset.fold_indices(10, 3, fold)
        assert sorted(training + validation) == list(range(10))
        seen += validation
    assert sorted(seen) == list(range(10))


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six synthetic clips, 16 frames 96x64, and their data set (true boxes as detections)."""
    root = tmp_path_factory.mktemp("tiny_set")
    synth.generate(root / "clips", 6, seed=21, scenario="mixed", fmt="mp4", width=96, height=64, frames=16)
    assert dataset.make_dataset(root / "clips/labels.jsonl", root / "data.jsonl", jitter=0.02, miss=0.1, seed=0) == 6
    return root / "data.jsonl"


def test_dataset_from_synth_labels(tmp_path: Path, tiny_set: Path) -> None:
    labels = tiny_set.parent / "clips/labels.jsonl"
    records = [json.loads(line) for line in labels.read_text().splitlines()]
    dataset.make_dataset(labels, tmp_path / "exact.jsonl", jitter=0.0, miss=0.0, seed=0)
    samples = dataset.read_dataset(tmp_path / "exact.jsonl")
    for record, sample in zip(records, samples, strict=True):
        assert sample.clip.resolve() == (labels.parent / record["clip"]).resolve()
        assert sorted(sample.proposals) == sorted(o["box"] for o in record["objects"])
        assert sample.important == [o["box"] for o in record["objects"] if o["important"]]
    dataset.make_dataset(labels, tmp_path / "blind.jsonl", jitter=0.0, miss=1.0, seed=0)
    assert all(not s.proposals for s in dataset.read_dataset(tmp_path / "blind.jsonl"))


def test_dataset_from_several_label_files(tmp_path: Path, tiny_set: Path) -> None:
    """The clips of each --labels file in turn, each path relative to the data set's folder (as the
    paired scenes of scripts/ablation.sh are put together); --predictions takes one file only."""
    labels = tiny_set.parent / "clips/labels.jsonl"
    out = tmp_path / "elsewhere/both.jsonl"
    assert train.main(["dataset", "--labels", str(labels), "--labels", str(labels), "--out", str(out),
                       "--jitter", "0", "--miss", "0"]) == 0  # fmt: skip
    samples = dataset.read_dataset(out)
    clips = [(labels.parent / json.loads(line)["clip"]).resolve() for line in labels.read_text().splitlines()]
    assert [s.clip.resolve() for s in samples] == clips + clips
    assert all(not Path(json.loads(line)["clip"]).is_absolute() for line in out.read_text().splitlines())
    with pytest.raises(SystemExit, match="--predictions takes one --labels file"):
        train.main(["dataset", "--labels", str(labels), "--labels", str(labels), "--out", str(tmp_path / "x.jsonl"),
                    "--predictions", str(tmp_path / "any.jsonl")])  # fmt: skip


def test_dataset_from_cli_predictions(tmp_path: Path, tiny_set: Path) -> None:
    labels = tiny_set.parent / "clips/labels.jsonl"
    records = [json.loads(line) for line in labels.read_text().splitlines()]
    predictions = tmp_path / "batch.jsonl"
    with open(predictions, "w") as handle:
        for r in records:
            objects = [{"box": o["box"], "label_id": o["label_id"], "detector_score": 0.1 * (i + 1)}
                       for i, o in enumerate(r["objects"])]  # fmt: skip
            handle.write(json.dumps({"clip": f"somewhere/{r['clip']}", "objects": objects}) + "\n")
    assert dataset.dataset_from_predictions(predictions, labels, tmp_path / "data.jsonl") == len(records)
    for record, sample in zip(records, dataset.read_dataset(tmp_path / "data.jsonl"), strict=True):
        assert sample.proposals == [o["box"] for o in reversed(record["objects"])]  # by descending score
        assert sample.important == [o["box"] for o in record["objects"] if o["important"]]


def test_clips_are_preprocessed_as_the_cli_does_and_cached(tmp_path: Path, tiny_set: Path) -> None:
    sample = dataset.read_dataset(tiny_set)[0]
    preset = im.PRESETS["tiny"]
    first, w, h = dataset.load_clip(sample, preset, tmp_path)
    assert (w, h) == (96, 64) and first.shape == (3, 16, 64, 96) and first.dtype == np.float16
    assert len(list(tmp_path.glob("*.npz"))) == 1
    again, _, _ = dataset.load_clip(sample, preset, tmp_path)
    assert np.array_equal(first, again)
    window, _ = reference.read_window(sample.clip, 16, None, pad_short=False)
    manual = np.stack([f.rgb for f in window]).astype(np.float32) / 127.5 - 1  # 96x64 already: resize is identity
    np.testing.assert_allclose(first.astype(np.float32), manual.transpose(3, 0, 1, 2), atol=1e-3)


@pytest.fixture(scope="module")
def trained(tiny_set: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[im.ImportanceModel, list[float]]:
    """A few steps of the paper's recipe on the six clips, all in one batch."""
    items = dataset.pack_dataset(dataset.read_dataset(tiny_set), im.PRESETS["tiny"], None, 2, "test")
    torch.manual_seed(0)
    model = im.build("tiny")  # PyTorch's default init, as train.py starts by default
    # The paper's recipe except a 10x learning rate, so that six steps move the loss clearly.
    trainer = training.Trainer(model, lr=3e-3, momentum=0.9, decay=1e-4, l2=5e-4)
    clip, boxes, targets = next(dataset.batches(items, 6, training=True))
    assert targets.sum() > 0

    def loss_now() -> float:
        model.train()
        with torch.no_grad():
            return float(training.hard_negative_loss(training.forward_logits(model, clip, boxes), targets)[0])

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a shared machine: one thread is faster than two contended ones
    try:
        losses = [loss_now()]
        for _ in range(6):
            trainer.step(clip, boxes, targets)
        losses.append(loss_now())
    finally:
        torch.set_num_threads(threads)
    return model, losses


def test_a_few_training_steps_lower_the_loss(trained: tuple[im.ImportanceModel, list[float]]) -> None:
    _, (before, after) = trained
    assert after < 0.9 * before, (before, after)


def test_a_saved_checkpoint_exports(tmp_path: Path, trained: tuple[im.ImportanceModel, list[float]]) -> None:
    model, _ = trained
    checkpoint, out = tmp_path / "model.pt", tmp_path / "model.onnx"
    torch.save(model.state_dict(), checkpoint)
    assert export.main(["importance", "--preset", "tiny", "--checkpoint", str(checkpoint), "--out", str(out)]) == 0
    (entry,) = [p for p in onnx.load(str(out)).metadata_props if p.key == "importance-cli"]
    meta = json.loads(entry.value)
    assert meta["trained"] is True and meta["checkpoint"] == "model.pt"


def test_train_command_runs_folds_and_writes_checkpoints(tmp_path: Path, tiny_set: Path) -> None:
    out = tmp_path / "run"
    args = ["train", "--data", str(tiny_set), "--out-dir", str(out), "--epochs", "1", "--folds", "2",
            "--batch-size", "3", "--cache-dir", str(tmp_path / "cache"), "--threads", "1"]  # fmt: skip
    assert train.main(args) == 0
    for name in ("fold0.pt", "fold1.pt", "fold0.best.pt", "fold0.log.jsonl", "fold1.log.jsonl", "summary.json"):
        assert (out / name).exists(), name
    log = [json.loads(line) for name in ("fold0", "fold1") for line in (out / f"{name}.log.jsonl").open()]
    assert [r["fold"] for r in log] == ["fold0", "fold1"]
    assert all(r["loss"] > 0 and r["epoch"] == 1 for r in log)
    # The logged validation AP is the AP of the checkpoint on the fold's validation clips.
    summary = json.loads((out / "summary.json").read_text())
    assert [f["best_val_ap11"] for f in summary["folds"]] == [r["val_ap11"] for r in log]
    model = im.build("tiny")
    im.load_checkpoint(model, str(out / "fold1.pt"))


def test_detector_training_step_and_export(tmp_path: Path) -> None:
    items = detector_training.synthetic_frames(seed=5, first=0, count=2, width=320, height=180)
    assert all(item["image"].shape == (180, 320, 3) for item in items)  # type: ignore[union-attr]
    model = detector_training.build("tiny", 3)
    detector_training.prepare_for_training(model)
    model.train()
    images, targets = zip(*(detector_training.to_target(item) for item in items), strict=True)
    losses = model(list(images), list(targets))
    assert set(losses) == {"loss_classifier", "loss_box_reg", "loss_objectness", "loss_rpn_box_reg"}

    # Real optimizer steps on one batch lower its loss, measured with the same seeded sampling of
    # anchors and RoIs before and after (the sampling alone moves the loss more than 5 steps do).
    def seeded_loss() -> float:
        torch.manual_seed(0)
        with torch.no_grad():
            return float(sum(model(list(images), list(targets)).values()))

    before = seeded_loss()
    optimizer = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.001)
    for step in range(5):
        torch.manual_seed(step)
        optimizer.zero_grad()
        sum(model(list(images), list(targets)).values()).backward()  # type: ignore[union-attr]
        optimizer.step()
    assert seeded_loss() < before
    checkpoint = tmp_path / "detector.pt"
    torch.save(model.state_dict(), checkpoint)
    out = tmp_path / "detector.onnx"
    args = ["detector", "--arch", "tiny", "--weights", str(checkpoint), "--score-threshold", "0.4", "--out", str(out)]
    assert export.main(args) == 0
    (entry,) = [p for p in onnx.load(str(out)).metadata_props if p.key == "importance-cli"]
    meta = json.loads(entry.value)
    assert meta["trained"] is True and meta["kind"] == "detector" and meta["score_threshold"] == 0.4
    assert meta["checkpoint_sha256"] == onnx_export.sha256_of(checkpoint)


def test_a_detector_checkpoint_of_another_arch_is_refused(tmp_path: Path, capsys) -> None:
    checkpoint = tmp_path / "tiny.pt"
    torch.save(detector_training.build("tiny", 3).state_dict(), checkpoint)
    out = tmp_path / "small.onnx"
    assert export.main(["detector", "--arch", "small", "--weights", str(checkpoint), "--out", str(out)]) == 1
    message = capsys.readouterr().err
    assert message.startswith("export.py: detector: missing keys: ") and message.count("\n") == 1
    assert not out.exists()


def test_small_fpn_starts_from_a_small_checkpoint_as_its_coarse_map_and_exports(tmp_path: Path) -> None:
    small = detector_training.build("small", 3)
    checkpoint = tmp_path / "small.pt"
    torch.save(small.state_dict(), checkpoint)
    fpn = detector_training.build("small-fpn", 4)
    kept = detector_training.load_matching_weights(fpn, checkpoint)
    assert kept == ["backbone.lateral.weight", "backbone.lateral.bias"]
    image = torch.rand(1, 3, 96, 160)
    with torch.no_grad():
        coarse = small.backbone(image)
        levels = fpn.backbone(image)
    assert list(levels) == ["0", "1"] and levels["0"].shape[-2:] == (24, 40) and coarse.shape[-2:] == (12, 20)
    torch.testing.assert_close(levels["1"], coarse)
    # The zero lateral convolution: the 1/4 level starts as the 1/8 map upsampled.
    torch.testing.assert_close(levels["0"], torch.nn.functional.interpolate(coarse, size=(24, 40), mode="nearest"))
    with torch.no_grad():
        fpn.backbone.lateral.weight.normal_()
        assert not torch.allclose(fpn.backbone(image)["0"], levels["0"])
    fpn_checkpoint = tmp_path / "fpn.pt"
    torch.save(fpn.state_dict(), fpn_checkpoint)
    out = tmp_path / "fpn.onnx"
    assert export.main(["detector", "--arch", "small-fpn", "--weights", str(fpn_checkpoint), "--out", str(out)]) == 0
    (entry,) = [p for p in onnx.load(str(out)).metadata_props if p.key == "importance-cli"]
    assert json.loads(entry.value)["arch"] == "small-fpn"


def test_a_checkpoint_without_a_matching_weight_is_refused(tmp_path: Path) -> None:
    checkpoint = tmp_path / "other.pt"
    torch.save({"head.weight": torch.zeros(2, 2)}, checkpoint)
    with pytest.raises(ValueError, match="no weight matches"):
        detector_training.load_matching_weights(detector_training.build("small-fpn", 3), checkpoint)
    # train_detector.py says so in one line, before rendering anything or making its folder.
    for bad, reason in ((checkpoint, "no weight matches"), (tmp_path / "missing.pt", "No such file")):
        out = tmp_path / "run"
        with pytest.raises(SystemExit, match=f"^train_detector.py train: --init-from {bad}: .*{reason}"):
            train_detector.main(["train", "--out-dir", str(out), "--arch", "small-fpn", "--init-from", str(bad)])
        assert not out.exists()


def test_dataset_lines_carry_the_labelled_boxes_and_the_family(tmp_path: Path, tiny_set: Path) -> None:
    labels = tiny_set.parent / "clips/labels.jsonl"
    records = [json.loads(line) for line in labels.read_text().splitlines()]
    for record, sample in zip(records, dataset.read_dataset(tiny_set), strict=True):
        assert sample.objects == [o["box"] for o in record["objects"]]
        assert sample.scenario == record["scenario"]


def test_test_command_reports_both_box_sources_per_family(tmp_path: Path, tiny_set: Path, capsys) -> None:
    model = im.build("tiny", im.Ablation(graph="geometric", mask_padding=True))
    checkpoint = tmp_path / "model.pt"
    torch.save(model.state_dict(), checkpoint)
    args = ["test", "--data", str(tiny_set), "--checkpoint", str(checkpoint), "--graph", "geometric",
            "--mask-padding", "--cache-dir", str(tmp_path / "cache"), "--threads", "1",
            "--out", str(tmp_path / "r.json")]  # fmt: skip
    assert train.main(args) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report == json.loads(capsys.readouterr().out)
    samples = dataset.read_dataset(tiny_set)
    families = {s.scenario for s in samples}
    for source in ("proposals", "labelled"):
        assert set(report[source]["by_scenario"]) == families
        assert sum(f["clips"] for f in report[source]["by_scenario"].values()) == len(samples)
    # The masked graph puts no attention on the hood-box padding slots.
    assert report["labelled_attention"]["padding_mass_max"] < 1e-6
    # The variant flags must be those of the checkpoint.
    with pytest.raises(SystemExit, match="variant flags"):
        train.main([*args[:5], "--cache-dir", str(tmp_path / "cache")])


def test_labelled_box_ap_is_the_ap_of_a_perfect_ranking_when_scores_follow_the_truth() -> None:
    important = [[0.0, 0.0, 10.0, 10.0]]
    objects = np.asarray([[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0]])
    assert metrics.average_precision([(objects, np.asarray([0.9, 0.1]), important)])["ap11"] == 1.0
    assert metrics.average_precision([(objects, np.asarray([0.1, 0.9]), important)])["ap11"] < 1.0
