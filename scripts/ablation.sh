#!/usr/bin/env bash
# The paper's ablation (model.tex, Table "ablation") and the interaction-graph variants, on
# synthetic clips: 11-point AP on a held-out synthetic test set, with two box sources (the
# labelled boxes as proposals, i.e. a perfect detector, and the bundled detector's boxes), per
# scene family, each variant trained on 3 folds.
#
#   scripts/ablation.sh [--detector models/synth/detector.onnx] [--epochs 20] [--jobs 2] [--preset tiny]
#                       [--variants "paper pairwise ..."] [--folds "0 1 2"] [--test-count 350]
#                       [--train-count 600] [--root .cache/ablation]
#
# Variants (train.py / export.py flags):
#   paper      the paper's graph (E = softmax(IS) + I, IS linear in v_i and v_j)
#   pairwise   additive attention phi^T tanh(Gamma v_i + Gamma' v_j), padding masked, residual
#   geometric  pairwise plus the two boxes' relative geometry, padding masked, residual
#   no-graph   without the interaction graph; no-global: without the global descriptor (paper
#              graph); no-self: without the self term (paper graph)
#   VARIANT-pos  VARIANT with --box-position (nodes also carry their box's place and size), e.g.
#              geometric-pos, no-graph-pos
#   VARIANT-roi  VARIANT with --frame-roi (nodes also carry their box's pixels of the last frame),
#              e.g. geometric-pos-roi
#
# Steps (each skipped when its output exists, so an interrupted run resumes):
#  1. synth.py: the training clips (seed 1000) and the test clips (seed 2000), 640x360, 30 frames;
#     the directional pairs (40 lead_and_crossing clips of seed 3000 and the same without the lead
#     car, as scripts/directional.py makes them), whose data set has the labelled boxes.
#  2. train.py dataset: the training set (jittered true boxes) and the test set, whose proposals
#     are the detector's boxes (`importance-cli batch` with --detector, once) and whose `objects`
#     are the labelled boxes.
#  3. train.py train for each variant and fold (fold K of 3 validates on the K-th third and keeps
#     the epoch with the best validation AP11), --jobs at a time, one torch thread each, folds in
#     the outer loop so that every variant's fold 0 is done first.
#  4. train.py test of each best checkpoint: AP11 with each box source, overall and per scene
#     family, and where the graph's attention goes; AP11 on the pairs (foldK.pairs.json), where
#     only the lead car tells whether a pedestrian matters.
# Prints Markdown tables (mean ± sd over the folds; per family) and writes them, with the raw
# figures as JSON lines, to ROOT/.
set -euo pipefail
cd "$(dirname "$0")/.."

detector=models/synth/detector.onnx
epochs=20
jobs=2
preset=tiny
variants="paper pairwise geometric no-graph no-global no-self"
folds="0 1 2"
test_count=350
train_count=600
root=.cache/ablation
while (($#)); do
  case $1 in
    --detector) detector=$2; shift 2 ;;
    --epochs) epochs=$2; shift 2 ;;
    --jobs) jobs=$2; shift 2 ;;
    --preset) preset=$2; shift 2 ;;
    --variants) variants=$2; shift 2 ;;
    --folds) folds=$2; shift 2 ;;
    --test-count) test_count=$2; shift 2 ;;
    --train-count) train_count=$2; shift 2 ;;
    --root) root=$2; shift 2 ;;
    *) echo "ablation: unknown option $1" >&2; exit 2 ;;
  esac
done

py=.venv/bin/python
bin=${IMPORTANCE_CLI:-target/release/importance-cli} # a binary built elsewhere may be named
train_clips=.cache/train/synth$train_count # seed 1000: the demo model's training clips
test_clips=$root/test
pairs=$root/pairs # the directional pairs: lead_and_crossing with and without the lead car (seed 3000)
runs=$root/$preset
say() { printf 'ablation: %s\n' "$*" >&2; }
flags_of() {
  case $1 in
    *-pos) echo "$(flags_of "${1%-pos}") --box-position" ;;
    *-roi) echo "$(flags_of "${1%-roi}") --frame-roi" ;;
    paper) ;;
    pairwise) echo "--graph pairwise --mask-padding --graph-residual" ;;
    geometric) echo "--graph geometric --mask-padding --graph-residual" ;;
    no-graph | no-global | no-self) echo "--$1" ;;
    *) echo "ablation: unknown variant $1" >&2; return 2 ;;
  esac
}

mkdir -p "$runs"
[[ -f $train_clips/labels.jsonl ]] || $py scripts/synth.py --out-dir "$train_clips" --count "$train_count" --seed 1000
[[ -f $train_clips/data.jsonl ]] || $py scripts/train.py dataset --labels "$train_clips/labels.jsonl" \
  --out "$train_clips/data.jsonl"
[[ -f $test_clips/labels.jsonl ]] || $py scripts/synth.py --out-dir "$test_clips" --count "$test_count" --seed 2000
for half in with_lead without_lead; do
  [[ -f $pairs/$half/labels.jsonl ]] || $py scripts/synth.py --out-dir "$pairs/$half" --count 40 --seed 3000 \
    --scenario lead_and_crossing $([[ $half == without_lead ]] && echo --without-lead)
done
[[ -f $pairs/data.jsonl ]] || $py scripts/train.py dataset --labels "$pairs/with_lead/labels.jsonl" \
  --labels "$pairs/without_lead/labels.jsonl" --jitter 0 --miss 0 --out "$pairs/data.jsonl"
[[ -x $bin ]] || cargo build --release --quiet
detections=$test_clips/detections.$(basename "$detector" .onnx).jsonl
[[ -s $detections ]] || $bin batch "$test_clips" --detector-model "$detector" --out "$detections" --quiet
[[ -f $test_clips/detected.jsonl && $test_clips/detected.jsonl -nt $detections ]] ||
  $py scripts/train.py dataset --labels "$test_clips/labels.jsonl" --predictions "$detections" \
    --out "$test_clips/detected.jsonl"

# One line per job: variant fold. Each job trains, then tests its best checkpoint.
train_one() {
  local variant=$1 fold=$2 dir=$runs/$1
  [[ -f $dir/fold$fold.test.json ]] || train_and_test "$@" || return 1
  [[ -f $dir/fold$fold.pairs.json ]] && return 0
  # shellcheck disable=SC2046
  $py scripts/train.py test --data "$pairs/data.jsonl" --checkpoint "$dir/fold$fold.best.pt" --preset "$preset" \
    --threads 1 --workers 1 $(flags_of "$variant") --out "$dir/fold$fold.pairs.json.part" >/dev/null \
    2>>"$dir/fold$fold.log" || { say "testing $variant fold $fold on the pairs failed (see $dir/fold$fold.log)"; return 1; }
  mv "$dir/fold$fold.pairs.json.part" "$dir/fold$fold.pairs.json"
}
train_and_test() {
  local variant=$1 fold=$2 dir=$runs/$1
  mkdir -p "$dir"
  # shellcheck disable=SC2046 # the variant's flags are words
  # The summary is written last: a run killed mid-training (its best.pt partial) is trained again.
  [[ -f $dir/fold$fold.summary.json ]] || $py scripts/train.py train --data "$train_clips/data.jsonl" --out-dir "$dir" \
    --preset "$preset" --epochs "$epochs" --fold "$fold" --folds 3 --lr 3e-3 --threads 1 --workers 1 \
    $(flags_of "$variant") >"$dir/fold$fold.log" 2>&1 || { say "training $variant fold $fold failed (see $dir/fold$fold.log)"; return 1; }
  # shellcheck disable=SC2046
  $py scripts/train.py test --data "$test_clips/detected.jsonl" --checkpoint "$dir/fold$fold.best.pt" \
    --preset "$preset" --threads 1 --workers 1 $(flags_of "$variant") --out "$dir/fold$fold.test.json.part" \
    >/dev/null 2>>"$dir/fold$fold.log"
  mv "$dir/fold$fold.test.json.part" "$dir/fold$fold.test.json"
  say "trained and tested $variant fold $fold"
}
export -f train_one train_and_test flags_of say
export py runs train_clips test_clips pairs epochs preset
for fold in $folds; do for variant in $variants; do echo "$variant $fold"; done; done |
  xargs -P "$jobs" -L 1 bash -c 'train_one "$0" "$1"'

$py scripts/ablation_table.py --runs "$runs" --variants "$variants" | tee "$runs/table.md"
say "wrote $runs/table.md"
