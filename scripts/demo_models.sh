#!/usr/bin/env bash
# Make the bundled demo models (fixtures/models/synth/, which models/synth/ points at) from training runs:
#
#   scripts/demo_models.sh --run DIR --fold K [--name NAME] [--final] [--data TEXT] [--detector-checkpoint DIR/detector.pt]
#                          [--out-dir fixtures/models/synth]
#
# - the detector: `export.py detector --arch ARCH` of the checkpoint (scripts/train_detector.py; ARCH
#   from the summary.json beside it), at the score threshold (of 0.2 0.3 0.4 0.5) that gives the
#   best AP11 of the whole pipeline on fold K's validation clips (without --detector-checkpoint,
#   the detector in --out-dir stays);
# - the importance model: `export.py importance` of DIR/foldK.best.pt (scripts/train.py,
#   fold K of 3 on the 600 training clips of scripts/ablation.sh), with `importance_threshold` set
#   to the threshold that maximises F1 on fold K's own validation clips (scored by `batch` with the
#   detector above): the test clips and the bundled fixture clips play no part in any choice;
# - its int8 copy (`export.py quantize`), calibrated on the first 32 of the training clips.
# The preset and the variant flags (--graph ..., --no-graph, ...) of the run are read from its summary.
# --name: the run's checkpoint and summary are DIR/NAME.best.pt and DIR/NAME.summary.json (default
# foldK; `model` for a `train.py --folds 1 --val` run validated on fold K's clips, whose summary is
# DIR/summary.json); --final: DIR/NAME.pt, the last epoch, instead of the best epoch by validation
# AP11 with the run's proposals; --data: what it was trained on, for the provenance (default: the
# 600 training clips).
set -euo pipefail
cd "$(dirname "$0")/.."

out_dir=fixtures/models/synth
detector_checkpoint=
run=
fold=
name=
checkpoint_suffix=.best.pt
data="synth.py --count 600 --seed 1000 (640x360, 30 frames)"
while (($#)); do
  case $1 in
    --detector-checkpoint) detector_checkpoint=$2; shift 2 ;;
    --run) run=$2; shift 2 ;;
    --fold) fold=$2; shift 2 ;;
    --name) name=$2; shift 2 ;;
    --data) data=$2; shift 2 ;;
    --final) checkpoint_suffix=.pt; shift ;;
    --out-dir) out_dir=$2; shift 2 ;;
    *) echo "demo_models: unknown option $1" >&2; exit 2 ;;
  esac
done
[[ -n $run && -n $fold ]] || { echo "demo_models: need --run and --fold" >&2; exit 2; }
name=${name:-fold$fold}
summary=$run/$name.summary.json
[[ -f $summary ]] || summary=$run/summary.json
checkpoint=$run/$name$checkpoint_suffix
[[ -n $detector_checkpoint || -f $out_dir/detector.onnx ]] ||
  { echo "demo_models: $out_dir/detector.onnx is missing: pass --detector-checkpoint" >&2; exit 2; }

py=.venv/bin/python
bin=${IMPORTANCE_CLI:-target/release/importance-cli}
clips=.cache/train/synth600
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$out_dir"

# Without --detector-checkpoint the detector already in --out-dir is kept.
export_detector() {  # THRESHOLD OUT
  local arch scenario seed
  read -r arch scenario seed < <($py -c 'import json, sys; a = json.load(open(sys.argv[1]))["args"]
print(a["arch"], a.get("scenario", "random"), a["seed"])' "$(dirname "$detector_checkpoint")/summary.json")
  $py scripts/export.py detector --arch "$arch" --weights "$detector_checkpoint" --score-threshold "$1" \
    --provenance "data=synth.py --scenario $scenario --seed $seed frames (scripts/train_detector.py)" --out "$2"
}
[[ -z $detector_checkpoint ]] || export_detector 0.5 "$tmp/detector.onnx"

# The run's preset and variant flags (--graph ..., --no-graph, ...), from the arguments in its summary.
read -r preset flags < <($py - "$summary" <<'EOF'
import argparse, json, sys
sys.path.insert(0, "scripts")
from importance import model as importance_model
args = argparse.Namespace(**json.load(open(sys.argv[1]))["args"])
args.graph = getattr(args, "graph", "paper")  # runs from before the graph variants
args.mask_padding = getattr(args, "mask_padding", False)
args.graph_residual = getattr(args, "graph_residual", False)
args.box_position = getattr(args, "box_position", False)  # runs from before the node cues
args.frame_roi = getattr(args, "frame_roi", False)
print(args.preset, " ".join(importance_model.variant_flags(importance_model.ablation_from_args(args))))
EOF
)
# shellcheck disable=SC2086 # $flags: zero or more flags
$py scripts/export.py importance --preset "$preset" --checkpoint "$checkpoint" $flags \
  --provenance "data=$data" --out "$tmp/importance.onnx"

# Fold K validates on the K-th third of the clips, in file order (train.py's fold_indices).
$py - "$clips" "$fold" "$tmp" <<'EOF'
import json, sys
from pathlib import Path
clips, fold, tmp = Path(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
lines = (clips / "gt.jsonl").read_text().splitlines()
block = len(lines) // 3
chosen = lines[fold * block : (fold + 1) * block if fold < 2 else len(lines)]
(tmp / "gt.jsonl").write_text("\n".join(chosen) + "\n")
(tmp / "inputs.txt").write_text("\n".join(str(clips / json.loads(l)["clip"]) for l in chosen) + "\n")
EOF
mapfile -t inputs <"$tmp/inputs.txt"
if [[ -n $detector_checkpoint ]]; then
  # The detector threshold with the best AP11 of the whole pipeline on the validation clips.
  best=$(for t in 0.2 0.3 0.4 0.5; do
    $bin batch "${inputs[@]}" --importance-model "$tmp/importance.onnx" --detector-model "$tmp/detector.onnx" \
      --detector-threshold "$t" --out "$tmp/val.$t.jsonl" --quiet
    $bin eval --pred "$tmp/val.$t.jsonl" --gt "$tmp/gt.jsonl" --key stem 2>/dev/null |
      $py -c 'import json, sys; print(json.load(sys.stdin)["ap11"], sys.argv[1])' "$t"
  done | sort -g | tail -n 1)
  echo "demo_models: detector threshold ${best#* } (AP11 ${best% *} on fold $fold's validation clips)" >&2
  export_detector "${best#* }" "$out_dir/detector.onnx"
fi
$bin batch "${inputs[@]}" --importance-model "$tmp/importance.onnx" --detector-model "$out_dir/detector.onnx" \
  --out "$tmp/val.jsonl" --quiet
best=$(for t in 0.05 0.1 0.15 0.2 0.25 0.3 0.35 0.4 0.45 0.5 0.55 0.6 0.65 0.7 0.75 0.8 0.85 0.9; do
  $bin eval --pred "$tmp/val.jsonl" --gt "$tmp/gt.jsonl" --key stem --threshold "$t" 2>/dev/null |
    $py -c 'import json, sys; r = json.load(sys.stdin); print(r.get("f1") or 0, sys.argv[1])' "$t"
done | sort -g | tail -n 1)
threshold=${best#* }
echo "demo_models: importance threshold $threshold (F1 ${best% *} on fold $fold's validation clips)" >&2

# shellcheck disable=SC2086
$py scripts/export.py importance --preset "$preset" --checkpoint "$checkpoint" $flags \
  --provenance "data=$data" --importance-threshold "$threshold" --out "$out_dir/importance.onnx"
# Its int8 copy (--precision int8), calibrated on the first 32 training clips and windows of the
# bundled real and fixture clips, checked on the next 16 training clips.
$py scripts/export.py quantize --model "$out_dir/importance.onnx" --clips "$clips" --calibration-clips 32 \
  --check-clips 16 --calibration-video fixtures/real/udacity-lanelines/solidWhiteRight.mp4 \
  --calibration-video fixtures/real/udacity-vehicle-detection/test_video.mp4 \
  --calibration-video fixtures/clips/textured.mp4 --calibration-video fixtures/clips/index.mp4 \
  --calibration-video fixtures/clips/frames --out "$out_dir/importance-int8.onnx"
echo "demo_models: wrote $out_dir/detector.onnx, $out_dir/importance.onnx and $out_dir/importance-int8.onnx" >&2
