"""ONNX export of both models under contract v1, and the committed fixture models."""

from __future__ import annotations

import argparse
import json
import stat
import urllib.error
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
import torchvision
import torchvision.models._api

import export
from importance import detector as detector_model
from importance import model as im
from importance import onnx_export

REPO = Path(__file__).resolve().parents[2]
FIXTURE_MODELS = REPO / "fixtures" / "models"
REQUIRED_IMPORTANCE_KEYS = {"contract", "kind", "frames", "height", "width", "proposals", "hood_box"}


def metadata_of(path: Path) -> dict[str, object]:
    entries = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert set(entries) == {"importance-cli"}
    return json.loads(entries["importance-cli"])


def static_dims(path: Path, name: str) -> list[object]:
    graph = onnx.load(str(path)).graph
    (value,) = [v for v in [*graph.input, *graph.output] if v.name == name]
    return [d.dim_param or d.dim_value for d in value.type.tensor_type.shape.dim]


def session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def check_importance_contract(path: Path, preset: im.Preset) -> dict[str, object]:
    meta = metadata_of(path)
    assert REQUIRED_IMPORTANCE_KEYS <= set(meta)
    assert meta["contract"] == 1 and meta["kind"] == "importance"
    assert meta["hood_box"] == [0.07, 0.91, 0.97, 1.0]
    assert static_dims(path, "clip") == ["batch", 3, meta["frames"], meta["height"], meta["width"]]
    assert static_dims(path, "boxes") == ["batch", meta["proposals"], 4]
    assert (meta["frames"], meta["height"], meta["width"], meta["proposals"]) == (
        preset.frames, preset.height, preset.width, preset.proposals,
    )  # fmt: skip
    names = [o.name for o in onnx.load(str(path)).graph.output]
    assert names == ["scores"]
    assert static_dims(path, "scores")[0] == "batch"  # dim 1 is 40 or, from some graphs, left symbolic
    return meta


def test_tiny_preset_exports_and_verifies(tmp_path) -> None:
    model = im.build("tiny")
    im.random_init(model, 3)
    out = tmp_path / "new" / "folders" / "tiny.onnx"  # made on the way
    worst = onnx_export.export_importance(model, out, {"trained": False})
    assert worst <= onnx_export.IMPORTANCE_TOLERANCE
    assert out.stat().st_size <= 5 * 1024 * 1024
    meta = check_importance_contract(out, model.preset)
    assert meta["trained"] is False and meta["opset"] == onnx_export.OPSET


def test_random_init_exports_record_their_version_and_are_readable_by_all(tmp_path) -> None:
    """Version 2 is export.py's default and recorded; version 1 leaves the key out, as the exports
    from before version 2 have it. The file is 0644 like any other, not a temporary file's 0600."""
    for version, expected in (([], 2), (["--random-init-version", "1"], None)):
        out = tmp_path / f"v{expected}.onnx"
        args = ["importance", "--preset", "tiny", "--random-init", "3", *version, "--out", str(out)]
        assert export.main(args) == 0
        meta = metadata_of(out)
        assert meta.get("random_init_version") == expected and meta["random_init_seed"] == 3
        assert meta["trained"] is False
        assert stat.S_IMODE(out.stat().st_mode) == 0o644


def test_paper_preset_exports_and_verifies(paper_importance) -> None:
    out = paper_importance
    check_importance_contract(out, im.PRESETS["paper"])
    assert 80e6 < out.stat().st_size < 95e6
    clip, boxes = im.synthetic_inputs(im.PRESETS["paper"], batch=2, seed=11)
    (scores,) = session(out).run(["scores"], {"clip": clip.numpy(), "boxes": boxes.numpy()})
    assert scores.shape == (2, 40)
    assert metadata_of(out)["random_init_version"] == im.RANDOM_INIT_VERSION == 2


def test_paper_size_random_init_scores_spread_across_boxes_on_any_clip(paper_importance) -> None:
    """On smooth clips and on uniform noise, unlike the calibration batch (version 1 gave a
    standard deviation of 1e-6 across the boxes of a noise clip: every box saturated)."""
    preset = im.PRESETS["paper"]
    smooth, boxes = im.synthetic_inputs(preset, batch=2, seed=12)
    noise = np.random.default_rng(13).uniform(-1, 1, smooth.shape).astype(np.float32)
    model = session(paper_importance)
    # The target (issue 17) is 0.01 on noise; smooth clips measured 0.010 at least over 3 seeds.
    for name, clip, least in (("smooth", smooth.numpy(), 0.005), ("uniform noise", noise, 0.01)):
        for one, one_boxes in zip(clip, boxes.numpy(), strict=True):
            (scores,) = model.run(["scores"], {"clip": one[None], "boxes": one_boxes[None]})
            assert scores.std() >= least, f"{name}: {scores.std():.2g} across 40 boxes"


def test_opset_below_16_is_refused_and_16_exports(tmp_path) -> None:
    with pytest.raises(onnx_export.ExportError, match="opset 15"):
        onnx_export.export_importance(im.build("tiny"), tmp_path / "x.onnx", {}, opset=15)
    assert not (tmp_path / "x.onnx").exists()
    model = im.build("tiny")
    im.random_init(model, 3)
    assert onnx_export.export_importance(model, tmp_path / "x.onnx", {}, opset=16) <= 1e-4
    assert metadata_of(tmp_path / "x.onnx")["opset"] == 16


class OffsetSession:
    """ONNX Runtime's scores moved by `offset`: a mismatch of known size."""

    def __init__(self, path: Path, offset: float) -> None:
        self.inner, self.offset = session(path), offset

    def run(self, names: list[str], feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        return [out + np.float32(self.offset) for out in self.inner.run(names, feeds)]


class RecordingSession(OffsetSession):
    """Records the inputs that the verification runs."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, 0.0)
        self.feeds: list[dict[str, np.ndarray]] = []

    def run(self, names: list[str], feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        self.feeds.append(feeds)
        return super().run(names, feeds)


def test_the_verification_runs_batches_of_1_2_and_3_the_last_padded(tmp_path, monkeypatch) -> None:
    """docs/models.md: verified at batch 1, 2 and 3, the third packed as the CLI packs a clip with
    few detections (from slot N/4 on, the hood box), so that the padding mask is exercised."""
    sessions: list[RecordingSession] = []

    def recording(path: Path) -> RecordingSession:
        sessions.append(RecordingSession(path))
        return sessions[-1]

    monkeypatch.setattr(onnx_export, "_session", recording)
    model = im.build("tiny")
    im.random_init(model, 3)
    onnx_export.export_importance(model, tmp_path / "z.onnx", {})
    (recorded,) = sessions
    assert [feeds["clip"].shape[0] for feeds in recorded.feeds] == [1, 2, 3]
    hood = np.array(im.HOOD_BOX, np.float32)
    quarter = model.preset.proposals // 4
    for feeds in recorded.feeds:
        is_hood = np.all(np.abs(feeds["boxes"] - hood) < 1e-6, axis=2)
        padded = feeds["clip"].shape[0] == 3
        assert is_hood[:, quarter:].all() == padded and not is_hood[:, :quarter].any()


@pytest.mark.parametrize("offset", [1.5e-4, 0.5e-4])
def test_the_export_fails_beyond_the_documented_tolerance(tmp_path, monkeypatch, offset: float) -> None:
    """docs/models.md: the exported scores agree with PyTorch's within 1e-4 or the export fails
    and leaves no file (the tiny model itself agrees within ~2e-5)."""
    monkeypatch.setattr(onnx_export, "_session", lambda path: OffsetSession(path, offset))
    model = im.build("tiny")
    im.random_init(model, 3)
    out = tmp_path / "y.onnx"
    if offset > 1e-4:
        with pytest.raises(onnx_export.ExportError, match=r"differs from PyTorch by 0\.000[12]\d* > 0\.0001$"):
            onnx_export.export_importance(model, out, {})
        assert not out.exists()
    else:
        assert onnx_export.export_importance(model, out, {}) == pytest.approx(offset, abs=3e-5)
        assert out.exists()


def test_checkpoint_export_is_marked_trained(tmp_path) -> None:
    model = im.build("tiny")
    im.random_init(model, 2)
    checkpoint = tmp_path / "ckpt.pt"
    torch.save(model.state_dict(), checkpoint)
    out = tmp_path / "from_ckpt.onnx"
    args = ["importance", "--preset", "tiny", "--checkpoint", str(checkpoint), "--out", str(out)]
    assert export.main(args) == 0
    meta = metadata_of(out)
    assert meta["trained"] is True and meta["checkpoint_sha256"] == onnx_export.sha256_of(checkpoint)
    assert "training_command" not in meta


def test_a_train_py_checkpoint_records_its_training_command_and_data(tmp_path) -> None:
    model = im.build("tiny")
    im.random_init(model, 2)
    checkpoint = tmp_path / "fold0.best.pt"
    torch.save(model.state_dict(), checkpoint)
    (tmp_path / "fold0.summary.json").write_text(json.dumps({"command": "train.py train --fold 0", "seconds": 1}))
    out = tmp_path / "trained.onnx"
    args = ["importance", "--preset", "tiny", "--checkpoint", str(checkpoint), "--out", str(out),
            "--provenance", "data=synth.py --count 600 --seed 1000"]  # fmt: skip
    assert export.main(args) == 0
    meta = metadata_of(out)
    assert meta["training_command"] == "train.py train --fold 0"
    assert meta["data"] == "synth.py --count 600 --seed 1000"
    assert "importance_threshold" not in meta
    assert export.main([*args[:-2], "--provenance", "no-equals-sign"]) == 1
    assert export.main([*args, "--importance-threshold", "0.3"]) == 0
    assert metadata_of(out)["importance_threshold"] == 0.3
    assert export.main([*args, "--importance-threshold", "1.3"]) == 1


def test_a_training_command_comes_only_from_a_summary_that_has_one(tmp_path) -> None:
    checkpoint = tmp_path / "fold1.best.pt"
    assert onnx_export.training_command(checkpoint) is None  # no summary
    (tmp_path / "summary.json").write_text(json.dumps({"seconds": 1}))
    assert onnx_export.training_command(checkpoint) is None  # a summary without a command
    (tmp_path / "fold1.summary.json").write_text(json.dumps(["not", "an", "object"]))
    assert onnx_export.training_command(checkpoint) is None
    (tmp_path / "summary.json").write_text(json.dumps({"command": "train_detector.py train"}))
    assert onnx_export.training_command(checkpoint) == "train_detector.py train"


def detector_args(**options: object) -> argparse.Namespace:
    defaults = {"arch": "small", "weights": "random", "seed": 0, "min_size": None, "rpn_proposals": None}
    return argparse.Namespace(**{**defaults, **options})


def test_detector_provenance_for_each_kind_of_weights(tmp_path) -> None:
    assert onnx_export.build_detector(detector_args())[1] == {
        "arch": "small", "seed": 0, "weights": "random", "trained": False,
    }  # fmt: skip
    state = tmp_path / "detector.pt"
    torch.save(detector_model.build_synthetic("small", 0).state_dict(), state)
    assert onnx_export.build_detector(detector_args(weights=str(state)))[1] == {
        "arch": "small", "seed": 0, "weights": "detector.pt", "checkpoint_sha256": onnx_export.sha256_of(state),
        "trained": True,
    }  # fmt: skip
    # torchvision's: min size 800 unless given; a state_dict is named by its file name.
    model, provenance = onnx_export.build_detector(detector_args(arch="maskrcnn_resnet50_fpn"))
    assert provenance == {"arch": "maskrcnn_resnet50_fpn", "weights": "random", "trained": False, "min_size": 800,
                          "working_size": {"shortest": 800, "longest": 1333}}  # fmt: skip
    assert tuple(model.transform.min_size) == (800,)
    full = torchvision.models.detection.maskrcnn_resnet50_fpn(weights=None, weights_backbone=None)
    torch.save(full.state_dict(), state)
    model, provenance = onnx_export.build_detector(
        detector_args(arch="maskrcnn_resnet50_fpn", weights=str(state), min_size=320)
    )
    assert provenance == {"arch": "maskrcnn_resnet50_fpn", "weights": "detector.pt", "trained": True, "min_size": 320,
                          "working_size": {"shortest": 320, "longest": 1333}}  # fmt: skip
    assert tuple(model.transform.min_size) == (320,)


def test_bad_checkpoint_exits_with_a_message(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.pt"
    torch.save({"nonsense.weight": torch.zeros(1)}, bad)
    out = tmp_path / "never.onnx"
    assert export.main(["importance", "--preset", "tiny", "--checkpoint", str(bad), "--out", str(out)]) == 1
    assert "unexpected keys: nonsense.weight" in capsys.readouterr().err
    assert not out.exists()


def test_tiny_detector_exports_under_the_contract(tmp_path) -> None:
    out = tmp_path / "det.onnx"
    model = detector_model.build_tiny(seed=1)
    compared = onnx_export.export_detector(model, out, {"arch": "tiny"}, score_threshold=0.9)
    # Every detection of the verification images (seed 99) was compared, counted here apart.
    wrapper = detector_model.BoxOnlyDetector(model).eval()
    with torch.no_grad():
        images = detector_model.synthetic_images(torch.Generator().manual_seed(99))
        assert compared == sum(len(wrapper(image)[0]) for image in images) > 0
    for name in ("boxes", "labels", "scores"):
        assert static_dims(out, name)[0] == "detections", name
    meta = metadata_of(out)
    assert meta["kind"] == "detector" and meta["contract"] == 1
    assert meta["keep"] == [1, 2, 3, 4, 6, 7, 8, 10, 13]
    assert meta["labels"]["3"] == "car" and meta["labels"]["13"] == "stop sign" and len(meta["labels"]) == 81
    assert static_dims(out, "image") == [3, "height", "width"]
    assert [o.name for o in onnx.load(str(out)).graph.output] == ["boxes", "labels", "scores"]
    assert out.stat().st_size <= 5 * 1024 * 1024


def test_resnet50_detector_exports_box_only(tmp_path) -> None:
    out = tmp_path / "r50.onnx"
    args = [
        "detector",
        "--arch",
        "maskrcnn_resnet50_fpn",
        "--weights",
        "random",
        "--min-size",
        "320",
        "--out",
        str(out),
    ]
    assert export.main(args) == 0
    graph = onnx.load(str(out)).graph
    assert not any("mask" in node.name.lower() for node in graph.node)
    # The RoI level merge scatters one 1-D permutation, not the pooled features once per level.
    assert sum(node.op_type == "ScatterElements" for node in graph.node) == 1
    boxes, labels, scores = session(out).run(
        None, {"image": np.random.default_rng(0).random((3, 240, 320), np.float32)}
    )
    assert boxes.shape[1] == 4 and labels.dtype == np.int64 and len(scores) == len(boxes)
    # The RPN's post-NMS cut is found in the FPN graph too (torchvision's 1000 proposals).
    fewer = tmp_path / "r50-300.onnx"
    assert onnx_export.limit_rpn_proposals(out, fewer, 300) == 1000
    assert metadata_of(fewer)["rpn_proposals"] == 300


def test_fewer_rpn_proposals_at_export_or_on_an_exported_file_are_the_same_model(tmp_path, capsys) -> None:
    full, few, rewritten = (tmp_path / f"{name}.onnx" for name in ("full", "few", "rewritten"))
    tiny = ["detector", "--arch", "tiny", "--weights", "random", "--seed", "3"]
    assert export.main([*tiny, "--out", str(full)]) == 0
    assert export.main([*tiny, "--rpn-proposals", "5", "--out", str(few)]) == 0
    assert export.main(["proposals", "--model", str(full), "--rpn-proposals", "5", "--out", str(rewritten)]) == 0
    assert "keeps 5 proposals after NMS (was 100)" in capsys.readouterr().err
    assert metadata_of(few)["rpn_proposals"] == 5
    meta = metadata_of(rewritten)
    assert meta.pop("rpn_proposals") == 5
    assert meta.pop("rpn_proposals_from") == {"count": 100, "sha256": onnx_export.sha256_of(full)}
    assert meta == metadata_of(full)
    for image in detector_model.synthetic_images(torch.Generator().manual_seed(5)):
        all_of, few_of, rewritten_of = (
            session(path).run(None, {"image": image.numpy()}) for path in (full, few, rewritten)
        )
        for exported, edited in zip(few_of, rewritten_of, strict=True):
            np.testing.assert_array_equal(exported, edited)
        assert 0 < len(few_of[0]) < len(all_of[0])

    # The old count's constant is gone with its last use, not left for ONNX Runtime to warn about.
    def constants(path: Path) -> int:
        graph = onnx.load(str(path)).graph
        return len(graph.initializer) + sum(node.op_type == "Constant" for node in graph.node)

    assert constants(rewritten) == constants(full)


def test_a_detector_without_the_rpn_cut_is_refused(tmp_path, capsys) -> None:
    model = onnx.load(str(FIXTURE_MODELS / "synth" / "detector.onnx"))
    for node in model.graph.node:
        if node.op_type == "Slice" and node.name.startswith("/model/rpn/"):
            node.name = node.name.replace("/model/rpn/", "/model/other/")
    source, out = tmp_path / "detector.onnx", tmp_path / "out.onnx"
    onnx.save(model, str(source))
    assert export.main(["proposals", "--model", str(source), "--rpn-proposals", "9", "--out", str(out)]) == 1
    assert "found 0 candidates for the RPN's post-NMS cut" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["detector", "--arch", "tiny", "--weights", "random", "--rpn-proposals", "0"], "--rpn-proposals 0: must be"),
        (["proposals", "--model", "fixtures/models/synth/detector.onnx", "--rpn-proposals", "0"], "must be at least 1"),
        (
            ["proposals", "--model", "fixtures/models/synth/importance.onnx", "--rpn-proposals", "9"],
            "not an export.py detector",
        ),
        (["proposals", "--model", "no-such.onnx", "--rpn-proposals", "9"], "no-such.onnx"),
    ],
)
def test_bad_rpn_proposals_fail_with_one_line(tmp_path, capsys, monkeypatch, args: list[str], message: str) -> None:
    monkeypatch.chdir(REPO)
    out = tmp_path / "out.onnx"
    assert export.main([*args, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_proposals_never_overwrite_the_model_they_read(tmp_path, capsys) -> None:
    model = tmp_path / "detector.onnx"
    model.write_bytes((FIXTURE_MODELS / "synth" / "detector.onnx").read_bytes())
    before = model.read_bytes()
    assert export.main(["proposals", "--model", str(model), "--rpn-proposals", "9", "--out", str(model)]) == 1
    assert "is the --model file" in capsys.readouterr().err
    assert model.read_bytes() == before
    # Another file that exists is replaced, and one proposal is a count like any other.
    other = tmp_path / "other.onnx"
    other.write_bytes(b"old")
    assert export.main(["proposals", "--model", str(model), "--rpn-proposals", "1", "--out", str(other)]) == 0
    assert metadata_of(other)["rpn_proposals"] == 1


def test_a_slice_without_axes_in_the_rpn_is_not_taken_for_the_cut(tmp_path) -> None:
    model = onnx.load(str(FIXTURE_MODELS / "synth" / "detector.onnx"))
    zero, three = (onnx.numpy_helper.from_array(np.array([v], np.int64), f"extra_{v}") for v in (0, 3))
    model.graph.initializer.extend([zero, three])
    data = model.graph.input[0].name
    model.graph.node.append(
        onnx.helper.make_node("Slice", [data, "extra_0", "extra_3"], ["extra"], name="/model/rpn/x")
    )
    source = tmp_path / "detector.onnx"
    onnx.save(model, str(source))
    assert onnx_export.limit_rpn_proposals(source, tmp_path / "out.onnx", 9) == 300


def test_coco_weights_without_network_fail_with_a_clear_message(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch-home"))  # no cached weights

    def offline(url: str, *args: object, **kwargs: object) -> None:
        raise urllib.error.URLError(f"no network in this test ({url})")

    # Offline for sure, also on a machine with network access (where the download would succeed).
    monkeypatch.setattr(torchvision.models._api, "load_state_dict_from_url", offline)
    out = tmp_path / "coco.onnx"
    assert export.main(["detector", "--arch", "maskrcnn_resnet50_fpn", "--weights", "coco", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "could not obtain torchvision's COCO weights" in err and "--weights" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_the_tiny_fixture_model_scores_spread_across_boxes_on_any_clip() -> None:
    """The goldens see a slot or box bug only where the boxes' scores differ: a standard
    deviation of at least 0.01 across 40 boxes on smooth clips, uniform noise and the bundled
    fixture clips (the first fixtures, random init version 1, gave 8.7e-4 on uniform noise)."""
    from importance import reference

    path = FIXTURE_MODELS / "importance-tiny.onnx"
    assert metadata_of(path)["random_init_version"] == im.RANDOM_INIT_VERSION
    model, preset = session(path), im.PRESETS["tiny"]
    rng = np.random.default_rng(21)
    centres, sizes = rng.uniform(0.1, 0.9, (40, 2)), rng.uniform(0.05, 0.4, (40, 2))
    spread_boxes = np.clip(np.concatenate([centres - sizes / 2, centres + sizes / 2], 1), 0, 1)[None]
    clips: list[tuple[str, np.ndarray, np.ndarray]] = []
    for seed in range(3):
        smooth, boxes = im.synthetic_inputs(preset, batch=1, seed=12 + seed)
        noise = np.random.default_rng(13 + seed).uniform(-1, 1, smooth.shape).astype(np.float32)
        clips += [(f"smooth {seed}", smooth.numpy(), boxes.numpy()), (f"noise {seed}", noise, boxes.numpy())]
    for name in ("textured.mp4", "index.mp4", "frames"):
        window, _ = reference.read_window(REPO / "fixtures" / "clips" / name, preset.frames, None, pad_short=False)
        packed = np.stack([reference.resize_bilinear(f.rgb, preset.height, preset.width) for f in window])
        clip = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None].astype(np.float32)
        clips.append((name, np.ascontiguousarray(clip), spread_boxes.astype(np.float32)))
    for name, clip, boxes in clips:
        for these in (boxes, spread_boxes.astype(np.float32)):
            (scores,) = model.run(["scores"], {"clip": clip, "boxes": these})
            assert scores.std() >= 0.01, f"{name}: {scores.std():.2g} across 40 boxes"


def test_fixture_models_regenerate_identically(tmp_path) -> None:
    assert export.main(["fixtures", "--out-dir", str(tmp_path)]) == 0
    clip, boxes = im.synthetic_inputs(im.PRESETS["tiny"], batch=2, seed=77)
    feeds = {"clip": clip.numpy(), "boxes": boxes.numpy()}
    (committed,) = session(FIXTURE_MODELS / "importance-tiny.onnx").run(["scores"], feeds)
    (fresh,) = session(tmp_path / "importance-tiny.onnx").run(["scores"], feeds)
    # Float32 sums (the random init's calibration, the detector's training steps) run in an order
    # that follows the thread count: 1.0e-5 apart on one thread. Another seed moves far more.
    assert np.abs(committed - fresh).max() <= 1e-4
    image = detector_model.synthetic_images(torch.Generator().manual_seed(8))[0].numpy()
    committed_det = session(FIXTURE_MODELS / "detector-tiny.onnx").run(None, {"image": image})
    fresh_det = session(tmp_path / "detector-tiny.onnx").run(None, {"image": image})
    assert np.array_equal(committed_det[1], fresh_det[1])
    for a, b in zip(committed_det[::2], fresh_det[::2], strict=True):
        assert np.abs(a - b).max() <= 1e-4
    assert metadata_of(FIXTURE_MODELS / "detector-tiny.onnx") == metadata_of(tmp_path / "detector-tiny.onnx")


def detections(boxes: list[list[float]], labels: list[int], scores: list[float]) -> tuple[np.ndarray, ...]:
    return np.array(boxes, np.float32).reshape(-1, 4), np.array(labels, np.int64), np.array(scores, np.float32)


def test_detection_sets_match_regardless_of_order() -> None:
    ours = detections([[0, 0, 10, 10], [5, 5, 20, 20]], [3, 1], [0.9, 0.8])
    theirs = detections([[5.2, 5, 20, 20.3], [0, 0, 10, 10]], [1, 3], [0.8, 0.9])
    assert onnx_export._match_detections(ours, theirs, cap=100) is None


def test_detection_sets_differing_by_a_box_or_label_do_not_match() -> None:
    ours = detections([[0, 0, 10, 10], [5, 5, 20, 20]], [3, 1], [0.9, 0.8])
    moved = detections([[0, 0, 10, 10], [5, 5, 21, 20]], [3, 1], [0.9, 0.8])
    relabelled = detections([[0, 0, 10, 10], [5, 5, 20, 20]], [3, 2], [0.9, 0.8])
    assert "has no match" in onnx_export._match_detections(ours, moved, cap=100)
    assert "has no match" in onnx_export._match_detections(ours, relabelled, cap=100)
    # The message names the detection, its box to 0.01 px.
    off = detections([[0, 0, 10, 10], [5.004, 5, 20, 20]], [3, 1], [0.9, 0.8])
    message = onnx_export._match_detections(off, moved, cap=100)
    named = "detection 1 (label 1, box [5.0, 5.0, 20.0, 20.0], score 0.8000)"
    assert message == f"PyTorch {named} has no match in ONNX Runtime", message
    # Boxes within 0.5 px are the same detection, also at exactly 0.5 px.
    half_pixel = detections([[0, 0, 10, 10], [5, 5, 20.5, 20]], [3, 1], [0.9, 0.8])
    assert onnx_export._match_detections(ours, half_pixel, cap=100) is None
    only_one = detections([[0, 0, 10, 10]], [3], [0.9])
    assert "2 detections in PyTorch, 1 in ONNX Runtime" in onnx_export._match_detections(ours, only_one, cap=100)


def test_near_ties_at_the_detection_cap_may_swap() -> None:
    # Both runtimes keep 2 (the cap); the last place is a near-tie that each broke differently.
    ours = detections([[0, 0, 10, 10], [30, 30, 40, 40]], [3, 3], [0.9, 0.5001])
    theirs = detections([[0, 0, 10, 10], [60, 60, 70, 70]], [3, 3], [0.9, 0.5000])
    assert onnx_export._match_detections(ours, theirs, cap=2) is None
    clear_loss = detections([[0, 0, 10, 10], [60, 60, 70, 70]], [3, 3], [0.9, 0.4])
    assert "has no match" in onnx_export._match_detections(ours, clear_loss, cap=2)
    # One runtime at the cap, the other short of it: the detection without a partner is named.
    short = detections([[0, 0, 10, 10]], [3], [0.9])
    assert "PyTorch detection 1" in onnx_export._match_detections(ours, short, cap=2)
    assert "ONNX Runtime detection 1" in onnx_export._match_detections(short, ours, cap=2)
    # The margin is 1e-3 of score: a detection 1.5e-3 above the other set's cut must be matched.
    above_margin = detections([[0, 0, 10, 10], [30, 30, 40, 40]], [3, 3], [0.9, 0.5015])
    assert "has no match" in onnx_export._match_detections(above_margin, theirs, cap=2)


@pytest.mark.parametrize(
    "flags",
    [["--graph", "pairwise"], ["--graph", "geometric", "--mask-padding"],
     ["--mask-padding", "--graph-residual"], ["--no-graph", "--box-position"],
     ["--graph", "geometric", "--mask-padding", "--graph-residual", "--box-position", "--frame-roi"]],
)  # fmt: skip
def test_every_graph_variant_exports_verifies_and_records_itself(tmp_path, flags: list[str]) -> None:
    out = tmp_path / "variant.onnx"
    assert export.main(["importance", "--preset", "tiny", "--random-init", "2", *flags, "--out", str(out)]) == 0
    meta = check_importance_contract(out, im.PRESETS["tiny"])
    assert im.variant_flags(im.Ablation(**meta["ablation"])) == flags
    # Verification covered a padded batch; recheck here that ONNX Runtime and PyTorch agree on one.
    model = im.build("tiny", im.Ablation(**meta["ablation"]))
    im.random_init(model, 2, im.RANDOM_INIT_VERSION)  # export.py's version
    clip, boxes = im.synthetic_inputs(model.preset, batch=2, seed=77)
    boxes[:, 7:] = torch.tensor(im.HOOD_BOX)
    with torch.no_grad():
        expected = model(clip, boxes).numpy()
    (got,) = session(out).run(["scores"], {"clip": clip.numpy(), "boxes": boxes.numpy()})
    assert float(np.abs(got - expected).max()) <= onnx_export.IMPORTANCE_TOLERANCE
