#!/usr/bin/env python3
"""Export the importance model and the detector to ONNX under the importance-cli model contract v1.

  export.py importance --preset paper|tiny (--checkpoint PATH | --random-init SEED [--random-init-version 2])
                       [--i3d-weights PATH] [--no-graph] [--no-global] [--no-self] --out FILE
  export.py detector   --arch maskrcnn_resnet50_fpn_v2|maskrcnn_resnet50_fpn|tiny
                       --weights coco|random|PATH [--min-size 800] [--seed S] --out FILE
                       [--rpn-proposals N]
  export.py proposals  --model DETECTOR.onnx --rpn-proposals N --out FILE   (fewer RPN proposals, no checkpoint)
  export.py motion     --checkpoint RUN/model.s0.pt [RUN/model.s1.pt ...] [--importance-threshold P] --out FILE
                       (the motion-aware road model, inputs boxes and tracks; several seeds as one graph)
  export.py fixtures   [--out-dir fixtures/models]   (the committed tiny models, from fixed seeds)
  export.py quantize   --model FLOAT.onnx --clips SYNTH_DIR [--calibration-clips 32] [--check-clips 16]
                       [--calibration-video CLIP ...] [--windows-per-video 4]
                       [--tolerance 0.1] --out INT8.onnx   (an int8 copy of an importance model)
  export.py yolo       --model SRC.onnx [--layout auto|yolox|ultralytics] [--labels FILE] [--score-threshold 0.3]
                       [--nms-iou 0.45] [--top-k 100] [--cross-class-iou 0.7] [--rect] [--licence TEXT] --out FILE
                       (a YOLOX or Ultralytics ONNX wrapped into a contract detector: letterbox, decoding, NMS
                       and the road classes' cross-class suppression inside the graph)

Each export is verified against PyTorch with ONNX Runtime and fails (exit 1) on a mismatch.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from importance import detector as detector_model
from importance import model as importance_model
from importance import onnx_export, quantize, toi_motion, yolo
from importance.onnx_export import ExportError

RPN_PROPOSALS_HELP = ("region proposals the RPN keeps after NMS at test time; the box head runs on each, so fewer is "
                      "faster and changes the detections (default: the architecture's, 1000 for R50-FPN)")  # fmt: skip


def cmd_importance(args: argparse.Namespace) -> None:
    started = time.perf_counter()
    model, provenance = onnx_export.build_importance(args)
    provenance |= onnx_export.extra_provenance(args.provenance)
    if args.importance_threshold is not None:
        if not 0.0 <= args.importance_threshold <= 1.0:
            raise ExportError(f"--importance-threshold {args.importance_threshold} is not in [0, 1]")
        provenance["importance_threshold"] = args.importance_threshold
    worst = onnx_export.export_importance(model, Path(args.out), provenance, opset=args.opset)
    size = Path(args.out).stat().st_size
    print(f"{args.out}: {size / 1e6:.1f} MB, max |ONNX - PyTorch| = {worst:.2e}, "
          f"{time.perf_counter() - started:.1f} s", file=sys.stderr)  # fmt: skip


def cmd_detector(args: argparse.Namespace) -> None:
    started = time.perf_counter()
    model, provenance = onnx_export.build_detector(args)
    provenance |= onnx_export.extra_provenance(args.provenance)
    compared = onnx_export.export_detector(model, Path(args.out), provenance, args.score_threshold)
    size = Path(args.out).stat().st_size
    tolerance = onnx_export.DETECTOR_BOX_TOLERANCE_PX
    print(f"{args.out}: {size / 1e6:.1f} MB, {compared} detections matched within "
          f"{tolerance} px, {time.perf_counter() - started:.1f} s", file=sys.stderr)  # fmt: skip


def cmd_proposals(args: argparse.Namespace) -> None:
    before = onnx_export.limit_rpn_proposals(Path(args.model), Path(args.out), args.rpn_proposals)
    print(f"{args.out}: the RPN keeps {args.rpn_proposals} proposals after NMS (was {before})", file=sys.stderr)


def cmd_fixtures(args: argparse.Namespace) -> None:
    out_dir = Path(args.out_dir)
    importance_args = argparse.Namespace(
        preset="tiny", checkpoint=None, random_init=onnx_export.FIXTURE_IMPORTANCE_SEED,
        random_init_version=importance_model.RANDOM_INIT_VERSION,
        i3d_weights=None,
        **importance_model.variant_arguments(importance_model.Ablation()),
        opset=onnx_export.OPSET, provenance=[], importance_threshold=None,
        out=str(out_dir / "importance-tiny.onnx"),
    )  # fmt: skip
    cmd_importance(importance_args)
    detector_args = argparse.Namespace(
        arch="tiny", weights="random", seed=onnx_export.FIXTURE_DETECTOR_SEED, min_size=None,
        score_threshold=onnx_export.FIXTURE_DETECTOR_THRESHOLD, provenance=[], rpn_proposals=None,
        out=str(out_dir / "detector-tiny.onnx"),
    )  # fmt: skip
    cmd_detector(detector_args)
    cmd_importance(onnx_export.boxes_fixture_args(out_dir))  # clip-free (boxes only), random init


def cmd_quantize(args: argparse.Namespace) -> None:
    started = time.perf_counter()
    out = Path(args.out)
    videos = [Path(v) for v in args.calibration_video]
    provenance = quantize.quantize_importance(
        Path(args.model), out, Path(args.clips), args.calibration_clips, args.check_clips, args.tolerance,
        videos, args.windows_per_video,
    )  # fmt: skip
    check = provenance["check"]
    print(f"{args.out}: {out.stat().st_size / 1e6:.1f} MB int8, max |int8 - float| = {check['max_abs_diff']:.3g} "  # type: ignore[index]
          f"(mean {check['mean_abs_diff']:.3g}) on {args.check_clips} held-out clips, "  # type: ignore[index]
          f"{time.perf_counter() - started:.1f} s", file=sys.stderr)  # fmt: skip


def cmd_yolo(args: argparse.Namespace) -> None:
    started = time.perf_counter()
    extra = onnx_export.extra_provenance(args.provenance)
    summary = yolo.wrap(Path(args.model), Path(args.out), args.layout, Path(args.labels) if args.labels else None,
                        args.score_threshold, args.nms_iou, args.top_k, args.licence, extra,
                        args.cross_class_iou, args.rect)  # fmt: skip
    size = Path(args.out).stat().st_size
    height, width = summary["input_size"]  # type: ignore[misc]
    print(f"{args.out}: {size / 1e6:.1f} MB, {summary['family']} {height}x{width}, "
          f"{summary['classes']} classes; {summary['compared']} detections matched the reference within "
          f"{summary['max_box_px']:.2g} px and {summary['max_score']:.2g} in score, "
          f"{time.perf_counter() - started:.1f} s", file=sys.stderr)  # fmt: skip


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    imp = sub.add_parser("importance", help="export the importance model")
    imp.add_argument("--preset", choices=sorted(importance_model.PRESETS), default="paper")
    source = imp.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="a state_dict of this model saved by torch.save")
    source.add_argument("--random-init", type=int, metavar="SEED", help="deterministic untrained weights")
    imp.add_argument("--random-init-version", type=int, choices=importance_model.RANDOM_INIT_VERSIONS,
                     default=importance_model.RANDOM_INIT_VERSION,
                     help="of --random-init: 2 keeps the boxes' scores apart on any clip, 1 rebuilds older exports "
                          "(the fixtures)")  # fmt: skip
    imp.add_argument("--i3d-weights", help="backbone init from the PyTorch I3D port (e.g. rgb_imagenet.pt)")
    importance_model.add_variant_arguments(imp)
    imp.add_argument("--opset", type=int, default=onnx_export.OPSET)
    imp.add_argument("--importance-threshold", type=float, metavar="P",
                     help="the CLI's default --threshold for this model (e.g. chosen on validation data)")  # fmt: skip
    imp.add_argument("--provenance", action="append", default=[], metavar="KEY=VALUE",
                     help="extra metadata, e.g. data='synth.py --count 600 --seed 1000' (repeatable)")  # fmt: skip
    imp.add_argument("--out", required=True)
    imp.set_defaults(func=cmd_importance)

    mot = sub.add_parser("motion", help="export the motion-aware road importance model (boxes and tracks)")
    mot.add_argument("--checkpoint", nargs="+", required=True, metavar="PATH",
                     help="train.py toi-motion checkpoints (DRIVE.sSEED.pt or model.sSEED.pt); several are "
                          "averaged into one graph")  # fmt: skip
    mot.add_argument("--importance-threshold", type=float, metavar="P", help="the CLI's default --threshold")
    mot.add_argument("--provenance", action="append", default=[], metavar="KEY=VALUE",
                     help="extra metadata (repeatable)")  # fmt: skip
    mot.add_argument("--out", required=True)
    mot.set_defaults(func=toi_motion.export_command)

    det = sub.add_parser("detector", help="export a box-only Mask R-CNN detector")
    det.add_argument("--arch", choices=[*detector_model.ARCHS, *detector_model.SYNTHETIC_ARCHS],
                     default="maskrcnn_resnet50_fpn_v2")  # fmt: skip
    det.add_argument("--weights", default="coco", help="coco (download), random, or a state_dict path")
    det.add_argument("--min-size", type=int, default=None, help="shorter side the model resizes to (800)")
    det.add_argument("--score-threshold", type=float, default=0.5, help="default threshold the CLI applies")
    det.add_argument("--seed", type=int, default=0, help="seed of the random weights for --arch tiny/small")
    det.add_argument("--provenance", action="append", default=[], metavar="KEY=VALUE",
                     help="extra metadata (repeatable)")  # fmt: skip
    det.add_argument("--rpn-proposals", type=int, metavar="N", help=RPN_PROPOSALS_HELP)
    det.add_argument("--out", required=True)
    det.set_defaults(func=cmd_detector)

    props = sub.add_parser("proposals", help="a copy of an exported detector with fewer RPN proposals")
    props.add_argument("--model", required=True, help="a detector exported by export.py detector")
    props.add_argument("--rpn-proposals", type=int, required=True, metavar="N", help=RPN_PROPOSALS_HELP)
    props.add_argument("--out", required=True)
    props.set_defaults(func=cmd_proposals)

    fix = sub.add_parser("fixtures", help="regenerate the committed tiny fixture models")
    fix.add_argument("--out-dir", default=str(Path(__file__).resolve().parent.parent / "fixtures" / "models"))
    fix.set_defaults(func=cmd_fixtures)

    quant = sub.add_parser("quantize", help="an int8 copy of an importance model (post-training, static)")
    quant.add_argument("--model", required=True, help="the float importance model (an export.py ONNX file)")
    quant.add_argument("--clips", required=True, help="a synth.py output folder (clips and labels.jsonl)")
    quant.add_argument("--calibration-clips", type=int, default=32, help="clips that set the activation ranges")
    quant.add_argument("--check-clips", type=int, default=16,
                       help="the next clips, on which int8 must stay within --tolerance of float")  # fmt: skip
    quant.add_argument("--tolerance", type=float, default=quantize.INT8_TOLERANCE,
                       help="largest |int8 - float| score allowed on the check clips (default %(default)s; "
                            "untrained models, which nothing relies on, may need more)")  # fmt: skip
    quant.add_argument("--calibration-video", action="append", default=[], metavar="CLIP",
                       help="a video or frame directory whose windows join the calibration (repeatable): real "
                            "clips keep real frames inside the activation ranges")  # fmt: skip
    quant.add_argument("--windows-per-video", type=int, default=4,
                       help="windows spread along each --calibration-video (default 4)")  # fmt: skip
    quant.add_argument("--out", required=True)
    quant.set_defaults(func=cmd_quantize)

    yo = sub.add_parser("yolo", help="wrap a YOLOX or Ultralytics ONNX into a contract detector")
    yo.add_argument("--model", required=True, help="the detector's ONNX file (static input size, one output)")
    yo.add_argument("--layout", choices=["auto", *yolo.LAYOUTS], default="auto",
                    help="yolox: output [1,A,5+C]; ultralytics: [1,4+C,A] (yolo export format=onnx); auto: by "
                         "shape")  # fmt: skip
    yo.add_argument("--labels", help="class names, one a line in the model's order (required unless 80 COCO classes)")
    yo.add_argument("--score-threshold", type=float, default=yolo.DEFAULT_SCORE_THRESHOLD,
                    help="NMS score threshold, also the CLI's default detector threshold "
                         "(default %(default)s)")  # fmt: skip
    yo.add_argument("--nms-iou", type=float, default=yolo.DEFAULT_NMS_IOU,
                    help="NMS IoU threshold (default %(default)s)")  # fmt: skip
    yo.add_argument("--top-k", type=int, default=yolo.DEFAULT_TOP_K,
                    help="most detections kept (default %(default)s)")  # fmt: skip
    yo.add_argument("--cross-class-iou", type=float, default=yolo.DEFAULT_CROSS_CLASS_IOU,
                    help="a road-class box that a better-scoring one of any road class overlaps by more is "
                         "dropped: one vehicle, found as car and truck (default %(default)s; 0: off)")  # fmt: skip
    yo.add_argument("--rect", action="store_true",
                    help="rectangular inference: pad the letterbox only to the next multiple of 32 on each side, "
                         "not to the network's size (a 16:9 frame: 416x256 instead of 416x416, about 0.6x the work; "
                         "the network must take any size)")  # fmt: skip
    yo.add_argument("--licence", help="the source model's licence, recorded in the metadata (e.g. Apache-2.0)")
    yo.add_argument("--provenance", action="append", default=[], metavar="KEY=VALUE",
                    help="extra metadata (repeatable)")  # fmt: skip
    yo.add_argument("--out", required=True)
    yo.set_defaults(func=cmd_yolo)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        args.func(args)
    except (ExportError, importance_model.CheckpointError, detector_model.WeightsUnavailable, quantize.QuantizeError,
            OSError) as error:  # fmt: skip
        print(f"export.py: {args.command}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
