"""The performance benchmark of scripts/bench.py: its inputs (720p clips, a 10-minute video and
paper-size random-weight models, prepared in .cache/bench/), the pipelines it times (PyTorch eager,
the reference pipeline's steps and command, importance-cli score, batch and bench-sessions, per
backend), the GEMM rate and the importance model's FLOPs, the OpenVINO agreement check, and the
Markdown report.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import onnx

from importance import onnx_export, synth
from importance.model import RANDOM_INIT_VERSION

REPO = Path(__file__).resolve().parents[2]
CACHE = REPO / ".cache" / "bench"
# The model cache of the warm-cache rows, emptied at the start of each.
MODEL_CACHE = CACHE / "model-cache"
BINARY = REPO / "target" / "release" / "importance-cli"
SCRIPTS = REPO / "scripts"
IMPORTANCE = CACHE / "importance-paper.onnx"
DETECTOR = CACHE / "detector-r50.onnx"
DETECTOR_MIN_SIZE = 512
# DETECTOR with fewer region proposals after the RPN's NMS (export.py proposals; torchvision's R50-FPN keeps 1000).
FEW_PROPOSALS = 300
DETECTOR_FEW = CACHE / f"detector-r50-p{FEW_PROPOSALS}.onnx"
LONG_VIDEO = CACHE / "long-720p-10min.mp4"
GNU_TIME = "/usr/bin/time"  # Debian package `time` (scripts/setup.sh installs it)
LONG_SECONDS = 600
# A keyframe every 2 s, as camera recordings have; seeking decodes at most one GOP before the window.
LONG_GOP = 60
SIZE = "1280x720"
# ffmpeg test sources of the 30-frame clips; the first is also the long video's and the 1-s clip's.
CLIP_SOURCES: dict[str, str] = {
    "testsrc2": f"testsrc2=size={SIZE}:rate=30",
    "mandelbrot": f"mandelbrot=size={SIZE}:rate=30",
    "life": f"life=size={SIZE}:rate=30:mold=10:ratio=0.3:random_seed=1",
    "cellauto": f"cellauto=size={SIZE}:rate=30:random_seed=1",
    "gradients": f"gradients=size={SIZE}:rate=30:seed=1",
    "sierpinski": f"sierpinski=size={SIZE}:rate=30:seed=1",
    "testsrc": f"testsrc=size={SIZE}:rate=30",
    # Sensor-like noise over moving content.
    "noisy": f"testsrc2=size={SIZE}:rate=30,noise=alls=12:allf=t",
}
STAGES = ("decode", "detect", "preprocess", "importance")
# The paper-size importance model's FLOPs per clip as first measured (the count from the graph is checked against it).
PAPER_GFLOP = 72.4
GEMM_SIZE = 2048
MODELS = ["--importance-model", str(IMPORTANCE), "--detector-model", str(DETECTOR)]
# The int8 copy of IMPORTANCE (export.py quantize), calibrated on synth.py clips made here.
IMPORTANCE_INT8 = CACHE / "importance-paper-int8.onnx"
SPREAD_CLIPS = 8  # clips of each kind for the random-init spread row
CALIBRATION = CACHE / "calibration"
CALIBRATION_CLIPS, CHECK_CLIPS = 32, 16
DEMO_INT8 = "fixtures/models/synth/importance-int8.onnx"


@dataclass(frozen=True)
class Variant:
    """One way of running the CLI: a label, the options that select it, a suffix for its rows' keys,
    and for int8 the importance models it runs instead of the float ones (paper-size, demo)."""

    label: str
    args: tuple[str, ...] = ()
    suffix: str = ""
    openvino: bool = False
    importance: Path | None = None
    demo_importance: str | None = None
    detector: Path | None = None

    def models(self) -> list[str]:
        """The paper-size model options of this variant."""
        return ["--importance-model", str(self.importance or IMPORTANCE), "--detector-model",
                str(self.detector or DETECTOR)]  # fmt: skip


ORT = Variant("ONNX Runtime")
OPENVINO_FP32 = Variant("OpenVINO fp32", ("--backend", "openvino", "--precision", "fp32"), "-ov32", openvino=True)
OPENVINO_BF16 = Variant("OpenVINO bf16", ("--backend", "openvino", "--precision", "bf16"), "-ov16", openvino=True)
OPENVINO_INT8 = Variant("OpenVINO int8 importance, fp32 detector", ("--backend", "openvino", "--precision", "int8"),
                        "-ov8", openvino=True, importance=IMPORTANCE_INT8, demo_importance=DEMO_INT8)  # fmt: skip
# Only rows (d) and (e): the option's speed (its AP cost is measured on trained models, docs/performance.md).
ORT_FEW_PROPOSALS = Variant(f"ONNX Runtime, detector with {FEW_PROPOSALS} RPN proposals", (),
                            f"-p{FEW_PROPOSALS}", detector=DETECTOR_FEW)  # fmt: skip
# Rows (d), (e) and the stream rows with the bundled road detector (issue 27) in place of the R50-FPN at 512.
ROAD_DETECTOR = REPO / "models" / "road" / "detector.onnx"
ORT_ROAD = Variant("ONNX Runtime, road detector YOLOX-Nano", (), "-road", detector=ROAD_DETECTOR)
# The whole road set (issue 28): the road detector and the clip-free boxes-only importance model, which
# reads no frames, so `stream` decodes each frame once and never packs a clip. The static one (the default
# until issue 34), which the independent Python road pipeline (g) reproduces.
ROAD_IMPORTANCE = REPO / "models" / "road" / "importance-static.onnx"
ORT_ROAD_SET = Variant("ONNX Runtime, road models (YOLOX-Nano, static boxes-only importance)", (), "-roadset",
                       importance=ROAD_IMPORTANCE, detector=ROAD_DETECTOR)  # fmt: skip
# The motion road model (issue 34, the default since): it reads each box's track (`tracks`), which `stream`'s
# tracker feeds it; row (s-roadmotion) runs it beside the static road set in one alternation.
ROAD_MOTION = REPO / "models" / "road" / "importance.onnx"
ORT_ROAD_MOTION = Variant("ONNX Runtime, road models with the motion importance model (tracks)", (), "-roadmotion",
                          importance=ROAD_MOTION, detector=ROAD_DETECTOR)  # fmt: skip
# Issue 34: the motion model's stream keeps at least this share of the static road set's frame rate.
MOTION_STREAM_RATIO = 0.9
# The real clip's own frame rate: the road set's stream row is real time at or above it.
STREAM_CLIP_FPS = 25.0
VARIANTS: list[Variant] = [ORT, OPENVINO_FP32, OPENVINO_BF16, OPENVINO_INT8, ORT_FEW_PROPOSALS, ORT_ROAD]
# The stream rows' video: a real one, 1280x720, 38 frames (23 windows at stride 1).
STREAM_CLIP = REPO / "fixtures" / "real" / "udacity-vehicle-detection" / "test_video.mp4"
# Rows (g): the real clips (two dashcam clips and the ego-lane cut of the first).
REAL_CLIPS = [STREAM_CLIP, REPO / "fixtures" / "real" / "udacity-lanelines" / "solidWhiteRight.mp4",
              REPO / "fixtures" / "real" / "derived" / "test_video_right_lane.mp4"]  # fmt: skip
OPENVINO_LIBS = REPO / ".openvino" / "lib"
# Clips and models of the bf16 agreement check: the demo models on the bundled synthetic clips.
AGREEMENT_CLIPS = [
    "fixtures/synth/crossing/clip_00001.mp4",
    "fixtures/synth/lead_and_crossing/clip_00000.mp4",
    "fixtures/synth/parked/clip_00000.mp4",
    "fixtures/clips/textured.mp4",
    "fixtures/clips/index.mp4",
]
AGREEMENT_PX = 2.0


class BenchError(RuntimeError):
    """A step of the benchmark failed."""


@dataclass
class Proc:
    wall_s: float
    peak_rss_kib: int
    stdout: str


@dataclass
class Row:
    """One line of the table: seconds per clip (median), stages (medians, seconds), peak RSS."""

    key: str
    label: str
    per_clip_s: float
    stages: dict[str, float] = field(default_factory=dict)
    peak_rss_kib: int | None = None
    note: str = ""


def log(text: str) -> None:
    print(f"bench.py: {text}", file=sys.stderr, flush=True)


def median(values: Sequence[float]) -> float:
    if not values:
        raise BenchError("no samples")
    return float(statistics.median(values))


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ORT_DYLIB_PATH", str(REPO / ".ort" / "lib" / "libonnxruntime.so"))
    # The default model cache of the rows that do not choose one: in .cache/bench, not the home folder.
    env["XDG_CACHE_HOME"] = str(CACHE / "xdg")
    return env


def measured(cmd: Sequence[str], stats: Path) -> list[str]:
    """`cmd` under GNU time, which writes the command's peak RSS (KiB) to `stats`.

    wait4's ru_maxrss of a child of this process would not do: Linux carries the parent's RSS
    high-water mark across fork and exec, so every child would report this (torch-sized) process.
    """
    return [GNU_TIME, "-f", "%M", "-o", str(stats), *cmd]


def peak_rss_kib(stats: Path) -> int:
    return int(stats.read_text().split()[-1])


def run(cmd: Sequence[str], env: dict[str, str] | None = None) -> Proc:
    """Run to completion; wall time and the command's own peak RSS."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "rss"
        started = time.perf_counter()
        proc = subprocess.run(measured(cmd, stats), stdout=out, stderr=err, cwd=REPO, env=env or environment())
        wall = time.perf_counter() - started
        if proc.returncode != 0:
            err.seek(0)
            tail = err.read().decode(errors="replace")[-3000:]
            raise BenchError(f"{' '.join(cmd)}: exit {proc.returncode}\n{tail}")
        out.seek(0)
        return Proc(wall, peak_rss_kib(stats), out.read().decode())


def run_watching(cmd: Sequence[str], output: Path) -> tuple[Proc, list[float]]:
    """Run, noting when each complete line appears in `output` (seconds after the start)."""
    with tempfile.TemporaryFile() as err, tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "rss"
        started = time.perf_counter()
        proc = subprocess.Popen(measured(cmd, stats), stdout=subprocess.DEVNULL, stderr=err, cwd=REPO,
                                env=environment())  # fmt: skip
        arrivals: list[float] = []
        while True:
            returncode = proc.poll()
            now = time.perf_counter() - started
            lines = output.read_bytes().count(b"\n") if output.exists() else 0
            arrivals.extend([now] * (lines - len(arrivals)))
            if returncode is not None:
                break
            time.sleep(0.005)
        if returncode != 0:
            err.seek(0)
            raise BenchError(f"{' '.join(cmd)}: exit {returncode}\n{err.read().decode(errors='replace')[-3000:]}")
        return Proc(time.perf_counter() - started, peak_rss_kib(stats), ""), arrivals


# --- inputs -------------------------------------------------------------------------------------


def ffmpeg(*args: str) -> None:
    subprocess.run(["ffmpeg", "-nostdin", "-v", "error", "-y", *args], check=True, cwd=REPO)


def clip_path(name: str) -> Path:
    return CACHE / f"{name}-720p.mp4"


def prepare_clips(count: int) -> list[Path]:
    """`count` distinct 30-frame 720p H.264 clips: libx264 defaults (as scripts/bench_batch.sh),
    capped at 8 Mbit/s like a dash camera's recording (noise-like sources would otherwise be
    tens of Mbit/s and measure the H.264 decoder rather than the pipeline)."""
    names = list(CLIP_SOURCES)
    if count > len(names):
        raise BenchError(f"at most {len(names)} distinct clips")
    paths = []
    for name in names[:count]:
        path = clip_path(name)
        if not path.exists():
            log(f"making {path.name}")
            tmp = path.with_suffix(".tmp.mp4")
            ffmpeg("-f", "lavfi", "-i", CLIP_SOURCES[name], "-frames:v", "30", "-c:v", "libx264",
                   "-maxrate", "8M", "-bufsize", "16M", "-pix_fmt", "yuv420p", str(tmp))  # fmt: skip
            tmp.replace(path)
        paths.append(path)
    return paths


def prepare_long_video() -> Path:
    """10 minutes of testsrc2 at 720p, 30 fps: ultrafast and 1 Mbit/s so that it is quick to make."""
    if not LONG_VIDEO.exists():
        log(f"making {LONG_VIDEO.name} (about a minute)")
        tmp = LONG_VIDEO.with_suffix(".tmp.mp4")
        ffmpeg("-f", "lavfi", "-i", CLIP_SOURCES["testsrc2"], "-t", str(LONG_SECONDS), "-c:v", "libx264",
               "-preset", "ultrafast", "-g", str(LONG_GOP), "-b:v", "1M", "-maxrate", "1M", "-bufsize", "2M",
               "-pix_fmt", "yuv420p", str(tmp))  # fmt: skip
        tmp.replace(LONG_VIDEO)
    return LONG_VIDEO


def model_metadata(model: Path) -> dict[str, object]:
    """A model's importance-cli metadata ({} without any)."""
    props = {entry.key: entry.value for entry in onnx.load(str(model), load_external_data=False).metadata_props}
    return json.loads(props.get(onnx_export.METADATA_KEY, "{}"))


def prepare_models() -> None:
    """Paper-size models with random weights (the names scripts/bench_batch.sh caches)."""
    exports = [
        (IMPORTANCE, ["importance", "--preset", "paper", "--random-init", "0"]),
        (DETECTOR, ["detector", "--arch", "maskrcnn_resnet50_fpn", "--weights", "random",
                    "--min-size", str(DETECTOR_MIN_SIZE)]),
    ]  # fmt: skip
    for path, args in exports:
        # Again when an older exporter (without later graph rewrites) or random init made it.
        meta = model_metadata(path) if path.exists() else {}
        current = meta.get("exporter_version") == onnx_export.EXPORTER_VERSION and (
            path != IMPORTANCE or meta.get("random_init_version", 1) == RANDOM_INIT_VERSION
        )
        if not current:
            log(f"exporting {path.name} (random weights; a minute or two)")
            run([sys.executable, str(SCRIPTS / "export.py"), *args, "--out", str(path)])
    made_from = model_metadata(DETECTOR_FEW).get("rpn_proposals_from") if DETECTOR_FEW.exists() else None
    if not isinstance(made_from, dict) or made_from.get("sha256") != onnx_export.sha256_of(DETECTOR):
        run([sys.executable, str(SCRIPTS / "export.py"), "proposals", "--model", str(DETECTOR), "--rpn-proposals",
             str(FEW_PROPOSALS), "--out", str(DETECTOR_FEW)])  # fmt: skip


def prepare_int8_model() -> None:
    """IMPORTANCE_INT8 from IMPORTANCE (again when IMPORTANCE changed), calibrated on synth.py clips."""
    if IMPORTANCE_INT8.exists():
        quantization = model_metadata(IMPORTANCE_INT8).get("quantization", {})
        if quantization.get("from_sha256") == onnx_export.sha256_of(IMPORTANCE):  # type: ignore[union-attr]
            return
    if not (CALIBRATION / "labels.jsonl").exists():
        log(f"making {CALIBRATION_CLIPS + CHECK_CLIPS} calibration clips (synth.py, a minute or two)")
        synth.generate(CALIBRATION, CALIBRATION_CLIPS + CHECK_CLIPS, seed=4242, scenario="mixed", fmt="mp4",
                       width=640, height=360, frames=30)  # fmt: skip
    # Random weights: the scores mean nothing, so neither does the check (the speed is what is measured).
    log(f"quantizing {IMPORTANCE.name} (export.py quantize)")
    run([sys.executable, str(SCRIPTS / "export.py"), "quantize", "--model", str(IMPORTANCE), "--clips",
         str(CALIBRATION), "--calibration-clips", str(CALIBRATION_CLIPS), "--check-clips", str(CHECK_CLIPS),
         "--tolerance", "1", "--out", str(IMPORTANCE_INT8)])  # fmt: skip


def build_binary(openvino: bool) -> None:
    """The release binary; with the OpenVINO backend when its libraries are installed."""
    features = ["--features", "openvino"] if openvino else []
    subprocess.run(["cargo", "build", "--release", "--quiet", *features], check=True, cwd=REPO)


# --- the pipelines ------------------------------------------------------------------------------


def stage_medians(timings: list[dict[str, float]]) -> dict[str, float]:
    """Median seconds of each stage over records' `timings_ms`."""
    return {stage: median([t[stage] for t in timings]) / 1e3 for stage in STAGES}


def bench_torch(clips: list[Path]) -> Row:
    cmd = [sys.executable, str(SCRIPTS / "torch_pipeline.py"), *map(str, clips), *MODELS,
           "--cache", str(CACHE), "--timings", "--warmup", "1"]  # fmt: skip
    proc = run(cmd)
    timings = [json.loads(line)["timings_ms"] for line in proc.stdout.splitlines()]
    return Row("a", "PyTorch eager (models loaded once)", median([t["total"] for t in timings]) / 1e3,
               stage_medians(timings), proc.peak_rss_kib)  # fmt: skip


def reference_worker(clips: list[str]) -> None:
    """(b): scripts/reference.py's steps, timed, with both sessions created once; one JSON line of
    milliseconds per clip (the first clip is scored once more first, as a warm-up)."""
    import numpy as np
    import onnxruntime as ort

    from importance import reference

    options = ort.SessionOptions()
    options.log_severity_level = 3
    importance = ort.InferenceSession(str(IMPORTANCE), options, providers=["CPUExecutionProvider"])
    detector = ort.InferenceSession(str(DETECTOR), options, providers=["CPUExecutionProvider"])
    imeta, dmeta = reference.read_metadata(importance), reference.read_metadata(detector)
    frames, height, width, slots = (int(imeta[k]) for k in ("frames", "height", "width", "proposals"))  # type: ignore[call-overload]
    hood = np.asarray(imeta["hood_box"], np.float32)
    threshold = float(dmeta.get("score_threshold", 0.5))  # type: ignore[arg-type]
    keep = {int(k) for k in dmeta["keep"]}  # type: ignore[union-attr]
    for i, clip in enumerate([clips[0], *clips]):
        t0 = time.perf_counter()
        window, _ = reference.read_window(Path(clip), frames, None, False)
        t1 = time.perf_counter()
        # reference.detect's steps, split so that its input conversion counts as preprocessing.
        rgb = window[-1].rgb
        image = np.ascontiguousarray((rgb.astype(np.float32) / 255.0).transpose(2, 0, 1))
        t2 = time.perf_counter()
        det_boxes, labels, scores = detector.run(["boxes", "labels", "scores"], {"image": image})
        chosen = [k for k in range(len(scores)) if int(labels[k]) in keep and float(scores[k]) >= threshold]
        chosen.sort(key=lambda k: -float(scores[k]))
        t3 = time.perf_counter()
        boxes = np.tile(hood, (1, slots, 1))
        frame_h, frame_w = rgb.shape[:2]
        for slot, k in enumerate(chosen[:slots]):
            x1, y1, x2, y2 = (float(v) for v in det_boxes[k])
            boxes[0, slot] = [min(max(v, 0.0), 1.0) for v in (x1 / frame_w, y1 / frame_h, x2 / frame_w, y2 / frame_h)]
        packed = np.stack([reference.resize_bilinear(f.rgb, height, width) for f in window])
        tensor = (packed / np.float32(127.5) - np.float32(1.0)).transpose(3, 0, 1, 2)[None].astype(np.float32)
        tensor = np.ascontiguousarray(tensor)
        t4 = time.perf_counter()
        importance.run(["scores"], {"clip": tensor, "boxes": boxes})
        t5 = time.perf_counter()
        if i == 0:
            continue
        ms = {"decode": t1 - t0, "preprocess": (t2 - t1) + (t4 - t3), "detect": t3 - t2, "importance": t5 - t4}
        ms = {k: v * 1e3 for k, v in ms.items()}
        ms["total"] = (t5 - t0) * 1e3
        print(json.dumps(ms), flush=True)


def bench_reference(clips: list[Path]) -> Row:
    proc = run([sys.executable, str(SCRIPTS / "bench.py"), "--reference-worker", *map(str, clips)])
    timings = [json.loads(line) for line in proc.stdout.splitlines()]
    return Row("b", "reference.py steps, sessions loaded once", median([t["total"] for t in timings]) / 1e3,
               stage_medians(timings), proc.peak_rss_kib)  # fmt: skip


def bench_reference_cli(clips: list[Path]) -> Row:
    procs = [run([sys.executable, str(SCRIPTS / "reference.py"), str(clip), *MODELS]) for clip in clips]
    return Row("b2", "reference.py, one process per clip", median([p.wall_s for p in procs]), {},
               max(p.peak_rss_kib for p in procs), "incl. model loading")  # fmt: skip


def bench_score(clips: list[Path], variant: Variant, warm: bool) -> Row:
    """One process per clip: with `warm`, every process finds the model cache (MODEL_CACHE) that
    an untimed first run filled; else `--no-cache`, so each builds its sessions afresh."""
    if warm:
        shutil.rmtree(MODEL_CACHE, ignore_errors=True)
        cache = ["--cache-dir", str(MODEL_CACHE)]
        run([str(BINARY), "score", str(clips[0]), *variant.models(), *cache, *variant.args])  # fills the cache
    else:
        cache = ["--no-cache"]
    procs = [run([str(BINARY), "score", str(clip), *variant.models(), "--timings", *cache, *variant.args])
             for clip in clips]  # fmt: skip
    timings = [json.loads(p.stdout)["timings_ms"] for p in procs]
    how = "warm model cache" if warm else "no model cache"
    label = f"importance-cli score, one process per clip ({variant.label}, {how})"
    return Row(("cw" if warm else "c") + variant.suffix, label, median([p.wall_s for p in procs]),
               stage_medians(timings), max(p.peak_rss_kib for p in procs), "incl. model loading")  # fmt: skip


def bench_batch(clips: list[Path], variant: Variant) -> Row:
    """Per clip: the median interval between consecutive records, so that model loading and the
    first clip (decoded before anything overlaps it) stay out; stages from those records too."""
    folder = Path(tempfile.mkdtemp(dir=CACHE, prefix="batch."))
    try:
        inputs = []
        for i, clip in enumerate(clips):
            link = folder / f"clip{i:03d}.mp4"  # natural order = this order
            link.symlink_to(clip)
            inputs.append(str(link))
        out = folder / "out.jsonl"
        cmd = [str(BINARY), "batch", *inputs, "--out", str(out), "--quiet", *variant.models(), "--timings",
               *variant.args]  # fmt: skip
        proc, arrivals = run_watching(cmd, out)
        records = [json.loads(line) for line in out.read_text().splitlines()]
        if len(records) != len(clips) or any("error" in r for r in records):
            raise BenchError(f"batch did not score every clip: {out}")
    finally:
        for path in sorted(folder.iterdir()):
            path.unlink()
        folder.rmdir()
    intervals = [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)]
    timings = [r["timings_ms"] for r in records[1:]]
    note = f"{len(intervals)} intervals; {proc.wall_s / len(clips):.3f} s/clip with loading"
    return Row("d" + variant.suffix, f"importance-cli batch ({variant.label})", median(intervals),
               stage_medians(timings), proc.peak_rss_kib, note)  # fmt: skip


def bench_road_pipelines(clips: list[Path], repeat: int) -> list[Row]:
    """(g) the independent Python road pipeline (scripts/road_pipeline.py: OpenCV, the raw YOLOX-Nano
    in onnxruntime, numpy decoding and NMS, the same importance model) and (g-batch) `importance-cli
    batch` with the road models, each one process over the real clips, model loading and the
    interpreter's start included; alternating, `repeat` runs each, seconds per clip (median)."""
    python_cmd = [sys.executable, str(SCRIPTS / "road_pipeline.py"), *map(str, clips)]
    python_runs: list[Proc] = []
    batch_runs: list[Proc] = []
    for _ in range(repeat):
        python_runs.append(run(python_cmd))
        with tempfile.TemporaryDirectory(dir=CACHE, prefix="road-batch.") as tmp:
            out = Path(tmp) / "out.jsonl"
            batch_runs.append(run([str(BINARY), "batch", *map(str, clips), "--out", str(out), "--quiet",
                                   *ORT_ROAD_SET.models()]))  # fmt: skip
            records = [json.loads(line) for line in out.read_text().splitlines()]
        if len(records) != len(clips) or any("error" in r for r in records):
            raise BenchError("batch did not score every real clip")
    names = ", ".join(c.name for c in clips)
    return [
        Row("g", "independent Python road pipeline, one process (OpenCV, onnxruntime, numpy)",
            median([p.wall_s for p in python_runs]) / len(clips), {}, max(p.peak_rss_kib for p in python_runs),
            f"{len(clips)} real clips ({names}); incl. model loading"),
        Row("g-batch", f"importance-cli batch ({ORT_ROAD_SET.label}), one process",
            median([p.wall_s for p in batch_runs]) / len(clips), {}, max(p.peak_rss_kib for p in batch_runs),
            "the same clips; incl. model loading"),
    ]  # fmt: skip


def bench_stream(clip: Path, variant: Variant) -> Row:
    """`stream --stride 1` (every window): per frame, the median interval between consecutive records, so that
    model loading and the first window's decoding stay out; stages from those records too."""
    with tempfile.TemporaryDirectory(dir=CACHE, prefix="stream.") as tmp:
        out = Path(tmp) / "out.jsonl"
        cmd = [str(BINARY), "stream", str(clip), "--stride", "1", "--out", str(out), *variant.models(), "--timings",
               *variant.args]  # fmt: skip
        proc, arrivals = run_watching(cmd, out)
        records = [json.loads(line) for line in out.read_text().splitlines()]
    intervals = [b - a for a, b in zip(arrivals, arrivals[1:], strict=False)]
    timings = [r["timings_ms"] for r in records[1:]]
    note = f"{clip.name}, {len(intervals)} intervals; {proc.wall_s:.1f} s in all"
    return Row("s" + variant.suffix, f"importance-cli stream, per frame ({variant.label})", median(intervals),
               stage_medians(timings), proc.peak_rss_kib, note)  # fmt: skip


def bench_motion_stream(clip: Path, repeat: int) -> list[Row]:
    """(s-roadmotion) `stream --stride 1` with tracking and the motion road model, and (s-roadstatic) the same
    with the static road set, alternating `repeat` runs each (static first), so both see the same machine; each
    row the median of its runs' per-frame medians (as `bench_stream`), its stages from the run nearest that
    median; the note also gives the median of the ratios of each pair of runs."""
    runs: dict[str, list[Row]] = {"static": [], "motion": []}
    for _ in range(repeat):
        runs["static"].append(bench_stream(clip, ORT_ROAD_SET))
        runs["motion"].append(bench_stream(clip, ORT_ROAD_MOTION))

    def middle(rows: list[Row]) -> Row:
        m = median([r.per_clip_s for r in rows])
        return min(rows, key=lambda r: abs(r.per_clip_s - m))

    static, motion = middle(runs["static"]), middle(runs["motion"])
    per_frame = {name: [f"{r.per_clip_s * 1e3:.1f}" for r in rows] for name, rows in runs.items()}
    # Each motion run against the static run just before it: a neighbour's load hits both alike.
    paired = median([s.per_clip_s / m.per_clip_s for s, m in zip(runs["static"], runs["motion"], strict=True)])
    return [
        Row("s-roadmotion", f"importance-cli stream, per frame ({ORT_ROAD_MOTION.label})", motion.per_clip_s,
            motion.stages, max(r.peak_rss_kib or 0 for r in runs["motion"]) or None,
            f"{clip.name}; median of {repeat} runs alternating with (s-roadstatic): ms/frame "
            f"{', '.join(per_frame['motion'])}; static ÷ motion per pair of runs, median {paired:.2f}"),
        Row("s-roadstatic", f"importance-cli stream, per frame ({ORT_ROAD_SET.label}; beside s-roadmotion)",
            static.per_clip_s, static.stages, max(r.peak_rss_kib or 0 for r in runs["static"]) or None,
            f"the same alternation: ms/frame {', '.join(per_frame['static'])}"),
    ]  # fmt: skip


def bench_sessions(clip: Path, repeat: int, variant: Variant) -> Row:
    proc = run([str(BINARY), "bench-sessions", str(clip), *variant.models(), "--repeat", str(repeat), *variant.args])
    times = json.loads(proc.stdout)
    detect, importance = median(times["detect_ms"]) / 1e3, median(times["importance_ms"]) / 1e3
    note = f"first runs {times['first_detect_ms'] / 1e3:.2f} + {times['first_importance_ms'] / 1e3:.2f} s"
    return Row("e" + variant.suffix, f"sessions alone, in Rust ({variant.label})", detect + importance,
               {"detect": detect, "importance": importance}, proc.peak_rss_kib, note)  # fmt: skip


GEMM_CODE = """
import sys, time
import numpy as np
import torch
threads, n = int(sys.argv[1]), int(sys.argv[2])
torch.set_num_threads(threads)
a = np.random.default_rng(0).standard_normal((n, n), dtype=np.float32)
b = np.random.default_rng(1).standard_normal((n, n), dtype=np.float32)
ta, tb = torch.from_numpy(a), torch.from_numpy(b)
def rate(f):
    f()
    best = float("inf")
    for _ in range(7):
        t = time.perf_counter(); f(); best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9
print(rate(lambda: a @ b), rate(lambda: ta @ tb))
"""


def ort_threads() -> int:
    """What ONNX Runtime's intra-op pool uses by default here: one thread per core."""
    return len(os.sched_getaffinity(0))


def bench_gemm(threads: int) -> dict[str, float]:
    """Best of 7 fp32 2048x2048 matmuls in numpy (OpenBLAS) and torch, on `threads` threads."""
    env = environment()
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[name] = str(threads)
    proc = run([sys.executable, "-c", GEMM_CODE, str(threads), str(GEMM_SIZE)], env)
    numpy_rate, torch_rate = (float(v) for v in proc.stdout.split())
    return {"numpy": numpy_rate, "torch": torch_rate}


def count_flops(path: Path, feeds: dict[str, object] | None = None) -> dict[str, float]:
    """FLOPs of the Conv, MatMul and Gemm nodes for one run (a multiply-add is 2).

    The I3D "SAME" padding is computed inside the graph, so ONNX shape inference cannot follow
    it; instead every operand of those nodes becomes a graph output, and one ONNX Runtime run
    (no graph optimisation) gives their actual shapes: on `feeds`, else on zero inputs (the
    importance model: a zero clip, every box the hood box)."""
    import numpy as np
    import onnx
    import onnxruntime as ort

    model = onnx.load(str(path))
    known = {init.name: list(init.dims) for init in model.graph.initializer}
    counted = [n for n in model.graph.node if n.op_type in ("Conv", "MatMul", "Gemm")]
    wanted = sorted({name for n in counted for name in [*n.input[:2], n.output[0]] if name not in known})
    present = {o.name for o in model.graph.output}
    for name in wanted:
        if name not in present:
            model.graph.output.append(onnx.ValueInfoProto(name=name))
    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    if feeds is None:
        feeds = {}
        for tensor in session.get_inputs():
            shape = [d if isinstance(d, int) else 1 for d in tensor.shape]
            feeds[tensor.name] = np.zeros(shape, np.float32)
        if "boxes" in feeds:
            feeds["boxes"][...] = [0.07, 0.91, 0.97, 1.0]  # type: ignore[index]
    shapes = dict(known)
    shapes.update({name: list(value.shape) for name, value in zip(wanted, session.run(wanted, feeds), strict=True)})
    totals = {"Conv": 0.0, "MatMul": 0.0, "Gemm": 0.0}
    for node in counted:
        out, a, b = (shapes[name] for name in (node.output[0], node.input[0], node.input[1]))
        if node.op_type == "Conv":
            totals["Conv"] += 2.0 * float(np.prod(out)) * float(np.prod(b[1:]))  # weight [Cout, Cin/g, k...]
        elif node.op_type == "MatMul":
            totals["MatMul"] += 2.0 * float(np.prod(out)) * a[-1]
        else:
            trans_a = any(att.name == "transA" and att.i for att in node.attribute)
            totals["Gemm"] += 2.0 * float(np.prod(out)) * (a[0] if trans_a else a[-1])
    return totals


def detector_flops(clip: Path) -> dict[str, float]:
    """The detector's FLOPs on the last frame of `clip` (its input image as the CLI makes it)."""
    import numpy as np

    from importance import reference

    window, _ = reference.read_window(clip, 1, None, pad_short=False)
    image = (window[-1].rgb.astype(np.float32) / 255.0).transpose(2, 0, 1)
    return count_flops(DETECTOR, {"image": np.ascontiguousarray(image)})


def random_init_spread(model: Path) -> dict[str, object]:
    """The paper-size --random-init model's score standard deviation across 40 random boxes, on
    SPREAD_CLIPS clips of uniform noise in [-1, 1] (the model's whole input range) and as many
    smooth ones: min and median over the clips. A model whose scores saturate gives ~1e-6."""
    import numpy as np
    import onnxruntime as ort

    from importance import model as importance_model

    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    smooth, boxes = importance_model.synthetic_inputs(importance_model.PRESETS["paper"], batch=SPREAD_CLIPS, seed=2024)
    noise = np.random.default_rng(2025).uniform(-1, 1, smooth.shape).astype(np.float32)
    result: dict[str, object] = {"version": model_metadata(model).get("random_init_version", 1)}
    for name, clips in (("uniform", noise), ("smooth", smooth.numpy())):
        spreads = [float(session.run(["scores"], {"clip": clip[None], "boxes": box[None]})[0].std())
                   for clip, box in zip(clips, boxes.numpy(), strict=True)]  # fmt: skip
        result[name] = {"min": min(spreads), "median": median(spreads)}
    return result


def bench_long(clip: Path, long: Path, repeat: int, variant: Variant) -> dict[str, float]:
    """`score` on the last window of the long video and on a 1-second clip, alternating."""
    short_s, long_s, short_decode, long_decode = [], [], [], []
    for _ in range(repeat):
        for path, walls, decodes in ((clip, short_s, short_decode), (long, long_s, long_decode)):
            proc = run([str(BINARY), "score", str(path), *variant.models(), "--timings", *variant.args])
            walls.append(proc.wall_s)
            decodes.append(json.loads(proc.stdout)["timings_ms"]["decode"] / 1e3)
    return {"short_s": median(short_s), "long_s": median(long_s),
            "short_decode_s": median(short_decode), "long_decode_s": median(long_decode)}  # fmt: skip


def matched_pairs(ours: list[dict], theirs: list[dict], tolerance_px: float) -> list[tuple[dict, dict]]:
    """Objects of two outputs paired one to one: same label, every box edge within tolerance (greedy,
    nearest first)."""
    candidates = sorted(
        (max(abs(a - b) for a, b in zip(o["box"], t["box"], strict=True)), i, j)
        for i, o in enumerate(ours)
        for j, t in enumerate(theirs)
        if o["label"] == t["label"]
    )
    used_o: set[int] = set()
    used_t: set[int] = set()
    pairs = []
    for distance, i, j in candidates:
        if distance <= tolerance_px and i not in used_o and j not in used_t:
            used_o.add(i)
            used_t.add(j)
            pairs.append((ours[i], theirs[j]))
    return pairs


def bench_agreement(variant: Variant, paper_clip: Path) -> dict[str, object]:
    """What `variant` changes against ONNX Runtime fp32: on the bundled demo models and clips, the
    share of boxes matched within 2 px and the largest importance difference over matched boxes;
    on the paper-size importance model, the largest difference on one fixed set of 12 boxes (the
    random-weight R50 finds no road objects to compare)."""
    matched = total = 0
    worst = 0.0
    for clip in AGREEMENT_CLIPS:
        base = json.loads(run([str(BINARY), "score", clip]).stdout)["objects"]
        demo = ["--importance-model", variant.demo_importance] if variant.demo_importance else []
        other = json.loads(run([str(BINARY), "score", clip, *demo, *variant.args]).stdout)["objects"]
        pairs = matched_pairs(base, other, AGREEMENT_PX)
        matched += 2 * len(pairs)
        total += len(base) + len(other)
        worst = max([worst, *(abs(a["importance"] - b["importance"]) for a, b in pairs)])
    boxes = [{"box": [80.0 * i, 200.0 + 10 * (i % 3), 80.0 * i + 120, 420.0 + 15 * (i % 4)], "label": "car",
              "score": 0.9} for i in range(12)]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        proposals = Path(tmp) / "boxes.json"
        proposals.write_text(json.dumps(boxes))
        fixed = ["score", str(paper_clip), "--proposals", str(proposals)]
        base = json.loads(run([str(BINARY), *fixed, "--importance-model", str(IMPORTANCE)]).stdout)["objects"]
        paper = str(variant.importance or IMPORTANCE)
        other = json.loads(run([str(BINARY), *fixed, "--importance-model", paper, *variant.args]).stdout)["objects"]
    paper_worst = max(abs(a["importance"] - b["importance"]) for a, b in zip(base, other, strict=True))
    return {"label": variant.label, "matched": matched, "total": total, "worst": worst, "paper_worst": paper_worst,
            "paper_clip": paper_clip.name}  # fmt: skip


# --- the report ---------------------------------------------------------------------------------


def fmt_s(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def table(rows: list[Row], base_a: Row | None, base_e: Row | None) -> str:
    head = ["", "pipeline", "s/clip", *STAGES, "÷ (a)", "÷ (e)", "peak RSS MiB", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---", "---", *["---:"] * 8, "---"]) + "|"]
    for row in rows:
        cells = [
            f"({row.key})",
            row.label,
            fmt_s(row.per_clip_s),
            *(fmt_s(row.stages.get(s)) for s in STAGES),
            f"{row.per_clip_s / base_a.per_clip_s:.2f}" if base_a else "–",
            f"{row.per_clip_s / base_e.per_clip_s:.2f}" if base_e else "–",
            f"{row.peak_rss_kib / 1024:.0f}" if row.peak_rss_kib else "–",
            row.note,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def machine() -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())  # fmt: skip
    import onnxruntime
    import torch

    return (f"{len(os.sched_getaffinity(0))} CPUs ({cpu}), Python {platform.python_version()}, "
            f"onnxruntime {onnxruntime.__version__} (Python; the CLI loads the same 1.32.0 library), "
            f"torch {torch.__version__}")  # fmt: skip


def report(results: dict[str, object]) -> str:
    rows: list[Row] = results["rows"]  # type: ignore[assignment]
    by_key = {row.key: row for row in rows}
    base_a, base_e = by_key.get("a"), by_key.get("e")
    out = [
        f"Measured {results['date']} on {results['machine']}; load average before the run "
        f"{results['load_before']}, after {results['load_after']}.",
        f"Command: `{results['command']}` ({results['repeat']} clips per pipeline, {results['wall_min']:.1f} min).",
        "",
        "Seconds per clip (median) and per stage (medians, seconds), 720p H.264 clips of 30 frames, paper-size models "
        f"with random weights (importance: 16×200×320, N = 40; detector: Mask R-CNN R50-FPN box-only, min size "
        f"{DETECTOR_MIN_SIZE}). ÷ (a) and ÷ (e): time per clip divided by that of (a) and (e).",
        "",
        table(rows, base_a, base_e),
        "",
    ]
    gemm: dict[str, float] | None = results.get("gemm")  # type: ignore[assignment]
    flops: dict[str, float] | None = results.get("flops")  # type: ignore[assignment]
    if gemm and flops:
        rate = max(gemm.values())
        total = sum(flops.values())
        floor = total / (rate * 1e9)
        runs = results.get("gemm_runs", [])
        spread = ", ".join(f"{r['numpy']:.0f}/{r['torch']:.0f}" for r in runs)  # type: ignore[index, union-attr]
        out.append(
            f"(f) fp32 GEMM {GEMM_SIZE}², {results['threads']} threads (ONNX Runtime's default intra-op pool here), "
            f"best of the runs before and after the rest (numpy/torch: {spread} GFLOP/s): numpy "
            f"{gemm['numpy']:.0f}, torch {gemm['torch']:.0f} GFLOP/s; the floor below uses the higher."
        )
        out.append(
            f"Importance model: {total / 1e9:.1f} GFLOP per clip counted from the ONNX graph (Conv "
            f"{flops['Conv'] / 1e9:.1f}, MatMul {flops['MatMul'] / 1e9:.2f}, Gemm {flops['Gemm'] / 1e9:.2f}; "
            f"expected {PAPER_GFLOP}), fp32 floor {floor:.3f} s."
        )
        for key in ("d", "e", "a", "b"):
            row = by_key.get(key)
            if row and "importance" in row.stages:
                share = floor / row.stages["importance"]
                out.append(f"- ({key}) importance {row.stages['importance']:.3f} s = {share:.0%} of the floor")
        detector: dict[str, float] | None = results.get("detector_flops")  # type: ignore[assignment]
        if detector:
            det_total = sum(detector.values())
            det_floor = det_total / (rate * 1e9)
            out.append(
                f"Detector: {det_total / 1e9:.1f} GFLOP on the first benchmark clip's last frame, counted the same way "
                f"(Conv {detector['Conv'] / 1e9:.1f}, MatMul {detector['MatMul'] / 1e9:.2f}, Gemm "
                f"{detector['Gemm'] / 1e9:.2f}), fp32 floor {det_floor:.3f} s."
            )
            for key in ("d", "e"):
                row = by_key.get(key)
                if row and "detect" in row.stages:
                    share = det_floor / row.stages["detect"]
                    out.append(f"- ({key}) detect {row.stages['detect']:.3f} s = {share:.0%} of the floor")
        out.append("")
    spread: dict[str, dict[str, float]] | None = results.get("spread")  # type: ignore[assignment]
    if spread:
        out.append(
            f"Paper-size `--random-init` (version {spread['version']}): the scores' standard deviation across 40 "
            f"random boxes on {SPREAD_CLIPS} clips of uniform noise, min {spread['uniform']['min']:.3f}, median "
            f"{spread['uniform']['median']:.3f} (target ≥ 0.01); on {SPREAD_CLIPS} smooth random clips, min "
            f"{spread['smooth']['min']:.3f}, median {spread['smooth']['median']:.3f}."
        )
        out.append("")
    long: dict[str, float] | None = results.get("long")  # type: ignore[assignment]
    if long:
        out.append(
            f"Last window of a {LONG_SECONDS // 60}-minute 720p video (GOP {LONG_GOP}) against a 1-second clip, "
            f"`score` end to end: {long['long_s']:.3f} s vs {long['short_s']:.3f} s = "
            f"{long['long_s'] / long['short_s']:.2f}× (decode {long['long_decode_s']:.3f} s vs "
            f"{long['short_decode_s']:.3f} s)."
        )
        out.append("")
    d = by_key.get("d")
    checks = []
    if d and base_e:
        checks.append(f"batch ÷ (e) = {d.per_clip_s / base_e.per_clip_s:.2f} (target ≤ 1.10)")
    if d and base_a:
        checks.append(f"(a) ÷ batch = {base_a.per_clip_s / d.per_clip_s:.2f} (target ≥ 1.6)")
    if d and "b" in by_key:
        checks.append(f"(b) ÷ batch = {by_key['b'].per_clip_s / d.per_clip_s:.2f} (target ≥ 1.1)")
    if long:
        checks.append(f"10-minute last window ÷ 1-s clip = {long['long_s'] / long['short_s']:.2f} (target ≤ 1.2)")
    long_road: dict[str, float] | None = results.get("long_road")  # type: ignore[assignment]
    if long_road:
        checks.append(f"road set (clip-free, one frame decoded): 10-minute video ÷ 1-s clip = "
                      f"{long_road['long_s'] / long_road['short_s']:.2f} (target ≤ 1.2; decode "
                      f"{long_road['long_decode_s']:.3f} s vs {long_road['short_decode_s']:.3f} s)")  # fmt: skip
    python_road, batch_road = by_key.get("g"), by_key.get("g-batch")
    if python_road and batch_road:
        ratio = python_road.per_clip_s / batch_road.per_clip_s
        checks.append(f"the real clips, independent Python road pipeline (g) ÷ importance-cli batch (g-batch), "
                      f"model loading included = {ratio:.2f} (target ≥ 3)")  # fmt: skip
    road_stream = by_key.get("s-roadset")
    if road_stream:
        stages = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in road_stream.stages.items() if k != "total")
        checks.append(f"stream with the road models, every frame of the 720p real clip: "
                      f"{1 / road_stream.per_clip_s:.1f} frames/s (target ≥ {STREAM_CLIP_FPS:.0f}, the clip's own "
                      f"rate; per frame {stages})")  # fmt: skip
    motion_stream, static_stream = by_key.get("s-roadmotion"), by_key.get("s-roadstatic")
    if motion_stream and static_stream:
        ratio = static_stream.per_clip_s / motion_stream.per_clip_s
        checks.append(f"stream with tracking and the motion road model, every frame of the 720p real clip: "
                      f"{1 / motion_stream.per_clip_s:.1f} frames/s (target ≥ {STREAM_CLIP_FPS:.0f}), "
                      f"{ratio:.2f}× the static road set's {1 / static_stream.per_clip_s:.1f} frames/s in the same "
                      f"run (target ≥ {MOTION_STREAM_RATIO})")  # fmt: skip
    if "c" in by_key and by_key["c"].peak_rss_kib:
        checks.append(f"score peak RSS = {by_key['c'].peak_rss_kib / 1024**2:.2f} GiB (target ≤ 1.5)")
    if gemm and flops and d:
        share = sum(flops.values()) / (max(gemm.values()) * 1e9) / d.stages["importance"]
        checks.append(f"importance in the CLI = {share:.0%} of the fp32 floor (target ≥ 55%)")
    if checks:
        out.append("Performance targets of the CLI with ONNX Runtime: " + "; ".join(checks) + ".")
        out.append("")
    checks = []
    for suffix, goal, name in (("-ov32", 1.3, "OpenVINO fp32"), ("-ov16", 3.0, "OpenVINO bf16")):
        for key in ("e", "d"):
            base, other = by_key.get(key), by_key.get(key + suffix)
            if base and other and "importance" in base.stages and "importance" in other.stages:
                ratio = base.stages["importance"] / other.stages["importance"]
                checks.append(f"({key}) importance ONNX Runtime ÷ {name} = {ratio:.2f} (target ≥ {goal})")
    for suffix, name in (("-ov32", "OpenVINO fp32"), ("-ov16", "OpenVINO bf16")):
        for key in ("d", "c"):
            base, other = by_key.get(key), by_key.get(key + suffix)
            if base and other:
                ratio = base.per_clip_s / other.per_clip_s
                checks.append(f"({key}) end to end ONNX Runtime ÷ {name} = {ratio:.2f} (target ≥ 1.5)")
    if checks:
        out.append("Performance targets of the OpenVINO backend: " + "; ".join(checks) + ".")
        out.append("")
    checks = []
    for key in ("e", "d"):
        bf16, int8 = by_key.get(key + "-ov16"), by_key.get(key + "-ov8")
        if bf16 and int8 and "importance" in bf16.stages and "importance" in int8.stages:
            ratio = bf16.stages["importance"] / int8.stages["importance"]
            checks.append(f"({key}) importance OpenVINO bf16 ÷ int8 = {ratio:.2f} (target ≥ 1.5)")
    if checks:
        out.append("int8 (issue 17): " + "; ".join(checks) + ".")
        out.append("")
    checks = []
    for key in ("e", "d"):
        full, few = by_key.get(key), by_key.get(f"{key}-p{FEW_PROPOSALS}")
        if full and few and "detect" in full.stages and "detect" in few.stages:
            ratio = full.stages["detect"] / few.stages["detect"]
            checks.append(f"({key}) detect, 1000 ÷ {FEW_PROPOSALS} RPN proposals = {ratio:.2f}")
    if checks:
        out.append("Detector in ONNX Runtime fp32 (issue 17; target ≥ 1.3 with the same detections, or an option "
                   "with its AP cost): " + "; ".join(checks) + f". {FEW_PROPOSALS} proposals change the detections "
                   "(`export.py proposals`; their AP cost on synthetic test clips: docs/performance.md).")  # fmt: skip
        out.append("")
    checks = []
    for key, what in (("d", "batch per clip"), ("s", "stream per frame")):
        r50, road = by_key.get(key), by_key.get(f"{key}-road")
        if r50 and road:
            checks.append(f"{what}, R50-FPN ÷ road detector = {r50.per_clip_s / road.per_clip_s:.2f} (detect "
                          f"{r50.stages['detect']:.3f} s ÷ {road.stages['detect']:.3f} s)")  # fmt: skip
    if checks:
        out.append("Road detector (issue 27; target: batch ≥ 3× faster per clip than with the R50-FPN at min size "
                   f"{DETECTOR_MIN_SIZE}, same importance model; stream on the real {STREAM_CLIP.name}): "
                   + "; ".join(checks) + ".")  # fmt: skip
        out.append("")
    checks = []
    ort_warm, ov_warm = by_key.get("cw"), by_key.get("cw-ov16")
    if ov_warm and ort_warm:
        checks.append(f"OpenVINO bf16 score, warm cache ÷ ONNX Runtime score, warm cache = "
                      f"{ov_warm.per_clip_s / ort_warm.per_clip_s:.2f} (target ≤ 0.6)")  # fmt: skip
    if ov_warm and "c" in by_key:
        checks.append(f"OpenVINO bf16 score, warm cache ÷ ONNX Runtime score, no cache = "
                      f"{ov_warm.per_clip_s / by_key['c'].per_clip_s:.2f}")  # fmt: skip
    if ort_warm and d:
        ratio = ort_warm.per_clip_s / d.per_clip_s
        checks.append(f"ONNX Runtime score, warm cache ÷ batch = {ratio:.2f} (target ≤ 1.4)")
    if "c" in by_key and d:
        checks.append(f"ONNX Runtime score, no cache ÷ batch = {by_key['c'].per_clip_s / d.per_clip_s:.2f}")
    for suffix in ("", "-ov32", "-ov16"):
        cold, warm = by_key.get("c" + suffix), by_key.get("cw" + suffix)
        if cold and warm:
            checks.append(f"(c{suffix}) ÷ (cw{suffix}) = {cold.per_clip_s / warm.per_clip_s:.2f}")
    if checks:
        out.append("Start-up (issue 17; the model cache is `score`'s default): " + "; ".join(checks) + ".")
        out.append("")
    for agreement in results.get("agreement", []):  # type: ignore[union-attr]
        share = agreement["matched"] / max(agreement["total"], 1)
        out.append(
            f"{agreement['label']} against ONNX Runtime fp32: on the bundled demo models and {len(AGREEMENT_CLIPS)} "
            f"bundled clips, {agreement['matched']} of {agreement['total']} boxes ({share:.0%}) matched within "
            f"{AGREEMENT_PX:.0f} px (same label), largest importance difference over matched boxes "
            f"{agreement['worst']:.2e}; paper-size importance model (random weights) on 12 fixed boxes of the first "
            f"benchmark clip, {agreement['paper_clip']}: largest difference {agreement['paper_worst']:.2e}."
        )
    if results.get("agreement"):
        out.append("")
    if results.get("parity"):
        out.append(f"Same models in torch and ONNX: {results['parity']}.")
        out.append("")
    return "\n".join(out)


DOC_HEADER = """# Benchmarks

Written by `scripts/bench.py` (see [Performance](performance.md)); regenerate rather than edit. (a) is
`scripts/torch_pipeline.py`, the same models rebuilt in PyTorch from the ONNX files' metadata; (b) runs
the functions of `scripts/importance/reference.py` step by step with both sessions loaded once; (c) and
(b2) are one process per clip, model loading included; (d) is the median interval between consecutive
records of one `batch` run (model loading and the first clip left out); (e) is `importance-cli
bench-sessions`: the two sessions alone on inputs prepared once. Stages: decode (demux, decode, RGB),
detect (the detector's session), preprocess (resize and pack the clip, the detector's input image),
importance (its session); in (d) decoding and preprocessing run on decode workers beside inference.

"""


# --- main ---------------------------------------------------------------------------------------


def load_average() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def measure(repeat: int, only: set[str], quick: bool, no_openvino: bool) -> dict[str, object]:
    """Prepare the inputs and run the steps named in `only` (`repeat` clips per pipeline), logging
    each; returns the results for `report`, less the run's date, machine, load and command."""
    CACHE.mkdir(parents=True, exist_ok=True)
    openvino = (OPENVINO_LIBS / "libopenvino_c.so").exists() and not no_openvino
    if not openvino:
        log("OpenVINO rows skipped (" + ("--no-openvino" if no_openvino else
            f"no {OPENVINO_LIBS}/libopenvino_c.so: run scripts/fetch_openvino.sh") + ")")  # fmt: skip
    build_binary(openvino)
    prepare_models()
    if openvino:
        prepare_int8_model()
    # (d) gets one clip more: its first record only starts the intervals.
    clips = prepare_clips(min(repeat + 1, len(CLIP_SOURCES)))
    samples = clips[:repeat]
    long = prepare_long_video() if "long" in only and (not quick or LONG_VIDEO.exists()) else None
    results: dict[str, object] = {"rows": [], "repeat": repeat, "threads": ort_threads()}
    rows: list[Row] = results["rows"]  # type: ignore[assignment]
    agreements: list[dict[str, object]] = []
    results["agreement"] = agreements
    # The GEMM rate before and after everything else: a neighbour that starts or stops
    # mid-run shows up as a difference between the two.
    gemm_runs: list[dict[str, float]] = []
    steps: list[tuple[str, Callable[[], object]]] = [("f", lambda: gemm_runs.append(bench_gemm(ort_threads())))]
    if "a" in only:
        steps.append(("a", lambda: rows.append(bench_torch(samples))))
    if "b" in only:
        steps.append(("b", lambda: rows.append(bench_reference(samples))))
    if "b2" in only:
        steps.append(("b2", lambda: rows.append(bench_reference_cli(samples))))
    for variant in VARIANTS:
        if variant.openvino and not openvino:
            continue
        if "c" in only and variant.detector is None:
            steps.append(("c", lambda v=variant: rows.append(bench_score(samples, v, warm=False))))
            steps.append(("cw", lambda v=variant: rows.append(bench_score(samples, v, warm=True))))
        if "d" in only:
            steps.append(("d", lambda v=variant: rows.append(bench_batch(clips, v))))
        if "road" in only and variant in (ORT, ORT_ROAD):
            steps.append(("stream", lambda v=variant: rows.append(bench_stream(STREAM_CLIP, v))))
        if "motion" in only and variant == ORT_ROAD:
            steps.append(("motion", lambda: rows.extend(bench_motion_stream(STREAM_CLIP, max(repeat, 7)))))
        if "road" in only and variant == ORT_ROAD:
            steps.append(("stream", lambda: rows.append(bench_stream(STREAM_CLIP, ORT_ROAD_SET))))
            steps.append(("g", lambda: rows.extend(bench_road_pipelines(REAL_CLIPS, max(repeat, 3)))))
        if "e" in only:
            steps.append(("e", lambda v=variant: rows.append(bench_sessions(samples[0], repeat, v))))
        if long is not None and variant == ORT:
            steps.append(("long", lambda v=variant: results.update(long=bench_long(samples[0], long, repeat, v))))
            if "road" in only:
                steps.append(("long-road", lambda: results.update(
                    long_road=bench_long(samples[0], long, repeat, ORT_ROAD_SET))))  # fmt: skip
        if variant.openvino and "agreement" in only:
            steps.append(("agreement", lambda v=variant: agreements.append(bench_agreement(v, samples[0]))))
    steps.append(("f", lambda: gemm_runs.append(bench_gemm(ort_threads()))))
    steps.append(("flops", lambda: results.update(flops=count_flops(IMPORTANCE))))
    steps.append(("detector flops", lambda: results.update(detector_flops=detector_flops(samples[0]))))
    steps.append(("spread", lambda: results.update(spread=random_init_spread(IMPORTANCE))))
    if "a" in only:
        check = [sys.executable, str(SCRIPTS / "torch_pipeline.py"), str(samples[0]), *MODELS,
                 "--cache", str(CACHE), "--check"]  # fmt: skip
        steps.append(("parity", lambda: results.update(parity=run_check(check))))
    for name, step in steps:
        log(f"({name}) ...")
        t = time.perf_counter()
        step()
        log(f"({name}) done in {time.perf_counter() - t:.0f} s")
    results["gemm"] = {lib: max(run[lib] for run in gemm_runs) for lib in gemm_runs[0]}
    results["gemm_runs"] = gemm_runs
    return results


def run_check(cmd: list[str]) -> str:
    """torch_pipeline.py --check's verdict (it reports on stderr)."""
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=environment(), check=False)
    if done.returncode != 0:
        raise BenchError(f"{' '.join(cmd)}: exit {done.returncode}\n{done.stderr[-3000:]}")
    return done.stderr.strip().splitlines()[-1].split(": ", 2)[-1]
