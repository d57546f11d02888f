#!/usr/bin/env bash
# The long fuzz run: N random + mutated inputs (default 1,000,000) into every parser of
# untrusted input (GN, BTP, whole datagrams, CPM, CAM, DENM, the merge datagram, both
# configs, calibration, GPS CSV); 0 panics allowed, caught or not. Figures go to
# bench/RESULTS.md by hand; the JSON report to $OUT (default target/fuzz.json).
# CI runs a 20,000-input pass of the same binary (crates/fuzz/tests/short_pass.rs).
set -euo pipefail
cd "$(dirname "$0")/.."
N="${1:-1000000}"
OUT="${OUT:-target/fuzz.json}"
cargo build --release -p fuzz --bin fuzz-decoders >&2
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}"
exec target/release/fuzz-decoders --inputs "$N" --seed "${SEED:-1}" --json "$OUT"
