"""Benchmark of the Python bindings and the Ray runner against the CLI, side by side in one run
(issue 29's targets), as a Markdown table on stdout.

- `Scorer.score` in a loop (models loaded once) against `importance-cli score` in a loop (one
  process per clip, as a Python program would call it), and against `importance-cli batch
  --jobs 1` (models loaded once too) on the same clips: per-clip time and ratio (target ≤ 1.05).
- `python -m importance_cli.ray score-dataset --workers 2` (a local Ray instance) against
  `importance-cli batch --jobs 2` on the same clips: clips/s end to end, and Ray's without its
  start (Ray and the workers' models), ratio (target ≥ 0.9).

Every run uses `--threads 1` per session (two workers on two cores; and the same scores in both).
The repeats alternate the contenders, and each figure is the median of its repeats.

    .venv/bin/python scripts/bench_python.py [--models tiny|synth] [--clips 48] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI = ROOT / "target" / "release" / "importance-cli"
MODEL_SETS = {
    "tiny": (ROOT / "fixtures/models/importance-tiny.onnx", ROOT / "fixtures/models/detector-tiny.onnx"),
    "synth": (ROOT / "fixtures/models/synth/importance.onnx", ROOT / "fixtures/models/synth/detector.onnx"),
}
SOURCES = ["textured.mp4", "index.mp4", "textured.mkv", "index.mkv"]


def make_clips(folder: Path, n: int) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    clips = []
    for i in range(n):
        source = ROOT / "fixtures/clips" / SOURCES[i % len(SOURCES)]
        clip = folder / f"clip{i:03d}{source.suffix}"
        shutil.copy(source, clip)
        clips.append(str(clip))
    return clips


def timed(args: list[str], env: dict[str, str]) -> tuple[float, str]:
    start = time.perf_counter()
    run = subprocess.run(args, env=env, capture_output=True, text=True, timeout=900)
    elapsed = time.perf_counter() - start
    if run.returncode != 0:
        sys.exit(f"bench_python: {' '.join(args[:3])} failed ({run.returncode}): {run.stderr.strip()[-400:]}")
    return elapsed, run.stderr


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", choices=sorted(MODEL_SETS), default="tiny")
    p.add_argument("--clips", type=int, default=48, help="clips for the batch/Ray rows (default 48)")
    p.add_argument("--loop-clips", type=int, default=8, help="clips for the score-loop rows (default 8)")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)

    import importance_cli

    importance, detector = MODEL_SETS[args.models]
    flags = ["--importance-model", str(importance), "--detector-model", str(detector), "--threads", "1"]
    env = {
        **os.environ,
        "ORT_DYLIB_PATH": os.environ.get("ORT_DYLIB_PATH", str(ROOT / ".ort/lib/libonnxruntime.so")),
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    os.environ.update(env)
    work = Path(tempfile.mkdtemp(prefix="bench-python-"))
    try:
        clips = make_clips(work / "clips", args.clips)
        loop = clips[: args.loop_clips]
        start = time.perf_counter()
        scorer = importance_cli.Scorer(importance, detector, threads=1)
        load_s = time.perf_counter() - start
        for clip in loop[:2]:
            scorer.score(clip)  # warm-up, as the CLI's later runs find the model cache warm
            subprocess.run([str(CLI), "score", clip, *flags], env=env, capture_output=True, check=True)

        api, cli, batch1, batch2, ray_all, ray_run = [], [], [], [], [], []
        for r in range(args.repeats):
            start = time.perf_counter()
            for clip in loop:
                scorer.score(clip)
            api.append((time.perf_counter() - start) / len(loop))
            start = time.perf_counter()
            for clip in loop:
                timed([str(CLI), "score", clip, *flags], env)
            cli.append((time.perf_counter() - start) / len(loop))
            out = work / f"b1-{r}.jsonl"
            elapsed, _ = timed([str(CLI), "batch", *loop, "--out", str(out), "--jobs", "1", "--quiet", *flags], env)
            batch1.append(elapsed / len(loop))

            out = work / f"b2-{r}.jsonl"
            elapsed, _ = timed([str(CLI), "batch", *clips, "--out", str(out), "--jobs", "2", "--quiet", *flags], env)
            batch2.append(len(clips) / elapsed)
            ray_out = work / f"ray-{r}.jsonl"
            module = ["-m", "importance_cli.ray", "score-dataset"]
            command = [sys.executable, *module, *clips, "--out", str(ray_out), "--workers", "2", *flags]
            elapsed, log = timed(command, env)
            rate = re.search(r"\(([0-9.]+) clips/s once the workers were ready\)", log)
            if rate is None:
                sys.exit(f"bench_python: no rate in Ray's summary: {log.strip()[-300:]}")
            ray_all.append(len(clips) / elapsed)
            ray_run.append(float(rate.group(1)))
            if sorted(ray_out.read_text().splitlines()) != sorted(out.read_text().splitlines()):
                shutil.copy(ray_out, "/tmp/bench-ray.jsonl")
                shutil.copy(out, "/tmp/bench-batch.jsonl")
                sys.exit(
                    "bench_python: the Ray output differs from batch's (/tmp/bench-ray.jsonl, /tmp/bench-batch.jsonl)"
                )

        med = statistics.median
        rows = [
            ("`Scorer.score` in a loop, per clip", f"{med(api) * 1e3:.1f} ms", "", ""),
            (
                "`importance-cli score` in a loop, per clip",
                f"{med(cli) * 1e3:.1f} ms",
                f"{med(api) / med(cli):.2f}",
                "≤ 1.05",
            ),
            (
                "`importance-cli batch --jobs 1`, per clip",
                f"{med(batch1) * 1e3:.1f} ms",
                f"{med(api) / med(batch1):.2f}",
                "",
            ),
            ("`importance-cli batch --jobs 2`", f"{med(batch2):.1f} clips/s", "", ""),
            (
                "Ray, 2 workers, end to end",
                f"{med(ray_all):.1f} clips/s",
                f"{med(ray_all) / med(batch2):.2f}",
                "",
            ),
            (
                "Ray, 2 workers, after its start",
                f"{med(ray_run):.1f} clips/s",
                f"{med(ray_run) / med(batch2):.2f}",
                "≥ 0.9",
            ),
        ]
        print(
            f"{args.models} models, {len(loop)} clips in the loops, {len(clips)} for batch and Ray, "
            f"--threads 1, median of {args.repeats}; the bindings' model load: {load_s * 1e3:.0f} ms\n"
        )
        print("| run | time | ratio (API/CLI, Ray/batch) | target |")
        print("|---|---|---|---|")
        for row in rows:
            print("| " + " | ".join(row) + " |")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
