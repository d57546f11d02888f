#!/usr/bin/env bash
# Fleet benchmark (issue 16): N poles x 5 Hz CPMs (+1 DENM/s at QoS 1) through one local
# Mosquitto to M tile subscribers. Starts its own broker on a free loopback port, runs
# bench/fleet/main.rs for each N, writes bench/fleet/results.json and bench/fleet.png.
#   bash bench/fleet/run.sh [--poles 10,100,1000] [--subscribers 10] [--seconds 10]
set -euo pipefail
cd "$(dirname "$0")/../.."
MOSQUITTO=$(command -v mosquitto || echo /usr/sbin/mosquitto)
[ -x "$MOSQUITTO" ] || { echo "mosquitto is not installed (bash scripts/setup.sh)" >&2; exit 1; }
ulimit -n "$(ulimit -Hn)" 2>/dev/null || true
work=$(mktemp -d)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
user=""; [ "$(id -u)" = 0 ] && user="user root"
cat > "$work/mosquitto.conf" <<CONF
$user
listener $port 127.0.0.1
allow_anonymous true
persistence false
max_queued_messages 10000
set_tcp_nodelay true
log_dest file $work/mosquitto.log
CONF
"$MOSQUITTO" -c "$work/mosquitto.conf" & broker=$!
trap 'kill $broker 2>/dev/null; rm -rf "$work"' EXIT
for _ in $(seq 50); do (exec 3<>/dev/tcp/127.0.0.1/$port) 2>/dev/null && break; sleep 0.1; done
echo "mosquitto $("$MOSQUITTO" -h 2>/dev/null | head -1 | awk '{print $3}') on 127.0.0.1:$port (pid $broker); $(nproc) cores" >&2
cargo bench --bench fleet -- --port "$port" --broker-pid "$broker" "$@"
