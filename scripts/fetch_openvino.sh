#!/usr/bin/env bash
# Put the OpenVINO shared libraries where importance-cli (built with `--features openvino`) looks
# for them: .openvino/lib/ (git-ignored, project-local). They come from the PyPI wheel, whose
# openvino/libs/ holds the C API, the CPU plugin and the ONNX frontend side by side (the plugins are
# found beside the core library, so the folder is copied whole). Idempotent: does nothing when the
# libraries are already there.
set -euo pipefail

OV_VERSION=2026.4.1
# The wheel's C library carries only this suffix (no unversioned name); see below.
OV_C_SUFFIX=2641
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
lib_dir="$root/.openvino/lib"
stamp="$lib_dir/.version"
cache="$root/.cache/openvino-$OV_VERSION"

if [[ -f "$stamp" && "$(cat "$stamp")" == "$OV_VERSION" && -e "$lib_dir/libopenvino_c.so" ]]; then
    echo "fetch_openvino: $lib_dir already present"
    exit 0
fi

mkdir -p "$cache" "$root/.openvino"
wheel="$(ls "$cache"/openvino-"$OV_VERSION"-*.whl 2>/dev/null | head -n 1 || true)"
if [[ -z "$wheel" ]]; then
    python3 -m pip download --quiet --no-deps --only-binary=:all: \
        --dest "$cache" "openvino==$OV_VERSION"
    wheel="$(ls "$cache"/openvino-"$OV_VERSION"-*.whl | head -n 1)"
fi

# Unzip into a temporary folder beside the final one and move it into place in one rename, so an
# interrupted run never leaves a half-filled library folder.
tmp="$(mktemp -d "$root/.openvino/.fetch.XXXXXX")"
trap 'rm -rf "$tmp"' EXIT
unzip -q -o "$wheel" 'openvino/libs/*' -d "$tmp"
mv "$tmp/openvino/libs" "$tmp/lib"
# The `openvino` crate's runtime linking looks for the unversioned name only.
if [[ ! -e "$tmp/lib/libopenvino_c.so" ]]; then
    ln -s "libopenvino_c.so.$OV_C_SUFFIX" "$tmp/lib/libopenvino_c.so"
fi
[[ -e "$tmp/lib/libopenvino_c.so" ]] || {
    echo "fetch_openvino: the wheel has no libopenvino_c.so.$OV_C_SUFFIX" >&2
    exit 1
}
echo "$OV_VERSION" >"$tmp/lib/.version"
rm -rf "$lib_dir.old"
[[ -d "$lib_dir" ]] && mv "$lib_dir" "$lib_dir.old"
mv "$tmp/lib" "$lib_dir"
rm -rf "$lib_dir.old"
echo "fetch_openvino: installed $lib_dir ($(du -sh "$lib_dir" | cut -f1))"
