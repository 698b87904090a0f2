#!/usr/bin/env python3
"""PyTorch eager pipeline: the models of two exported ONNX files, rebuilt and run in PyTorch.

  torch_pipeline.py CLIP... --importance-model F.onnx --detector-model F.onnx
                    [--checkpoint PT] [--detector-weights PT] [--frame K] [--pad-short]
                    [--threshold 0.5] [--detector-threshold P] [--threads N] [--timings]
                    [--warmup N] [--cache DIR] [--check]

What a researcher runs without the CLI: the reference pipeline's decoding (the ffmpeg CLI) and
resizing, and the same two models in PyTorch eager mode, loaded once for all clips. The torch
models are rebuilt from the ONNX files' metadata the way scripts/export.py built them
(`--random-init SEED`, or the `--checkpoint` it was exported from), so both files and this
script compute one function; `--check` runs torch and ONNX Runtime on one clip's inputs and says
how far apart they are. Prints one JSON line per clip: `importance-cli score`'s object (schema
2), plus `timings_ms` (milliseconds per stage, as the CLI's `--timings`) with --timings.
Written for the benchmark (scripts/bench.py), not as a supported interface.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from importance.torch_pipeline import Pipeline


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clips", nargs="+")
    parser.add_argument("--importance-model", default="models/synth/importance.onnx")
    parser.add_argument("--detector-model", default="models/synth/detector.onnx")
    parser.add_argument("--checkpoint", help="the importance state_dict the ONNX file was exported from")
    parser.add_argument("--detector-weights", help="the detector state_dict the ONNX file was exported from")
    parser.add_argument("--frame", type=int, default=None, help="target frame K (default: the last)")
    parser.add_argument("--pad-short", action="store_true")
    parser.add_argument("--threshold", type=float, default=0.5)
    parser.add_argument("--detector-threshold", type=float, default=None)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--timings", action="store_true", help="add timings_ms to each line")
    parser.add_argument("--warmup", type=int, default=0, help="score the first clip this many times first, unprinted")
    parser.add_argument("--cache", help="folder for the rebuilt random-init weights (keyed by the ONNX file)")
    parser.add_argument("--check", action="store_true", help="compare with ONNX Runtime on the first clip and stop")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    pipeline = Pipeline(args)
    clips = [Path(c) for c in args.clips]
    if args.check:
        print(f"torch_pipeline.py: {clips[0]}: {pipeline.check(clips[0])}", file=sys.stderr)
        return 0
    for _ in range(args.warmup):
        pipeline.score(clips[0])
    for clip in clips:
        sys.stdout.write(json.dumps(pipeline.score(clip)) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
