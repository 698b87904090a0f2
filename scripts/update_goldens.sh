#!/usr/bin/env bash
# Regenerate the golden outputs in fixtures/expected/ from the release binary and the tiny
# fixture models. Run it after an intended change of output (new fixture models, a pipeline fix),
# then review the diff:
#
#     scripts/update_goldens.sh && git diff fixtures/expected
#
# tests/golden.rs compares against these files and never writes them.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

cargo build --release --quiet
bin="target/release/importance-cli"
models=(--importance-model fixtures/models/importance-tiny.onnx
        --detector-model fixtures/models/detector-tiny.onnx)
mkdir -p fixtures/expected

# One case a line: golden name, clip, extra arguments (tests/golden.rs has the same list).
while read -r name clip extra; do
    [[ -z "$name" || "$name" == \#* ]] && continue
    out="fixtures/expected/$name.json"
    # shellcheck disable=SC2086 # $extra is a list of flags
    "$bin" score "$clip" "${models[@]}" $extra --pretty > "$out.tmp"
    mv "$out.tmp" "$out"
    echo "update_goldens: $out"
done <<'CASES'
textured.mp4 fixtures/clips/textured.mp4
textured.mkv fixtures/clips/textured.mkv
index.mp4 fixtures/clips/index.mp4
index.mkv fixtures/clips/index.mkv
frames fixtures/clips/frames
short10.mp4 fixtures/clips/short10.mp4 --pad-short
CASES
