#!/usr/bin/env bash
# Put the ONNX Runtime shared library where importance-cli looks for it: .ort/lib/libonnxruntime.so
# (git-ignored, project-local). The `ort` crate's own download needs a CDN we cannot reach, so the
# library comes from the PyPI wheel instead. Idempotent: does nothing when the library is already there.
set -euo pipefail

ORT_VERSION=1.32.0
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
lib_dir="$root/.ort/lib"
lib="$lib_dir/libonnxruntime.so.$ORT_VERSION"
link="$lib_dir/libonnxruntime.so"
cache="$root/.cache/onnxruntime-$ORT_VERSION"

if [[ -f "$lib" && -L "$link" && "$(readlink "$link")" == "libonnxruntime.so.$ORT_VERSION" ]]; then
    echo "fetch_ort: $link already present"
    exit 0
fi

mkdir -p "$cache" "$lib_dir"
wheel="$(ls "$cache"/onnxruntime-"$ORT_VERSION"-*.whl 2>/dev/null | head -n 1 || true)"
if [[ -z "$wheel" ]]; then
    python3 -m pip download --quiet --no-deps --only-binary=:all: \
        --dest "$cache" "onnxruntime==$ORT_VERSION"
    wheel="$(ls "$cache"/onnxruntime-"$ORT_VERSION"-*.whl | head -n 1)"
fi

# Unzip to a temporary name first so an interrupted run never leaves a half-written library.
tmp="$(mktemp -d "$lib_dir/.fetch.XXXXXX")"
trap 'rm -rf "$tmp"' EXIT
unzip -q -j -o "$wheel" "onnxruntime/capi/libonnxruntime.so.$ORT_VERSION" -d "$tmp"
mv -f "$tmp/libonnxruntime.so.$ORT_VERSION" "$lib"
ln -sfn "libonnxruntime.so.$ORT_VERSION" "$link"
echo "fetch_ort: installed $lib"
