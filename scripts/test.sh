#!/usr/bin/env bash
# Runs every test of the workspace (unit, golden, integration, fuzz-style) against the real
# ONNX Runtime, OpenCV and UDP sockets. Needs scripts/setup.sh to have run once.
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="$(bash scripts/ort-path.sh)"
export ORT_DISABLE_TELEMETRY=1
export PATH="$PWD/.venv/bin:$PATH"   # python3 with asn1tools for the cross-check tests
# The benchmarks are built too (not run): a bench that no longer compiles is found here, not
# by the next person who measures (bench/cpm_codec.rs went unbuilt for a session).
cargo build --release --workspace --benches
cargo test --release --workspace "$@"
