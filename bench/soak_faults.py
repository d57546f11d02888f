#!/usr/bin/env python3
"""The soak under faults (issue 43): the pole (`polecam run`, both demo cameras at real time,
the left one's footage looped), the robot (`moderator run`) and the broker (mosquitto) together,
with faults on a schedule, and per fault how long each took to be detected and to recover, and
what the robot decided meanwhile (the share of its samples not SAFE); plus both units' resident memory and open descriptors over
time, the CPM cycles missed outside the fault windows, and whether the recording survived.

Everything is judged from outside the units, by their own public outputs: the pole's /metrics
(camera_image_fault, mqtt_connected, udp_send_errors), the robot's /live/state.json, the CPMs
that reach a UDP relay standing for the OBU, and /proc.

The schedule repeats every 60 s (its cycle). The left camera's footage is cut by ffmpeg into a
60 s loop that carries the image faults, so they recur on every loop:
  10-12 s frozen (the frame repeated exactly), 20-22 s black (a full cover), 30-33 s a flat grey
  cap over the left half, 40-44 s the image panned by 2 degrees;
and the link faults alternate, one per cycle, at 50-54 s: the OBU unreachable (the relay's port
closed; the robot still hears the broker) in even cycles, the broker killed (SIGKILL) and
restarted in odd ones. At 5 s of each cycle the pole's wall clock steps by 1 s (forward in even
cycles, back in odd ones), through libfaketime (Debian's faketime package, LD_PRELOAD, its
offset file re-read every second; the monotonic clock untouched): no privilege, and nothing of
the pole's own code. Not injected: the camera unplugged (a file source that vanishes is not
reopened until its loop ends; docs/limits.md).

    bash bench/soak.sh --minutes 60 [--out DIR] [--json]
"""
import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FPS = 24.0
CYCLE_S = 60.0
# (name, the fault's gauge label at the pole, start, end) in seconds of the 60 s loop.
IMAGE_FAULTS = [
    ("frozen", "frozen", 10.0, 12.0),
    ("black", "dark_or_covered", 20.0, 22.0),
    ("half cover", "partly_covered", 30.0, 33.0),
    ("pan 2 deg", "moved", 40.0, 44.0),
]
LINK_AT_S, LINK_FOR_S = 50.0, 4.0
CLOCK_STEP_AT_S = 5.0
LIBFAKETIME = Path("/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1")
# The bounds (s) for detection and recovery, plus the 0.25 s the poller may lag.
BOUND_S = {"frozen": 0.75, "black": 0.75, "half cover": 2.25, "pan 2 deg": 2.25}
BLINDING = {"frozen", "black", "pan 2 deg"}


def free_port(kind=socket.SOCK_STREAM):
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def assets_dir():
    return Path(os.environ.get("POLECAM_ASSETS", REPO.parent / "shared"))


def faulted_video(out: Path):
    """60 s of the left camera's footage (looped) with the image faults burnt in, lossless."""
    src = assets_dir() / "data/videos/roadside-along-road-1.mp4"
    n = lambda s: int(s * FPS)
    (fz, _, fa, fb), (_, _, ba, bb), (_, _, ca, cb), (_, _, pa, pb) = IMAGE_FAULTS
    # 2 degrees of an 80 degree field of view over 640 px: 16 px.
    graph = (
        f"[0:v]split[a][b];[a][b]freezeframes=first={n(fa)}:last={n(fb) - 1}:replace={n(fa)},"
        f"drawbox=x=0:y=0:w=iw:h=ih:color=black:t=fill:enable='between(n,{n(ba)},{n(bb) - 1})',"
        f"drawbox=x=0:y=0:w=iw/2:h=ih:color=gray:t=fill:enable='between(n,{n(ca)},{n(cb) - 1})',"
        f"split[c][d];[d]crop=iw-16:ih:0:0,pad=iw+16:ih:16:0[s];"
        f"[c][s]overlay=0:0:enable='between(n,{n(pa)},{n(pb) - 1})'"
    )
    subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-y", "-stream_loop", "2", "-i", str(src), "-filter_complex", graph,
         "-frames:v", str(n(CYCLE_S)), "-r", str(FPS), "-c:v", "ffv1", str(out)],
        check=True,
    )


def pole_config(d: Path, video: Path, http: int, mqtt: int) -> Path:
    text = (REPO / "configs/demo.toml").read_text()
    text = text.replace("../calibration/", f"{REPO}/calibration/")
    text = text.replace('listen = "127.0.0.1:9180"', f'listen = "127.0.0.1:{http}"')
    left = '"${assets}/data/videos/roadside-along-road-1.mp4", realtime = true'
    assert left in text, "configs/demo.toml: the left camera's source changed"
    text = text.replace(left, f'"{video}", realtime = true, loop = true')
    right = '"${assets}/data/videos/elevated-along-road-1.mp4", realtime = true'
    text = text.replace(right, right + ", loop = true")
    # The moved check (off by default, docs/limits.md) on for the camera whose image is panned.
    text = text.replace('name = "left"\n', 'name = "left"\ncheck_moved = true\n', 1)
    text += f'\n[mqtt]\nurl = "mqtt://127.0.0.1:{mqtt}"\n'
    p = d / "pole.toml"
    p.write_text(text)
    return p


def robot_config(d: Path, obu: int, merge: int, http: int, mqtt: int) -> Path:
    # The site of tests/camera_faults.rs: the zone 20 m east of the pole, in the left camera's
    # view, a slow road so that the demo cameras' short ranges cover the horizon.
    p = d / "robot.toml"
    p.write_text(
        f'station_id = 4242\n[obu]\nlisten = "udp://127.0.0.1:{obu}"\nsend = "udp://127.0.0.1:9"\n'
        f"[map]\nrobot = [52.2670, 10.52129]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n"
        f"zod_length_m = 10.0\n[fusion]\nspeed_limit_kmh = 4.0\n"
        f'[merge]\nlisten = "udp://127.0.0.1:{merge}"\n[telemetry]\nlisten = "127.0.0.1:{http}"\n'
        f'[mqtt]\nurl = "mqtt://127.0.0.1:{mqtt}"\n'
    )
    return p


def get(url, timeout=0.5):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.read().decode()


def proc_usage(pid):
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        rss = next(int(l.split()[1]) for l in status.splitlines() if l.startswith("VmRSS:")) / 1024.0
        return rss, len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, StopIteration):
        return None, None


class Relay:
    """The OBU: forwards the pole's datagrams to the robot and notes when each CPM arrived;
    `down()` closes its port (the OBU unreachable), `up()` opens it again."""

    def __init__(self, port, to):
        self.port, self.to = port, to
        self.arrivals = []
        self.lock = threading.Lock()
        self.sock = None
        self.stop = False
        self.up()
        threading.Thread(target=self.run, daemon=True).start()

    def up(self):
        with self.lock:
            if self.sock is None:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind(("127.0.0.1", self.port))
                s.settimeout(0.05)
                self.sock = s

    def down(self):
        with self.lock:
            if self.sock is not None:
                self.sock.close()
                self.sock = None

    def run(self):
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not self.stop:
            with self.lock:
                s = self.sock
            if s is None:
                time.sleep(0.02)
                continue
            try:
                data = s.recv(65536)
            except (socket.timeout, OSError):
                continue
            self.arrivals.append(time.monotonic())
            out.sendto(data, ("127.0.0.1", self.to))


def metric(text, name, **labels):
    """The value of one Prometheus sample (None when absent)."""
    for line in text.splitlines():
        if not line.startswith(name):
            continue
        head, _, value = line.rpartition(" ")
        if head == name or (head.startswith(name + "{") and all(f'{k}="{v}"' in head for k, v in labels.items())):
            try:
                return float(value)
            except ValueError:
                return None
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--out", type=Path, help="keep the logs, samples and recording here")
    ap.add_argument("--json", action="store_true", help="print only the JSON report")
    ap.add_argument("--polecam", type=Path, default=REPO / "target/release/polecam")
    ap.add_argument("--moderator", type=Path, default=REPO / "target/release/moderator")
    a = ap.parse_args()
    polecam, moderator = a.polecam, a.moderator
    for b in (polecam, moderator):
        if not b.exists():
            sys.exit(f"{b}: not built (cargo build --release --workspace --bins)")
    tmp = tempfile.TemporaryDirectory(prefix="polecam-soak-")
    d = a.out or Path(tmp.name)
    d.mkdir(parents=True, exist_ok=True)
    say = (lambda *m: print(*m, file=sys.stderr)) if a.json else print
    say(f"soak under faults: {a.minutes} min, files in {d}")
    video = d / "left-faults.mkv"
    faulted_video(video)
    ports = dict(pole_http=free_port(), robot_http=free_port(), mqtt=free_port(),
                 relay=free_port(socket.SOCK_DGRAM), robot_obu=free_port(socket.SOCK_DGRAM),
                 merge=free_port(socket.SOCK_DGRAM))
    pole_cfg = pole_config(d, video, ports["pole_http"], ports["mqtt"])
    robot_cfg = robot_config(d, ports["robot_obu"], ports["merge"], ports["robot_http"], ports["mqtt"])

    def start_broker():
        return subprocess.Popen(["mosquitto", "-p", str(ports["mqtt"])], stdout=subprocess.DEVNULL,
                                stderr=open(d / "mosquitto.txt", "ab"))

    env = dict(os.environ, RUST_LOG="info", NO_COLOR="1")
    broker = start_broker()
    relay = Relay(ports["relay"], ports["robot_obu"])
    robot = subprocess.Popen([str(moderator), "run", "--config", str(robot_cfg)], env=env,
                             stdout=subprocess.DEVNULL, stderr=open(d / "robot.txt", "wb"))
    recording = d / "soak.mcap"
    pole_env = dict(env)
    clock_file = d / "faketime-offset"
    if LIBFAKETIME.exists():
        clock_file.write_text("+0\n")
        pole_env.update(LD_PRELOAD=str(LIBFAKETIME), FAKETIME_TIMESTAMP_FILE=str(clock_file),
                        FAKETIME_CACHE_DURATION="1", FAKETIME_DONT_FAKE_MONOTONIC="1")
    else:
        say(f"{LIBFAKETIME}: missing (apt-get install faketime): no clock steps")
    pole = subprocess.Popen(
        [str(polecam), "run", "--config", str(pole_cfg), "--obu", f"udp://127.0.0.1:{ports['relay']}",
         "--record", str(recording)],
        env=pole_env, stdout=subprocess.DEVNULL, stderr=open(d / "pole.txt", "wb"))
    pole_url, robot_url = f"http://127.0.0.1:{ports['pole_http']}", f"http://127.0.0.1:{ports['robot_http']}"

    # The schedule follows the left camera's media clock, its frames read / 24 (the looped file
    # plays a little late at each loop: about 0.04 s a minute here, which a fixed origin turned
    # into 2.3 s of apparent latency over an hour).
    samples, usage = [], []
    media_s = None
    merge_tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t_start = time.monotonic()
    deadline = t_start + 120.0
    while time.monotonic() < deadline:
        try:
            text = get(f"{pole_url}/metrics")
            if (metric(text, "polecam_frames_read_total", camera="left") or 0) > 0:
                break
        except OSError:
            pass
        time.sleep(0.1)
    else:
        sys.exit(f"the pole never started reading; see {d / 'pole.txt'}")
    run_until = time.monotonic() + a.minutes * 60.0
    link_events = []  # (kind, start, end)
    clock_steps = []  # (when the offset file was written, the step in s)
    stepped_cycles = set()
    link_state = None
    next_usage = 0.0
    cycle_links = {}
    while time.monotonic() < run_until:
        now = time.monotonic()
        merge_tx.sendto(b'{"merge": true}', ("127.0.0.1", ports["merge"]))
        sample = {"t": now}
        try:
            text = get(f"{pole_url}/metrics")
            read = metric(text, "polecam_frames_read_total", camera="left")
            if read is not None:
                media_s = sample["media_s"] = read / FPS
            for _, gauge, _, _ in IMAGE_FAULTS:
                sample[gauge] = metric(text, "polecam_camera_image_fault", camera="left", fault=gauge)
            sample["mqtt"] = metric(text, "polecam_mqtt_connected")
            sample["udp_errors"] = metric(text, "polecam_udp_send_errors_total")
            sample["clock_steps"] = metric(text, "polecam_clock_steps_total")
        except OSError:
            sample["pole_down"] = True
        try:
            s = json.loads(get(f"{robot_url}/live/state.json"))["now"]
            sample["robot"] = s.get("state")
            sample["reason"] = s.get("reason", "")
        except (OSError, ValueError, KeyError):
            sample["robot"] = None
        samples.append(sample)
        # The link faults, on the loop's clock.
        if media_s is not None:
            k, into = divmod(media_s, CYCLE_S)
            if LIBFAKETIME.exists() and into >= CLOCK_STEP_AT_S and int(k) not in stepped_cycles:
                stepped_cycles.add(int(k))
                clock_file.write_text("+1\n" if int(k) % 2 == 0 else "+0\n")
                clock_steps.append((now, 1.0 if int(k) % 2 == 0 else -1.0))
            want = "obu" if int(k) % 2 == 0 else "broker"
            inside = LINK_AT_S <= into < LINK_AT_S + LINK_FOR_S
            if inside and link_state is None and cycle_links.get(int(k)) is None:
                cycle_links[int(k)] = want
                link_state = (want, now)
                if want == "obu":
                    relay.down()
                else:
                    broker.kill()
                    broker.wait()
            elif not inside and link_state is not None:
                kind, since = link_state
                if kind == "obu":
                    relay.up()
                else:
                    broker = start_broker()
                link_events.append((kind, since, now))
                link_state = None
        if now >= next_usage:
            (prss, pfd), (rrss, rfd) = proc_usage(pole.pid), proc_usage(robot.pid)
            usage.append({"t_s": round(now - t_start, 1), "pole_rss_mib": prss, "pole_fds": pfd,
                          "robot_rss_mib": rrss, "robot_fds": rfd})
            next_usage = now + 5.0
        if pole.poll() is not None or robot.poll() is not None:
            break
        time.sleep(max(0.0, 0.25 - (time.monotonic() - now)))
    if link_state is not None:
        (relay.up() if link_state[0] == "obu" else None)
        if link_state[0] == "broker":
            broker = start_broker()
        link_events.append((link_state[0], link_state[1], time.monotonic()))
    # An orderly stop: the recording must be finished and readable.
    pole_alive = pole.poll() is None
    pole.send_signal(signal.SIGTERM)
    try:
        pole_rc = pole.wait(timeout=15)
    except subprocess.TimeoutExpired:
        pole.kill()
        pole_rc = "killed after 15 s"
    robot.send_signal(signal.SIGTERM)
    try:
        robot.wait(timeout=10)
    except subprocess.TimeoutExpired:
        robot.kill()
    broker.kill()
    relay.stop = True
    read = subprocess.run([sys.executable, str(REPO / "tests/record/read_cut.py"), "--mcap", str(recording), "--finished"],
                          capture_output=True, text=True)
    report = judge(samples, link_events, relay.arrivals, usage)
    # A clock step: seen once the pole's step counter moves (libfaketime re-reads its offset
    # file once a second, so up to 1 s of this is the injector's own latency).
    steps = []
    for t, by in clock_steps:
        before = next((s["clock_steps"] for s in reversed(samples) if s["t"] < t and s.get("clock_steps") is not None), None)
        seen = next((s["t"] for s in samples if s["t"] >= t and before is not None and (s.get("clock_steps") or 0) > before), None)
        steps.append({"step_s": by, "detect_s": None if seen is None else round(seen - t, 2)})
    report["faults"]["clock step"] = steps
    report["image_faults_raised"] = raised_in_log(d / "pole.txt")
    report["false_alarms"] = false_alarms(report)
    report.update({
        "minutes": a.minutes,
        "pole_ran_to_the_end": pole_alive,
        "pole_exit": pole_rc,
        "recording": {"bytes": recording.stat().st_size if recording.exists() else 0,
                      "readable": read.returncode == 0, "reader": (read.stdout or read.stderr).strip()[-400:]},
        "usage_samples": usage if a.out else len(usage),
    })
    if a.out:
        (d / "samples.json").write_text(json.dumps({"samples": samples, "usage": usage,
                                                    "link_events": link_events, "arrivals": relay.arrivals,
                                                    "clock_steps": clock_steps}))
        (d / "report.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report) if a.json else json.dumps(report, indent=1))
    return 0


def raised_in_log(log: Path):
    """Per camera and fault, how often the pole's log says it was raised (one WARN each)."""
    out = {}
    for line in log.read_text(errors="replace").splitlines():
        if " WARN " not in line or "camera '" not in line or " at frame " not in line:
            continue
        cam = line.split("camera '", 1)[1].split("'", 1)[0]
        fault = line.split("camera '", 1)[1].split("': ", 1)[1].split(" at frame ", 1)[0]
        out.setdefault(cam, {}).setdefault(fault, 0)
        out[cam][fault] += 1
    return out


def false_alarms(report):
    """Faults raised beyond those injected: any on the right camera (its footage is unaltered),
    and on the left any beyond one per injected occurrence."""
    injected = {"frozen": "frozen", "black": "dark or covered", "half cover": "partly covered", "pan 2 deg": "moved"}
    want = {injected[k]: report["injected"][k] for k in injected}
    raised = report["image_faults_raised"]
    extra = sum(raised.get("right", {}).values())
    for fault, n in raised.get("left", {}).items():
        extra += max(0, n - want.get(fault, 0))
    return extra


def at_media(samples, m):
    """The monotonic time at which the left camera's media clock reached `m` s (interpolated
    between polls); None if it never did."""
    prev = None
    for s in samples:
        if "media_s" not in s:
            continue
        if s["media_s"] >= m:
            if prev is None or s["media_s"] == prev["media_s"]:
                return s["t"]
            f = (m - prev["media_s"]) / (s["media_s"] - prev["media_s"])
            return prev["t"] + f * (s["t"] - prev["t"])
        prev = s
    return None


def judge(samples, link_events, arrivals, usage):
    """Per fault occurrence: detection and recovery (s), what the robot showed meanwhile."""
    end = samples[-1]["t"]
    out = {}
    windows = []
    for name, gauge, a, b in IMAGE_FAULTS:
        occ = []
        k = 0
        while (after := at_media(samples, k * CYCLE_S + b + 3.0)) is not None and after < end:
            s0, s1 = at_media(samples, k * CYCLE_S + a), at_media(samples, k * CYCLE_S + b)
            windows.append((s0, s1 + 3.0))
            raised = next((s["t"] for s in samples if s0 <= s["t"] <= s1 + 3.0 and s.get(gauge) == 1), None)
            cleared = next((s["t"] for s in samples if s["t"] >= s1 and (raised or 0) <= s["t"] and s.get(gauge) == 0), None)
            during = [s for s in samples if raised and raised + 0.5 <= s["t"] <= (cleared or s1)]
            occ.append({
                "detect_s": None if raised is None else round(raised - s0, 2),
                "recover_s": None if cleared is None else round(cleared - s1, 2),
                "robot_stop_share": round(sum(s.get("robot") not in ("SAFE", None) for s in during) / len(during), 3) if during else None,
            })
            k += 1
        out[name] = occ
    for kind in ("obu", "broker"):
        occ = []
        for (kk, s0, s1) in link_events:
            if kk != kind:
                continue
            windows.append((s0 - 1.0, s1 + 3.0))
            if kind == "broker":
                raised = next((s["t"] for s in samples if s["t"] >= s0 and s.get("mqtt") == 0), None)
                cleared = next((s["t"] for s in samples if s["t"] >= s1 and s.get("mqtt") == 1), None)
            else:
                # The pole cannot know a UDP datagram was lost unless the kernel says so (ICMP
                # port unreachable): its send errors; recovery = CPMs arriving again.
                e0 = next((s.get("udp_errors") for s in samples if s["t"] >= s0 and s.get("udp_errors") is not None), None)
                raised = next((s["t"] for s in samples if s["t"] >= s0 and e0 is not None and (s.get("udp_errors") or 0) > e0), None)
                cleared = next((t for t in arrivals if t >= s1), None)
            during = [s for s in samples if s0 <= s["t"] <= s1]
            occ.append({
                "detect_s": None if raised is None else round(raised - s0, 2),
                "recover_s": None if cleared is None else round(cleared - s1, 2),
                "robot_stop_share": round(sum(s.get("robot") not in ("SAFE", None) for s in during) / len(during), 3) if during else None,
            })
        out[kind] = occ
    # CPM cycles missed outside the link windows: gaps between arrivals beyond 1.75 periods.
    first = arrivals[0] if arrivals else end
    missed = 0
    link_windows = [(s0 - 1.0, s1 + 3.0) for (_, s0, s1) in link_events]
    for t0, t1 in zip(arrivals, arrivals[1:]):
        if t1 - t0 > 0.35 and not any(w0 <= t1 and t0 <= w1 for w0, w1 in link_windows):
            missed += round((t1 - t0) / 0.2) - 1
    quiet = [s for s in samples if s["t"] >= first and not any(w0 <= s["t"] <= w1 for w0, w1 in windows)]
    rss = [u["pole_rss_mib"] for u in usage if u["pole_rss_mib"]]
    q = max(1, len(rss) // 4)
    # Every occurrence that began before the end (the last may be cut short, and not judged).
    reached = max((s["media_s"] for s in samples if "media_s" in s), default=0.0)
    injected = {name: sum(1 for k in range(int(reached // CYCLE_S) + 1) if k * CYCLE_S + a <= reached)
                for name, _, a, _ in IMAGE_FAULTS}
    return {
        "faults": out,
        "injected": injected,
        "cpms_at_the_obu": len(arrivals),
        "cpm_cycles_missed_outside_link_faults": missed,
        "robot_stop_share_outside_fault_windows": round(sum(s.get("robot") not in ("SAFE", None) for s in quiet) / len(quiet), 3) if quiet else None,
        "pole_rss_mib_quarters": [round(statistics.median(rss[i * q:(i + 1) * q]), 1) for i in range(4)] if len(rss) >= 4 else rss,
        "pole_fds_first_last": [usage[0]["pole_fds"], usage[-1]["pole_fds"]] if usage else None,
        "robot_rss_mib_first_last": [usage[0]["robot_rss_mib"], usage[-1]["robot_rss_mib"]] if usage else None,
        "robot_fds_first_last": [usage[0]["robot_fds"], usage[-1]["robot_fds"]] if usage else None,
    }


if __name__ == "__main__":
    sys.exit(main())
