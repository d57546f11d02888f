#!/usr/bin/env bash
# Installs everything (scripts/setup.sh), builds, and runs the demo: both camera paths on the
# shared videos, CPMs at 5 Hz over UDP to a local listener, objects, annotated frames and a
# pcap under out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --bin polecam
export ORT_DYLIB_PATH="$(bash scripts/ort-path.sh)" ORT_DISABLE_TELEMETRY=1
mkdir -p out
./target/release/polecam listen --bind udp://127.0.0.1:4400 > out/received.jsonl &
listener=$!
trap 'kill $listener 2>/dev/null || true' EXIT
echo "live view: http://127.0.0.1:9180/live (while the demo runs)"
./target/release/polecam run --config configs/demo.toml --obu udp://127.0.0.1:4400 --framing btp-b \
  --pcap out/cpm.pcap --objects-out out/objects.jsonl --annotate out/annotated "$@"
sleep 0.3
echo "objects: out/objects.jsonl ($(wc -l < out/objects.jsonl) lines); annotated frames: out/annotated/;"
echo "CPMs received by the listener: out/received.jsonl ($(wc -l < out/received.jsonl) lines); pcap: out/cpm.pcap"
