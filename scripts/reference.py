#!/usr/bin/env python3
"""Python reference pipeline: the oracle the Rust CLI is held to (docs/architecture.md: the pipeline
and the model contract).

  reference.py CLIP --importance-model F --detector-model F [--frame K] [--pad-short]
               [--threshold P] [--detector-threshold P] [--pretty]

Decodes the clip with the ffmpeg CLI (same swscale conversion as the Rust decoder), takes the T
frames ending at the target, runs both ONNX models with onnxruntime and prints the JSON that
`importance-cli score` prints with its default backend (schema 2; `backend` "ort", `precision`
"fp32"). As in the CLI, `--threshold` defaults to the importance model's metadata
`importance_threshold`, else 0.5, and `--detector-threshold` to the detector's `score_threshold`,
else 0.5. Written for clarity, not speed.
"""

from __future__ import annotations

import argparse
import json
import sys

from importance import reference


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clip")
    parser.add_argument("--importance-model", default="models/synth/importance.onnx")
    parser.add_argument("--detector-model", default="models/synth/detector.onnx")
    parser.add_argument("--frame", type=int, default=None, help="target frame K (default: the last)")
    parser.add_argument("--pad-short", action="store_true")
    parser.add_argument(
        "--threshold", type=float, default=None, help="default: the model's metadata importance_threshold, else 0.5"
    )
    parser.add_argument("--detector-threshold", type=float, default=None)
    parser.add_argument("--pretty", action="store_true")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    result = reference.score(args)
    json.dump(result, sys.stdout, indent=2 if args.pretty else None)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
