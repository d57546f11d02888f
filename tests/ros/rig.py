#!/usr/bin/python3
"""The moderator against a real ROS 1 graph (run by tests/ros/rosbridge.sh, which sets
PYTHONPATH/ROS_PACKAGE_PATH): roscore and rosbridge_websocket on 127.0.0.1, a rospy node of our
own as the robot's other side, and the moderator binary.

1. Seed run: `moderator simulate --realtime --gesture-sink ws://.../moderator/gesture` (the seed
   paper's V2X run, paced to the wall clock). A rospy subscriber must receive every STOP/PASS of
   the moderator's log, in order, with reason and decision time; decision -> subscriber latency.
2. Live: `moderator run` with `[ros]`: merge requests (std_msgs/Bool) and the pose
   (geometry_msgs/PoseStamped in `map`) come from rospy publishers; the fail-safe STOP reaches
   the subscriber; the pose moves the robot's CAM position and heading (CAMs received on UDP and
   decoded with asn1tools, independently of the product's codec); a stale pose falls back to the
   standby point with the reason in /health. rosbridge is killed mid-run and started again: the
   gesture decided in the gap is counted as not delivered (never as delivered), health says the
   link is down, the link reconnects, re-advertises (the latest gesture re-published, latched),
   subscribes again (a new merge request gives a new STOP).
3. nav_msgs/Odometry (speed) and sensor_msgs/NavSatFix (position) each move the CAM as well.
"""
import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ASSETS = os.environ.get("POLECAM_ASSETS", os.path.join(REPO, "..", "shared"))
# asn1tools (and the pyparsing it needs, newer than Debian's, which rospy loads) lives in the
# repo's venv (scripts/setup.sh): CAMs are decoded by a co-process on that interpreter.
VENV_PY = os.path.join(REPO, ".venv", "bin", "python")
DECODER = r"""
import json, os, sys
sys.path.insert(0, os.path.join(sys.argv[1], "tests", "asn1"))
import crosscheck
db = crosscheck.compile_sets(sys.argv[2])["CAM"]
print("ready", flush=True)
for line in sys.stdin:
    try:
        top = db.decode("CAM", bytes.fromhex(line.strip()))
        p = top["cam"]["camParameters"]
        ref = p["basicContainer"]["referencePosition"]
        hf = p["highFrequencyContainer"][1]
        print(json.dumps([ref["latitude"], ref["longitude"], hf["heading"]["headingValue"], hf["speed"]["speedValue"]]), flush=True)
    except Exception as e:
        print(json.dumps({"error": str(e)}), flush=True)
"""

import rospy  # noqa: E402
import rosgraph  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import NavSatFix  # noqa: E402
from std_msgs.msg import Bool, String  # noqa: E402

ROBOT = (52.2670, 10.5210)
STANDBY = (round(ROBOT[0] * 1e7), round(ROBOT[1] * 1e7))
failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what, flush=True)
    if not ok:
        failures.append(what)
    return ok


def free_port(kind=socket.SOCK_STREAM):
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def wait_tcp(port, limit_s):
    end = time.time() + limit_s
    while time.time() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return True
        except OSError:
            time.sleep(0.1)
    return False


def listen_addresses(port):
    """Local addresses listening on TCP `port` (from /proc/net/tcp, state 0A = LISTEN)."""
    out = []
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        f = line.split()
        addr, p = f[1].split(":")
        if int(p, 16) == port and f[3] == "0A":
            out.append(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


class Proc:
    """A child in its own process group, stopped by PID (and its group) at the end."""

    def __init__(self, name, cmd, log_dir, env=None):
        self.name = name
        self.log = open(os.path.join(log_dir, name + ".log"), "w")
        self.p = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env, start_new_session=True)

    def stop(self, sig=signal.SIGTERM, limit_s=10):
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(limit_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        self.log.close()


def http(port, path):
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=2) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def metric(text, name, label=None):
    for line in text.splitlines():
        if line.startswith(name) and (label is None or label in line) and not line.startswith("#"):
            return float(line.split()[-1])
    return None


class Gestures:
    """The robot's side: a rospy subscriber on the gesture topic, with receive times."""

    def __init__(self, topic):
        self.lock = threading.Lock()
        self.got = []
        self.sub = rospy.Subscriber(topic, String, self.on, queue_size=100)

    def on(self, msg):
        t = time.time() * 1000.0
        with self.lock:
            self.got.append((t, json.loads(msg.data)))

    def snapshot(self):
        with self.lock:
            return list(self.got)

    def wait_for(self, pred, limit_s):
        end = time.time() + limit_s
        while time.time() < end:
            for g in self.snapshot():
                if pred(g[1]):
                    return g
            time.sleep(0.05)
        return None


def percentile(xs, q):
    xs = sorted(xs)
    if not xs:
        return None
    k = (len(xs) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def offset_deg(lat0, east_m, north_m):
    """WGS84 offsets of a local (east, north) point (meridian and prime-vertical radii)."""
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(lat0))
    m = a * (1 - e2) / (1 - e2 * s * s) ** 1.5
    n = a / math.sqrt(1 - e2 * s * s)
    return math.degrees(north_m / m), math.degrees(east_m / (n * math.cos(math.radians(lat0))))


class Cams:
    """The OBU's side: UPER CAMs from the moderator on UDP, decoded with asn1tools."""

    def __init__(self, port):
        self.dec = subprocess.Popen([VENV_PY, "-c", DECODER, REPO, os.path.join(ASSETS, "asn1")], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.dec.stdout.readline().strip() == "ready", "the asn1tools decoder did not start"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.got = []
        self.run = True
        self.t = threading.Thread(target=self.loop, daemon=True)
        self.t.start()

    def loop(self):
        while self.run:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            t = time.time()
            self.dec.stdin.write(data.hex() + "\n")
            self.dec.stdin.flush()
            r = json.loads(self.dec.stdout.readline())
            if isinstance(r, dict):
                failures.append(f"asn1tools could not decode a CAM: {r['error']}")
                continue
            self.got.append((t, *r))

    def after(self, t0, limit_s=3.0):
        """The first CAM received after wall time t0."""
        end = time.time() + limit_s
        while time.time() < end:
            for c in list(self.got):
                if c[0] > t0:
                    return c
            time.sleep(0.05)
        return None

    def close(self):
        self.run = False
        self.t.join()
        self.sock.close()
        self.dec.stdin.close()
        self.dec.wait()


class Publisher:
    """Publishes `make()` at `hz` on a thread until stopped."""

    def __init__(self, topic, cls, make, hz=10.0, latch=False):
        self.pub = rospy.Publisher(topic, cls, queue_size=10, latch=latch)
        self.make, self.hz, self.on = make, hz, False
        threading.Thread(target=self.loop, daemon=True).start()

    def loop(self):
        while not rospy.is_shutdown():
            if self.on:
                self.pub.publish(self.make())
            time.sleep(1.0 / self.hz)


def robot_config(d, ws_port, obu_in, obu_out, http_port, pose_type, pose_topic):
    path = os.path.join(d, f"robot-{pose_type.split('/')[1]}.toml")
    with open(path, "w") as f:
        f.write(f"""station_id = 4242
[obu]
listen = "udp://127.0.0.1:{obu_in}"
send = "udp://127.0.0.1:{obu_out}"
framing = "uper"
[map]
robot = [{ROBOT[0]}, {ROBOT[1]}]
road = [[52.26707, 10.51880], [52.26707, 10.52390]]
[decision]
stale_after_s = 1.0
hold_down_s = 0.2
[merge]
hold_s = 0.5
[pose]
stale_after_s = 1.0
[gesture]
sink = "ros"
[ros]
url = "ws://127.0.0.1:{ws_port}"
gesture_topic = "/moderator/gesture"
state_topic = "/moderator/state"
state_rate_hz = 2.0
pose_topic = "{pose_topic}"
pose_type = "{pose_type}"
merge_topic = "/robot/merge_request"
merge_type = "std_msgs/Bool"
[log]
path = "{d}/live-{pose_type.split('/')[1]}.jsonl"
[telemetry]
listen = "127.0.0.1:{http_port}"
""")
    return path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--moderator", required=True)
    ap.add_argument("--toggles", type=int, default=6, help="merge on/off pairs for latency samples")
    ap.add_argument("--out", default=os.path.join(REPO, "target", "ros-rig"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    d = tempfile.mkdtemp(prefix="ros-rig-")
    t_setup = time.time()
    master_port, ws_port = free_port(), free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{master_port}")
    os.environ.update(env)
    procs = []
    summary = {}
    try:
        roscore = Proc("roscore", ["roscore", "-p", str(master_port)], d, env)
        procs.append(roscore)
        end = time.time() + 30
        while time.time() < end:
            try:
                rosgraph.Master("/rig").getPid()
                break
            except Exception:  # noqa: BLE001 - not up yet
                time.sleep(0.2)
        else:
            raise SystemExit("roscore did not come up (see " + d + "/roscore.log)")

        def start_rosbridge(tag):
            p = Proc("rosbridge-" + tag, ["/usr/bin/python3", os.environ["ROSBRIDGE_SCRIPT"], "--port", str(ws_port), "--address", "127.0.0.1", "__name:=rosbridge_websocket"], d, env)
            procs.append(p)
            if not wait_tcp(ws_port, 30):
                raise SystemExit("rosbridge did not listen (see " + d + "/rosbridge-" + tag + ".log)")
            return p

        bridge = start_rosbridge("1")
        # Unpacking and generating the messages (0 once cached), then roscore + rosbridge up.
        summary["setup_s"] = {"cache": round(float(os.environ.get("RIG_CACHE_S", "0")), 1), "roscore_and_rosbridge": round(time.time() - t_setup, 1)}
        check(listen_addresses(ws_port) == ["127.0.0.1"], f"rosbridge listens on 127.0.0.1 only ({listen_addresses(ws_port)})")
        rospy.init_node("polecam_rig", anonymous=True, disable_signals=True)
        gestures = Gestures("/moderator/gesture")
        states = []
        rospy.Subscriber("/moderator/state", String, lambda m: states.append(json.loads(m.data)), queue_size=100)
        time.sleep(0.5)

        # 1. The seed paper's run, paced to the wall clock.
        sim_out = os.path.join(d, "sim")
        r = subprocess.run([args.moderator, "simulate", "--scenario", os.path.join(REPO, "configs", "scenarios", "fmp-v2x-run.toml"), "--out", sim_out, "--realtime", "--json",
                            "--gesture-sink", f"ws://127.0.0.1:{ws_port}/moderator/gesture"], capture_output=True, text=True, timeout=120)
        check(r.returncode == 0, "moderator simulate --realtime ran (" + r.stderr.strip()[-300:] + ")")
        time.sleep(0.5)
        logged = [json.loads(l) for l in open(os.path.join(sim_out, "moderator.jsonl"))]
        want = [(l["decision"], l["reason"], l["t_ms"]) for l in logged if l["decision"] in ("STOP", "PASS")]
        got = [(g["command"], g["reason"], g["t_unix_ms"]) for _, g in gestures.snapshot() if not g.get("resent")]
        check(len(want) >= 2, f"the seed run decides STOP and PASS ({[w[0] for w in want]})")
        check(got == want, f"the ROS subscriber got the log's {len(want)} gestures in order with reason and decision time (got {len(got)})")
        lat = [t - g["t_unix_ms"] for t, g in gestures.snapshot() if not g.get("resent")]
        sim_json = json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 else {}
        delivered = (sim_json.get("gestures_delivered") or [0, 0])
        check(delivered[0] == len(want) and delivered[1] == 0, f"the link counted {delivered[0]} delivered, {delivered[1]} not")
        summary["seed_run"] = {"gestures": [w[0] for w in want], "latency_ms": [round(x, 2) for x in lat]}

        # 2. Live, with pose and merge requests from ROS, and a rosbridge restart.
        obu_in, obu_out, http_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM), free_port()
        cams = Cams(obu_out)
        yaw = math.radians(30.0)  # map x = East: compass heading 90 - 30 = 60 degrees
        pose_xy = [30.0, -5.0]

        def pose_msg():
            m = PoseStamped()
            m.header.stamp = rospy.Time.now()
            m.header.frame_id = "map"
            m.pose.position.x, m.pose.position.y = pose_xy
            m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            return m

        pose_pub = Publisher("/robot/pose", PoseStamped, pose_msg, hz=10)
        merge_pub = Publisher("/robot/merge_request", Bool, lambda: Bool(data=True), hz=10)
        cfg = robot_config(d, ws_port, obu_in, obu_out, http_port, "geometry_msgs/PoseStamped", "/robot/pose")
        live = Proc("moderator-live", [args.moderator, "run", "--config", cfg, "--seconds", str(25 + 2 * args.toggles)], d, env)
        procs.append(live)
        check(wait_tcp(http_port, 10), "the live moderator serves /health")
        time.sleep(1.5)  # link up; rospy publishers connected to rosbridge's subscriptions
        t0 = time.time()
        pose_pub.on = True
        time.sleep(1.5)
        cam = cams.after(t0 + 0.5)
        dlat, dlon = offset_deg(ROBOT[0], 30.0, -5.0)
        exp = (round((ROBOT[0] + dlat) * 1e7), round((ROBOT[1] + dlon) * 1e7))
        check(cam is not None and abs(cam[1] - exp[0]) <= 3 and abs(cam[2] - exp[1]) <= 3,
              f"PoseStamped (30, -5) m in map moves the CAM to {exp} (asn1tools: {cam and cam[1:3]})")
        check(cam is not None and abs(cam[3] - 600) <= 1, f"PoseStamped yaw 30 deg gives CAM heading 60.0 deg ({cam and cam[3]})")
        merge_pub.on = True
        stop = gestures.wait_for(lambda g: g["command"] == "STOP" and not g.get("resent") and g["t_unix_ms"] > t0 * 1000, 5)
        check(stop is not None, f"a merge request on /robot/merge_request gives the fail-safe STOP on ROS ({stop and stop[1]['reason']})")
        check(any("state" in s and "objects" in s for s in states), f"the state topic carries the log line ({len(states)} messages)")
        # Stale pose: the standby point, and health says why.
        pose_pub.on = False
        t_stale = time.time()
        time.sleep(1.6)
        cam = cams.after(t_stale + 1.2)
        check(cam is not None and (cam[1], cam[2]) == STANDBY, f"a stale pose puts the CAM back on the standby point ({cam and cam[1:3]})")
        code, body = http(http_port, "/health")
        check(code == 503 and "robot pose" in body, f"health names the stale pose ({code} {body[:160]})")

        # rosbridge restart: merge requests stop with it, so PASS is decided in the gap.
        merge_pub.on = False
        bridge.stop()
        t_kill = time.time()
        time.sleep(1.5)
        code, body = http(http_port, "/health")
        check(code == 503 and "rosbridge not connected" in body, f"health says rosbridge is down ({body[:200]})")
        _, m = http(http_port, "/metrics")
        undelivered = metric(m, "moderator_ros_gestures_total", 'outcome="undelivered"')
        check(metric(m, "moderator_ros_connected") == 0 and (undelivered or 0) >= 1, f"metrics: disconnected, {undelivered} gestures not delivered")
        bridge = start_rosbridge("2")
        resent = gestures.wait_for(lambda g: g.get("resent") and g["command"] == "PASS", 10)
        check(resent is not None, "after the restart the link re-advertised and re-published the latest gesture (PASS, resent)")
        summary["reconnect_s"] = round(resent[0] / 1000.0 - t_kill, 2) if resent else None
        merge_pub.on = True
        t_again = time.time()
        again = gestures.wait_for(lambda g: g["command"] == "STOP" and not g.get("resent") and g["t_unix_ms"] > t_again * 1000, 8)
        check(again is not None, "after the restart a merge request reaches the moderator again (re-subscribed) and its STOP reaches ROS")
        merge_pub.on = False
        # More latency samples: merge requests on and off (fail-safe STOP, then PASS).
        for _ in range(args.toggles):
            time.sleep(1.2)
            merge_pub.on = True
            time.sleep(0.4)
            merge_pub.on = False
        time.sleep(1.5)
        _, m = http(http_port, "/metrics")
        delivered = metric(m, "moderator_ros_gestures_total", 'outcome="delivered"') or 0
        received = len(gestures.snapshot())
        check(metric(m, "moderator_ros_reconnects_total") >= 1, f"metrics count the reconnection ({metric(m, 'moderator_ros_reconnects_total')})")
        check(delivered <= received - len(want), f"nothing counted delivered that ROS did not receive ({delivered} delivered, {received - len(want)} received live)")
        live.stop(signal.SIGINT)
        live_log = [json.loads(l) for l in open(os.path.join(d, "live-PoseStamped.jsonl"))]
        live_want = [(l["decision"], l["t_ms"]) for l in live_log if l["decision"] in ("STOP", "PASS")]
        live_got = [(g["command"], g["t_unix_ms"]) for _, g in gestures.snapshot()[len(want):] if not g.get("resent")]
        check(all(g in live_want for g in live_got) and [g for g in live_want if g in live_got] == live_got,
              f"live gestures on ROS are the log's, in its order ({len(live_got)} of {len(live_want)}; the rest counted undelivered: {undelivered})")
        lat += [t - g["t_unix_ms"] for t, g in gestures.snapshot()[len(want):] if not g.get("resent")]

        # 3. Odometry and NavSatFix move the CAM too.
        for pose_type, topic, cls, make, expect in [
            ("nav_msgs/Odometry", "/robot/odom", Odometry, None, None),
            ("sensor_msgs/NavSatFix", "/robot/fix", NavSatFix, None, None),
        ]:
            if cls is Odometry:
                def make():
                    m = Odometry()
                    m.header.stamp, m.header.frame_id = rospy.Time.now(), "map"
                    m.pose.pose.position.x, m.pose.pose.position.y = -12.0, 3.0
                    m.pose.pose.orientation.w = 1.0
                    m.twist.twist.linear.x = 1.5
                    return m
                dlat, dlon = offset_deg(ROBOT[0], -12.0, 3.0)
                expect = (round((ROBOT[0] + dlat) * 1e7), round((ROBOT[1] + dlon) * 1e7), 900, 150)
            else:
                fix = (52.26712, 10.52131)

                def make():
                    m = NavSatFix()
                    m.header.stamp, m.header.frame_id = rospy.Time.now(), "gps"
                    m.status.status = 0
                    m.latitude, m.longitude = fix
                    return m
                expect = (round(fix[0] * 1e7), round(fix[1] * 1e7), None, None)
            pub = Publisher(topic, cls, make, hz=10)
            pub.on = True
            http_port = free_port()
            cfg = robot_config(d, ws_port, free_port(socket.SOCK_DGRAM), obu_out, http_port, pose_type, topic)
            p = Proc("moderator-" + pose_type.split("/")[1], [args.moderator, "run", "--config", cfg, "--seconds", "6"], d, env)
            procs.append(p)
            t0 = time.time()
            time.sleep(2.5)
            cam = cams.after(t0 + 1.5)
            ok = cam is not None and abs(cam[1] - expect[0]) <= 3 and abs(cam[2] - expect[1]) <= 3
            ok = ok and (expect[2] is None or abs(cam[3] - expect[2]) <= 1) and (expect[3] is None or abs(cam[4] - expect[3]) <= 2)
            check(ok, f"{pose_type} moves the CAM to {expect} (asn1tools: {cam and cam[1:]})")
            pub.on = False
            p.stop(signal.SIGINT)
        cams.close()
        summary["latency_ms"] = {"n": len(lat), "p50": round(percentile(lat, 0.5), 1) if lat else None, "p99": round(percentile(lat, 0.99), 1) if lat else None, "max": round(max(lat), 1) if lat else None}
    finally:
        try:
            rospy.signal_shutdown("rig done")
        except Exception:  # noqa: BLE001
            pass
        for p in reversed(procs):
            p.stop()
    summary["failures"] = failures
    if failures:
        summary["logs"] = d  # kept for the post-mortem
    else:
        __import__("shutil").rmtree(d, ignore_errors=True)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps(summary))
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
