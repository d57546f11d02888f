#!/usr/bin/env bash
# Fleet benchmark (issues 16, 28): N poles x 5 Hz CPMs (+1 DENM/s at QoS 1) through a local
# broker to M tile subscribers, for each N; writes the results JSON and a plot.
#   bash bench/fleet/run.sh [--broker mosquitto|nats-cluster] [--poles 10,100,1000] [--subscribers 10] [--seconds 10]
# mosquitto (default): one Mosquitto on a free loopback port -> bench/fleet/results.json, bench/fleet.png.
# nats-cluster: three nats-server nodes (cluster routes, JetStream, MQTT on each); pole k on
# node k mod 3 with node k + 1 as its hot standby, subscriber s on node s + 1 mod 3, CPU per
# node -> bench/fleet/results-nats.json, bench/fleet-nats.png; then each node's warnings and
# errors, counted by kind.
set -euo pipefail
cd "$(dirname "$0")/../.."
broker=mosquitto
if [ "${1:-}" = "--broker" ]; then broker="$2"; shift 2; fi
ulimit -n "$(ulimit -Hn)" 2>/dev/null || true
work=$(mktemp -d)
pids=()
trap 'kill "${pids[@]}" 2>/dev/null; rm -rf "$work"' EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
wait_port() { for _ in $(seq 100); do (exec 3<>/dev/tcp/127.0.0.1/$1) 2>/dev/null && return 0; sleep 0.1; done; echo "nothing listens on $1" >&2; exit 1; }
case "$broker" in
  mosquitto)
    MOSQUITTO=$(command -v mosquitto || echo /usr/sbin/mosquitto)
    [ -x "$MOSQUITTO" ] || { echo "mosquitto is not installed (bash scripts/setup.sh)" >&2; exit 1; }
    port=$(free_port)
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
    "$MOSQUITTO" -c "$work/mosquitto.conf" & pids+=($!)
    wait_port "$port"
    echo "mosquitto $("$MOSQUITTO" -h 2>/dev/null | head -1 | awk '{print $3}') on 127.0.0.1:$port (pid ${pids[0]}); $(nproc) cores" >&2
    cargo bench --bench fleet -- --port "$port" --broker-pid "${pids[0]}" --broker mosquitto "$@"
    ;;
  nats-cluster)
    command -v nats-server >/dev/null || { echo "nats-server is not installed (bash scripts/setup.sh)" >&2; exit 1; }
    routes=($(free_port) $(free_port) $(free_port)); mqtt=($(free_port) $(free_port) $(free_port))
    list="nats://127.0.0.1:${routes[0]}, nats://127.0.0.1:${routes[1]}, nats://127.0.0.1:${routes[2]}"
    for i in 0 1 2; do
      cat > "$work/n$i.conf" <<CONF
server_name: n$i
listen: 127.0.0.1:$(free_port)
max_payload: 65536
jetstream { store_dir: "$work/js$i" }
cluster { name: fleet, listen: 127.0.0.1:${routes[$i]}, routes: [$list] }
mqtt { listen: 127.0.0.1:${mqtt[$i]} }
CONF
      nats-server -c "$work/n$i.conf" > "$work/n$i.log" 2>&1 & pids+=($!)
    done
    for i in 0 1 2; do wait_port "${mqtt[$i]}"; done
    sleep 3  # the JetStream meta leader, before the first MQTT session
    echo "$(nats-server --version) x3 on 127.0.0.1:${mqtt[0]},${mqtt[1]},${mqtt[2]} (pids ${pids[*]}); $(nproc) cores" >&2
    cargo bench --bench fleet -- --port "${mqtt[0]},${mqtt[1]},${mqtt[2]}" --broker-pid "${pids[0]},${pids[1]},${pids[2]}" --broker nats-cluster \
      --out bench/fleet/results-nats.json --plot bench/fleet-nats.png "$@"
    # What the nodes complained of, by kind (slow consumers, JetStream timeouts, dropped clients).
    for i in 0 1 2; do
      echo "node n$i warnings and errors:" >&2
      grep -E '\[(WRN|ERR)\]' "$work/n$i.log" | sed -E 's/^\[[0-9]+\] [0-9/]+ [0-9:.]+ //; s/[0-9]+(\.[0-9]+)?/N/g' | sort | uniq -c | sort -rn | head -12 >&2 || true
    done
    ;;
  *) echo "--broker mosquitto|nats-cluster" >&2; exit 2 ;;
esac
