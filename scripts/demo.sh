#!/usr/bin/env bash
# Installs everything (scripts/setup.sh), builds, and runs the demo: both camera paths on the
# shared videos, CPMs at 5 Hz over UDP to a local listener and over MQTT to a local broker,
# objects, annotated frames and a pcap under out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --release --bin polecam
export ORT_DYLIB_PATH="$(bash scripts/ort-path.sh)" ORT_DISABLE_TELEMETRY=1
mkdir -p out
./target/release/polecam listen --bind udp://127.0.0.1:4400 > out/received.jsonl &
listener=$!
# The broker: Debian's mosquitto service if it runs on 1883, else a private one for the demo.
broker=""
if ! (exec 3<>/dev/tcp/127.0.0.1/1883) 2>/dev/null; then
  printf '%s\nlistener 1883 127.0.0.1\nallow_anonymous true\npersistence false\nset_tcp_nodelay true\n' \
    "$([ "$(id -u)" = 0 ] && echo 'user root')" > out/mosquitto.conf
  "$(command -v mosquitto || echo /usr/sbin/mosquitto)" -c out/mosquitto.conf 2> out/mosquitto.log &
  broker=$!
  for _ in $(seq 50); do (exec 3<>/dev/tcp/127.0.0.1/1883) 2>/dev/null && break; sleep 0.1; done
fi
# An independent subscriber (paho-mqtt + asn1tools) writes what it decodes to out/mqtt.jsonl.
.venv/bin/python tests/mqtt/subscriber.py --port 1883 --filter 'its/v1/#' --seconds 3600 --out out/mqtt.jsonl &
subscriber=$!
trap 'kill $listener $subscriber $broker 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q ready out/mqtt.jsonl 2>/dev/null && break; sleep 0.1; done
echo "live view: http://127.0.0.1:9180/live (while the demo runs)"
./target/release/polecam run --config configs/demo.toml --obu udp://127.0.0.1:4400 --framing btp-b \
  --mqtt mqtt://127.0.0.1:1883 --pcap out/cpm.pcap --objects-out out/objects.jsonl --annotate out/annotated "$@"
sleep 0.3
echo "objects: out/objects.jsonl ($(wc -l < out/objects.jsonl) lines); annotated frames: out/annotated/;"
echo "CPMs received by the listener: out/received.jsonl ($(wc -l < out/received.jsonl) lines); pcap: out/cpm.pcap"
echo "over MQTT (its/v1/#, decoded by asn1tools): out/mqtt.jsonl ($(grep -c '"kind": "cpm"' out/mqtt.jsonl || true) CPMs)"
