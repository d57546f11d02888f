#!/usr/bin/env bash
# Interop with Vanetza (github.com/riebl/vanetza, source in ../shared/interop/), both ways, over
# a veth pair between two network namespaces and our eth:// raw-Ethernet GN link.
#
#   bash tests/interop/vanetza.sh            # opt-in: needs root (netns, raw sockets)
#
# Builds Vanetza's socktap once into $CACHE (default ~/.cache/polecam-interop, ~5 min here),
# with the dump application of this folder for BTP ports 2002 (DENM) and 2009 (CPM).
# ns "vz" runs socktap (applications: ca = its CAM application, dump = ours) on veth-vz;
# ns "pc" runs our binaries on veth-pc:
#   us -> Vanetza: the moderator's CAMs (SHB) and repeated DENM (GBC), polecam's CPMs in both
#                  encodings (asn1c-compat; conformant, which Vanetza's decoder is known to refuse)
#   Vanetza -> us: socktap's CAMs, decoded by `polecam listen --bind eth://veth-pc`.
# Then secured: a `polecam pki init` PKI; socktap signs its CAMs with our robot ticket and
# `polecam listen --trust` verifies them; the moderator signs (sign+verify) into a strict socktap.
# Then a stricter peer: socktap with our root in a v3 trust store (tests/interop/
# socktap_trust_store.py) verifies our signed CAMs, CPMs and repeated DENMs — the DENMs
# originated by socktap itself — and refuses the same messages signed under a foreign PKI.
# Prints a results table (the README keeps it) and exits 1 when an expected row fails.
set -euo pipefail
cd "$(dirname "$0")/../.."
REPO="$PWD"
SHARED="${POLECAM_SHARED:-$REPO/../shared}"
CACHE="${CACHE:-$HOME/.cache/polecam-interop}"
SRC_TGZ="$SHARED/interop/vanetza-9811d58e.tar.gz"
[ "$(id -u)" = 0 ] || { echo "needs root (network namespaces, AF_PACKET)" >&2; exit 2; }
[ -f "$SRC_TGZ" ] || { echo "no Vanetza source at $SRC_TGZ (POLECAM_SHARED)" >&2; exit 2; }

# --- build socktap with the dump application (once) -------------------------------------------
need=""
for p in cmake g++ libboost-date-time-dev libboost-program-options-dev libboost-system-dev libcrypto++-dev libgeographiclib-dev iproute2; do
  dpkg -s "$p" >/dev/null 2>&1 || need="$need $p"
done
[ -z "$need" ] || DEBIAN_FRONTEND=noninteractive apt-get install -y -q $need >/dev/null
SOCKTAP="$CACHE/build-vanetza/bin/socktap"
STAMP="$CACHE/build-vanetza/.dump-$(cat tests/interop/its_dump_application.cpp tests/interop/socktap_trust_store.py | sha256sum | cut -c1-12)"
if [ ! -x "$SOCKTAP" ] || [ ! -f "$STAMP" ]; then
  mkdir -p "$CACHE"
  [ -d "$CACHE/vanetza-9811d58e" ] || tar xzf "$SRC_TGZ" -C "$CACHE"
  T="$CACHE/vanetza-9811d58e/tools/socktap"
  cp tests/interop/its_dump_application.hpp tests/interop/its_dump_application.cpp "$T/"
  python3 tests/interop/socktap_trust_store.py "$T"  # a v3 trust store for --trusted-certificate
  python3 - "$T" <<'PY'
import sys, pathlib
t = pathlib.Path(sys.argv[1])
cm = (t / "CMakeLists.txt").read_text()
if "its_dump_application.cpp" not in cm:
    cm = cm.replace("    hello_application.cpp\n", "    hello_application.cpp\n    its_dump_application.cpp\n", 1)
    (t / "CMakeLists.txt").write_text(cm)
m = (t / "main.cpp").read_text()
if "its_dump_application" not in m:
    m = m.replace('#include "hello_application.hpp"', '#include "hello_application.hpp"\n#include "its_dump_application.hpp"', 1)
    m = m.replace('            } else if (app_name == "benchmark") {',
        '            } else if (app_name == "dump") {\n'
        '                apps.emplace("dump-denm", std::unique_ptr<Application>(new ItsDumpApplication(2002)));\n'
        '                apps.emplace("dump-cpm", std::unique_ptr<Application>(new ItsDumpApplication(2009)));\n'
        '            } else if (app_name == "benchmark") {', 1)
    (t / "main.cpp").write_text(m)
# The DENM port's dump can originate DENMs too (SOCKTAP_DENM_STATION): it needs the clock and position.
m = (t / "main.cpp").read_text()
m = m.replace("new ItsDumpApplication(2002))", "new ItsDumpApplication(2002, *positioning, trigger.runtime()))")
(t / "main.cpp").write_text(m)
PY
  cmake -S "$CACHE/vanetza-9811d58e" -B "$CACHE/build-vanetza" -DCMAKE_BUILD_TYPE=Release -DBUILD_SOCKTAP=ON >/dev/null
  cmake --build "$CACHE/build-vanetza" -j"$(nproc)" --target socktap >/dev/null
  touch "$STAMP"
fi

# --- our binaries --------------------------------------------------------------------------------
[ -x target/release/polecam ] && [ -x target/release/moderator ] || cargo build --release --workspace --bins >&2
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}"

# --- the wire ------------------------------------------------------------------------------------
WORK="$(mktemp -d /tmp/vanetza-interop-XXXX)"
cleanup() {
  for p in $(jobs -p); do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  ip netns del vz 2>/dev/null || true
  ip netns del pc 2>/dev/null || true
}
trap cleanup EXIT
ip netns del vz 2>/dev/null || true; ip netns del pc 2>/dev/null || true
ip netns add vz; ip netns add pc
ip link add veth-vz netns vz type veth peer name veth-pc netns pc
ip -n vz link set veth-vz up; ip -n pc link set veth-pc up
ip -n vz link set lo up; ip -n pc link set lo up

# Vanetza: unsecured, non-strict (accepts unsecured frames), a fixed position near ours.
ip netns exec vz "$SOCKTAP" -i veth-vz -a ca dump --security none --non-strict \
  --positioning static --latitude 52.2670 --longitude 10.5210 --cam-interval 500 --station-id 777 \
  > "$WORK/vanetza.log" 2>&1 &
# Vanetza's CAMs into polecam listen.
ip netns exec pc target/release/polecam listen --bind eth://veth-pc > "$WORK/listen.jsonl" 2> "$WORK/listen.err" &
sleep 1.5

# The moderator on eth://veth-pc: CAMs, and a DENM it repeats as a GeoBroadcast.
cat > "$WORK/robot.toml" <<TOML
station_id = 4242
[obu]
listen = "udp://127.0.0.1:4501"
send = "eth://veth-pc"
framing = "gn"
[map]
robot = [52.2670, 10.5210]
road = [[52.26707, 10.51880], [52.26707, 10.52390]]
TOML
ip netns exec pc target/release/moderator run --config "$WORK/robot.toml" > "$WORK/moderator.log" 2>&1 &
sleep 1
# A GBC DENM (v2 and v1) from an RSU, written by asn1tools, for the moderator to repeat.
ip netns exec pc .venv/bin/python3 tests/interop/send_denm.py 127.0.0.1 4501 "$SHARED/asn1" >> "$WORK/sent.log"

# polecam: CPMs over eth://, first asn1c-compat, then conformant.
for enc in asn1c-compat conformant; do
  sed -e 's/^framing = "btp-b"/framing = "gn"/' -e "s|\.\./calibration/|$REPO/calibration/|g" configs/demo.toml \
    | sed '/^\[telemetry\]/,/^$/d' > "$WORK/pole-$enc.toml"
  sed -i "s/^encoding = \"conformant\"/encoding = \"$enc\"/" "$WORK/pole-$enc.toml"
  ip netns exec pc env RUST_LOG=warn target/release/polecam run --frames 40 --config "$WORK/pole-$enc.toml" --obu eth://veth-pc > "$WORK/pole-$enc.log" 2>&1
  sleep 1  # let socktap print the last ones before the next encoding starts
done
sleep 1

# --- secured (TS 103 097): a test PKI from polecam; Vanetza signs with the robot's ticket ---------
kill %1 %2 %3 2>/dev/null || true; sleep 0.5  # the unsecured socktap, listen and moderator
target/release/polecam pki init --out "$WORK/pki" --days 30 >/dev/null
.venv/bin/python3 - "$WORK/pki" <<'PY'
import sys
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives import serialization
d = sys.argv[1]
for who in ("robot", "pole"):  # socktap reads PEM keys; ours are the raw scalar
    k = ec.derive_private_key(int.from_bytes(open(f"{d}/{who}.key", "rb").read(), "big"), ec.SECP256R1())
    open(f"{d}/{who}.pem", "wb").write(k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.TraditionalOpenSSL, serialization.NoEncryption()))
PY
P="$WORK/pki"
ip netns exec vz "$SOCKTAP" -i veth-vz -a ca --security certs --certificate "$P/robot.cert" --certificate-key "$P/robot.pem" \
  --certificate-chain "$P/aa.cert" "$P/root.cert" --positioning static --latitude 52.2670 --longitude 10.5210 \
  --cam-interval 500 --station-id 778 > "$WORK/vanetza-secured.log" 2>&1 &
VZ_SECURED=$!
ip netns exec pc target/release/polecam listen --bind eth://veth-pc --trust "$P" > "$WORK/listen-secured.jsonl" 2> "$WORK/listen-secured.err" &
LISTEN_SECURED=$!
sleep 1
sed -e "s|^send = .*|send = \"eth://veth-pc\"|" "$WORK/robot.toml" > "$WORK/robot-secured.toml"
printf '[security]\nmode = "sign+verify"\ncertificate = "%s/robot.cert"\nkey = "%s/robot.key"\ntrust_dir = "%s"\n' "$P" "$P" "$P" >> "$WORK/robot-secured.toml"
ip netns exec pc timeout 5 target/release/moderator run --config "$WORK/robot-secured.toml" > "$WORK/moderator-secured.log" 2>&1 || true
sleep 1

# --- a stricter peer: Vanetza's v3 validator anchored at our root (socktap_trust_store.py) -----
# socktap (strict, --trusted-certificate root.cert) signs with the robot ticket and originates a
# DENM a second (its dump app, SOCKTAP_DENM_STATION); the moderator (eth both ways, sign+verify)
# verifies it and repeats it signed with its own ticket; polecam sends CPMs signed with the pole
# ticket. Then the same socktap against our binaries signing under a foreign PKI.
kill "$VZ_SECURED" "$LISTEN_SECURED" 2>/dev/null || true; sleep 0.5  # the previous secured socktap and listen
target/release/polecam pki init --out "$WORK/pki-foreign" --days 30 >/dev/null
trusted_socktap() {  # $1: its log; $2 = "untrusting": the same without the trust store (the control)
  local trust=(--trusted-certificate "$P/root.cert"); [ "${2:-}" = untrusting ] && trust=()
  ip netns exec vz env SOCKTAP_DENM_STATION=779 "$SOCKTAP" -i veth-vz -a ca dump --security certs \
    --certificate "$P/robot.cert" --certificate-key "$P/robot.pem" --certificate-chain "$P/aa.cert" \
    "${trust[@]}" --positioning static --latitude 52.2670 --longitude 10.5210 \
    --cam-interval 500 --station-id 779 > "$1" 2>&1 &
  VZ_PID=$!
  sleep 1.5
}
signed_peers() {  # $1: the PKI our binaries sign and verify with, $2: a tag for their files
  sed -e 's|^listen = .*|listen = "eth://veth-pc"|' -e 's|^send = .*|send = "eth://veth-pc"|' "$WORK/robot.toml" > "$WORK/robot-$2.toml"
  printf '[security]\nmode = "sign+verify"\ncertificate = "%s/robot.cert"\nkey = "%s/robot.key"\ntrust_dir = "%s"\n' "$1" "$1" "$1" >> "$WORK/robot-$2.toml"
  printf '[log]\npath = "%s"\n' "$WORK/moderator-$2.jsonl" >> "$WORK/robot-$2.toml"
  ip netns exec pc env RUST_LOG=info,v2x=debug,moderator=debug timeout 8 target/release/moderator run --config "$WORK/robot-$2.toml" > "$WORK/moderator-$2.log" 2>&1 &
  local moderator=$!
  cp "$WORK/pole-asn1c-compat.toml" "$WORK/pole-$2.toml"
  printf '\n[security]\nmode = "sign+verify"\ncertificate = "%s/pole.cert"\nkey = "%s/pole.key"\ntrust_dir = "%s"\n' "$1" "$1" "$1" >> "$WORK/pole-$2.toml"
  ip netns exec pc env RUST_LOG=warn target/release/polecam run --frames 40 --config "$WORK/pole-$2.toml" --obu eth://veth-pc > "$WORK/pole-$2.log" 2>&1
  wait "$moderator" 2>/dev/null || true
  sleep 1
}
trusted_socktap "$WORK/vanetza-trust.log"
signed_peers "$P" trust
kill "$VZ_PID" 2>/dev/null || true; sleep 0.5
trusted_socktap "$WORK/vanetza-foreign.log"
signed_peers "$WORK/pki-foreign" foreign
kill "$VZ_PID" 2>/dev/null || true; sleep 0.5
trusted_socktap "$WORK/vanetza-control.log" untrusting
signed_peers "$WORK/pki-foreign" control
kill "$VZ_PID" 2>/dev/null || true; sleep 0.5

# --- results ---------------------------------------------------------------------------------------
V="$WORK/vanetza.log"
# socktap writes its log itself, so the two runs are told apart by order: all asn1c-compat CPMs
# come before all conformant ones; the counts are compared with what polecam says it sent.
sent() { grep -o 'CPM: [0-9]* cycles, [0-9]* sent' "$WORK/pole-$1.log" | awk '{print $4}'; }
sent_compat=$(sent asn1c-compat); sent_conf=$(sent conformant)
cpm_ok=$(grep -c 'DUMP CPM port=2009 decoded=ok' "$V" || true)
cpm_fail=$(grep -c 'DUMP CPM port=2009 decoded=fail' "$V" || true)
cam_ok=$(grep -c 'CAM application received a packet with decodable content' "$V" || true)
denm_ok=$(grep -c 'DUMP DENMv[12] port=2002 decoded=ok' "$V" || true)
denm_gbc=$(grep -c 'DUMP DENMv.* decoded=ok .* gbc=1' "$V" || true)
rx_cam=$(grep -c '"station_id":777' "$WORK/listen.jsonl" || true)
count() { python3 -c 'import json,sys; print(sum(1 for l in open(sys.argv[1]) if eval(sys.argv[2], {"j": json.loads(l)})))' "$@"; }
sec_verified=$(count "$WORK/listen-secured.jsonl" 'j.get("security") == "verified" and j["message"].get("cam", {}).get("station_id") == 778')
sec_other=$(count "$WORK/listen-secured.jsonl" 'j.get("security") != "verified"')
sec_cam_ok=$(grep -c 'CAM application received a packet with decodable content' "$WORK/vanetza-secured.log" || true)
T="$WORK/vanetza-trust.log"; F="$WORK/vanetza-foreign.log"
tr_cam=$(grep -c 'CAM application received a packet with decodable content' "$T" || true)
tr_cpm=$(grep -c 'DUMP CPM port=2009 decoded=ok' "$T" || true)
tr_sent=$(sent trust)
tr_origin=$(grep -c 'DENM ORIGIN station=779 .* accepted=1' "$T" || true)
tr_repeated=$(grep -c 'DUMP DENMv1 port=2002 decoded=ok station=779 gbc=1' "$T" || true)
fo_cam=$(grep -c 'CAM application received a packet with decodable content' "$F" || true)
fo_cpm=$(grep -c 'DUMP CPM port=2009' "$F" || true)
fo_sent=$(sent foreign)
# Vanetza's CAMs at the moderator: their generationDeltaTime against ours (a clock finding).
mod_cam_old=$(grep -o '"type":"CAM","station":779[^}]*"refused":"too_old"' "$WORK/moderator-trust.jsonl" | wc -l)
mod_cam_all=$(grep -o '"type":"CAM","station":779' "$WORK/moderator-trust.jsonl" | wc -l)
fo_alive=$(grep -c 'DENM ORIGIN station=779 .* accepted=1' "$F" || true)  # the refusing socktap did run
co_cam=$(grep -c 'CAM application received a packet with decodable content' "$WORK/vanetza-control.log" || true)
co_cpm=$(grep -c 'DUMP CPM port=2009 decoded=ok' "$WORK/vanetza-control.log" || true)
printf '| direction | what | result |\n|---|---|---|\n' | tee "$WORK/results.md"
row() { printf '| %s | %s | %s |\n' "$1" "$2" "$3" | tee -a "$WORK/results.md"; }
row "us → Vanetza" "moderator CAMs (SHB, port 2001), Vanetza's CAM application" "$cam_ok decodable"
row "us → Vanetza" "repeated DENMs (GBC, port 2002), dump app" "$denm_ok decoded, $denm_gbc as GeoBroadcast"
row "us → Vanetza" "polecam CPMs, asn1c-compat (port 2009)" "$cpm_ok of $sent_compat decoded"
row "us → Vanetza" "polecam CPMs, conformant (port 2009)" "$cpm_fail of $sent_conf refused by Vanetza's decoder (its container-list defect)"
row "Vanetza → us" "socktap CAMs into polecam listen --bind eth://" "$rx_cam decoded"
row "Vanetza → us" "CAMs signed by Vanetza (certs, v3) with our robot ticket, polecam listen --trust" "$sec_verified verified, $sec_other refused (unknown_signer when a digest-signed CAM comes before the first full certificate)"
row "us → Vanetza" "moderator CAMs signed with sign+verify, Vanetza strict (unsecured dropped)" "$sec_cam_ok accepted (socktap has no trust store: it also accepts a foreign PKI, so this proves the format, not our chain)"
row "us → Vanetza" "moderator CAMs signed (sign+verify), Vanetza strict **with our root in its trust store**" "$tr_cam accepted"
row "us → Vanetza" "polecam CPMs signed with the pole ticket (asn1c-compat), Vanetza with our trust store" "$tr_cpm of $tr_sent verified and decoded"
row "Vanetza → us → Vanetza" "DENMs originated by Vanetza (signed, GBC), verified and repeated by the moderator, Vanetza with our trust store" "$tr_origin sent, $tr_repeated repeats verified and decoded"
row "us → Vanetza" "CAMs and CPMs signed under a foreign PKI, Vanetza with our trust store" "$fo_cam CAMs and $fo_cpm of $fo_sent CPMs accepted (0 expected; the same socktap sent $fo_alive DENMs meanwhile)"
row "us → Vanetza" "the same, into the same socktap without the trust store (the control)" "$co_cam CAMs and $co_cpm of $(sent control) CPMs accepted: stock socktap's v3 validator anchors nothing"
row "Vanetza → us" "socktap's signed CAMs into the moderator (verified)" "$mod_cam_old of $mod_cam_all refused as too old: socktap's TimestampIts leaves out the 5 leap seconds since 2004 that the CDD counts (TAI), so its generationDeltaTime lags ours by 5,000 ms"
echo "logs: $WORK"
[ "$tr_cam" -gt 0 ] && [ "$tr_cpm" -eq "$tr_sent" ] && [ "$tr_sent" -gt 0 ] && [ "$tr_repeated" -gt 0 ] && [ "$fo_cam" -eq 0 ] && [ "$fo_cpm" -eq 0 ] && [ "$fo_sent" -gt 0 ] && [ "$fo_alive" -gt 0 ] && [ "$co_cpm" -gt 0 ] && \
[ "$cam_ok" -gt 0 ] && [ "$sec_verified" -gt 0 ] && [ "$sec_cam_ok" -gt 0 ] && [ "$denm_ok" -gt 0 ] && [ "$cpm_ok" -eq "$sent_compat" ] && [ "$cpm_fail" -eq "$sent_conf" ] && [ "$rx_cam" -gt 0 ]
