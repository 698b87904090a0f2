"""The motion-aware road importance model (issue 34 item 3): the `tracks` input built from TOI's
object ids, the motion features (masked history), the export under the contract within 1e-4, training
that resumes bit for bit after a kill, one metric code for the model and the baselines, and the
augmentation's missed boxes. Small subsets and few epochs: seconds each."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from importance import metrics, onnx_export, toi_boxes
from importance import model as im
from importance import toi_motion as tm

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "scripts"
TOI = ROOT / "fixtures" / "toi"
BINARY = ROOT / "target" / "release" / "importance-cli"
ORT_LIB = ROOT / ".ort" / "lib" / "libonnxruntime.so"
SIZE = np.asarray([1242, 375, 1242, 375], np.float64)


@pytest.fixture(scope="module")
def frames() -> list[tm.MotionFrame]:
    return tm.read_motion_frames(toi_boxes.annotation_files([str(TOI)]))


# ---------------------------------------------------------------------------------------------
# The tracks input


def test_tracks_hold_the_same_objects_boxes_1_to_h_frames_earlier_as_the_contract_defines(
    frames: list[tm.MotionFrame],
) -> None:
    annotations = {p.stem: toi_boxes.read_annotations(p) for p in TOI.glob("00[25]*.txt")}
    checked = invalid = 0
    for mf in [f for f in frames if f.drive in annotations][::37]:
        steps = 6
        boxes, tracks, _, real = tm.motion_slots(mf, 40, steps)
        objects = annotations[mf.drive][mf.frame.frame]
        for slot, k in enumerate(mf.frame.inputs()):
            track_id = objects[k].track_id
            for h in range(steps):
                lag = steps - h
                past = {o.track_id: o.box for o in annotations[mf.drive].get(mf.frame.frame - lag, [])}
                box = past.get(track_id)
                if box is not None and box[2] > box[0] and box[3] > box[1]:
                    np.testing.assert_allclose(tracks[slot, h, :4], np.asarray(box) / SIZE, atol=1e-6)
                    assert tracks[slot, h, 4] == 1.0
                    checked += 1
                else:
                    assert (tracks[slot, h] == 0.0).all()  # invalid entries are all zero
                    invalid += 1
        assert (tracks[~real] == 0.0).all()  # padding slots all invalid
        np.testing.assert_allclose(boxes[real], mf.frame.boxes[mf.frame.inputs()] / SIZE, atol=1e-6)
    assert checked > 200 and invalid > 10


# ---------------------------------------------------------------------------------------------
# Features


def moving_box(speed_x: float, growth: float, steps: int, valid: list[bool]) -> tuple[torch.Tensor, torch.Tensor]:
    """One real box (and 39 padding slots) whose past moves at `speed_x` (image widths/s) and grows
    by `growth` (log/s), with the past steps `valid`."""
    boxes = torch.tensor(im.HOOD_BOX).repeat(1, 40, 1)
    boxes[0, 0] = torch.tensor([0.30, 0.50, 0.40, 0.60])
    tracks = torch.zeros(1, 40, steps, 5)
    for h in range(steps):
        t = -(steps - h) * tm.HISTORY_STEP_S
        scale = float(np.exp(growth * t))
        cx, cy, w, hh = 0.35 + speed_x * t, 0.55, 0.1 * scale, 0.1 * scale
        if valid[h]:
            tracks[0, 0, h] = torch.tensor([cx - w / 2, cy - hh / 2, cx + w / 2, cy + hh / 2, 1.0])
    return boxes, tracks


def test_motion_features_read_speed_toward_the_centre_and_expansion_from_the_valid_steps_only() -> None:
    boxes, tracks = moving_box(0.1, 0.5, 6, [True] * 6)
    f = tm.motion_features(boxes, tracks)[0, 0]
    # Left of the centre line, moving right at 0.1 image widths/s: toward the centre, 1 box width/s.
    assert f[0] == pytest.approx(1.0, abs=1e-4) and f[1] == pytest.approx(0.1, abs=1e-5)
    assert f[2] == pytest.approx(0.5, abs=1e-4) and f[3] == pytest.approx(0.5, abs=1e-4)
    # Moving right while growing: faster than a still object there (which moves left, out from the centre).
    assert f[8] == pytest.approx(1.0 + 0.15 * 0.5 / 0.1, abs=1e-3)
    # Masked, not zero-filled: whatever an invalid step holds changes nothing.
    holes, _ = moving_box(0.1, 0.5, 6, [True] * 6)
    _, partial = moving_box(0.1, 0.5, 6, [False, True, False, True, True, False])
    garbage = partial.clone()
    garbage[0, 0, [0, 2, 5], :4] = torch.tensor([0.9, 0.1, 0.95, 0.2])
    a, b = tm.motion_features(holes, partial)[0, 0], tm.motion_features(holes, garbage)[0, 0]
    torch.testing.assert_close(a, b)
    assert a[0] == pytest.approx(1.0, abs=1e-4) and a[2] == pytest.approx(0.5, abs=1e-4)
    # No past at all: no motion, no history.
    _, none = moving_box(0.1, 0.5, 6, [False] * 6)
    assert (tm.motion_features(holes, none)[0, 0] == 0.0).all()
    # Padding slots get zeros.
    assert (tm.motion_features(boxes, tracks)[0, 1:] == 0.0).all()


def random_model(features: tuple[str, ...] = ("static", "motion"), head: str = "mlp+linear", seed: int = 3,
                 steps: int = 6) -> tm.MotionImportanceModel:  # fmt: skip
    torch.manual_seed(seed)
    model = tm.MotionImportanceModel(tm.MotionConfig(steps=steps, features=features, head=head, channels=16))
    with torch.no_grad():
        model.scale.uniform_(0.5, 2.0)
    return model.eval()


def test_scores_do_not_depend_on_the_slot_order_or_on_leaving_out_the_padding(frames: list[tm.MotionFrame]) -> None:
    model = random_model()
    boxes, tracks, _, real = tm.stacked(frames[100:104], 40, 6)
    count = int(real.sum(dim=1).max())
    order = torch.cat([torch.randperm(count, generator=torch.Generator().manual_seed(1)), torch.arange(count, 40)])
    with torch.no_grad():
        scores = model(boxes, tracks)
        permuted = model(boxes[:, order], tracks[:, order])
        x = tm.all_features(boxes, tracks, model.config.features)
        cut = torch.sigmoid(model.feature_logits(x[:, :count], real[:, :count]))  # as training feeds the bank
    torch.testing.assert_close(permuted[real[:, order]], scores[:, order][real[:, order]], atol=1e-5, rtol=0)
    torch.testing.assert_close(cut[real[:, :count]], scores[real], atol=1e-6, rtol=0)
    # score_frames (cached features) gives what the graph gives from boxes and tracks.
    scored = tm.score_frames(model, frames[100:104], model.config)
    torch.testing.assert_close(torch.from_numpy(np.concatenate(scored.scores)), scores[real], atol=1e-6, rtol=0)


# ---------------------------------------------------------------------------------------------
# Export


def metadata(path: Path) -> dict[str, object]:
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    return json.loads(props[onnx_export.METADATA_KEY])


@pytest.mark.parametrize("head", tm.HEADS)
def test_the_motion_model_exports_with_boxes_and_tracks_and_agrees_with_pytorch_within_1e_4(
    tmp_path: Path, frames: list[tm.MotionFrame], head: str
) -> None:
    model = random_model(head=head)
    tm.fit_scaling(model, frames[:200])
    out = tmp_path / "motion.onnx"
    worst = tm.export_motion(model, out, {"trained": False})
    assert worst <= onnx_export.IMPORTANCE_TOLERANCE
    graph = onnx.load(str(out)).graph
    assert [i.name for i in graph.input] == ["boxes", "tracks"] and [o.name for o in graph.output] == ["scores"]
    dims = [[d.dim_value or d.dim_param for d in i.type.tensor_type.shape.dim] for i in graph.input]
    assert dims == [["batch", 40, 4], ["batch", 40, 6, 5]]
    meta = metadata(out)
    assert meta["inputs"] == ["boxes", "tracks"] and meta["history_steps"] == 6 and meta["history_step_s"] == 0.1
    assert meta["contract"] == 1 and meta["kind"] == "importance" and meta["opset"] == 17
    # Independently of the export's own check: real TOI frames and their tracks.
    boxes, tracks, _, real = tm.stacked(frames[1000:1016], 40, 6)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    (got,) = session.run(None, {"boxes": boxes.numpy(), "tracks": tracks.numpy()})
    with torch.no_grad():
        np.testing.assert_allclose(got, model(boxes, tracks).numpy(), atol=1e-4)


def test_seeds_export_as_one_graph_that_scores_their_mean_and_a_mismatch_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, frames: list[tm.MotionFrame]
) -> None:
    members = [random_model(seed=s) for s in (1, 2)]
    for m in members:
        tm.fit_scaling(m, frames[:200])
    ensemble = tm.MotionEnsemble(members)
    out = tmp_path / "ensemble.onnx"
    assert tm.export_motion(ensemble, out, {}) <= onnx_export.IMPORTANCE_TOLERANCE
    boxes, tracks, _, _ = tm.stacked(frames[2000:2008], 40, 6)
    (got,) = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(
        None, {"boxes": boxes.numpy(), "tracks": tracks.numpy()}
    )
    with torch.no_grad():
        mean = (members[0](boxes, tracks) + members[1](boxes, tracks)) / 2
    np.testing.assert_allclose(got, mean.numpy(), atol=1e-4)
    monkeypatch.setattr(onnx_export, "IMPORTANCE_TOLERANCE", -1.0)  # any difference is too much
    with pytest.raises(onnx_export.ExportError, match="differs from PyTorch"):
        tm.export_motion(ensemble, tmp_path / "bad.onnx", {})
    assert not (tmp_path / "bad.onnx").exists()


def test_a_logistic_regression_becomes_the_linear_torch_module_with_the_same_scores(
    frames: list[tm.MotionFrame],
) -> None:
    from sklearn.linear_model import LogisticRegression
    from sklearn.preprocessing import StandardScaler

    config = tm.MotionConfig(steps=6)
    x, y, _ = tm.real_features(frames[:800], config)
    scaler = StandardScaler().fit(x)
    classifier = LogisticRegression(max_iter=2000).fit(scaler.transform(x), y)
    model = tm.linear_from_sklearn(config, scaler, classifier)
    test = frames[900:1000]
    scored = tm.score_frames(model, test, config)
    features, _, _ = tm.real_features(test, config)
    expected = classifier.predict_proba(scaler.transform(features))[:, 1]
    np.testing.assert_allclose(np.concatenate(scored.scores), expected, atol=1e-5)


def test_gradient_boosting_becomes_a_graph_of_its_trees_with_the_same_scores(
    tmp_path: Path, frames: list[tm.MotionFrame]
) -> None:
    config = tm.MotionConfig(steps=6)
    x, y, _ = tm.real_features(frames[:800], config)
    classifier = tm.fit_baseline("gb", x, y, seed=0)
    model = tm.BoostedTrees.of(config, classifier)
    test = frames[900:1100]
    features, _, _ = tm.real_features(test, config)
    expected = classifier.predict_proba(features)[:, 1]  # type: ignore[attr-defined]
    np.testing.assert_allclose(np.concatenate(tm.score_frames(model, test, config).scores), expected, atol=1e-5)
    # Saved and loaded as a checkpoint, exported under the contract within 1e-4.
    tm.save_checkpoint(model, tmp_path / "gb.pt")
    loaded = tm.load_checkpoint(tmp_path / "gb.pt")
    assert tm.export_motion(loaded, tmp_path / "gb.onnx", {}) <= onnx_export.IMPORTANCE_TOLERANCE
    boxes, tracks, _, real = tm.stacked(test, 40, 6)
    (got,) = ort.InferenceSession(str(tmp_path / "gb.onnx"), providers=["CPUExecutionProvider"]).run(
        None, {"boxes": boxes.numpy(), "tracks": tracks.numpy()}
    )
    # Trees are not continuous: where ONNX Runtime rounds a feature otherwise than PyTorch, a box
    # right at a split goes the other way (one box of the 1,000 here, by 1e-4).
    difference = np.abs(got[real.numpy()] - expected)
    assert np.mean(difference > 1e-4) <= 0.005 and difference.max() <= 0.02
    # Only the real rows are walked: the padding slots score 0, and a frame with no real box at all
    # (only the hood-box padding) runs too.
    assert np.all(got[~real.numpy()] == 0)
    empty = np.broadcast_to(np.asarray(im.HOOD_BOX, np.float32), (1, 40, 4)).copy()
    (none,) = ort.InferenceSession(str(tmp_path / "gb.onnx"), providers=["CPUExecutionProvider"]).run(
        None, {"boxes": empty, "tracks": np.zeros((1, 40, 6, 5), np.float32)}
    )
    assert none.shape == (1, 40) and np.all(none == 0)


# ---------------------------------------------------------------------------------------------
# Training: resume after a kill; one metric code


# Four drives with important boxes in their first 40 frames.
DRIVES = ("0013", "0020", "0064", "0093")


def motion_command(out: Path, *extra: str) -> list[str]:
    files = [str(TOI / f"{d}.txt") for d in DRIVES]
    return [sys.executable, str(SCRIPTS / "train.py"), "toi-motion", "--annotations", *files, "--out-dir", str(out),
            "--max-frames", "40", "--drives", "0020", "--batch-size", "8", "--steps", "6", "--channels", "16",
            "--views", "2", *extra]  # fmt: skip


def state_epoch(path: Path) -> int:
    try:
        return int(torch.load(path, weights_only=False)["epoch"])
    except Exception:  # not written yet, or being replaced
        return 0


def test_a_motion_training_killed_mid_run_resumes_to_the_weights_of_an_uninterrupted_run(tmp_path: Path) -> None:
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    subprocess.run(motion_command(whole, "--epochs", "30"), check=True, capture_output=True, timeout=600)
    killed = subprocess.Popen(motion_command(cut, "--epochs", "30"), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 600
    while state_epoch(cut / "0020.s0.state.pt") < 2 and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)
    assert killed.wait(timeout=60) == -signal.SIGKILL
    assert not (cut / "0020.s0.pt").exists(), "the run finished before the kill: the test proves nothing"
    resume = [sys.executable, str(SCRIPTS / "train.py"), "toi-motion", "--resume", str(cut)]
    done = subprocess.run(resume, check=True, capture_output=True, text=True, timeout=600)
    assert "resuming after epoch" in done.stderr
    a, b = (torch.load(d / "0020.s0.pt", weights_only=True)["state_dict"] for d in (whole, cut))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert (whole / "0020.s0.pred.jsonl").read_bytes() == (cut / "0020.s0.pred.jsonl").read_bytes()
    histories = [json.loads((d / "0020.s0.summary.json").read_text())["history"] for d in (whole, cut)]
    assert histories[0] == histories[1] and len(histories[0]) == 30
    # export.py motion records what the checkpoint was trained on and how.
    import export

    out = tmp_path / "motion.onnx"
    assert export.main(["motion", "--checkpoint", str(cut / "0020.s0.pt"), "--importance-threshold", "0.3",
                        "--out", str(out)]) == 0  # fmt: skip
    meta = metadata(out)
    summary = json.loads((cut / "0020.s0.summary.json").read_text())
    assert meta["trained_on"] == summary["trained_on"] == {"data": "TOI", "drives": ["0013", "0064", "0093"],
                                                           "validated_on": []}  # fmt: skip
    assert "toi-motion" in str(meta["training_command"]) and meta["importance_threshold"] == 0.3
    assert meta["inputs"] == ["boxes", "tracks"] and meta["history_steps"] == 6


def drive_figures(run: Path, tag: str) -> tuple[dict[str, float], dict[str, float]]:
    """Per-drive AP and pooled figures computed here from the predictions, straight from metrics."""
    per_drive, pooled, pooled_thresholds = {}, [], []
    for pred in sorted(run.glob(f"*.{tag}.pred.jsonl")):
        drive = pred.name.split(".")[0]
        clips, thresholds = toi_boxes.read_eval_files(pred, run / f"{drive}.gt.jsonl")
        if any(c[2] for c in clips):
            per_drive[drive] = metrics.average_precision([c[:3] for c in clips])["ap_all"]
        pooled += clips
        pooled_thresholds += thresholds
    correct, objects = metrics.accuracy(pooled, pooled_thresholds)
    figures = metrics.average_precision([c[:3] for c in pooled]) | metrics.f1_at([c[:3] for c in pooled],
                                                                                 pooled_thresholds)  # fmt: skip
    return per_drive, figures | {"accuracy": correct / objects}


def test_the_model_and_the_baselines_are_scored_by_one_metric_code(tmp_path: Path) -> None:
    runs = {"net": tmp_path / "net", "lr": tmp_path / "lr", "gb": tmp_path / "gb"}
    for method, out in runs.items():
        command = motion_command(out, "--method", method, "--epochs", "2", "--drives", "0013", "0093")
        subprocess.run(command, check=True, capture_output=True, timeout=600)
    text = tm.table(list(runs.values()))
    for method, out in runs.items():
        report = tm.lodo_report(out, "s0")
        per_drive, pooled = drive_figures(out, "s0")
        assert report["per_drive"] == pytest.approx(per_drive, abs=1e-12) and set(per_drive) == {"0013", "0093"}
        for key in ("ap_all", "f1", "accuracy"):
            assert report["pooled"][key] == pytest.approx(pooled[key], abs=1e-12), (method, key)  # type: ignore[index]
        row = next(line for line in text.splitlines() if line.startswith(f"| {out.name} |"))
        assert f"| {100 * float(np.mean(list(per_drive.values()))):.1f} |" in row
        assert f"| {100 * pooled['ap_all']:.1f} |" in row
        # The summary's test figures (the training run's own) are the same metric.
        summary = json.loads((out / "0093.s0.summary.json").read_text())
        assert summary["test"]["ap_all"] == pytest.approx(per_drive["0093"], abs=1e-12)
    if BINARY.exists():  # and importance-cli eval agrees on one drive's files
        env = os.environ | {"ORT_DYLIB_PATH": str(ORT_LIB)}
        for out in runs.values():
            done = subprocess.run([str(BINARY), "eval", "--pred", str(out / "0013.s0.pred.jsonl"), "--gt",
                                   str(out / "0013.gt.jsonl")], check=True, capture_output=True, text=True, env=env,
                                  timeout=120)  # fmt: skip
            assert json.loads(done.stdout)["ap_all"] == pytest.approx(tm.lodo_report(out, "s0")["per_drive"]["0013"],  # type: ignore[index]
                                                                      abs=1e-12)  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Augmentation: what a miss does


def test_the_blend_weight_of_a_drive_is_chosen_without_it_and_the_end_weights_are_the_members_alone(
    tmp_path: Path,
) -> None:
    drives = DRIVES[:3]
    files = [str(TOI / f"{d}.txt") for d in drives]
    out = tmp_path / "blend"
    subprocess.run([sys.executable, str(SCRIPTS / "train.py"), "toi-motion-blend", "--annotations", *files,
                    "--out-dir", str(out), "--max-frames", "40", "--steps", "6", "--jobs", "2"],
                   check=True, capture_output=True, timeout=600)  # fmt: skip
    summary = json.loads((out / "blend.json").read_text())
    frames = tm.blend_frames([Path(f) for f in files], 40)
    # Weights 1 and 0: gradient boosting with motion, and the static logistic regression, alone.
    held = drives[0]
    train = [f for f in frames if f.drive != held]
    for tag, (method, features) in zip(("w100", "w000"), tm.BLEND_MEMBERS, strict=True):
        score, _ = tm.baseline_scorer(method, tm.MotionConfig(steps=6, features=features), train, 0)
        alone = metrics.average_precision(score([f for f in frames if f.drive == held]).clips())["ap_all"]
        assert tm.lodo_report(out, tag)["per_drive"][held] == pytest.approx(alone, abs=1e-12), tag  # type: ignore[index]
    # A drive's weight is what a plain leave-one-drive-out over the other drives, without it, prefers.
    others = drives[1:]
    aps = []
    for inner in others:
        (first, _), (second, _) = tm.member_scores(frames, [d for d in others if d != inner], [inner], 6, 0)
        aps.append([tm.drive_ap(tm.blended(first, second, w)) for w in tm.BLEND_WEIGHTS])
    means = np.mean(aps, axis=0)
    assert summary["inner_mean_ap"][held] == pytest.approx(means, abs=1e-12)
    assert summary["chosen"][held] == tm.BLEND_WEIGHTS[int(np.argmax(means))]
    # With the held-out drive among the training drives the inner figures differ: the check can fail.
    (first, _), (second, _) = tm.member_scores(frames, [held, others[1]], [others[0]], 6, 0)
    assert tm.drive_ap(tm.blended(first, second, 0.5)) != pytest.approx(aps[0][2], abs=1e-9)
    assert "| weight chosen inside the training drives |" in tm.blend_table(out)


def test_a_missed_unimportant_box_is_gone_and_a_missed_important_box_stays_where_it_is() -> None:
    boxes = toi_boxes.normalised(np.asarray([[200, 170, 400, 300], [700, 180, 760, 210], [900, 150, 1000, 230.0]]))
    labels = np.asarray([False, True, False])
    always_missed = toi_boxes.Augment(flip=0.0, camera=0.0, jitter=0.0, drop=1.0, drop_small=1.0)
    out, out_labels = toi_boxes.augment(boxes, labels, np.random.default_rng(0), always_missed)
    # Only the important box is left, at its own coordinates (not in a hood slot), as a positive.
    np.testing.assert_array_equal(out, boxes[[1]])
    np.testing.assert_array_equal(out_labels, [True])
    # The same rule on tracks: the target box stays, its missed past steps become invalid.
    seq = np.repeat(boxes[:, None], 4, axis=1)
    valid = np.ones((3, 4), bool)
    out_seq, out_valid, out_labels = tm.augment_tracks(seq, valid, labels, np.random.default_rng(0), always_missed,
                                                       tm.NO_HISTORY_AUGMENT)  # fmt: skip
    np.testing.assert_array_equal(out_seq, seq[[1]])
    np.testing.assert_array_equal(out_valid, [[False, False, False, True]])
    np.testing.assert_array_equal(out_labels, [True])
    # Without misses, a younger track loses its oldest steps only.
    never = toi_boxes.Augment(flip=0.0, camera=0.0, jitter=0.0, drop=0.0, drop_small=0.0)
    _, young, _ = tm.augment_tracks(seq, valid, labels, np.random.default_rng(0), never, tm.HistoryAugment(cut=1.0))
    for row in young:
        assert row[-1] and all(row[i] <= row[i + 1] for i in range(3))  # invalid steps only before valid ones
