"""export.py quantize: an int8 copy of an importance model, checked against the float model on
held-out clips, with its provenance in the metadata; bad inputs fail with one clear line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest

import export
from importance import onnx_export, quantize, reference, synth

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "fixtures" / "models" / "synth" / "importance.onnx"
DEMO_INT8 = REPO / "fixtures" / "models" / "synth" / "importance-int8.onnx"


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Twelve synth.py clips with labels, of 16 frames at synth.py's usual 640x360 (about 10 s)."""
    root = tmp_path_factory.mktemp("quantize") / "clips"
    synth.generate(root, 12, seed=31, scenario="mixed", fmt="mp4", width=640, height=360, frames=16)
    return root


def metadata_of(path: Path) -> dict[str, object]:
    model = onnx.load(str(path))
    props = {entry.key: entry.value for entry in model.metadata_props}
    return json.loads(props[onnx_export.METADATA_KEY])


def test_quantize_writes_an_int8_copy_within_tolerance(tmp_path: Path, clips: Path, capsys) -> None:
    out = tmp_path / "int8.onnx"
    args = ["quantize", "--model", str(DEMO), "--clips", str(clips), "--calibration-clips", "8", "--check-clips", "4"]
    assert export.main([*args, "--out", str(out)]) == 0
    assert "int8" in capsys.readouterr().err
    meta, source = metadata_of(out), metadata_of(DEMO)
    assert meta["precision"] == "int8"
    # Everything the CLI reads is the float model's.
    for key in ("contract", "kind", "frames", "height", "width", "proposals", "hood_box", "importance_threshold"):
        assert meta[key] == source[key], key
    provenance = meta["quantization"]
    assert provenance["from_sha256"] == onnx_export.sha256_of(DEMO)  # type: ignore[index]
    assert provenance["calibration"] == {"clips": str(clips), "first": 0, "count": 8}  # type: ignore[index]
    check = provenance["check"]  # type: ignore[index]
    assert check["first"] == 8 and check["count"] == 4 and check["tolerance"] == quantize.INT8_TOLERANCE
    # The recorded check is what the two models really give on those held-out clips.
    held_out = quantize.clip_inputs(clips, source, 8, 4)
    worst, mean = quantize.score_difference(DEMO, out, held_out, source["hood_box"])  # type: ignore[arg-type]
    assert worst == pytest.approx(check["max_abs_diff"]) and mean == pytest.approx(check["mean_abs_diff"])
    assert 0 < worst <= quantize.INT8_TOLERANCE
    graph = onnx.load(str(out)).graph
    ops = [node.op_type for node in graph.node]
    assert ops.count("QuantizeLinear") >= ops.count("Conv") > 0
    # 7-bit weights, which no x86 int8 kernel can saturate (quantize.REDUCE_RANGE).
    weights = [onnx.numpy_helper.to_array(t) for t in graph.initializer if t.data_type == onnx.TensorProto.INT8]
    assert weights and max(int(np.abs(w.astype(np.int16)).max()) for w in weights if w.size) <= 64
    assert [i.name for i in graph.input] == ["clip", "boxes"] and [o.name for o in graph.output] == ["scores"]


def test_clip_inputs_pack_the_labelled_boxes_and_pad_with_the_hood(clips: Path) -> None:
    meta = metadata_of(DEMO)
    (feed,) = quantize.clip_inputs(clips, meta, 2, 1)
    record = [json.loads(line) for line in (clips / "labels.jsonl").read_text().splitlines()][2]
    assert feed["clip"].shape == (1, 3, meta["frames"], meta["height"], meta["width"])
    assert -1.0 <= feed["clip"].min() and feed["clip"].max() <= 1.0
    objects = record["objects"]
    for slot, obj in enumerate(objects):
        x1, y1, x2, y2 = obj["box"]
        expected = np.clip(
            [x1 / record["width"], y1 / record["height"], x2 / record["width"], y2 / record["height"]], 0, 1
        )
        assert np.allclose(feed["boxes"][0, slot], expected)
    assert np.allclose(feed["boxes"][0, len(objects) :], meta["hood_box"])


def test_an_int8_model_too_far_from_float_is_not_written(tmp_path: Path, clips: Path, capsys) -> None:
    out = tmp_path / "int8.onnx"
    args = ["quantize", "--model", str(DEMO), "--clips", str(clips), "--calibration-clips", "4", "--check-clips", "2"]
    assert export.main([*args, "--tolerance", "0", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("export.py: quantize: int8 scores differ from the float model's by up to")
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("model", "clips_of", "counts", "message"),
    [
        (DEMO_INT8, "clips", ("4", "2"), "already quantized"),
        (REPO / "fixtures" / "models" / "synth" / "detector.onnx", "clips", ("4", "2"), "not an importance model"),
        (DEMO, "empty", ("4", "2"), "labels.jsonl: not found"),
        (DEMO, "clips", ("8", "8"), "12 clips, 16 needed"),
        (DEMO, "clips", ("0", "2"), "must be at least 1"),
    ],
)
def test_bad_inputs_fail_with_one_line(tmp_path: Path, clips: Path, capsys, model, clips_of, counts, message) -> None:
    folder = clips if clips_of == "clips" else tmp_path
    out = tmp_path / "out.onnx"
    args = ["quantize", "--model", str(model), "--clips", str(folder), "--calibration-clips", counts[0],
            "--check-clips", counts[1], "--out", str(out)]  # fmt: skip
    assert export.main(args) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_the_bundled_int8_demo_model_is_the_demo_models_quantized_copy() -> None:
    meta, source = metadata_of(DEMO_INT8), metadata_of(DEMO)
    assert meta["precision"] == "int8"
    assert meta["quantization"]["from_sha256"] == onnx_export.sha256_of(DEMO)  # type: ignore[index]
    assert meta["quantization"]["check"]["max_abs_diff"] <= quantize.INT8_TOLERANCE  # type: ignore[index]
    assert {k: v for k, v in meta.items() if k not in ("precision", "quantization")} == source


def test_quantize_never_overwrites_the_float_model(tmp_path: Path, clips: Path, capsys) -> None:
    model = tmp_path / "importance.onnx"
    model.write_bytes(DEMO.read_bytes())
    args = ["quantize", "--model", str(model), "--clips", str(clips), "--out", str(model)]
    assert export.main(args) == 1
    assert "is the --model file" in capsys.readouterr().err
    assert model.read_bytes() == DEMO.read_bytes()


# Every clip the project bundles, real dashcam clips included (issue 30, item 27).
BUNDLED_CLIPS = [
    "fixtures/synth/crossing/clip_00001.mp4",
    "fixtures/synth/lead_and_crossing/clip_00000.mp4",
    "fixtures/synth/parked/clip_00000.mp4",
    "fixtures/clips/textured.mp4",
    "fixtures/clips/index.mp4",
    "fixtures/clips/frames",
    *(f"fixtures/pairs/{half}/clip_0000{i}.mp4" for half in ("with_lead", "without_lead") for i in range(4)),
    "fixtures/real/udacity-lanelines/solidWhiteRight.mp4",
    "fixtures/real/udacity-vehicle-detection/test_video.mp4",
]


def test_the_bundled_int8_demo_model_stays_near_float_on_every_bundled_clip() -> None:
    """On the same boxes (40 spread over the frame) for the last window of every bundled clip:
    the copy calibrated on synth.py clips alone was 0.26 from float here on a paired scene."""
    meta = metadata_of(DEMO)
    frames, height, width, slots = (int(meta[k]) for k in ("frames", "height", "width", "proposals"))  # type: ignore[call-overload]
    boxes = quantize.spread_boxes(slots, seed=5)
    differences = {}
    for name in BUNDLED_CLIPS:
        window, _ = reference.read_window(REPO / name, frames, None, pad_short=True)
        packed = np.stack([reference.resize_bilinear(f.rgb, height, width) for f in window])
        clip = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None].astype(np.float32)
        feed = {"clip": np.ascontiguousarray(clip), "boxes": boxes}
        worst, _ = quantize.score_difference(DEMO, DEMO_INT8, [feed], [-1.0] * 4)
        differences[name] = worst
    assert max(differences.values()) <= quantize.INT8_TOLERANCE, differences
    # The real clips were part of its calibration.
    calibration = metadata_of(DEMO_INT8)["quantization"]["calibration"]  # type: ignore[index]
    assert {"fixtures/real/udacity-lanelines/solidWhiteRight.mp4"} <= set(calibration["videos"])  # type: ignore[index]


def test_calibration_videos_add_windows_along_each_video(tmp_path: Path, clips: Path) -> None:
    meta = metadata_of(DEMO)
    video = REPO / "fixtures" / "clips" / "textured.mp4"
    feeds = quantize.video_inputs([video], meta, 3)
    assert len(feeds) == 3 and all(f["boxes"].shape == (1, meta["proposals"], 4) for f in feeds)
    assert not np.array_equal(feeds[0]["clip"], feeds[-1]["clip"])  # windows along the video
    out = tmp_path / "int8.onnx"
    args = ["quantize", "--model", str(DEMO), "--clips", str(clips), "--calibration-clips", "4", "--check-clips", "2",
            "--calibration-video", str(video), "--windows-per-video", "2", "--out", str(out)]  # fmt: skip
    assert export.main(args) == 0
    calibration = metadata_of(out)["quantization"]["calibration"]  # type: ignore[index]
    assert calibration["videos"] == [str(video)] and calibration["windows_per_video"] == 2  # type: ignore[index]
    missing = ["quantize", "--model", str(DEMO), "--clips", str(clips), "--calibration-video", str(tmp_path / "no.mp4"),
               "--out", str(tmp_path / "x.onnx")]  # fmt: skip
    assert export.main(missing) == 1
    assert not (tmp_path / "x.onnx").exists()
