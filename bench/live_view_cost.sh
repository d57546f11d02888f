#!/usr/bin/env bash
# The live view's cost, measured two ways in one run of `polecam run` on the demo (real time):
#  1. the camera path's own timing of rendering + encoding each live frame (/live/state.json
#     `live_render_ms_p50`) times the 5 frames a second it renders while watched;
#  2. the process's CPU time (utime + stime from /proc) over 20 s without a viewer and 20 s
#     with one viewer on camera `left` (curl reading the MJPEG stream), the difference.
# Needs scripts/setup.sh and a release build. Prints one JSON line.
set -euo pipefail
cd "$(dirname "$0")/.."
export ORT_DYLIB_PATH="$(bash scripts/ort-path.sh)" ORT_DISABLE_TELEMETRY=1
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
cfg=$(mktemp --suffix=.toml)
# The demo's [telemetry] listen moves to a free port so that a running demo does not clash.
sed "s|^listen = \"127.0.0.1:9180\"|listen = \"127.0.0.1:$port\"|; s|\.\./calibration/|$PWD/calibration/|" configs/demo.toml > "$cfg"
grep -q "127.0.0.1:$port" "$cfg" || { echo "live_view_cost: configs/demo.toml has no [telemetry] listen = \"127.0.0.1:9180\" line to move" >&2; exit 1; }
# Loop the recordings so that 50 s of real time never run out of video.
sed -i 's|realtime = true }|realtime = true, loop = true }|' "$cfg"
RUST_LOG=warn ./target/release/polecam run --config "$cfg" > /dev/null 2>&1 &
pid=$!
trap 'kill $pid 2>/dev/null || true; kill $viewer 2>/dev/null || true; rm -f "$cfg"' EXIT
viewer=""
cpu() { awk '{print $14 + $15}' /proc/$pid/stat; }   # clock ticks (USER_HZ = 100)
sleep 8
c0=$(cpu); sleep 20; c1=$(cpu)
curl -s "http://127.0.0.1:$port/live/camera/left.mjpg" -o /dev/null &
viewer=$!
sleep 2
c2=$(cpu); sleep 20; c3=$(cpu)
state=$(curl -s "http://127.0.0.1:$port/live/state.json")
python3 - "$c0" "$c1" "$c2" "$c3" "$state" <<'PY'
import json, sys
c0, c1, c2, c3 = (float(v) for v in sys.argv[1:5])
s = json.loads(sys.argv[5])
left = next(c for c in s["cameras"] if c["name"] == "left")
without, with_viewer = (c1 - c0) / 100 / 20, (c3 - c2) / 100 / 20
print(json.dumps({
    "cores_without_viewer": round(without, 4), "cores_with_one_viewer": round(with_viewer, 4),
    "viewer_cost_cores_by_process_cpu": round(with_viewer - without, 4),
    "live_frames_rendered": left["live_frames"], "live_render_ms_p50": left["live_render_ms_p50"],
    "viewer_cost_cores_by_render_time": round(left["live_render_ms_p50"] * 5 / 1000, 4) if left["live_render_ms_p50"] else None,
}))
PY
