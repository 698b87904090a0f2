#!/usr/bin/env bash
# Benchmark (not a test): `importance-cli batch` against a shell loop of `importance-cli score`
# on the same clips, side by side in one run: clips/s and peak RSS (GNU time's %M, which for the
# loop is its largest `score` process). Also batch's peak RSS on N and 2N clips, to show that it
# does not grow with the clip count.
#
#   scripts/bench_batch.sh            # small set (24 and 48 fixture clips) and paper set (5)
#   SMALL=40 PAPER=0 scripts/bench_batch.sh
#
# Inputs are cached in .cache/bench/ (git-ignored): copies of fixtures/clips/textured.mp4
# (640x360, 30 frames, tiny models), 720p H.264 30-frame clips made with ffmpeg testsrc2, and
# paper-size models exported with random weights (several minutes the first time).
set -euo pipefail
cd "$(dirname "$0")/.."

SMALL=${SMALL:-24}   # fixture-sized clips; batch is also timed on twice as many
PAPER=${PAPER:-5}    # paper-size clips (about 3 s each on 2 cores); 0 skips the set
JOBS=${JOBS:-}       # batch --jobs (default: the CLI's)
BIN=target/release/importance-cli
CACHE=.cache/bench
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$PWD/.ort/lib/libonnxruntime.so}

if [[ ! -x /usr/bin/time ]]; then
    echo "installing GNU time" >&2
    apt-get install -y -qq time >/dev/null || sudo apt-get install -y -qq time >/dev/null
fi
cargo build --release --quiet
mkdir -p "$CACHE"

# n copies of a clip in a directory of its own (kept between runs).
clips_dir() { # name count source
    local dir=$CACHE/$1
    if [[ $(find "$dir" -name '*.mp4' 2>/dev/null | wc -l) -ne $2 ]]; then
        rm -rf "$dir" && mkdir -p "$dir"
        for i in $(seq 1 "$2"); do cp "$3" "$dir/clip$i.mp4"; done
    fi
    echo "$dir"
}

# Prints "<wall seconds> <peak RSS in KiB>" of a command; its own output is discarded.
measure() {
    local stats
    stats=$(mktemp)
    /usr/bin/time -f '%e %M' -o "$stats" "$@" >/dev/null 2>&1 || true
    cat "$stats"
    rm -f "$stats"
}

loop() { # dir models...
    local dir=$1
    shift
    measure bash -c 'dir=$1; shift; for f in "$dir"/*.mp4; do "$0" score "$f" "$@" >/dev/null || exit 1; done' \
        "$BIN" "$dir" "$@"
}

batch() { # dir models...
    local dir=$1 out
    shift
    out=$(mktemp -u "$CACHE/out.XXXXXX.jsonl")
    measure "$BIN" batch "$dir" --out "$out" --quiet ${JOBS:+--jobs "$JOBS"} "$@"
    if [[ $(wc -l <"$out") -ne $(find "$dir" -name '*.mp4' | wc -l) ]]; then
        echo "batch on $dir did not record every clip" >&2
        exit 1
    fi
    rm -f "$out"
}

rate() { awk -v n="$1" -v t="$2" 'BEGIN { printf "%.2f", (t > 0 ? n / t : 0) }'; }
mib() { awk -v k="$1" 'BEGIN { printf "%.0f", k / 1024 }'; }

ROWS=()
row() { # label clips loop_stats batch_stats
    local label=$1 n=$2 ls=($3) bs=($4)
    local lr=- lm=- speed=-
    if [[ ${#ls[@]} -eq 2 ]]; then
        lr=$(rate "$n" "${ls[0]}")
        lm=$(mib "${ls[1]}")
        speed=$(awk -v a="${ls[0]}" -v b="${bs[0]}" 'BEGIN { printf "%.2fx", a / b }')
    fi
    ROWS+=("$(printf '| %-26s | %5s | %12s | %13s | %7s | %14s | %15s |' \
        "$label" "$n" "$lr" "$(rate "$n" "${bs[0]}")" "$speed" "$lm" "$(mib "${bs[1]}")")")
}

# --- small clips, tiny models -------------------------------------------------------------------
TINY=(--importance-model fixtures/models/importance-tiny.onnx
    --detector-model fixtures/models/detector-tiny.onnx)
small=$(clips_dir small-$SMALL "$SMALL" fixtures/clips/textured.mp4)
double=$(clips_dir small-$((2 * SMALL)) $((2 * SMALL)) fixtures/clips/textured.mp4)
echo "small clips: $SMALL and $((2 * SMALL)) copies of textured.mp4 (640x360), tiny models" >&2
"$BIN" score "$small/clip1.mp4" "${TINY[@]}" >/dev/null # warm the page cache
row "640x360, tiny models" "$SMALL" "$(loop "$small" "${TINY[@]}")" "$(batch "$small" "${TINY[@]}")"
row "640x360, tiny models (2N)" $((2 * SMALL)) "" "$(batch "$double" "${TINY[@]}")"

# --- paper-size clips and models ----------------------------------------------------------------
if [[ $PAPER -gt 0 ]]; then
    IMP=$CACHE/importance-paper.onnx
    DET=$CACHE/detector-r50.onnx
    if [[ ! -f $IMP ]]; then
        echo "exporting $IMP (random weights)" >&2
        .venv/bin/python scripts/export.py importance --preset paper --random-init 0 --out "$IMP"
    fi
    if [[ ! -f $DET ]]; then
        echo "exporting $DET (random weights)" >&2
        .venv/bin/python scripts/export.py detector --arch maskrcnn_resnet50_fpn --weights random \
            --min-size 512 --out "$DET"
    fi
    src=$CACHE/testsrc2-720p.mp4
    if [[ ! -f $src ]]; then
        ffmpeg -v error -y -f lavfi -i testsrc2=size=1280x720:rate=30 -frames:v 30 \
            -c:v libx264 -pix_fmt yuv420p "$src"
    fi
    PAPER_MODELS=(--importance-model "$IMP" --detector-model "$DET")
    paper=$(clips_dir paper-$PAPER "$PAPER" "$src")
    echo "paper clips: $PAPER copies of a 720p 30-frame H.264 clip, paper-size models" >&2
    row "1280x720, paper models" "$PAPER" "$(loop "$paper" "${PAPER_MODELS[@]}")" \
        "$(batch "$paper" "${PAPER_MODELS[@]}")"
fi

echo
echo "$(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
echo "| set                        | clips | loop clips/s | batch clips/s | speedup | loop peak MiB | batch peak MiB |"
echo "|----------------------------|------:|-------------:|--------------:|--------:|--------------:|---------------:|"
printf '%s\n' "${ROWS[@]}"
