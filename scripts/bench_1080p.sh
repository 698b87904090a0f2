#!/usr/bin/env bash
# `stream --stride 1` with the road models at 720p, 1080p and 4K, two binaries side by side in one
# run (issue 36): frames/s, the 1080p / 720p per-frame cost, the per-stage milliseconds of
# `--timings` (medians), peak RSS (GNU time), and peak RSS on a 1-minute against a 10-minute 1080p
# video (default stride, once a second: every frame is still decoded).
#
# The clips are fixtures/real/udacity-vehicle-detection/test_video.mp4 (1280x720, 25 fps, 38
# frames) played 8 times in a row (304 frames) and scaled with ffmpeg to 1920x1080 and 3840x2160
# (H.264, yuv420p), made once in a temporary folder. The detector is models/road/detector.onnx
# with `"working_size": {"longest": 416}` in its metadata (added to a copy when the file has
# none; a binary that does not know the key ignores it). frames/s = frames / wall-clock seconds of
# the whole command, model loading included.
#
# Then `batch` against the independent Python road pipeline on the real clips and on the 720p and
# 1080p copies (seconds per clip, model loading included).
#
# Usage: scripts/bench_1080p.sh [--old BIN] [--new BIN] [--no-long]
#   --old BIN   a second binary to run beside it (e.g. one built from an older commit into a
#               temporary folder); without it only --new runs
#   --new BIN   default: this checkout's target/release/importance-cli (built here)
#   --no-long   leave out the 1-minute / 10-minute rows
#   --clips DIR keep the clips in DIR and reuse those already there (default: a temporary folder)
#   --importance MODEL  the importance model (default models/road/importance.onnx, the default
#               road model; models/road/importance-static.onnx for a binary that predates it)
#   --old-detector FILE  the detector of the --old rows (default: models/road/detector.onnx, as
#               for --new), e.g. the 416x416 letterbox made without `export.py yolo --rect`
#   --old-args "ARGS"    extra `stream` and `batch` arguments of the --old rows, e.g.
#               "--threads 2" (with an explicit thread count `stream` runs no second detector)
set -euo pipefail
cd "$(dirname "$0")/.."

old="" new="" long=1 clips_dir="" importance=models/road/importance.onnx
old_detector=models/road/detector.onnx old_args=""
while [ $# -gt 0 ]; do
    case "$1" in
        --old) old="$2"; shift 2 ;;
        --old-detector) old_detector="$2"; shift 2 ;;
        --old-args) old_args="$2"; shift 2 ;;
        --new) new="$2"; shift 2 ;;
        --no-long) long=0; shift ;;
        --clips) clips_dir="$2"; shift 2 ;;
        --importance) importance="$2"; shift 2 ;;
        *) echo "bench_1080p.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
if [ -z "$new" ]; then
    cargo build --release --quiet
    new=target/release/importance-cli
fi
bins=("$new")
names=("new")
if [ -n "$old" ]; then
    bins=("$old" "$new")
    names=("old" "new")
fi
command -v ffmpeg >/dev/null || { echo "bench_1080p.sh: ffmpeg not found" >&2; exit 1; }
[ -x /usr/bin/time ] || { echo "bench_1080p.sh: GNU time not found (apt-get install time)" >&2; exit 1; }
if [ -z "${ORT_DYLIB_PATH:-}" ] && [ -f .ort/lib/libonnxruntime.so ]; then
    export ORT_DYLIB_PATH="$PWD/.ort/lib/libonnxruntime.so"
fi
py=.venv/bin/python

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
src=fixtures/real/udacity-vehicle-detection/test_video.mp4

# The road detectors with their working size.
with_working_size() { # source destination
    "$py" - "$1" "$2" <<'EOF'
import json, sys
import onnx
m = onnx.load(sys.argv[1])
for p in m.metadata_props:
    if p.key == "importance-cli":
        meta = json.loads(p.value)
        meta.setdefault("working_size", {"longest": 416})
        p.value = json.dumps(meta)
onnx.save(m, sys.argv[2])
EOF
}
with_working_size models/road/detector.onnx "$tmp/detector.onnx"
with_working_size "$old_detector" "$tmp/old-detector.onnx"
# Each binary's model and extra arguments, as words, by its index in bins.
model_args=("--importance-model $importance --detector-model $tmp/detector.onnx")
if [ -n "$old" ]; then
    model_args=("--importance-model $importance --detector-model $tmp/old-detector.onnx $old_args"
                "--importance-model $importance --detector-model $tmp/detector.onnx")
fi

clips_dir="${clips_dir:-$tmp}"
mkdir -p "$clips_dir"
copy() { # name scale loops -> path (kept when --clips DIR already has it)
    local out="$clips_dir/$1.mp4"
    if [ ! -s "$out" ]; then
        ffmpeg -nostdin -v error -y -stream_loop "$(( $3 - 1 ))" -i "$src" -vf "scale=$2" \
            -c:v libx264 -preset veryfast -crf 18 -pix_fmt yuv420p "$out.partial.mp4"
        mv "$out.partial.mp4" "$out"
    fi
    echo "$out"
}
echo "making the clips in $clips_dir" >&2
c720="$(copy 720p 1280:720 8)"
c1080="$(copy 1080p 1920:1080 8)"
c2160="$(copy 2160p 3840:2160 8)"

load() { cut -d' ' -f1-3 /proc/loadavg; }

run() { # index clip extra... -> "fps rss_mib decode preprocess detect importance records"
    local i="$1" clip="$2"; shift 2
    local log="$tmp/time.log" out="$tmp/out.jsonl"
    # shellcheck disable=SC2086  # the model arguments are words
    /usr/bin/time -v "${bins[$i]}" stream "$clip" ${model_args[$i]} --timings --out "$out" "$@" 2>"$log" >/dev/null
    "$py" - "$log" "$out" <<'EOF'
import json, re, statistics, sys
log = open(sys.argv[1]).read()
rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", log).group(1)) / 1024
wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (.*)", log).group(1)
secs = sum(float(x) * 60**i for i, x in enumerate(reversed(wall.split(":"))))
records = [json.loads(line) for line in open(sys.argv[2])]
frames = records[-1]["frame"]["index"] + 1
t = [r["timings_ms"] for r in records[2:]] or [r["timings_ms"] for r in records]
med = lambda k: statistics.median(x[k] for x in t)
print(f"{frames / secs:.1f} {rss:.0f} {med('decode'):.1f} {med('preprocess'):.1f} "
      f"{med('detect'):.1f} {med('importance'):.1f} {len(records)}")
EOF
}

echo "load average before: $(load)"
declare -A fps
printf '%-4s %-6s %9s %9s %9s %11s %9s %11s\n' bin clip frames/s "RSS MiB" decode preprocess detect importance
for i in "${!bins[@]}"; do
    for res in 720p 1080p 2160p; do
        clip="$clips_dir/$res.mp4"
        read -r f rss d p det imp _ <<<"$(run "$i" "$clip" --stride 1)"
        fps["${names[$i]},$res"]="$f"
        printf '%-4s %-6s %9s %9s %9s %11s %9s %11s\n' "${names[$i]}" "$res" "$f" "$rss" "$d" "$p" "$det" "$imp"
    done
done
for n in "${names[@]}"; do
    awk -v a="${fps[$n,720p]}" -v b="${fps[$n,1080p]}" -v n="$n" \
        'BEGIN { printf "%s: 1080p / 720p cost per frame: %.2f\n", n, a / b }'
done

# `batch` against the independent Python road pipeline (scripts/road_pipeline.py: OpenCV, the raw
# YOLOX-Nano in onnxruntime), one process each over the same clips, model loading and start-up
# included, alternating, median of 3: the 3 real clips, then the 720p and 1080p copies.
real=(fixtures/real/udacity-vehicle-detection/test_video.mp4 fixtures/real/udacity-lanelines/solidWhiteRight.mp4
      fixtures/real/derived/test_video_right_lane.mp4)
wall() { # command... -> seconds
    /usr/bin/time -f %e -o "$tmp/wall" "$@" >/dev/null 2>&1 || { echo "bench_1080p.sh: failed: $*" >&2; exit 1; }
    cat "$tmp/wall"
}
median3() { printf '%s\n' "$@" | sort -g | sed -n 2p; }
printf '%-4s %-22s %9s %12s %12s %8s\n' bin clips clips "python s" "batch s" ratio
for i in "${!bins[@]}"; do
    for set in real copies; do
        if [ "$set" = real ]; then clips=("${real[@]}"); else clips=("$c720" "$c1080"); fi
        py_runs=() batch_runs=()
        for _ in 1 2 3; do
            py_runs+=("$(wall "$py" scripts/road_pipeline.py "${clips[@]}")")
            # shellcheck disable=SC2086
            batch_runs+=("$(wall "${bins[$i]}" batch "${clips[@]}" ${model_args[$i]} --quiet --out "$tmp/batch.$RANDOM.jsonl")")
        done
        p="$(median3 "${py_runs[@]}")" b="$(median3 "${batch_runs[@]}")"
        awk -v n="${names[$i]}" -v s="$set" -v k="${#clips[@]}" -v p="$p" -v b="$b" \
            'BEGIN { printf "%-4s %-22s %9d %12.3f %12.3f %8.2f\n", n, s, k, p / k, b / k, p / b }'
    done
done

if [ "$long" = 1 ]; then
    # 1 minute = 1500 frames at 25 fps (test_video played 40 times), 10 minutes = 400 times.
    echo "making the 1- and 10-minute 1080p videos" >&2
    m1="$(copy 1min 1920:1080 40)"
    m10="$(copy 10min 1920:1080 400)"
    printf '%-4s %-7s %9s %9s\n' bin video records "RSS MiB"
    for i in "${!bins[@]}"; do
        for v in 1min 10min; do
            read -r _ rss _ _ _ _ n <<<"$(run "$i" "$clips_dir/$v.mp4")"
            printf '%-4s %-7s %9s %9s\n' "${names[$i]}" "$v" "$n" "$rss"
        done
    done
fi
echo "load average after: $(load) ($(nproc) CPUs)"
