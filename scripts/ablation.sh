#!/usr/bin/env bash
# The paper's ablation (model.tex, Table "ablation") reproduced on synthetic clips:
# 11-point AP on a held-out synthetic test set for the full model, without the interaction graph,
# without the global descriptor and without the self term, each trained on 3 folds.
#
#   scripts/ablation.sh [--detector fixtures/models/synth/detector.onnx] [--epochs 20] [--jobs 2]
#
# Steps (each skipped when its output exists, so an interrupted run resumes):
#  1. synth.py: 600 training clips (seed 1000) and 500 test clips (seed 2000), 640x360, 30 frames.
#  2. train.py dataset, then train.py train for each variant and fold (--fold K of 3: trains on the
#     other two thirds, keeps the epoch with the best validation AP11), --jobs trainings at a time,
#     one torch thread each; export.py exports each fold's best checkpoint.
#  3. importance-cli batch on the test clips with the trained detector and each exported model,
#     then importance-cli eval (11-point AP, IoU > 0.5) against the test set's ground truth.
# Prints a Markdown table (mean and per-fold AP11, training minutes) and writes it, with the raw
# figures as JSON, to .cache/ablation/. The PR curves of fold 0 go to docs/ablation-pr.svg.
set -euo pipefail
cd "$(dirname "$0")/.."

detector=fixtures/models/synth/detector.onnx
epochs=20
jobs=2
while (($#)); do
  case $1 in
    --detector) detector=$2; shift 2 ;;
    --epochs) epochs=$2; shift 2 ;;
    --jobs) jobs=$2; shift 2 ;;
    *) echo "ablation: unknown option $1" >&2; exit 2 ;;
  esac
done

py=.venv/bin/python
bin=target/release/importance-cli
root=.cache/ablation
train_clips=.cache/train/synth600 # the same seed and count as the demo model's training clips
test_clips=$root/test
variants=(full no-graph no-global no-self)
say() { printf 'ablation: %s\n' "$*" >&2; }
flags_of() { [[ $1 == full ]] || echo "--$1"; }

mkdir -p "$root"
[[ -f $train_clips/labels.jsonl ]] || $py scripts/synth.py --out-dir "$train_clips" --count 600 --seed 1000
[[ -f $train_clips/data.jsonl ]] || $py scripts/train.py dataset --labels "$train_clips/labels.jsonl" \
  --out "$train_clips/data.jsonl"
[[ -x $bin ]] || cargo build --release --quiet

# One line per training job: variant fold. Each job trains, then exports its best checkpoint.
train_one() {
  local variant=$1 fold=$2 dir=$root/$1
  [[ -f $dir/fold$fold.onnx ]] && return 0
  mkdir -p "$dir"
  # shellcheck disable=SC2046 # the variant's flag is one word or none
  $py scripts/train.py train --data "$train_clips/data.jsonl" --out-dir "$dir" --preset tiny \
    --epochs "$epochs" --fold "$fold" --folds 3 --lr 3e-3 --threads 1 --workers 1 $(flags_of "$variant") \
    >"$dir/fold$fold.log" 2>&1
  # shellcheck disable=SC2046
  $py scripts/export.py importance --preset tiny --checkpoint "$dir/fold$fold.best.pt" $(flags_of "$variant") \
    --out "$dir/fold$fold.onnx" >>"$dir/fold$fold.log" 2>&1
  say "trained $variant fold $fold"
}
export -f train_one flags_of say
export py root train_clips epochs
for variant in "${variants[@]}"; do for fold in 0 1 2; do echo "$variant $fold"; done; done |
  xargs -P "$jobs" -L 1 bash -c 'train_one "$0" "$1"'

# Score the test set with each model and evaluate.
[[ -f $test_clips/labels.jsonl ]] || $py scripts/synth.py --out-dir "$test_clips" --count 500 --seed 2000
results=$root/results.jsonl
: >"$results"
for variant in "${variants[@]}"; do
  for fold in 0 1 2; do
    dir=$root/$variant
    preds=$dir/fold$fold.test.jsonl
    [[ -s $preds ]] || $bin batch "$test_clips" --importance-model "$dir/fold$fold.onnx" \
      --detector-model "$detector" --out "$preds" --quiet
    plot=()
    [[ $fold == 0 ]] && plot=(--plot "$dir/fold0.pr.svg")
    ap=$($bin eval --pred "$preds" --gt "$test_clips/gt.jsonl" --key stem "${plot[@]}" |
      $py -c 'import json, sys; print(json.load(sys.stdin)["mean_ap11"])')
    seconds=$($py -c 'import json, sys; print(json.load(open(sys.argv[1]))["seconds"])' "$dir/fold$fold.summary.json")
    echo "{\"variant\": \"$variant\", \"fold\": $fold, \"ap11\": $ap, \"train_seconds\": $seconds}" >>"$results"
  done
done
$py - "$results" <<'EOF' | tee "$root/table.md"
import json, statistics, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
names = {"full": "full model", "no-graph": "without the interaction graph",
         "no-global": "without the global descriptor", "no-self": "without the self term (E = softmax(IS))"}
print("| variant | AP11 mean ± sd (3 folds) | fold 0 | fold 1 | fold 2 | training min/fold |")
print("|---|---:|---:|---:|---:|---:|")
for variant, name in names.items():
    aps = [r["ap11"] for r in rows if r["variant"] == variant]
    minutes = statistics.mean(r["train_seconds"] for r in rows if r["variant"] == variant) / 60
    print(f"| {name} | {statistics.mean(aps):.3f} ± {statistics.stdev(aps):.3f} | "
          + " | ".join(f"{a:.3f}" for a in aps) + f" | {minutes:.1f} |")
EOF

# One PR plot with a curve per variant (fold 0): each variant's records and the ground truth are
# put under a variant/ prefix, and each variant is a split of the combined set.
combined=$root/combined
mkdir -p "$combined"
$py - "$root" "$test_clips/gt.jsonl" "$combined" "${variants[@]}" <<'EOF'
import json, sys
from pathlib import Path
root, gt, out, variants = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4:]
with open(out / "pred.jsonl", "w") as pred, open(out / "gt.jsonl", "w") as truth:
    for variant in variants:
        names = []
        for line in open(root / variant / "fold0.test.jsonl"):
            record = json.loads(line)
            record["clip"] = f"{variant}/{Path(record['clip']).name}"
            names.append(record["clip"])
            pred.write(json.dumps(record) + "\n")
        for line in open(gt):
            record = json.loads(line)
            record["clip"] = f"{variant}/{Path(record['clip']).name}"
            truth.write(json.dumps(record) + "\n")
        (out / f"{variant}.txt").write_text("\n".join(names) + "\n")
EOF
splits=()
for variant in "${variants[@]}"; do splits+=(--split "$combined/$variant.txt"); done
$bin eval --pred "$combined/pred.jsonl" --gt "$combined/gt.jsonl" "${splits[@]}" --plot docs/ablation-pr.svg >/dev/null
say "wrote $root/table.md and docs/ablation-pr.svg"
