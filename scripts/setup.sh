#!/usr/bin/env bash
# One idempotent set-up for a fresh machine: system packages (FFmpeg for video-rs), the ONNX Runtime
# shared library (.ort/), the OpenVINO libraries for `--features openvino` builds (.openvino/), the
# Python environment (.venv/), the release binary and the Python bindings.
# Re-running skips whatever is already in place.
set -euo pipefail
cd "$(dirname "$0")/.."

# chromium and chromium-driver: the review page's browser test (tests/python/test_review_page.py).
# binutils: readelf, for tests/install.rs (which FFmpeg libraries the binary links).
APT_PACKAGES=(pkg-config clang libclang-dev libavcodec-dev libavformat-dev libavutil-dev libswscale-dev
  libswresample-dev libavdevice-dev libavfilter-dev ffmpeg python3-venv time binutils chromium chromium-driver)

say() { printf 'setup: %s\n' "$*" >&2; }

missing=()
for package in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
done
if ((${#missing[@]})); then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  say "installing ${missing[*]}"
  # A fresh machine's unattended upgrades (or another setup) may hold dpkg's lock: wait for it.
  wait_lock=(-o DPkg::Lock::Timeout=600)
  $sudo apt-get "${wait_lock[@]}" update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get "${wait_lock[@]}" install -y -qq --no-install-recommends \
    "${missing[@]}" >/dev/null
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

# The Python bindings (bindings/python, `import importance_cli`) installed into .venv as an
# editable package: rebuilt only when the Rust they are made of changes (the library, the
# bindings, the manifests and the lock file; their hash is kept beside the venv).
stamp=.venv/.bindings.sha256
want=$(find src bindings/python/src -name '*.rs' | LC_ALL=C sort |
  cat - <(printf '%s\n' Cargo.toml Cargo.lock bindings/python/Cargo.toml bindings/python/pyproject.toml) |
  xargs cat | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] || ! .venv/bin/python -c "import importance_cli._native" 2>/dev/null; then
  say "building the Python bindings into .venv (maturin)"
  (cd bindings/python && VIRTUAL_ENV="$OLDPWD/.venv" "$OLDPWD/.venv/bin/maturin" develop --release --locked --quiet)
  echo "$want" >"$stamp"
fi
say "ready: target/release/importance-cli, and importance_cli in .venv"
