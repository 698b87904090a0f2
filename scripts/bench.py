#!/usr/bin/env python3
"""Performance benchmark: importance-cli against the Python pipelines, side by side in one run.

  bench.py [--quick] [--repeat N] [--only a,b,b2,c,d,e,long,agreement,road,motion] [--no-openvino]
           [--out FILE | --no-write]

Prepares its inputs in .cache/bench/ (git-ignored, kept between runs): 720p H.264 clips of 30
frames (1 s) from several ffmpeg test sources, a 10-minute 720p video, and paper-size models
exported with random weights by scripts/export.py (the importance model with `--random-init 0`,
Mask R-CNN R50-FPN box-only at min size 512). Then measures, on the same clips, median of N:

  (a)  PyTorch eager: scripts/torch_pipeline.py, the same models in torch, loaded once
  (b)  scripts/reference.py's steps (Python + onnxruntime), sessions loaded once
  (b2) scripts/reference.py as a command, one process per clip
  (c)  importance-cli score, one process per clip, with --no-cache (every session built afresh)
  (cw) the same with a warm model cache (the default: sessions from the cache of an earlier run)
  (d)  importance-cli batch, per clip (interval between consecutive records)
  (e)  the two sessions alone in the Rust process (importance-cli bench-sessions)
  (f)  the fp32 GEMM rate (numpy and torch, 2048x2048 matmul, as many threads as ONNX Runtime)

plus scoring the last window of the 10-minute video against a 1-second clip, and the importance
model's FLOPs counted from its ONNX graph (the fp32 floor is FLOPs / GEMM rate). Prints one table
and writes it to docs/benchmarks.md. A benchmark, not a test: nothing here asserts a time.

(c), (d) and (e) run once per backend: ONNX Runtime, then, when scripts/fetch_openvino.sh has
installed the OpenVINO libraries (the binary is then built with `--features openvino`), OpenVINO
in fp32, in bf16 and with an int8 importance model (rows (c-ov32), (c-ov16), (c-ov8), ...; the
int8 model is export.py quantize's copy of the paper-size one, calibrated on synth.py clips made in
.cache/bench/calibration). For each OpenVINO precision, the agreement
with ONNX Runtime fp32 is printed too: on the bundled demo models and clips, the share of boxes
matched within 2 px and the largest importance difference; on the paper-size importance model, the
largest difference on fixed boxes. `--no-openvino` leaves those rows out.

(d-road) and (e-road) are (d) and (e) with the bundled road detector (models/road/detector.onnx,
YOLOX-Nano) in place of the R50-FPN; `road` adds `stream --stride 1` per frame on the real
fixtures/real/udacity-vehicle-detection/test_video.mp4 with each of the two detectors, (s) and
(s-road), side by side in the same run. `motion` runs the same stream with tracking and the motion
road model (s-roadmotion) alternating with the static road set (s-roadstatic), at least 7 runs each.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from pathlib import Path

from importance import bench


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="2 clips, no long video unless cached, no file written")
    parser.add_argument("--repeat", type=int, default=None, help="clips (samples) per pipeline (default 6; quick 2)")
    parser.add_argument("--only", default="a,b,b2,c,d,e,long,agreement,road,motion",
                        help="comma-separated subset of a,b,b2,c,d,e,long,agreement,road,motion")  # fmt: skip
    parser.add_argument("--no-openvino", action="store_true", help="leave out the OpenVINO rows")
    parser.add_argument("--out", default=str(bench.REPO / "docs" / "benchmarks.md"))
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--reference-worker", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.reference_worker:
        bench.reference_worker(args.reference_worker)
        return 0
    repeat = args.repeat or (2 if args.quick else 6)
    only = set(args.only.split(","))
    started = time.perf_counter()
    load_before = bench.load_average()
    try:
        results = bench.measure(repeat, only, args.quick, args.no_openvino)
    except (bench.BenchError, subprocess.CalledProcessError) as error:
        bench.log(f"failed: {error}")
        return 1
    results.update(
        date=datetime.date.today().isoformat(),
        machine=bench.machine(),
        load_before=load_before,
        load_after=bench.load_average(),
        command="scripts/bench.py" + "".join(f" {a}" for a in (argv if argv is not None else sys.argv[1:])),
        wall_min=(time.perf_counter() - started) / 60,
    )
    text = bench.report(results)
    print(text)
    if not args.quick and not args.no_write:
        Path(args.out).write_text(bench.DOC_HEADER + text + "\n")
        bench.log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
