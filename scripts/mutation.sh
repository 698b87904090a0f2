#!/usr/bin/env bash
# Mutation testing of the core modules: cargo-mutants (crates.io) on the Rust library, each module
# with the tests that guard it, and a summary table per module in docs/mutation.md.
#
#   scripts/mutation.sh [--module NAME ...] [--jobs N] [--timeout S] [--out DIR] [--table] [--missed]
#
# Not part of CI (a full run takes hours on 2 cores): run it after changing a core module, kill
# every surviving mutant with a sharper test or list it in docs/mutation.md as equivalent, with
# the reason. Results stay in DIR (default .cache/mutants/NAME/mutants.out: caught.txt,
# missed.txt, timeout.txt, unviable.txt, outcomes.json); the table is rewritten from every module
# that has results, so modules can be run one at a time (`--table`: only rewrite the table).
# `--missed`: after adding tests, run again only the mutants that the module's last full run
# missed (cargo-mutants -F with their names), into DIR/NAME-missed; the table keeps the full run.
#
# Modules (NAME: files | cargo test arguments): FILES and TESTS below.
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A FILES TESTS
FILES[proposals]="src/pipeline/proposals.rs";        TESTS[proposals]="--lib --test cli --test golden"
FILES[preprocess]="src/pipeline/preprocess.rs";      TESTS[preprocess]="--lib --test golden"
FILES[window]="src/video/window.rs";                 TESTS[window]="--lib --test frames --test golden"
FILES[output]="src/report/json.rs";                  TESTS[output]="--lib --test golden --test cli"
FILES[eval]="src/commands/eval/metric.rs src/commands/eval/accuracy.rs src/commands/eval/input.rs"
TESTS[eval]="--lib --test eval --test eval_cli"
FILES[accuracy]="src/commands/eval/accuracy.rs";    TESTS[accuracy]="--lib --test eval"
FILES[batch]="src/commands/batch/plan.rs src/commands/batch/sink.rs"; TESTS[batch]="--lib --test batch"
FILES[sink]="src/commands/batch/sink.rs";            TESTS[sink]="--lib --test batch"
FILES[contract]="src/model/contract.rs";             TESTS[contract]="--lib --test cli"
ALL=(proposals preprocess window output eval batch contract)  # accuracy, sink: parts of eval, batch, for quick runs

modules=()
table_only=
missed_only=
jobs=1
timeout=300
out=.cache/mutants
while (($#)); do
  case $1 in
    --module) modules+=("$2"); shift 2 ;;
    --jobs) jobs=$2; shift 2 ;;
    --timeout) timeout=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --table) table_only=1; shift ;;
    --missed) missed_only=1; shift ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) echo "mutation: unknown option $1" >&2; exit 2 ;;
  esac
done
((${#modules[@]})) || [[ -n $table_only ]] || modules=("${ALL[@]}")
command -v cargo-mutants >/dev/null ||
  { echo "mutation: cargo-mutants is not installed: cargo install cargo-mutants --locked" >&2; exit 2; }
for m in "${modules[@]+"${modules[@]}"}"; do
  [[ -n ${FILES[$m]:-} ]] || { echo "mutation: unknown module $m (modules: ${ALL[*]})" >&2; exit 2; }
done

# The build copies leave the gitignored .ort behind: point the tests at this checkout's library.
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$PWD/.ort/lib/libonnxruntime.so}
for m in "${modules[@]+"${modules[@]}"}"; do
  file_args=()
  for f in ${FILES[$m]}; do file_args+=(--file "$f"); done
  dest=$out/$m
  if [[ -n $missed_only ]]; then
    missed=$out/$m/mutants.out/missed.txt
    [[ -f $missed ]] || { echo "mutation: $m has no full run to take the missed mutants from ($missed)" >&2; exit 2; }
    [[ -s $missed ]] || { echo "mutation: $m: its last run missed nothing" >&2; continue; }
    # A name is "FILE:LINE:COL: DESCRIPTION"; the regular expression matches the description.
    while IFS= read -r name; do
      file_args+=(-F "$(printf '%s' "${name#*: }" | sed 's/[][\.*^$(){}+?|]/\\&/g')")
    done <"$missed"
    dest=$out/$m-missed
  fi
  mkdir -p "$dest"
  echo "mutation: $m: ${FILES[$m]} with cargo test ${TESTS[$m]}" >&2
  # Exit 2 means "some mutants survived": that is what the table reports, not a failure here.
  # shellcheck disable=SC2086
  cargo mutants "${file_args[@]}" --jobs "$jobs" --timeout "$timeout" --output "$dest" \
    --no-shuffle -- ${TESTS[$m]} || (($? == 2 || $? == 3))
done

# The table, from every module with results.
{
  echo "| module | files | tests | mutants | caught | missed | timeout | unviable | score |"
  echo "|---|---|---|---:|---:|---:|---:|---:|---:|"
  for m in "${ALL[@]}" accuracy sink; do
    dir=$out/$m/mutants.out
    [[ -d $dir ]] || continue
    count() { if [[ -s $dir/$1.txt ]]; then grep -c . "$dir/$1.txt"; else echo 0; fi; }
    caught=$(count caught); missed=$(count missed); timed=$(count timeout); unviable=$(count unviable)
    total=$((caught + missed + timed + unviable))
    viable=$((caught + missed + timed))
    score=$( ((viable)) && awk -v c="$((caught + timed))" -v v="$viable" 'BEGIN { printf "%.0f%%", 100 * c / v }' || echo -)
    echo "| $m | ${FILES[$m]} | \`${TESTS[$m]}\` | $total | $caught | $missed | $timed | $unviable | $score |"
  done
} > "$out/table.md"
cat "$out/table.md"
echo "mutation: the table is in $out/table.md; surviving mutants in $out/MODULE/mutants.out/missed.txt" >&2
