#!/usr/bin/env bash
# The soak under faults (bench/soak_faults.py): the pole, the robot and the broker at real time
# on the demo footage looped, with camera, OBU and broker faults on a 60 s schedule; per fault
# the time to detect and to recover, what the robot decided meanwhile, memory and descriptors
# over time, CPM cycles missed outside the faults, and whether the recording survived.
#   bash bench/soak.sh [--minutes 60] [--out DIR] [--json]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ] || ! command -v ffmpeg >/dev/null || ! command -v mosquitto >/dev/null; then
    bash scripts/setup.sh >&2
fi
cargo build --release --quiet --bin polecam >&2
cargo build --release --quiet -p moderator-cli --bin moderator >&2
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}" ORT_DISABLE_TELEMETRY=1
exec .venv/bin/python bench/soak_faults.py "$@"
