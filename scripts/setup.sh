#!/usr/bin/env bash
# One idempotent set-up for a fresh machine: system packages (FFmpeg for video-rs), the ONNX Runtime
# shared library (.ort/), the OpenVINO libraries for `--features openvino` builds (.openvino/), the
# Python environment (.venv/) and the release binary.
# Re-running skips whatever is already in place.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(pkg-config clang libclang-dev libavcodec-dev libavformat-dev libavutil-dev libswscale-dev
  libswresample-dev libavdevice-dev libavfilter-dev ffmpeg python3-venv time)

say() { printf 'setup: %s\n' "$*" >&2; }

missing=()
for package in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
done
if ((${#missing[@]})); then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  say "installing ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

scripts/fetch_ort.sh
scripts/fetch_openvino.sh

# The venv is rebuilt only when the pinned requirements change (their hash is kept beside it).
stamp=.venv/.requirements.sha256
want=$(sha256sum scripts/requirements.txt | cut -d' ' -f1)
if [ ! -x .venv/bin/python ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "creating .venv (PyTorch and ONNX tooling; about 3 GB)"
  python3 -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r scripts/requirements.txt
  echo "$want" >"$stamp"
fi

say "building the release binary"
cargo build --release --locked --quiet
say "ready: target/release/importance-cli"
