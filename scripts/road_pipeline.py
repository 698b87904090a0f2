#!/usr/bin/env python3
"""The independent Python road pipeline as a command: one JSON line per clip on stdout.

  road_pipeline.py CLIP... [--detector models/road/yolox-nano/yolox_nano.onnx]
                   [--importance-model models/road/importance-static.onnx] [--threads 2]

OpenCV decodes each clip to its last frame, the raw YOLOX-Nano runs in onnxruntime with Megvii's
demo pre- and post-processing, then the road importance model scores the boxes
(importance/road_pipeline.py). Loads both models once. scripts/bench.py times it against
`importance-cli batch` with the road models; it is not the CLI's reference (that is reference.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from importance.road_pipeline import RoadPipeline

ROAD = Path(__file__).resolve().parents[1] / "models" / "road"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("clips", nargs="+", type=Path)
    parser.add_argument("--detector", type=Path, default=ROAD / "yolox-nano" / "yolox_nano.onnx")
    parser.add_argument("--importance-model", type=Path, default=ROAD / "importance-static.onnx")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    try:
        pipeline = RoadPipeline(args.detector, args.importance_model, threads=args.threads)
        for clip in args.clips:
            print(json.dumps(pipeline.score(clip)), flush=True)
    except (OSError, ValueError, RuntimeError) as e:
        print(f"road_pipeline.py: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
