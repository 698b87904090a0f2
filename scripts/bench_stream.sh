#!/usr/bin/env bash
# Peak memory of `importance-cli stream` on a 1-minute and a 10-minute video: frames are decoded
# once into a ring of T, so the two should be within 10% of each other.
#
# The videos (640x360, 30 fps, H.264, a moving test pattern) are generated once with the ffmpeg
# CLI into .cache/bench/ (git-ignored). Peak RSS comes from GNU time (`/usr/bin/time -v`;
# installed with apt-get if missing). Uses the release binary and the tiny fixture models.
#
# Usage: scripts/bench_stream.sh [STRIDE]   (default 30)
set -euo pipefail
cd "$(dirname "$0")/.."

stride="${1:-30}"
cache=.cache/bench
mkdir -p "$cache"

command -v ffmpeg >/dev/null || { echo "bench_stream.sh: ffmpeg not found (apt-get install ffmpeg)" >&2; exit 1; }
if [ ! -x /usr/bin/time ]; then
    echo "bench_stream.sh: installing GNU time" >&2
    if [ "$(id -u)" -eq 0 ]; then apt-get install -y -qq time >/dev/null; else sudo apt-get install -y -qq time >/dev/null; fi
fi

cargo build --release --quiet
bin=target/release/importance-cli
models=(--importance-model fixtures/models/importance-tiny.onnx --detector-model fixtures/models/detector-tiny.onnx)
if [ -z "${ORT_DYLIB_PATH:-}" ] && [ -f .ort/lib/libonnxruntime.so ]; then
    export ORT_DYLIB_PATH="$PWD/.ort/lib/libonnxruntime.so"
fi

video() { # minutes -> path (generated once)
    local path="$cache/testsrc2-360p-30fps-$1min.mp4"
    if [ ! -f "$path" ]; then
        echo "generating $path" >&2
        ffmpeg -nostdin -v error -y -f lavfi -i testsrc2=s=640x360:rate=30 \
            -frames:v $(( $1 * 60 * 30 )) -c:v libx264 -preset ultrafast -pix_fmt yuv420p -g 60 \
            "$path.partial.mp4"
        mv "$path.partial.mp4" "$path"
    fi
    echo "$path"
}

measure() { # video -> "peak_kib records seconds"
    local log out
    log="$(mktemp)"
    out="$(mktemp)"
    /usr/bin/time -v "$bin" stream "$1" "${models[@]}" --stride "$stride" --out "$out" 2>"$log"
    local rss secs
    rss="$(awk -F': ' '/Maximum resident set size/ {print $2}' "$log")"
    secs="$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$log")"
    echo "$rss $(wc -l <"$out") $secs"
    rm -f "$log" "$out"
}

short="$(video 1)"
long="$(video 10)"
read -r rss1 n1 t1 <<<"$(measure "$short")"
read -r rss10 n10 t10 <<<"$(measure "$long")"

awk -v n1="$n1" -v r1="$rss1" -v t1="$t1" -v n10="$n10" -v r10="$rss10" -v t10="$t10" 'BEGIN {
    printf "%-8s %8s %14s %10s\n", "video", "records", "peak RSS MiB", "wall"
    printf "%-8s %8d %14.1f %10s\n", "1 min", n1, r1 / 1024, t1
    printf "%-8s %8d %14.1f %10s\n", "10 min", n10, r10 / 1024, t10
    printf "10 min / 1 min peak RSS: %.3f\n", r10 / r1
    exit (r10 / r1 > 1.10 || r10 / r1 < 0.90) ? 1 : 0
}' || { echo "bench_stream.sh: peak RSS differs by more than 10%" >&2; exit 1; }
