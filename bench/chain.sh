#!/usr/bin/env bash
# The whole chain on ground truth (bench/chain/run.py): the accuracy generator's scenes play in
# real time through `polecam run` (wizard calibration from noisy GPS points), its CPMs go over
# UDP to a live `moderator run` whose zone lies behind the pole on the generated road, merge
# requests arrive as datagrams, and every robot cycle is scored against the trajectories.
#   bash bench/chain.sh [--json] [--scenes 0,1,2] [--frames N] [--merge continuous|random]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ] || ! command -v ffmpeg >/dev/null; then bash scripts/setup.sh >&2; fi
cargo build --release --quiet --bin polecam >&2
cargo build --release --quiet -p moderator-cli --bin moderator >&2
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}"
exec .venv/bin/python bench/chain/run.py "$@"
