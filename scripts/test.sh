#!/usr/bin/env bash
# Sets everything up, then runs every check: formatting, lints, Rust tests (the default build, then
# the build with the OpenVINO backend), Python lint and tests.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export ORT_DYLIB_PATH="$PWD/.ort/lib/libonnxruntime.so"
cargo fmt --check
cargo clippy --locked --all-targets --quiet -- -D warnings
cargo test --locked --release
# The second backend (cargo feature `openvino`, libraries from scripts/fetch_openvino.sh).
cargo clippy --locked --all-targets --features openvino --quiet -- -D warnings
cargo test --locked --release --features openvino
# pytest runs the binary that the feature build left in target/release (tests/python/test_openvino.py).
export IMPORTANCE_CLI_REQUIRE_OPENVINO=1
.venv/bin/ruff check scripts tests/python
.venv/bin/ruff format --check scripts tests/python
.venv/bin/python -m pytest -q
