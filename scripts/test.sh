#!/usr/bin/env bash
# Sets everything up, then runs every check: formatting, lints, Rust tests (the default build, then
# the build with the OpenVINO backend), Python lint and tests.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export ORT_DYLIB_PATH="$PWD/.ort/lib/libonnxruntime.so"
cargo fmt --check
cargo clippy --locked --all-targets --quiet -- -D warnings
# The Python bindings, a second member of the workspace (pyo3 finds the venv's Python).
cargo fmt --check -p importance-cli-python
PYO3_PYTHON="$PWD/.venv/bin/python" cargo clippy --locked -p importance-cli-python --all-targets --quiet -- -D warnings
cargo test --locked --release
# The second backend (cargo feature `openvino`, libraries from scripts/fetch_openvino.sh).
cargo clippy --locked --all-targets --features openvino --quiet -- -D warnings
cargo test --locked --release --features openvino
# pytest runs the binary that the feature build left in target/release (tests/python/test_openvino.py).
export IMPORTANCE_CLI_REQUIRE_OPENVINO=1
.venv/bin/ruff check scripts tests/python bindings/python/python
.venv/bin/ruff format --check scripts tests/python bindings/python/python
# tests/python/test_bindings.py and test_ray.py (a two-node Ray cluster; about a minute) fail
# rather than skip when the bindings are missing.
export IMPORTANCE_CLI_REQUIRE_BINDINGS=1
# pytest gets an empty HOME of its own (removed after), so that nothing earlier runs left in the
# home folder (~/.ray/auth_token, caches) can hide a missing step; nothing it runs needs ~/.cargo.
home=$(mktemp -d)
trap 'rm -rf "$home"' EXIT
HOME="$home" .venv/bin/python -m pytest -q
