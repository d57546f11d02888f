#!/usr/bin/env python3
"""The whole chain on ground truth: pole → CPM over UDP → live robot → STOP/PASS, scored
against trajectories the product never sees.

For each scene of the accuracy generator (bench/accuracy/drive_by.py: its own camera, road,
trajectories and GPS noise; nothing there imports polecam), the pole is calibrated with the
wizard from the scene's noisy surveyed points (as bench/accuracy does), then

    polecam run   (the video paced at its own 25 fps, CPMs to udp://127.0.0.1:P, BTP-B)
      → moderator run   (a live robot whose map puts it and its Zone of Danger on the
                         generated road, 35–85 m *behind* the pole: vehicles in the two
                         approach lanes leave the camera's view ~8 m before the pole and
                         cross the zone unseen — the case object permanence is for)
      ← merge requests  (datagrams every 100 ms: throughout the scene, or in random episodes)

and every decision cycle of the robot's log is scored against the generator's trajectories
(vehicles.json, `drive_by.state`), on the pole's capture clock:

- unsafe PASS: no STOP while a merge is requested and a true vehicle's body is inside the zone
  or enters it within τ (5 s) — counted only from the moment the camera could have warned:
  its first frame in view within 80 m (the range the product promises), unoccluded, plus 1 s
  for the chain (track confirmation, the 200 ms CPM period, the link); the same figure for a
  robot that never stops is reported beside it (`unsafe_pass_s_if_never_stop`), so a scene
  without a real threat cannot pass for a safe robot;
- warning margin per entry (entry − start of the STOP that covers it) and the margin the
  camera allowed (entry − first frame in view);
- false STOP share: STOP time with no true vehicle inside or entering within τ + 2 s;
- availability: the truly safe merge-request time shown as PASS;
- capture → decision: for every received CPM, the first decision cycle after it minus the
  CPM's reference time (the capture of the frame it reports);
- oracle availability: the availability of an omniscient robot that knows every vehicle's
  true position and speed at once (no detector, no link, no latency, no hold-down) but keeps
  the product's worst case — it may accelerate towards the zone at 3 m/s², at most P/v with
  P = 40 W/kg, up to the speed cap (80 km/h × 1.5) — written here from the robot's documented
  defaults, not from its code: what the worst case alone leaves (`availability_oracle`, and
  the robot's share of it, `availability_vs_oracle`). The real robot can exceed it: it does
  not see the vehicles beyond its camera's range whose worst case, but not their truth,
  reaches the zone in time.

    bash bench/chain.sh [--json] [--scenes 0,2] [--frames N] [--merge continuous|random]

With --json the last line is one JSON object (all scenes together, and per scene).
"""
import argparse
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "accuracy"))
import drive_by  # noqa: E402


def _accuracy_bench():
    """bench/accuracy/run.py by its path (this file is a `run.py` too)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("accuracy_bench", os.path.join(HERE, "..", "accuracy", "run.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


accuracy = _accuracy_bench()

REPO = drive_by.REPO
POLECAM = os.path.join(REPO, "target", "release", "polecam")
MODERATOR = os.path.join(REPO, "target", "release", "moderator")
# The scoring horizon and the oracle's worst case come from the robot itself
# (`moderator check --envelope-json`, read once the robot's config is written): the chain's
# merge requests state no manoeuvre, so the robot takes the most demanding one, and so does the
# scoring (unsafe = a vehicle enters within its clearing time after a PASS) and the oracle (the
# robot's own horizon in place, its car envelope and cap). These are the values until then.
TAU_S = 5.0
ORACLE_HORIZON_S = 5.0
FALSE_STOP_MARGIN_S = 2.0
# The zone, along the road (north), behind the camera that looks north; 50 m long.
ZONE_CENTRE_M = -60.0
ZONE_LENGTH_M = 50.0
# The camera could warn from its first unoccluded frame within this range — the range the
# product promises to report (the accuracy bench's recall target holds within 80 m; beyond it
# recall is 0.52 even with the whole-road far field, bench/RESULTS.md 2026-12-21) — plus the
# chain's own delay.
PERCEIVABLE_RANGE_M = 80.0
CHAIN_ALLOWANCE_S = 1.0
# The pole's layout for real time on this CPU: the ROI at 640 plus the far-field tile, both
# cores (the frontier's `roi-640-far`, ~13 fps here) with the product's tracker defaults; the
# accuracy bench's default (1280-wide ROI) runs at ~4 fps here and drops 85 % of the frames.
CHAIN_VARIANT = dict(estimator="kalman", ground="plane", roi=True, input=640, far="auto", threads=2)
# The generator's traffic runs at 5–30 m/s: an 80 km/h road (30 m/s = 1.35 × the limit).
SPEED_LIMIT_KMH = 80.0


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def robot_toml(meta, obu_port, merge_port, log_path):
    """The robot's map on the generated road: the road's centre line (four lanes, the
    calibrated one is lane 0), the robot 6 m beyond the road's west edge beside the zone."""
    lane0 = meta["scene"]["lane_offset_m"]
    w = drive_by.LANE_WIDTH_M
    centre = lane0 - w / 2 + drive_by.LANES * w / 2
    south, north = drive_by.to_wgs84(centre, -400.0), drive_by.to_wgs84(centre, 400.0)
    robot = drive_by.to_wgs84(lane0 - w / 2 - 6.0, ZONE_CENTRE_M)
    return f"""# bench/chain: the robot beside the generated road, its zone behind the pole
station_id = 4242
[obu]
listen = "udp://127.0.0.1:{obu_port}"
send = "udp://127.0.0.1:9"
framing = "btp-b"
[map]
robot = [{robot[0]:.9f}, {robot[1]:.9f}]
road = [[{south[0]:.9f}, {south[1]:.9f}], [{north[0]:.9f}, {north[1]:.9f}]]
zod_length_m = {ZONE_LENGTH_M}
zod_width_m = 50.0
[fusion]
speed_limit_kmh = {SPEED_LIMIT_KMH}
[merge]
listen = "udp://127.0.0.1:{merge_port}"
hold_s = 0.5
[cam]
enabled = false
[repeater]
enabled = false
[log]
path = "{log_path}"
"""


def merge_episodes(mode, duration_s, rng):
    if mode == "continuous":
        return [(0.0, duration_s)]
    out, t = [], rng.uniform(0.5, 2.0)
    while t < duration_s:
        length = rng.uniform(2.0, 6.0)
        out.append((t, min(duration_s, t + length)))
        t += length + rng.uniform(0.5, 3.0)
    return out


def send_merges(port, episodes, t0, stop):
    """`{"merge": true}` every 100 ms inside the episodes (seconds after t0, wall clock)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not stop.is_set():
            t = time.time() - t0
            if any(a <= t <= b for a, b in episodes):
                s.sendto(b'{"merge": true}', ("127.0.0.1", port))
            time.sleep(0.1)


def run_scene(i, a, sprites, rng):
    scene = drive_by.SCENES[i]
    d = os.path.join(a.out, scene["name"])
    stamp = os.path.join(d, "frames.txt")
    want = str(a.frames or int(drive_by.DURATION_S * drive_by.FPS))
    if not os.path.exists(os.path.join(d, "vehicles.json")) or not os.path.exists(stamp) or open(stamp).read() != want:
        drive_by.render_scene(scene, d, sprites, a.frames)
        open(stamp, "w").write(want)
    meta = json.load(open(os.path.join(d, "scene.json")))
    accuracy.calibrate(d, meta)
    n_frames = int(want)
    duration_s = n_frames / drive_by.FPS
    obu_port, merge_port = free_port(), free_port()
    log_path = os.path.join(d, "chain.moderator.jsonl")
    objs_path = os.path.join(d, "chain.objects.jsonl")
    for p in (log_path, objs_path):
        if os.path.exists(p):
            os.remove(p)
    robot_cfg = os.path.join(d, "chain.robot.toml")
    open(robot_cfg, "w").write(robot_toml(meta, obu_port, merge_port, log_path))
    load_envelope(robot_cfg)
    pole_cfg = os.path.join(d, "chain.pole.toml")
    # The accuracy bench's config, played in real time with the product's one-frame queue
    # (drop-oldest: a late frame is worth less than the next one).
    variant = dict(CHAIN_VARIANT, model=a.model) if a.model else CHAIN_VARIANT
    text = accuracy.config_text(d, meta, variant).replace("realtime = false", "realtime = true").replace("queue_capacity = 4", "queue_capacity = 1")
    # TS 103 324 §6.1.2.3's inclusion rules or every object every cycle (--object-inclusion).
    inclusion = f'object_inclusion = "{a.object_inclusion}"\n'
    text = text.replace("[cpm]\n", "[cpm]\n" + inclusion, 1) if "[cpm]\n" in text else text + "\n[cpm]\n" + inclusion
    open(pole_cfg, "w").write(text + f'\n[obu]\nurl = "udp://127.0.0.1:{obu_port}"\nframing = "btp-b"\n')
    env = dict(os.environ)
    env.setdefault("ORT_DYLIB_PATH", subprocess.run(["bash", os.path.join(REPO, "scripts", "ort-path.sh")], capture_output=True, text=True).stdout.strip())
    recording = os.path.join(d, "chain.moderator.mcap")
    robot = subprocess.Popen([MODERATOR, "run", "--config", robot_cfg, "--seconds", str(duration_s + 8.0), "--record", recording], cwd=REPO, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(0.5)
    episodes = merge_episodes(a.merge, duration_s + 4.0, rng)
    stop = threading.Event()
    t0 = time.time()
    sender = threading.Thread(target=send_merges, args=(merge_port, episodes, t0, stop), daemon=True)
    sender.start()
    pole = subprocess.run([POLECAM, "run", "--config", pole_cfg, "--objects-out", objs_path], cwd=REPO, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    open(os.path.join(d, "chain.polecam.log"), "w").write(pole.stderr)
    if pole.returncode != 0:
        raise SystemExit(f"polecam run failed ({pole.returncode}):\n{pole.stderr[-2000:]}")
    # The robot keeps running past the video: its log must show the fail-safe too, but the
    # score stops at the video's end.
    stop.set()
    robot.terminate()
    try:
        robot.wait(timeout=10)
    except subprocess.TimeoutExpired:
        robot.kill()
    vehicles = json.load(open(os.path.join(d, "vehicles.json")))
    truth = accuracy.load_jsonl(os.path.join(d, "truth.jsonl"))
    objects = accuracy.load_jsonl(objs_path)
    lines = accuracy.load_jsonl(log_path)
    if not objects or not lines:
        raise SystemExit(f"{scene['name']}: no objects ({len(objects)}) or no robot log ({len(lines)}); robot stderr:\n{robot.stderr.read()[-2000:]}")
    # Wall-clock merge episodes → the pole's capture clock (video second 0).
    start_ms = video_start_unix_ms(objects)
    offset_s = (t0 * 1000.0 - start_ms) / 1000.0
    requests = [(a_ + offset_s, b_ + offset_s) for a_, b_ in episodes]
    json.dump(dict(requests=requests, start_ms=start_ms, duration_s=duration_s), open(os.path.join(d, "chain.requests.json"), "w"))
    result = score(scene["name"], vehicles, truth, lines, start_ms, duration_s, requests)
    result.update(replay_recording(recording, env))
    return result


def replay_recording(recording, env):
    """`moderator replay` on the robot's recording of the scene: how many of its cycles decide
    as they did live (the decision core fed the recorded inputs at the recorded clocks)."""
    r = subprocess.run([MODERATOR, "replay", recording], cwd=REPO, env=env, capture_output=True, text=True)
    m = re.search(r"(\d+) cycles, (\d+) decisions identical", r.stderr)
    if m is None:
        raise SystemExit(f"moderator replay {recording} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return dict(replay_cycles=int(m.group(1)), replay_identical=int(m.group(2)), replay_ok=r.returncode == 0)


def rescore(i, a):
    """Scores a scene's last run again from its files (no new run)."""
    d = os.path.join(a.out, drive_by.SCENES[i]["name"])
    q = json.load(open(os.path.join(d, "chain.requests.json")))
    return score(drive_by.SCENES[i]["name"], json.load(open(os.path.join(d, "vehicles.json"))), accuracy.load_jsonl(os.path.join(d, "truth.jsonl")),
                 accuracy.load_jsonl(os.path.join(d, "chain.moderator.jsonl")), q["start_ms"], q["duration_s"], [tuple(x) for x in q["requests"]])


def video_start_unix_ms(objects):
    """Capture time of video frame 0: each row's capture time minus its frame's offset."""
    from datetime import datetime
    starts = []
    for o in objects:
        t = datetime.fromisoformat(o["t_capture_utc"].replace("Z", "+00:00")).timestamp() * 1000.0
        starts.append(t - o["frame"] * 1000.0 / drive_by.FPS)
    return float(np.median(starts))


def zone_intervals(veh, until_s):
    """[enter, leave] of the vehicle's body in the zone (s), sampled at 10 ms."""
    lo, hi = ZONE_CENTRE_M - ZONE_LENGTH_M / 2, ZONE_CENTRE_M + ZONE_LENGTH_M / 2
    out, open_at = [], None
    for k in range(int(until_s * 100) + 1):
        t = k / 100.0
        st = drive_by.state(veh, t)
        inside = st is not None and st[0] - veh["length"] / 2 <= hi and st[0] + veh["length"] / 2 >= lo
        if inside and open_at is None:
            open_at = t
        elif not inside and open_at is not None:
            out.append((open_at, t))
            open_at = None
    if open_at is not None:
        out.append((open_at, math.inf))
    return out


# The oracle's worst case: the robot's effective car envelope (read by load_envelope).
ORACLE_ACCEL_MPS2 = 3.0
ORACLE_POWER_W_PER_KG = 40.0
ORACLE_CAP_MPS = SPEED_LIMIT_KMH / 3.6 * 1.5


def load_envelope(robot_cfg):
    """The robot's effective envelope and horizons, from the robot itself."""
    global TAU_S, ORACLE_HORIZON_S, FALSE_STOP_MARGIN_S, ORACLE_ACCEL_MPS2, ORACLE_POWER_W_PER_KG, ORACLE_CAP_MPS
    out = subprocess.run([MODERATOR, "check", "--config", robot_cfg, "--envelope-json"], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"moderator check --envelope-json {robot_cfg}: {out.stderr.strip()}")
    e = json.loads(out.stdout.strip().splitlines()[-1])
    unknown = e["manoeuvres"]["unknown"]
    car = e["classes"]["car"]
    inf = lambda v: math.inf if v == "inf" else float(v)
    TAU_S = unknown["clearing_s"]
    ORACLE_HORIZON_S = unknown["horizon_in_place_s"]
    FALSE_STOP_MARGIN_S = e["false_stop_margin_s"]
    ORACLE_ACCEL_MPS2 = car["max_accel_mps2"]
    ORACLE_POWER_W_PER_KG = inf(car["max_specific_power_w_per_kg"])
    ORACLE_CAP_MPS = min(e["speed_cap_mps"], inf(car["max_speed_mps"]))
    return e


def earliest_entry_s(gap_m, v_mps):
    """The least time to cover `gap_m` from `v_mps` accelerating as hard as the worst case
    allows: a = min(a0, P/v) up to the cap, then the cap (integrated in 10 ms steps)."""
    if gap_m <= 0.0:
        return 0.0
    t, x, v, dt = 0.0, 0.0, max(v_mps, 0.0), 0.01
    while x < gap_m:
        a = 0.0 if v >= ORACLE_CAP_MPS else min(ORACLE_ACCEL_MPS2, ORACLE_POWER_W_PER_KG / max(v, 1e-6))
        v_next = min(v + a * dt, max(v, ORACLE_CAP_MPS))
        x += 0.5 * (v + v_next) * dt
        v, t = v_next, t + dt
        if t > 60.0:
            break
    return t


def oracle_stop(vehicles, t):
    """Whether the oracle shows STOP at `t`: some true vehicle's body is in the zone, or may
    reach it within τ in the worst case from its true position and speed."""
    lo, hi = ZONE_CENTRE_M - ZONE_LENGTH_M / 2, ZONE_CENTRE_M + ZONE_LENGTH_M / 2
    for veh in vehicles:
        st = drive_by.state(veh, t)
        if st is None:
            continue
        y, v = st
        near, far = y - veh["length"] / 2, y + veh["length"] / 2
        if near <= hi and far >= lo:
            return True
        if v < 0 and near > hi and earliest_entry_s(near - hi, -v) <= ORACLE_HORIZON_S:
            return True
        if v > 0 and far < lo and earliest_entry_s(lo - far, v) <= ORACLE_HORIZON_S:
            return True
    return False


def first_perceivable(truth):
    """Per vehicle id: the first frame time it is in view, unclipped, unoccluded, within range."""
    seen = {}
    for row in truth:
        for g in row["vehicles"]:
            if g["id"] not in seen and not g["truncated"] and g["occlusion"] < 0.5 and abs(g["along_m"]) <= PERCEIVABLE_RANGE_M:
                seen[g["id"]] = row["t_s"]
    return seen


def score(name, vehicles, truth, lines, start_ms, duration_s, requests):
    horizon = duration_s + TAU_S + FALSE_STOP_MARGIN_S + 30.0
    intervals = {v["id"]: zone_intervals(v, horizon) for v in vehicles}
    perceivable = first_perceivable(truth)

    def requested(t, from_first_cycle=True):
        # As the campaign counts it: a request counts from the robot's first decision cycle
        # on it (the datagram, then the next 100 ms cycle).
        lag = 0.2 if from_first_cycle else 0.0
        return any(a + lag <= t <= b for a, b in requests)

    def threat(t, within_s, physical):
        for vid, ivs in intervals.items():
            for a, b in ivs:
                if a - within_s <= t <= b:
                    if not physical:
                        return True
                    p = perceivable.get(vid)
                    if p is not None and t >= p + CHAIN_ALLOWANCE_S:
                        return True
        return False

    cycles = []
    for ln in lines:
        t = (ln["t_ms"] - start_ms) / 1000.0
        if 0.5 <= t <= duration_s:
            cycles.append((t, ln["state"] == "DANGER", ln))
    if len(cycles) < 10:
        raise SystemExit(f"{name}: only {len(cycles)} robot cycles inside the video")
    dt = float(np.median(np.diff([c[0] for c in cycles])))
    r = dict(scene=name, cycles=len(cycles), unsafe_at_s=[], unsafe_pass_s=0.0, unsafe_pass_s_if_never_stop=0.0, stop_s=0.0, false_stop_s=0.0, safe_request_s=0.0, pass_on_safe_s=0.0, oracle_pass_on_safe_s=0.0, request_s=0.0)
    stop_spans, since = [], None
    for t, stop, _ in cycles:
        if stop:
            r["stop_s"] += dt
            if not threat(t, TAU_S + FALSE_STOP_MARGIN_S, False):
                r["false_stop_s"] += dt
            since = t if since is None else since
        elif since is not None:
            stop_spans.append((since, t))
            since = None
        if requested(t):
            r["request_s"] += dt
            if threat(t, TAU_S, True):
                r["unsafe_pass_s_if_never_stop"] += dt
                if not stop:
                    r["unsafe_pass_s"] += dt
                    r["unsafe_at_s"].append(round(t, 2))
            if not threat(t, TAU_S, False):
                r["safe_request_s"] += dt
                r["pass_on_safe_s"] += 0.0 if stop else dt
                r["oracle_pass_on_safe_s"] += 0.0 if oracle_stop(vehicles, t) else dt
    if since is not None:
        stop_spans.append((since, math.inf))
    entries, margins, available = 0, [], []
    for vid, ivs in intervals.items():
        for a, _ in ivs:
            if 0.5 <= a <= duration_s and requested(a, False):
                entries += 1
                span = next((s for s in stop_spans if s[0] <= a <= s[1]), None)
                margins.append(a - span[0] if span else 0.0)
                if vid in perceivable:
                    available.append(a - perceivable[vid])
    # Capture → decision: each received CPM's reference time to the first cycle after it.
    latencies = []
    cycle_ms = [ln["t_ms"] for _, _, ln in cycles]
    for _, _, ln in cycles:
        for rx in ln.get("rx", []):
            if rx.get("type") == "CPM" and rx.get("ref_ms"):
                k = np.searchsorted(cycle_ms, rx["t_rx_ms"])
                if k < len(cycle_ms):
                    latencies.append(cycle_ms[k] - rx["ref_ms"])
    r.update(
        entries=entries,
        min_warning_margin_s=round(min(margins), 3) if margins else None,
        min_available_margin_s=round(min(available), 3) if available else None,
        cpms=len(latencies),
        capture_to_decision_ms_p50=round(float(np.percentile(latencies, 50)), 1) if latencies else None,
        capture_to_decision_ms_p99=round(float(np.percentile(latencies, 99)), 1) if latencies else None,
    )
    r["latencies"] = latencies
    r["margins"] = margins
    return r


def summary(per_scene):
    tot = lambda k: sum(s[k] for s in per_scene)  # noqa: E731
    lat = [x for s in per_scene for x in s.pop("latencies")]
    margins = [x for s in per_scene for x in s.pop("margins")]
    out = dict(
        scenes=len(per_scene),
        unsafe_pass_s=round(tot("unsafe_pass_s"), 2),
        unsafe_pass_s_if_never_stop=round(tot("unsafe_pass_s_if_never_stop"), 2),
        entries=tot("entries"),
        min_warning_margin_s=round(min(margins), 3) if margins else None,
        false_stop_share=round(tot("false_stop_s") / tot("stop_s"), 4) if tot("stop_s") > 0 else None,
        availability=round(tot("pass_on_safe_s") / tot("safe_request_s"), 4) if tot("safe_request_s") > 0 else None,
        availability_oracle=round(tot("oracle_pass_on_safe_s") / tot("safe_request_s"), 4) if tot("safe_request_s") > 0 else None,
        availability_vs_oracle=round(tot("pass_on_safe_s") / tot("oracle_pass_on_safe_s"), 4) if tot("oracle_pass_on_safe_s") > 0 else None,
        capture_to_decision_ms_p99=round(float(np.percentile(lat, 99)), 1) if lat else None,
        capture_to_decision_ms_p50=round(float(np.percentile(lat, 50)), 1) if lat else None,
        # `moderator replay` of each scene's recording: cycles deciding as they did live.
        replay_identical=f"{sum(s.get('replay_identical', 0) for s in per_scene)}/{sum(s.get('replay_cycles', 0) for s in per_scene)}",
    )
    for s in per_scene:
        for k in ("unsafe_pass_s", "unsafe_pass_s_if_never_stop", "stop_s", "false_stop_s", "safe_request_s", "pass_on_safe_s", "oracle_pass_on_safe_s", "request_s"):
            s[k] = round(s[k], 2)
    out["per_scene"] = per_scene
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scenes", default="0,1,2")
    ap.add_argument("--frames", type=int, help="frames per scene (default the whole 16 s drive-by)")
    ap.add_argument("--merge", choices=["continuous", "random"], default="continuous")
    ap.add_argument("--object-inclusion", choices=["all", "etsi"], default="all", help="the pole's [cpm] object_inclusion")
    ap.add_argument("--seed", type=int, default=1, help="merge episodes (--merge random)")
    ap.add_argument("--out", default=os.path.join(REPO, "out", "accuracy"))
    ap.add_argument("--rescore", action="store_true", help="score the scenes' last runs again, without running them")
    ap.add_argument("--model", help="the pole's ONNX model (default the shared YOLOv8n FP32; e.g. out/models/yolov8n-int8.onnx from polecam model quantize)")
    a = ap.parse_args()
    a.out = os.path.abspath(a.out)
    for b in (POLECAM, MODERATOR):
        if not os.access(b, os.X_OK):
            raise SystemExit(f"{b} is not built (bash bench/chain.sh builds it)")
    rng = np.random.default_rng(a.seed)
    t0 = time.time()
    sprites = drive_by.cut_sprites(os.path.join(a.out, "sprites"))
    per_scene = []
    for i in (int(s) for s in a.scenes.split(",")):
        s = rescore(i, a) if a.rescore else run_scene(i, a, sprites, rng)
        print(f"{s['scene']:18s} unsafe PASS {s['unsafe_pass_s']:.1f} s  entries {s['entries']}  min margin {s['min_warning_margin_s']} s "
              f"(camera allowed {s['min_available_margin_s']} s)  false STOP {s['false_stop_s']:.1f}/{s['stop_s']:.1f} s  "
              f"PASS on safe {s['pass_on_safe_s']:.1f}/{s['safe_request_s']:.1f} s (oracle {s['oracle_pass_on_safe_s']:.1f})  capture→decision p99 {s['capture_to_decision_ms_p99']} ms", flush=True)
        per_scene.append(s)
    out = summary(per_scene)
    print(f"\nall scenes: unsafe PASS {out['unsafe_pass_s']} s, {out['entries']} entries, min margin {out['min_warning_margin_s']} s, "
          f"false STOP share {out['false_stop_share']}, availability {out['availability']} (oracle {out['availability_oracle']}), capture→decision p99 {out['capture_to_decision_ms_p99']} ms "
          f"({time.time() - t0:.0f} s)")
    if a.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
