"""The boxes-only model trained on TOI annotations (issue 28): its clip-free export, folds by drive,
training that resumes bit for bit after a kill, augmentation, and the metric agreement with
`importance-cli eval`. Small annotation subsets and few epochs, so the whole file takes about a minute."""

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

import model_compare
from importance import model as im
from importance import onnx_export, toi_boxes

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "scripts"
TOI = ROOT / "fixtures" / "toi"
FIXTURE = ROOT / "fixtures" / "models" / "importance-boxes-tiny.onnx"
BINARY = ROOT / "target" / "release" / "importance-cli"
ORT_LIB = ROOT / ".ort" / "lib" / "libonnxruntime.so"

VARIANTS = [
    im.Ablation(graph="geometric", mask_padding=True, residual=True, boxes_only=True),
    im.Ablation(graph="geometric", mask_padding=True, residual=True, boxes_only=True, box_context=True),
    im.Ablation(graph="pairwise", boxes_only=True),
    im.Ablation(graph="paper", boxes_only=True),
    im.Ablation(interaction_graph=False, boxes_only=True, box_context=True),
    im.Ablation(interaction_graph=False, global_descriptor=False, boxes_only=True),
    im.Ablation(graph="geometric", mask_padding=True, residual=True, boxes_only=True, box_linear=True),
]


def metadata(path: Path) -> dict[str, object]:
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    return json.loads(props[onnx_export.METADATA_KEY])


@pytest.mark.parametrize("ablation", VARIANTS, ids=lambda a: " ".join(im.variant_flags(a)))
def test_every_boxes_only_variant_exports_under_the_clip_free_contract_within_1e_4(
    tmp_path: Path, ablation: im.Ablation
) -> None:
    model = im.build("tiny", ablation)
    im.random_init_boxes(model, 3)
    out = tmp_path / "boxes.onnx"
    worst = onnx_export.export_importance(model, out, {"trained": False})
    assert worst <= onnx_export.IMPORTANCE_TOLERANCE
    graph = onnx.load(str(out)).graph
    assert [i.name for i in graph.input] == ["boxes"] and [o.name for o in graph.output] == ["scores"]
    meta = metadata(out)
    assert meta["inputs"] == ["boxes"] and meta["contract"] == 1 and meta["kind"] == "importance"
    assert meta["proposals"] == 40 and meta["hood_box"] == list(im.HOOD_BOX)
    assert not {"frames", "height", "width", "resize"} & set(meta)
    assert im.Ablation(**meta["ablation"]) == ablation  # type: ignore[arg-type]
    # Independently of the export's own check: ONNX Runtime against PyTorch on other boxes.
    boxes = im.random_boxes(4, 40, 77, real=13)
    (got,) = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(None, {"boxes": boxes.numpy()})
    with torch.no_grad():
        np.testing.assert_allclose(got, model(boxes).numpy(), atol=1e-4)


def test_an_export_that_differs_from_pytorch_is_refused_and_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = im.build("tiny", VARIANTS[0])
    im.random_init_boxes(model, 3)
    real_session = onnx_export._session

    class Shifted:
        def __init__(self, session: ort.InferenceSession) -> None:
            self.session = session

        def run(self, names: list[str], feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
            return [s + 1e-3 for s in self.session.run(names, feeds)]

    monkeypatch.setattr(onnx_export, "_session", lambda path: Shifted(real_session(path)))
    with pytest.raises(onnx_export.ExportError, match="differs from PyTorch"):
        onnx_export.export_importance(model, tmp_path / "bad.onnx", {})
    assert not (tmp_path / "bad.onnx").exists()


def test_the_committed_clip_free_fixture_is_what_export_py_fixtures_makes_and_its_scores_vary(tmp_path: Path) -> None:
    import export

    export.cmd_importance(onnx_export.boxes_fixture_args(tmp_path))
    # The same graph and metadata; the weights within float rounding (see model_compare).
    assert model_compare.weight_difference(tmp_path / "importance-boxes-tiny.onnx", FIXTURE) <= WEIGHT_TOLERANCE
    meta = metadata(FIXTURE)
    assert meta["inputs"] == ["boxes"] and "frames" not in meta and meta["trained"] is False
    session = ort.InferenceSession(str(FIXTURE), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(5)
    corners = rng.random((8, 40, 2, 2))
    boxes = np.concatenate([corners.min(axis=2), corners.max(axis=2)], axis=2).astype(np.float32)
    (scores,) = session.run(None, {"boxes": boxes})
    assert scores.shape == (8, 40) and np.isfinite(scores).all()
    assert scores.std(axis=1).min() >= 0.01


def test_real_boxes_are_scored_the_same_whatever_their_slot_order() -> None:
    model = im.build("tiny", VARIANTS[1])
    im.random_init_boxes(model, 4)
    boxes = im.random_boxes(2, 40, 9, real=17)
    order = torch.cat([torch.randperm(17, generator=torch.Generator().manual_seed(1)), torch.arange(17, 40)])
    with torch.no_grad():
        scores, permuted = model(boxes)[:, :17], model(boxes[:, order])[:, :17]
    torch.testing.assert_close(permuted, scores[:, order[:17]], atol=1e-5, rtol=0)


# ---------------------------------------------------------------------------------------------
# Folds


@pytest.fixture(scope="module")
def frames() -> list[toi_boxes.Frame]:
    return toi_boxes.read_frames(toi_boxes.annotation_files([str(TOI)]))


def test_the_15_drives_load_with_every_box(frames: list[toi_boxes.Frame]) -> None:
    assert len({f.drive for f in frames}) == 15 and len(frames) == 4025
    assert sum(len(f.boxes) for f in frames) == 20571 and sum(int(f.important.sum()) for f in frames) == 2057


def test_folds_never_split_a_drive_and_balance_the_important_boxes(frames: list[toi_boxes.Frame]) -> None:
    drives = {f.drive for f in frames}
    tested: list[str] = []
    for fold in range(3):
        split = toi_boxes.split_of(frames, 3, fold)
        parts = [set(split.train), set(split.val), set(split.test)]
        assert all(parts) and sum(map(len, parts)) == len(drives) and set().union(*parts) == drives
        tested += split.test
    assert sorted(tested) == sorted(drives)  # each drive tests in exactly one fold
    counts = toi_boxes.drive_counts(frames)
    important = [sum(counts[d][0] for d in toi_boxes.split_of(frames, 3, k).test) for k in range(3)]
    assert max(important) - min(important) <= max(c[0] for c in counts.values())
    assert toi_boxes.split_of(frames, 3, 1) == toi_boxes.split_of(list(reversed(frames)), 3, 1)  # deterministic


def test_dealing_random_drives_keeps_every_drive_whole_and_the_parts_balanced() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        count = int(rng.integers(3, 20))
        drives = {f"d{i}": (int(rng.integers(0, 400)), int(rng.integers(1, 600))) for i in range(count)}
        parts = int(rng.integers(1, 4))
        assignment = toi_boxes.deal(drives, parts)
        assert set(assignment) == set(drives) and set(assignment.values()) <= set(range(parts))
        load = [sum(drives[d][0] for d, p in assignment.items() if p == k) for k in range(parts)]
        assert max(load) - min(load) <= max(c[0] for c in drives.values())


# ---------------------------------------------------------------------------------------------
# Slots and augmentation


def test_slots_are_the_nonzero_boxes_largest_first_normalised_and_padded_with_the_hood(
    frames: list[toi_boxes.Frame],
) -> None:
    frame = next(f for f in frames if ((f.boxes[:, 2] - f.boxes[:, 0]) * (f.boxes[:, 3] - f.boxes[:, 1]) == 0).any())
    boxes, targets, real = toi_boxes.slots(frame, 40)
    index = frame.inputs()
    assert real.sum() == len(index) < len(frame.boxes)
    np.testing.assert_allclose(boxes[: len(index)] * [1242, 375, 1242, 375], frame.boxes[index], atol=1e-3)
    assert (boxes[len(index) :] == np.float32(im.HOOD_BOX)).all()
    np.testing.assert_array_equal(targets[: len(index)], frame.important[index])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    assert (np.diff(areas[: len(index)]) <= 1e-9).all()


def test_augmented_boxes_stay_valid_and_a_missed_important_box_comes_back_as_a_positive() -> None:
    rng = np.random.default_rng(1)
    boxes = toi_boxes.normalised(np.asarray([[200, 170, 400, 300], [700, 180, 760, 210], [900, 150, 1000, 230.0]]))
    labels = np.asarray([True, False, False])
    aspects, flips = [], 0
    for _ in range(300):
        out, out_labels = toi_boxes.augment(boxes, labels, rng, toi_boxes.Augment(drop=0.5, drop_small=0.5))
        assert ((out >= 0) & (out <= 1)).all() and (out[:, 2:] >= out[:, :2]).all()
        kept_important = out[out_labels]
        assert len(kept_important) <= 1
        if len(kept_important):
            w, h = kept_important[0, 2] - kept_important[0, 0], kept_important[0, 3] - kept_important[0, 1]
            aspects.append(w / h)
            flips += kept_important[0, 0] + kept_important[0, 2] > 1.0
    # The important box is not lost to a miss (the paper's rule), only to the new frame's edges.
    assert len(aspects) > 250
    # Its normalised shape spreads as other cameras make it: w/h in normalised units is the pixels'
    # w/h times the frame's H/W, 1.86 times KITTI's on a 16:9 frame; KITTI's own shape stays too.
    original = (200 / 1242) / (130 / 375)
    assert min(aspects) < 1.05 * original and max(aspects) > 1.7 * original and 0 < flips < 300


# ---------------------------------------------------------------------------------------------
# Training: resume after a kill; the metrics of importance-cli eval


def toi_command(out: Path, *extra: str) -> list[str]:
    return [sys.executable, str(SCRIPTS / "train.py"), "toi-boxes", "--annotations", str(TOI), "--out-dir", str(out),
            "--folds", "3", "--fold", "1", "--max-frames", "40", "--batch-size", "8", "--threads", "1",
            "--graph", "geometric", "--mask-padding", "--graph-residual", "--box-context", *extra]  # fmt: skip


def state_epoch(path: Path) -> int:
    try:
        return int(torch.load(path, weights_only=False)["epoch"])
    except Exception:  # not written yet, or being replaced
        return 0


def test_a_toi_training_killed_mid_run_resumes_to_the_weights_of_an_uninterrupted_run(tmp_path: Path) -> None:
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    subprocess.run(toi_command(whole, "--epochs", "5"), check=True, capture_output=True, timeout=600)
    killed = subprocess.Popen(toi_command(cut, "--epochs", "5"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while state_epoch(cut / "fold1.state.pt") < 2 and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    killed.send_signal(signal.SIGKILL)
    assert killed.wait(timeout=60) == -signal.SIGKILL
    assert not (cut / "fold1.pt").exists(), "the run finished before the kill: the test proves nothing"
    resume = [sys.executable, str(SCRIPTS / "train.py"), "toi-boxes", "--resume", str(cut), "--fold", "1"]
    done = subprocess.run(resume, check=True, capture_output=True, text=True, timeout=600)
    assert "resuming after epoch" in done.stderr
    for name in ("fold1.pt", "fold1.best.pt"):
        a, b = torch.load(whole / name, weights_only=True), torch.load(cut / name, weights_only=True)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name
    logs = [[json.loads(line)["loss"] for line in (d / "fold1.log.jsonl").read_text().splitlines()]
            for d in (whole, cut)]  # fmt: skip
    assert logs[0] == logs[1] and len(logs[0]) == 5
    summary = json.loads((cut / "fold1.summary.json").read_text())
    assert summary["test"] == json.loads((whole / "fold1.summary.json").read_text())["test"]
    assert summary["trained_on"] == {"data": "TOI", "drives": summary["split"]["train"],
                                     "validated_on": summary["split"]["val"]}  # fmt: skip


@pytest.fixture(scope="module")
def trained_fold(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("toi-fold")
    subprocess.run(toi_command(out, "--epochs", "2"), check=True, capture_output=True, timeout=600)
    return out


def run_eval(pred: Path, gt: Path) -> tuple[dict[str, float], str]:
    if not BINARY.exists():
        pytest.skip("target/release/importance-cli is not built")
    env = os.environ | {"ORT_DYLIB_PATH": str(ORT_LIB)}
    done = subprocess.run([str(BINARY), "eval", "--pred", str(pred), "--gt", str(gt), "--toi-table"], check=True,
                          capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    return json.loads(done.stdout), done.stderr


def test_python_and_importance_cli_eval_agree_on_a_folds_predictions(trained_fold: Path) -> None:
    summary = json.loads((trained_fold / "fold1.summary.json").read_text())
    figures, table = run_eval(trained_fold / "fold1.pred.jsonl", trained_fold / "fold1.gt.jsonl")
    test = summary["test"]
    assert test["num_gt"] > 10 and 0 < figures["f1"] < 1 and 0 < figures["ap_all"] < 1
    for key in ("ap_all", "ap11", "precision", "recall", "f1", "accuracy"):
        assert test[key] == pytest.approx(figures[key], abs=1e-12), key
    assert test["num_gt"] == figures["num_gt"] and test["objects"] == figures["num_objects"]
    # The table's published rows are eval's.
    for name, ap, f1, acc in toi_boxes.PUBLISHED_ROWS:
        row = next(line for line in table.splitlines() if line.startswith(name))
        assert [float(v) for v in row[len(name) :].split()] == [ap, f1, acc]
    # And toi-table's pooled figures over one fold are the same.
    pooled = toi_boxes.run_figures(trained_fold)["pooled"]
    for key in ("ap_all", "f1", "accuracy"):
        assert pooled[key] == pytest.approx(figures[key], abs=1e-12), key  # type: ignore[index]


def test_python_and_eval_agree_where_scores_tie_and_sit_exactly_on_the_threshold(
    trained_fold: Path, tmp_path: Path
) -> None:
    pred = tmp_path / "pred.jsonl"
    with open(pred, "w") as out:
        for i, line in enumerate((trained_fold / "fold1.pred.jsonl").read_text().splitlines()):
            record = json.loads(line)
            for o in record["objects"]:
                o["importance"] = round(o["importance"], 1)  # ties across and within frames
            if record["objects"]:  # each record's threshold on one of its own scores, varying
                record["threshold"] = record["objects"][i % len(record["objects"])]["importance"]
            out.write(json.dumps(record) + "\n")
    figures, _ = run_eval(pred, trained_fold / "fold1.gt.jsonl")
    ours = toi_boxes.figures(*toi_boxes.read_eval_files(pred, trained_fold / "fold1.gt.jsonl"))
    for key in ("ap_all", "ap11", "precision", "recall", "f1", "accuracy"):
        assert ours[key] == pytest.approx(figures[key], abs=1e-12), key


def test_the_baselines_write_the_same_files_and_agree_with_eval_too(tmp_path: Path) -> None:
    command = [sys.executable, str(SCRIPTS / "train.py"), "toi-boxes", "--annotations", str(TOI), "--out-dir",
               str(tmp_path), "--folds", "3", "--fold", "0", "--max-frames", "40", "--baseline", "gb"]  # fmt: skip
    subprocess.run(command, check=True, capture_output=True, timeout=600)
    summary = json.loads((tmp_path / "fold0.summary.json").read_text())
    figures, _ = run_eval(tmp_path / "fold0.pred.jsonl", tmp_path / "fold0.gt.jsonl")
    for key in ("ap_all", "f1", "accuracy"):
        assert summary["test"][key] == pytest.approx(figures[key], abs=1e-12), key
    assert summary["variant"] == ["--baseline gb"]


def test_an_exported_toi_checkpoint_records_the_drives_it_was_trained_on(trained_fold: Path, tmp_path: Path) -> None:
    import export

    out = tmp_path / "road.onnx"
    flags = ["--boxes-only", "--graph", "geometric", "--mask-padding", "--graph-residual", "--box-context"]
    assert export.main(["importance", "--checkpoint", str(trained_fold / "fold1.best.pt"), *flags,
                        "--importance-threshold", "0.4", "--out", str(out)]) == 0  # fmt: skip
    meta = metadata(out)
    summary = json.loads((trained_fold / "fold1.summary.json").read_text())
    assert meta["trained_on"] == summary["trained_on"] and meta["trained"] is True
    assert meta["importance_threshold"] == 0.4 and meta["inputs"] == ["boxes"]
    assert "toi-boxes" in str(meta["training_command"])


# The bundled road model (made on an Intel CPU with AMX) against the one its recipe remakes on an AMD
# CPU with AVX2: scores up to 0.022 apart, pooled AP 3.4e-4, 11-point AP 1.8e-6, mean per-drive AP
# 4.9e-4 and F1 4.4e-3. The margins are 10 to 30 times that; the same recipe with 2 epochs instead of
# 4 moves pooled AP by 0.018 and fails.
FIGURE_MARGINS = {"ap_all": 0.01, "ap11": 0.01, "mean_drive_ap": 0.015, "f1": 0.02}
# importance-boxes-tiny.onnx re-exported on the AMD CPU: 4.8e-7 from the committed weights (one last bit).
WEIGHT_TOLERANCE = 1e-5


def onnx_figures(model: Path, frames: list[toi_boxes.Frame], threshold: float) -> dict[str, float]:
    """Pooled AP, F1 at `threshold` and the mean of per-drive APs (drives with an important box) of an
    exported boxes-only model on `frames`, by the metric code of toi_boxes (eval's)."""
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    boxes, _, real = toi_boxes.stacked(frames, 40)
    (out,) = session.run(None, {"boxes": boxes.numpy()})
    scored = toi_boxes.Scored(list(frames), [row[mask] for row, mask in zip(out, real.numpy(), strict=True)])
    figures = scored.report([threshold] * len(frames))
    per_drive = []
    for drive in sorted({f.drive for f in frames}):
        index = [i for i, f in enumerate(frames) if f.drive == drive]
        if any(f.important.any() for f in (frames[i] for i in index)):
            per_drive.append(toi_boxes.Scored([frames[i] for i in index], [scored.scores[i] for i in index])
                             .report([threshold] * len(index))["ap_all"])  # fmt: skip
    return {**figures, "mean_drive_ap": float(np.mean(per_drive))}


def test_the_static_road_model_is_clip_free_trained_on_the_15_drives_and_what_its_recipe_makes(tmp_path: Path) -> None:
    import export

    bundled = ROOT / "models" / "road" / "importance-static.onnx"
    meta = metadata(bundled)
    assert meta["inputs"] == ["boxes"] and not {"frames", "height", "width"} & set(meta)
    drives = sorted(p.stem for p in TOI.glob("[0-9]*.txt"))
    assert meta["trained_on"] == {"data": "TOI", "drives": drives, "validated_on": []}  # type: ignore[comparison-overlap]
    flags = im.variant_flags(im.Ablation(**meta["ablation"]))  # type: ignore[arg-type]
    threshold = str(meta["importance_threshold"])
    command = str(meta["training_command"]).split()[1:]  # the recipe, as the metadata records it
    epochs = command[command.index("--epochs") + 1]
    train = [sys.executable, str(SCRIPTS / "train.py"), "toi-boxes", "--annotations", str(TOI), "--out-dir",
             str(tmp_path), "--folds", "1", "--all-drives", "--threshold", threshold, "--epochs", epochs,
             *[f for f in flags if f != "--boxes-only"]]  # fmt: skip
    subprocess.run(train, check=True, capture_output=True, timeout=600)
    out = tmp_path / "remade.onnx"
    assert export.main(["importance", *flags, "--checkpoint", str(tmp_path / "model.pt"), "--importance-threshold",
                        threshold, "--out", str(out)]) == 0  # fmt: skip
    # Retrained on another CPU the scores move (up to 0.022 between AVX2 and AMX), so what is compared
    # is what a user relies on: the ranking figures on the 15 drives, pooled and per drive.
    frames = toi_boxes.read_frames(toi_boxes.annotation_files([str(TOI)]))
    bundled_figures, remade_figures = (onnx_figures(p, frames, float(threshold)) for p in (bundled, out))
    for key, margin in FIGURE_MARGINS.items():
        assert abs(bundled_figures[key] - remade_figures[key]) <= margin, (key, bundled_figures, remade_figures)
    assert metadata(out)["checkpoint_sha256"] != "" and metadata(out)["trained_on"] == meta["trained_on"]
