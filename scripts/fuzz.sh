#!/usr/bin/env bash
# Fuzz the hand-written parsers (tests/fuzz.rs): the ONNX metadata reader, the --proposals file,
# batch records. Not part of CI's time budget (CI runs 2,000 inputs per parser).
#
#   scripts/fuzz.sh [CASES_PER_RUN (100000)] [SEEDS ("1 2 3")]
#
# Any failing input is written to fixtures/fuzz/<parser>/ and the run fails; commit the file
# with the fix, so that `regressions_never_panic` replays it in every test run. Prints a table.
set -euo pipefail
cd "$(dirname "$0")/.."
cases=${1:-100000}
seeds=${2:-1 2 3}
cargo build --release --quiet --tests
printf '| seed | parser | inputs | failed |\n|---:|---|---:|---:|\n'
status=0
for seed in $seeds; do
  log=$(FUZZ_CASES=$cases FUZZ_SEED=$seed cargo test --release --quiet --test fuzz fuzz_every_parser \
    -- --nocapture 2>&1) || status=1
  sed -n 's/^fuzz: \([a-z_]*\): \([0-9]*\) inputs, \([0-9]*\) failed$/| '"$seed"' | \1 | \2 | \3 |/p' <<<"$log"
done
exit $status
