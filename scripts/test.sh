#!/usr/bin/env bash
# Checks formatting and clippy, then runs every test of the workspace (unit, golden,
# integration, fuzz-style) against the real
# ONNX Runtime, OpenCV and UDP sockets. Needs scripts/setup.sh to have run once.
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="$(bash scripts/ort-path.sh)"
export ORT_DISABLE_TELEMETRY=1
export PATH="$PWD/.venv/bin:$PATH"   # python3 with asn1tools for the cross-check tests
# The house's habits first: one format (rustfmt.toml) and no clippy warning. Clippy runs in
# the release profile so that it reuses the dependencies the build below compiles.
cargo fmt --all --check
cargo clippy --release --workspace --all-targets -- -D warnings
# The benchmarks are built too (not run): a bench that no longer compiles is found here, not
# by the next person who measures (bench/cpm_codec.rs went unbuilt for a session).
cargo build --release --workspace --benches
cargo test --release --workspace "$@"
