#!/usr/bin/env bash
# Install importance-cli into a prefix, so that it runs from any directory:
#
#   PREFIX/bin/importance-cli
#   PREFIX/lib/                              libonnxruntime.so (from .ort/lib), and OpenVINO's
#                                            libraries (from .openvino/lib) when the binary has it
#   PREFIX/share/importance-cli/models/      road/ and synth/ (the model sets of models/), each with
#                                            importance.onnx and detector.onnx
#
# The binary finds these relative to itself (docs/architecture.md, "Install and look-up");
# flags and the variables ORT_DYLIB_PATH, OPENVINO_LIB_DIR and IMPORTANCE_CLI_MODELS come first.
#
#   scripts/install.sh --prefix DIR [--features openvino] [--binary FILE]
#
# --features: build the release binary with these cargo features (default: none).
# --binary FILE: install FILE instead of building (the OpenVINO libraries go with it when its
#   `--version` says OpenVINO is built in).
# Needs what scripts/setup.sh provides: the FFmpeg libraries the binary links to, .ort/lib (and
# .openvino/lib for an OpenVINO build).
set -euo pipefail
cd "$(dirname "$0")/.."

usage() {
    awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0" >&2
    exit 2
}

prefix="" features="" binary=""
while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) prefix="${2:?--prefix needs a folder}"; shift 2 ;;
        --features) features="${2:?--features needs a list}"; shift 2 ;;
        --binary) binary="${2:?--binary needs a file}"; shift 2 ;;
        -h|--help) usage ;;
        *) echo "install: unknown argument $1" >&2; usage ;;
    esac
done
[ -n "$prefix" ] || { echo "install: --prefix DIR is required" >&2; usage; }

if [ -z "$binary" ]; then
    cargo build --release --locked ${features:+--features "$features"}
    binary=target/release/importance-cli
fi
[ -x "$binary" ] || { echo "install: $binary is not an executable" >&2; exit 1; }
ort=.ort/lib/libonnxruntime.so
[ -e "$ort" ] || { echo "install: no $ort (run scripts/fetch_ort.sh)" >&2; exit 1; }
sets=(road synth)
for set in "${sets[@]}"; do
    for model in "models/$set/importance.onnx" "models/$set/detector.onnx"; do
        [ -e "$model" ] || { echo "install: no $model" >&2; exit 1; }
    done
done

mkdir -p "$prefix/bin" "$prefix/lib" "$prefix/share/importance-cli/models"
install -m 755 "$binary" "$prefix/bin/importance-cli"
# The library under its versioned name and the plain name pointing at it, as in .ort/lib.
cp -P .ort/lib/libonnxruntime.so* "$prefix/lib/"
# The models' own files (models/synth holds links to the bundled demo models), with the road
# models' provenance and the licence of the YOLOX-Nano they are made from.
for set in "${sets[@]}"; do
    mkdir -p "$prefix/share/importance-cli/models/$set"
    cp -L "models/$set/importance.onnx" "models/$set/detector.onnx" "$prefix/share/importance-cli/models/$set/"
done
cp models/road/README.md "$prefix/share/importance-cli/models/road/"
cp models/road/yolox-nano/LICENSE "$prefix/share/importance-cli/models/road/LICENSE-YOLOX"

if "$binary" --version | grep -q '^OpenVINO: built in'; then
    [ -d .openvino/lib ] || { echo "install: no .openvino/lib (run scripts/fetch_openvino.sh)" >&2; exit 1; }
    # The C library finds the others beside it (RPATH $ORIGIN), the plugins too.
    cp -P .openvino/lib/lib* .openvino/lib/*.json "$prefix/lib/"
fi

echo "install: $prefix/bin/importance-cli"
"$prefix/bin/importance-cli" --version | sed 's/^/install:   /'
