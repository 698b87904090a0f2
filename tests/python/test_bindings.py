"""The Python bindings (bindings/python, `import importance_cli`) against the CLI: the same records
byte for byte (same backend, tolerance 0), the same messages in exceptions by kind, numpy frames
equal to the same frames read from a file, the GIL released while a clip is scored, and bad inputs
that give one clear error and change nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

if os.environ.get("IMPORTANCE_CLI_REQUIRE_BINDINGS"):
    import importance_cli
else:
    importance_cli = pytest.importorskip("importance_cli", reason="the bindings are built by scripts/setup.sh")

ROOT = Path(__file__).resolve().parents[2]
CLI = ROOT / "target" / "release" / "importance-cli"
MODELS = ROOT / "fixtures" / "models"
IMPORTANCE = MODELS / "importance-tiny.onnx"
DETECTOR = MODELS / "detector-tiny.onnx"
BOXES_ONLY = MODELS / "importance-boxes-tiny.onnx"
CLIPS = ROOT / "fixtures" / "clips"
# Relative names, as a user types them: the records carry the clip path as given.
os.environ.setdefault("ORT_DYLIB_PATH", str(ROOT / ".ort" / "lib" / "libonnxruntime.so"))


def cli(*args: str | os.PathLike[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(CLI), *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=120)


def model_flags(importance: Path = IMPORTANCE, detector: Path | None = DETECTOR) -> list[str]:
    flags = ["--importance-model", str(importance)]
    if detector is not None:
        flags += ["--detector-model", str(detector)]
    return flags


@pytest.fixture(autouse=True)
def in_root(monkeypatch: pytest.MonkeyPatch) -> None:
    # Relative clip names, as the CLI is run from the root too.
    monkeypatch.chdir(ROOT)


@pytest.fixture(scope="module")
def scorer() -> importance_cli.Scorer:
    return importance_cli.Scorer(IMPORTANCE, DETECTOR)


@pytest.mark.parametrize(
    ("clip", "frame"),
    [
        ("fixtures/clips/textured.mp4", None),
        ("fixtures/clips/textured.mkv", None),
        ("fixtures/clips/index.mp4", 20),
        ("fixtures/clips/frames", None),
        ("fixtures/clips/frames", 17),
    ],
)
def test_score_is_the_cli_record_byte_for_byte(scorer: importance_cli.Scorer, clip: str, frame: int | None) -> None:
    args = ["score", clip, *model_flags()] + ([] if frame is None else ["--frame", str(frame)])
    run = cli(*args)
    assert run.returncode == 0, run.stderr
    assert scorer.score_json(clip, frame) == run.stdout
    assert scorer.score(clip, frame) == json.loads(run.stdout)


def test_clip_free_model_and_proposals_and_options_match_the_cli(tmp_path: Path) -> None:
    boxes_only = importance_cli.Scorer(BOXES_ONLY, DETECTOR)
    assert not boxes_only.reads_clip and boxes_only.frames == 1
    run = cli("score", "fixtures/clips/textured.mp4", *model_flags(BOXES_ONLY))
    assert run.returncode == 0, run.stderr
    assert boxes_only.score_json("fixtures/clips/textured.mp4") == run.stdout

    proposals = tmp_path / "p.json"
    proposals.write_text(json.dumps([{"box": [10, 20, 120, 90], "label": "car", "score": 0.9}]))
    with_proposals = importance_cli.Scorer(IMPORTANCE, proposals=proposals, threshold=0.3, pad_short=True)
    run = cli(
        "score",
        "fixtures/clips/short10.mp4",
        "--importance-model",
        IMPORTANCE,
        "--proposals",
        proposals,
        "--threshold",
        "0.3",
        "--pad-short",
    )
    assert run.returncode == 0, run.stderr
    assert with_proposals.score_json("fixtures/clips/short10.mp4") == run.stdout


def test_stream_yields_the_cli_stream_lines(scorer: importance_cli.Scorer) -> None:
    run = cli("stream", "fixtures/clips/textured.mp4", "--stride", "7", *model_flags())
    assert run.returncode == 0, run.stderr
    records = list(scorer.stream("fixtures/clips/textured.mp4", stride=7))
    assert len(records) >= 2
    assert records == [json.loads(line) for line in run.stdout.splitlines()]
    # An abandoned stream frees the scorer for the next call.
    first = next(iter(scorer.stream("fixtures/clips/textured.mp4", stride=1)))
    assert first["frame"]["index"] == 15
    assert scorer.score("fixtures/clips/textured.mp4")["frame"]["index"] > 15
    # A call while a stream is open is refused at once (from inside the loop it would wait for
    # ever), and close() frees the scorer.
    stream = scorer.stream("fixtures/clips/textured.mp4", stride=1)
    next(stream)
    for call in (lambda: scorer.score("fixtures/clips/textured.mp4"), lambda: scorer.stream("x.mp4")):
        with pytest.raises(importance_cli.UsageError, match="streaming a video"):
            call()
    stream.close()
    assert list(stream) == []
    assert scorer.score("fixtures/clips/textured.mp4")["frame"]["index"] > 15
    # An error ends the stream, and the scorer is free again.
    with pytest.raises(importance_cli.ClipError, match="no such file"):
        list(scorer.stream("fixtures/clips/nope.mp4"))
    assert scorer.score("fixtures/clips/textured.mp4")["frame"]["index"] > 15


def test_batch_line_is_the_batch_record(scorer: importance_cli.Scorer, tmp_path: Path) -> None:
    out = tmp_path / "b.jsonl"
    clips = ["fixtures/clips/textured.mp4", "fixtures/clips/truncated.mp4"]
    run = cli("batch", *clips, "--out", out, "--quiet", *model_flags())
    assert run.returncode == 1, run.stderr
    assert sorted(scorer.batch_line(c) for c in clips) == sorted(out.read_text().splitlines())


def frames_of(directory: Path) -> list[np.ndarray]:
    names = sorted(directory.glob("frame_*.png"), key=lambda p: int(p.stem.split("_")[1]))
    return [np.asarray(Image.open(p).convert("RGB")) for p in names]


def test_numpy_frames_equal_the_same_frames_from_a_file(scorer: importance_cli.Scorer) -> None:
    frames = np.stack(frames_of(CLIPS / "frames"))
    t = scorer.frames
    from_file = scorer.score("fixtures/clips/frames")
    # All 20 frames given: the model's window is the last 16, numbered as in the folder.
    from_array = scorer.score_frames(frames, clip="fixtures/clips/frames")
    assert from_array == from_file
    # Only the window, numbered from its first frame.
    window = frames[-t:]
    first = len(frames) - t
    assert scorer.score_frames(window, clip="fixtures/clips/frames", first_index=first) == from_file
    # A non-contiguous view is the same frames.
    assert scorer.score_frames(frames[:, :, ::-1][:, :, ::-1], clip="fixtures/clips/frames") == from_file


def test_numpy_boxes_equal_a_proposals_file(tmp_path: Path) -> None:
    boxes = [
        {"box": [30, 40, 200, 150], "label": "car", "score": 0.8},
        {"box": [0, 0, 50, 60], "label": 1, "score": 0.6},
    ]
    proposals = tmp_path / "boxes.json"
    proposals.write_text(json.dumps(boxes))
    frames = np.stack(frames_of(CLIPS / "frames"))
    expected = importance_cli.Scorer(IMPORTANCE, proposals=proposals).score("fixtures/clips/frames")
    got = importance_cli.Scorer(IMPORTANCE, DETECTOR).score_frames(frames, boxes, clip="fixtures/clips/frames")
    assert got["models"]["detector"] == {"proposals": "boxes"}
    expected["models"]["detector"] = {"proposals": "boxes"}
    assert got == expected
    # A clip-free model takes the last frame only.
    boxes_only = importance_cli.Scorer(BOXES_ONLY, proposals=proposals)
    from_file = boxes_only.score("fixtures/clips/frames")
    got = importance_cli.Scorer(BOXES_ONLY, DETECTOR).score_frames(frames[-1:], json.dumps(boxes), first_index=19)
    assert got["objects"] == from_file["objects"]
    assert got["window"] == from_file["window"] == {"first_index": 19, "frames": 1, "padded": False}


def cli_message(*args: str | os.PathLike[str]) -> tuple[int, str]:
    run = cli(*args)
    lines = [line for line in run.stderr.splitlines() if line.startswith("importance-cli: ")]
    assert lines, run.stderr
    return run.returncode, lines[-1].removeprefix("importance-cli: ")


def test_every_exception_kind_carries_the_cli_message(scorer: importance_cli.Scorer, tmp_path: Path) -> None:
    # Bad clip.
    code, message = cli_message("score", "fixtures/clips/nope.mp4", *model_flags())
    with pytest.raises(importance_cli.ClipError) as clip_error:
        scorer.score("fixtures/clips/nope.mp4")
    assert (str(clip_error.value), clip_error.value.exit_code, clip_error.value.stage) == (message, code, "decode")
    code, message = cli_message("score", "fixtures/clips/truncated.mp4", *model_flags())
    with pytest.raises(importance_cli.ClipError, match="corrupt|truncated") as clip_error:
        scorer.score("fixtures/clips/truncated.mp4")
    assert str(clip_error.value) == message and code == 3

    # Bad model: a file that is not ONNX, and a missing one.
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not a model at all")
    for model in (broken, tmp_path / "absent.onnx"):
        code, message = cli_message("score", "fixtures/clips/textured.mp4", *model_flags(model))
        with pytest.raises(importance_cli.ModelError) as model_error:
            importance_cli.Scorer(model, DETECTOR)
        assert (str(model_error.value), model_error.value.exit_code) == (message, code) == (message, 4)

    # Bad proposals.
    proposals = tmp_path / "p.json"
    proposals.write_text('{"box": 1}')
    code, message = cli_message(
        "score", "fixtures/clips/textured.mp4", "--importance-model", IMPORTANCE, "--proposals", proposals
    )
    with pytest.raises(importance_cli.ProposalsError) as proposals_error:
        importance_cli.Scorer(IMPORTANCE, proposals=proposals)
    assert (str(proposals_error.value), proposals_error.value.exit_code) == (message, code) == (message, 3)
    with pytest.raises(importance_cli.ProposalsError, match=r"^proposals: boxes: not an array"):
        scorer.score_frames(np.zeros((16, 32, 32, 3), np.uint8), '{"box": 1}')

    # Usage: the CLI's line, `usage: …` ending with where to look. The library's own usage errors
    # are the CLI's messages to the letter; the bindings' checks of their arguments (the CLI's
    # flags) point to the same command's help, or to the Python help for what the CLI lacks.
    code, message = cli_message("stream", "fixtures/clips/textured.mp4", "--start", "5", "--end", "1", *model_flags())
    with pytest.raises(importance_cli.UsageError) as usage_error:
        list(scorer.stream("fixtures/clips/textured.mp4", start=5, end=1))
    assert (str(usage_error.value), usage_error.value.exit_code) == (message, code) == (message, 2)
    assert message.endswith(" (see importance-cli stream --help)")
    for kwargs, text in [
        ({"backend": "tpu"}, "backend must be one of ort, openvino"),
        ({"models": "moon"}, "models must be one of road, synth"),
        ({"threshold": 1.5}, r"threshold must be in \[0,1\]"),
        ({"threads": 0}, "threads must be at least 1"),
    ]:
        with pytest.raises(importance_cli.UsageError, match=rf"^usage: settings: {text}") as usage_error:
            importance_cli.Scorer(IMPORTANCE, DETECTOR, **kwargs)
        assert str(usage_error.value).endswith(" (see importance-cli score --help)")
        assert usage_error.value.exit_code == 2
    for frames in (np.zeros((16, 32, 32, 3), np.float32), np.zeros((16, 32, 32, 4), np.uint8)):
        with pytest.raises(importance_cli.UsageError, match="^usage: settings: frames must be") as usage_error:
            scorer.score_frames(frames)
        assert str(usage_error.value).endswith(" (see help(importance_cli.Scorer.score_frames))")
    with pytest.raises(importance_cli.ClipError, match="only 3 frames, need 16"):
        scorer.score_frames(np.zeros((3, 32, 32, 3), np.uint8))
    # Every kind is an ImportanceError.
    for kind in (importance_cli.ClipError, importance_cli.ModelError, importance_cli.ProposalsError):
        assert issubclass(kind, importance_cli.ImportanceError)
    assert issubclass(importance_cli.UsageError, importance_cli.ImportanceError)


def test_the_default_models_are_the_clis() -> None:
    folder, source, exists = importance_cli.default_models_dir()
    run = cli("--version")
    assert f"default models: {folder} ({source})" in run.stdout
    assert exists
    for models in ("road", "synth"):
        run = cli("score", "fixtures/clips/textured.mp4", "--models", models)
        if run.returncode != 0:
            # A checkout without that set's files: the same refusal.
            with pytest.raises(importance_cli.ModelError) as missing:
                importance_cli.Scorer(models=models)
            assert f"importance-cli: {missing.value}" in run.stderr
            assert f"{folder}/{models}/" in str(missing.value)
            continue
        scorer = importance_cli.Scorer(models=models)
        assert scorer.score_json("fixtures/clips/textured.mp4") == run.stdout
        paths = {m["path"] for m in scorer.models.values()}
        assert paths == {f"{folder}/{models}/importance.onnx", f"{folder}/{models}/detector.onnx"}


def score_n(scorer: importance_cli.Scorer, clip: str, n: int) -> None:
    for _ in range(n):
        scorer.score(clip)


class Ticker(threading.Thread):
    """Pure Python work on a thread of its own: it only advances while it holds the GIL."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.ticks = 0
        self.stopped = False

    def run(self) -> None:
        while not self.stopped:
            self.ticks += 1


def test_the_gil_is_released_while_a_clip_is_scored() -> None:
    clip, n = "fixtures/clips/textured.mkv", 12
    scorers = [importance_cli.Scorer(IMPORTANCE, DETECTOR, threads=1) for _ in range(2)]
    score_n(scorers[0], clip, 2)  # warm-up

    # Two threads, each with its own scorer, against one thread doing half the work.
    start = time.perf_counter()
    score_n(scorers[0], clip, n)
    alone = time.perf_counter() - start
    threads = [threading.Thread(target=score_n, args=(s, clip, n)) for s in scorers]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    together = time.perf_counter() - start
    print(
        f"one thread: {alone:.3f} s for {n} clips; two threads: {together:.3f} s for {2 * n} ({together / alone:.2f}x)"
    )

    # The ticker's progress while clips are scored, against its progress alone: with the GIL
    # held through a call it could not advance at all until the call returned.
    # A short switch interval: the GIL's hand-overs between calls give the ticker little time.
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    ticker = Ticker()
    ticker.start()
    time.sleep(0.3)
    before, t0 = ticker.ticks, time.perf_counter()
    time.sleep(0.3)
    rate = (ticker.ticks - before) / (time.perf_counter() - t0)
    during, busy = 0, 0.0
    for _ in range(n):
        before, t0 = ticker.ticks, time.perf_counter()
        scorers[0].score_json(clip)
        during += ticker.ticks - before
        busy += time.perf_counter() - t0
    ticker.stopped = True
    ticker.join()
    sys.setswitchinterval(interval)
    share = during / (rate * busy)
    print(f"the ticker ran at {share:.0%} of its own pace while {n} clips were scored ({busy:.3f} s)")
    assert share > 0.2
    # The wall-time ratio is printed, not asserted: on a shared 2-core machine it measures the
    # neighbours as much as the GIL (1.6x to 2.2x seen under a load of 9).


def test_bad_inputs_give_one_clear_error_and_change_nothing(scorer: importance_cli.Scorer, tmp_path: Path) -> None:
    # A missing clip: one line, the CLI's.
    with pytest.raises(importance_cli.ClipError) as missing:
        scorer.score(tmp_path / "none.mp4")
    assert "\n" not in str(missing.value) and str(missing.value).endswith("none.mp4: no such file or directory")
    # A broken model (NaN scores under the contract): refused as the CLI refuses it.
    code, message = cli_message(
        "score", "fixtures/clips/textured.mp4", *model_flags(MODELS / "broken/importance-nan.onnx")
    )
    broken = importance_cli.Scorer(MODELS / "broken/importance-nan.onnx", DETECTOR)
    with pytest.raises(importance_cli.ModelError) as nan:
        broken.score("fixtures/clips/textured.mp4")
    assert (str(nan.value), nan.value.exit_code) == (message, code)
    # An output folder that is a file: batch's own refusal, and the file is as it was.
    blocker = tmp_path / "results"
    blocker.write_text("mine\n")
    code, message = cli_message("batch", "fixtures/clips/textured.mp4", "--out", blocker / "out.jsonl", *model_flags())
    with pytest.raises(importance_cli.ImportanceError) as refused:
        importance_cli._native.BatchOutput(["fixtures/clips/textured.mp4"], str(blocker / "out.jsonl"))
    assert (str(refused.value), refused.value.exit_code) == (message, code)
    assert blocker.read_text() == "mine\n"
    assert sorted(os.listdir(tmp_path)) == ["results"]
    # The scorer still works after every one of them.
    assert scorer.score("fixtures/clips/textured.mp4")["objects"]


def test_expand_inputs_takes_the_clips_batch_takes(tmp_path: Path) -> None:
    out = tmp_path / "b.jsonl"
    run = cli("batch", "fixtures/clips", "--out", out, "--quiet", *model_flags())
    assert run.returncode == 1, run.stderr  # the fixture clips that fail on purpose
    batch_order = [json.loads(line)["clip"] for line in out.read_text().splitlines()]
    assert importance_cli.expand_inputs(["fixtures/clips"]) == batch_order
    code, message = cli_message("batch", "fixtures/none", "--out", tmp_path / "c.jsonl", *model_flags())
    with pytest.raises(importance_cli.UsageError) as missing:
        importance_cli.expand_inputs(["fixtures/none"])
    assert missing.value.exit_code == code == 2
    assert str(missing.value) == message
    assert message.startswith("usage: input: ") and message.endswith(" (see importance-cli batch --help)")
