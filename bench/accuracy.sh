#!/usr/bin/env bash
# Ground-truth accuracy benchmark (bench/accuracy/run.py): renders the synthetic drive-by
# scenes, calibrates them with the wizard, runs the pipeline and scores it against the truth.
# One command from a fresh clone: installs what it needs (scripts/setup.sh), builds, runs.
#   bash bench/accuracy.sh [--json] [--scenes 0,1,2] [--frames N] [--variants a,b]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ] || ! command -v ffmpeg >/dev/null; then bash scripts/setup.sh >&2; fi
cargo build --release --quiet --bin polecam >&2
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}"
exec .venv/bin/python bench/accuracy/run.py "$@"
