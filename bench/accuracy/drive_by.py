#!/usr/bin/env python3
"""Synthetic drive-by scenes with known ground truth, for the accuracy benchmark.

Independent of the product's geometry code on purpose: its own pinhole camera (position,
yaw, pitch, roll, field of view), its own road (a textured plane with lane markings, four
lanes beside the pole), its own trajectories, and its own GPS noise. Nothing here imports or
calls polecam; the benchmark hands the product only what a site would have — a video, GPS
points paired with pixels, a reference line — and compares what comes out with the truth
written here.

The vehicles are real: boxes of cars, vans and trucks cut from the public footage in
../shared/data/videos (found with the YOLOv8n model through ONNX Runtime in Python), pasted
with the perspective size of a 3-D box at their true position, far to near (occlusion order),
over a soft shadow, then the frame gets sensor noise and is compressed with x264.

World frame: x East, y North (the road direction, away from the camera), z up, metres; the
pole stands at the origin. Along-road distance is y (the calibrated lane runs north at
x = lane_offset_m, so the foot of the pole on it is y = 0).

    python3 bench/accuracy/drive_by.py --out out/accuracy --scene 0
"""
import argparse
import json
import math
import os
import subprocess
import sys

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
ASSETS = os.path.abspath(os.environ.get("POLECAM_ASSETS", os.path.join(REPO, "..", "shared")))
POLE = (52.2671, 10.5210)
FPS = 25

# Scenes: camera height 4-8 m, D455 (90 deg) and a narrower lens, day-like contrast changes.
SCENES = [
    dict(name="pole6.5m-d455", height_m=6.5, pitch_deg=7.0, yaw_deg=7.0, roll_deg=0.4, hfov_deg=90.0,
         lane_offset_m=4.0, contrast=1.0, brightness=0.0, haze=0.15, seed=11),
    dict(name="pole4m-narrow", height_m=4.0, pitch_deg=4.0, yaw_deg=5.0, roll_deg=-0.3, hfov_deg=65.0,
         lane_offset_m=4.0, contrast=0.8, brightness=18.0, haze=0.25, seed=23),
    dict(name="pole8m-d455-dim", height_m=8.0, pitch_deg=8.5, yaw_deg=8.0, roll_deg=0.2, hfov_deg=90.0,
         lane_offset_m=5.0, contrast=1.15, brightness=-22.0, haze=0.1, seed=37),
]
WIDTH, HEIGHT = 1280, 720
LANE_WIDTH_M = 3.5
LANES = 4
DURATION_S = 16.0


class Camera:
    """Pinhole: u = cu + f x_c / z_c, v = cv + f y_c / z_c (x right, y down, z forward)."""

    def __init__(self, height_m, pitch_deg, yaw_deg, roll_deg, hfov_deg):
        self.c = np.array([0.0, 0.0, height_m])
        self.f = (WIDTH / 2) / math.tan(math.radians(hfov_deg) / 2)
        self.cu, self.cv = WIDTH / 2, HEIGHT / 2
        p, y, r = (math.radians(a) for a in (pitch_deg, yaw_deg, roll_deg))
        fwd = np.array([math.sin(y) * math.cos(p), math.cos(y) * math.cos(p), -math.sin(p)])
        right = np.array([math.cos(y), -math.sin(y), 0.0])
        down = np.cross(fwd, right)
        self.right = right * math.cos(r) + down * math.sin(r)
        self.down = down * math.cos(r) - right * math.sin(r)
        self.fwd = fwd

    def project(self, pts):
        """(N, 3) world points → (N, 2) pixels and depths."""
        d = np.asarray(pts, float) - self.c
        x, y, z = d @ self.right, d @ self.down, d @ self.fwd
        return np.stack([self.cu + self.f * x / z, self.cv + self.f * y / z], 1), z

    def ground_of_pixels(self, u, v):
        """World (x, y) of pixels on the ground plane; NaN above the horizon."""
        dx = self.fwd[None, None, :] + ((u - self.cu) / self.f)[..., None] * self.right + ((v - self.cv) / self.f)[..., None] * self.down
        t = np.where(dx[..., 2] < -1e-6, -self.c[2] / np.minimum(dx[..., 2], -1e-6), np.nan)
        return self.c[0] + t * dx[..., 0], self.c[1] + t * dx[..., 1], t


def value_noise(x, y, scale, seed):
    """Smooth value noise on a grid of `scale` metres (bilinear between hashed lattice values)."""
    gx, gy = x / scale, y / scale
    x0, y0 = np.floor(gx), np.floor(gy)
    fx, fy = gx - x0, gy - y0

    def h(i, j):
        n = (i * 374761393 + j * 668265263 + seed * 982451653) % 2147483647
        n = (n ^ (n >> 13)) * 1274126177 % 2147483647
        return (n % 10007) / 10007.0

    i0, j0 = x0.astype(np.int64), y0.astype(np.int64)
    a, b, c, d = h(i0, j0), h(i0 + 1, j0), h(i0, j0 + 1), h(i0 + 1, j0 + 1)
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    return (a * (1 - sx) + b * sx) * (1 - sy) + (c * (1 - sx) + d * sx) * sy


def render_background(cam, scene):
    """The static scene: asphalt, lane markings, verges, sky, with haze towards the horizon."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(float)
    gx, gy, t = cam.ground_of_pixels(u + 0.5, v + 0.5)
    ground = np.isfinite(t) & (t < 2000)
    gx, gy = np.where(ground, gx, 0.0), np.where(ground, gy, 0.0)
    seed = scene["seed"]
    road_lo = scene["lane_offset_m"] - LANE_WIDTH_M / 2
    road_hi = road_lo + LANES * LANE_WIDTH_M
    noise = 0.5 * value_noise(gx, gy, 0.3, seed) + 0.3 * value_noise(gx, gy, 1.5, seed + 1) + 0.2 * value_noise(gx, gy, 7.0, seed + 2)
    img = np.zeros((HEIGHT, WIDTH, 3))
    asphalt = 80 + 40 * noise
    img[..., 0] = asphalt
    img[..., 1] = asphalt
    img[..., 2] = asphalt + 4
    verge = (gx < road_lo - 0.5) | (gx > road_hi + 0.5)
    grass = np.stack([70 + 50 * noise, 105 + 60 * noise, 55 + 30 * noise], -1)
    img = np.where(verge[..., None], grass, img)
    # Markings: solid edges, dashed lane lines (3 m dash, 9 m gap), a solid centre line.
    paint = np.zeros_like(gx, bool)
    for k in range(LANES + 1):
        xb = road_lo + k * LANE_WIDTH_M
        near = np.abs(gx - xb) < 0.075
        if k in (0, LANES, LANES // 2):
            paint |= near
        else:
            paint |= near & (np.mod(gy, 12.0) < 3.0)
    img = np.where(paint[..., None], 215 + 20 * noise[..., None], img)
    # Sky and haze.
    sky = np.stack([150 + 0.08 * v, 175 + 0.06 * v, 205 + 0.03 * v], -1)
    dist = np.where(ground, np.hypot(gx, gy), 1e4)
    k_haze = np.clip(1 - np.exp(-scene["haze"] * dist / 100.0), 0, 1)[..., None]
    img = np.where(ground[..., None], img * (1 - k_haze) + sky * k_haze, sky)
    return img


# ---- vehicle sprites from the real footage ----

def video_size(path):
    out = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries", "stream=width,height", "-of", "csv=p=0", path],
                         check=True, capture_output=True, text=True).stdout.strip().split(",")
    return int(out[0]), int(out[1])


def read_frame(path, t_s):
    w, h = video_size(path)
    raw = subprocess.run(["ffmpeg", "-v", "error", "-ss", str(t_s), "-i", path, "-frames:v", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         check=True, capture_output=True).stdout
    return np.frombuffer(raw, np.uint8)[: w * h * 3].reshape(h, w, 3)


def detect_vehicles(session, rgb):
    """YOLOv8n (COCO, Ultralytics layout) on a letterboxed 640 input: [(x1, y1, x2, y2, conf, cls)]."""
    h, w = rgb.shape[:2]
    k = 640 / max(h, w)
    nh, nw = int(round(h * k)), int(round(w * k))
    img = np.asarray(Image.fromarray(rgb).resize((nw, nh), Image.BILINEAR), np.float32) / 255.0
    pad = np.full((640, 640, 3), 114 / 255.0, np.float32)
    pad[:nh, :nw] = img
    out = session.run(None, {session.get_inputs()[0].name: pad.transpose(2, 0, 1)[None]})[0][0]
    boxes = []
    for j in range(out.shape[1]):
        scores = out[4:, j]
        c = int(np.argmax(scores))
        if c in (2, 5, 7) and scores[c] > 0.5:
            cx, cy, bw, bh = out[:4, j] / k
            boxes.append((cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2, float(scores[c]), c))
    boxes.sort(key=lambda b: -b[4])
    kept = []
    for b in boxes:
        if all(iou(b, o) < 0.3 for o in kept):
            kept.append(b)
    return kept


def iou(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def cut_sprites(cache_dir):
    """Vehicle images cut from the footage (cached): isolated, unclipped, at least 48 px tall."""
    os.makedirs(cache_dir, exist_ok=True)
    index = os.path.join(cache_dir, "sprites.json")
    if os.path.exists(index):
        return [(Image.open(os.path.join(cache_dir, s["file"])), s["class"]) for s in json.load(open(index))]
    import onnxruntime as ort
    session = ort.InferenceSession(os.path.join(ASSETS, "models", "yolov8n-coco-fp32-dynamic.onnx"), providers=["CPUExecutionProvider"])
    found, seen = [], []
    for video, times in [("roadside-along-road-2.mp4", [0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5]), ("roadside-along-road-1.mp4", [1.0 + 1.5 * i for i in range(24)]),
                         ("elevated-along-road-1.mp4", [0.5 + 1.0 * i for i in range(9)])]:
        path = os.path.join(ASSETS, "data", "videos", video)
        for t in times:
            rgb = read_frame(path, t)
            h, w = rgb.shape[:2]
            dets = detect_vehicles(session, rgb)
            for b in dets:
                x1, y1, x2, y2, conf, cls = b
                bw, bh = x2 - x1, y2 - y1
                if bh < 24 or x1 < 2 or y1 < 2 or x2 > w - 2 or y2 > h - 2 or not (0.7 < bw / bh < 3.0):
                    continue
                if any(iou(b, o) > 0.05 for o in dets if o is not b):
                    continue  # touching another vehicle: not a clean cut
                if any(v == video and iou(b, o) > 0.5 for v, o in seen):
                    continue  # the same (parked) vehicle again
                seen.append((video, b))
                found.append((Image.fromarray(rgb[int(y1):int(y2), int(x1):int(x2)].copy()), cls))
    # The largest first (the sharpest when pasted near the camera), one per place in a video.
    found.sort(key=lambda f: -f[0].size[1])
    sprites = []
    for i, (img, cls) in enumerate(found[:24]):
        name = f"sprite{i:02d}.png"
        img.save(os.path.join(cache_dir, name))
        sprites.append({"file": name, "class": cls})
    json.dump(sprites, open(index, "w"), indent=1)
    if not sprites:
        sys.exit("no vehicle could be cut from the footage")
    return [(Image.open(os.path.join(cache_dir, s["file"])), s["class"]) for s in sprites]


def sprite_alpha(w, h):
    """A soft mask that keeps the vehicle and fades the corners of its box (road background)."""
    y, x = np.mgrid[0:h, 0:w].astype(float)
    nx, ny = (x + 0.5) / w * 2 - 1, (y + 0.5) / h * 2 - 1
    r = np.maximum(np.abs(nx) ** 4 + np.abs(ny) ** 4, 0) ** 0.25
    a = np.clip((1.04 - r) / 0.12, 0, 1)
    return Image.fromarray((a * 255).astype(np.uint8))


# ---- trajectories ----

def trajectories(scene, rng):
    """Vehicles in all four lanes: lanes 0-1 recede (northbound), 2-3 approach; cruising at
    5-30 m/s, braking to a stop, accelerating; 8-150 m."""
    vehicles = []
    vid = 0
    for lane in range(LANES):
        t0 = rng.uniform(0.0, 1.5)
        while t0 < DURATION_S - 3.0:
            receding = lane < 2
            kind = rng.choice(["cruise", "cruise", "brake", "accelerate"])
            v0 = rng.uniform(5.0, 30.0)
            if kind == "brake":
                v0 = rng.uniform(12.0, 25.0)
            if kind == "accelerate":
                v0 = rng.uniform(5.0, 12.0)
            accel = {"cruise": 0.0, "brake": -rng.uniform(2.5, 5.0), "accelerate": rng.uniform(1.0, 2.5)}[kind]
            length = rng.uniform(4.0, 4.9)
            width = rng.uniform(1.72, 1.9)
            height = rng.uniform(1.4, 1.6)
            # Receding vehicles start behind the camera's view; approaching ones at 160 m.
            y0 = -8.0 if receding else 160.0
            brake_start = rng.uniform(0.5, 3.0)
            veh = dict(id=vid, lane=lane, receding=receding, kind=kind, t0=t0, y0=y0, v0=v0, accel=accel,
                       brake_start_s=brake_start, length=length, width=width, height=height,
                       x=scene["lane_offset_m"] + lane * LANE_WIDTH_M + rng.uniform(-0.25, 0.25),
                       sprite=int(rng.integers(0, 1 << 30)))
            # No vehicle drives through the one ahead in its lane: start it later until it
            # keeps at least a 1 s gap plus the two half-lengths and 3 m the whole time.
            leaders = [v for v in vehicles if v["lane"] == lane]
            while veh["t0"] < DURATION_S - 3.0 and any(conflict(veh, lead) for lead in leaders):
                veh["t0"] += 0.5
            if veh["t0"] < DURATION_S - 3.0:
                vehicles.append(veh)
                vid += 1
            t0 = veh["t0"] + rng.uniform(2.0, 4.0) + (3.0 if kind == "brake" else 0.0)
    return vehicles


def conflict(veh, lead):
    """Whether `veh` comes closer than a safe gap to `lead` (same lane) during the scene."""
    for k in range(int(DURATION_S * FPS) + 1):
        t = k / FPS
        a, b = state(veh, t), state(lead, t)
        if a is None or b is None:
            continue
        gap = (veh["length"] + lead["length"]) / 2 + 3.0 + abs(a[1])
        if abs(a[0] - b[0]) < gap:
            return True
    return False


def state(veh, t):
    """(y, signed speed along +y) of a vehicle at time t, or None before it starts."""
    tau = t - veh["t0"]
    if tau < 0:
        return None
    sign = 1.0 if veh["receding"] else -1.0
    if veh["kind"] == "brake":
        tb = veh["brake_start_s"]
        if tau <= tb:
            s, v = veh["v0"] * tau, veh["v0"]
        else:
            tstop = -veh["v0"] / veh["accel"]
            dt = min(tau - tb, tstop)
            s = veh["v0"] * tb + veh["v0"] * dt + 0.5 * veh["accel"] * dt * dt
            v = max(0.0, veh["v0"] + veh["accel"] * (tau - tb))
    else:
        s = veh["v0"] * tau + 0.5 * veh["accel"] * tau * tau
        v = veh["v0"] + veh["accel"] * tau
    return veh["y0"] + sign * s, sign * v


def box_corners(veh, y):
    x, hl, hw = veh["x"], veh["length"] / 2, veh["width"] / 2
    return np.array([[x + dx, y + dy, z] for dx in (-hw, hw) for dy in (-hl, hl) for z in (0.0, veh["height"])])


def render_scene(scene, out_dir, sprites, frames=None):
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(scene["seed"])
    cam = Camera(scene["height_m"], scene["pitch_deg"], scene["yaw_deg"], scene["roll_deg"], scene["hfov_deg"])
    bg = render_background(cam, scene)
    bg = np.clip((bg - 128) * scene["contrast"] + 128 + scene["brightness"], 0, 255)
    Image.fromarray(bg.astype(np.uint8)).save(os.path.join(out_dir, "frame0.png"))
    vehicles = trajectories(scene, rng)
    # The size follows what the sprite shows (COCO class of its cut): vans and lorries are
    # longer and taller than cars.
    for veh in vehicles:
        cls = sprites[veh["sprite"] % len(sprites)][1]
        if cls == 7:
            veh.update(length=rng.uniform(6.0, 10.0), width=rng.uniform(2.2, 2.5), height=rng.uniform(2.6, 3.4))
        elif cls == 5:
            veh.update(length=rng.uniform(10.5, 12.5), width=2.55, height=3.1)
    # The whole trajectories (what `state` needs), for scorers that follow vehicles beyond
    # the camera's view (bench/chain: a Zone of Danger behind the pole).
    json.dump(vehicles, open(os.path.join(out_dir, "vehicles.json"), "w"), indent=0)
    n_frames = frames or int(DURATION_S * FPS)
    enc = subprocess.Popen(["ffmpeg", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{WIDTH}x{HEIGHT}", "-r", str(FPS), "-i", "-",
                            "-c:v", "libx264", "-preset", "veryfast", "-crf", "23", "-pix_fmt", "yuv420p", os.path.join(out_dir, "drive-by.mp4")],
                           stdin=subprocess.PIPE)
    truth = open(os.path.join(out_dir, "truth.jsonl"), "w")
    sun = np.array([0.9, -0.5])  # shadow offset per metre of height
    noise_rng = np.random.default_rng(scene["seed"] + 1000)
    for fi in range(n_frames):
        t = fi / FPS
        frame = Image.fromarray(bg.astype(np.uint8))
        shade = Image.new("L", (WIDTH, HEIGHT), 0)
        visible = []
        for veh in vehicles:
            st = state(veh, t)
            if st is None or not (-10.0 < st[0] < 400.0):
                continue
            y, v = st
            px, z = cam.project(box_corners(veh, y))
            if np.any(z < 1.0):
                continue
            x1, y1 = px[:, 0].min(), px[:, 1].min()
            x2, y2 = px[:, 0].max(), px[:, 1].max()
            if x2 < 0 or y2 < 0 or x1 > WIDTH or y1 > HEIGHT:
                continue
            visible.append((y, v, veh, (x1, y1, x2, y2)))
        # Shadows on the road first (they do not occlude), then vehicles far to near.
        draw = ImageDraw.Draw(shade)
        for y, v, veh, _ in visible:
            c = box_corners(veh, y)[[0, 2, 6, 4]]
            c[:, :2] += sun * veh["height"] * 0.35
            c[:, 2] = 0.0
            p, z = cam.project(c)
            if np.all(z > 1.0):
                draw.polygon([tuple(q) for q in p], fill=110)
        shade = shade.filter(ImageFilter.GaussianBlur(2))
        dark = Image.fromarray((np.asarray(frame, float) * 0.45).astype(np.uint8))
        frame = Image.composite(dark, frame, shade)
        records = []
        for y, v, veh, (x1, y1, x2, y2) in sorted(visible, key=lambda r: -(abs(r[0]))):
            bw, bh = int(round(x2 - x1)), int(round(y2 - y1))
            if bw < 2 or bh < 2:
                continue
            img, cls = sprites[veh["sprite"] % len(sprites)]
            if veh["receding"] == (veh["sprite"] % 2 == 0):
                img = img.transpose(Image.FLIP_LEFT_RIGHT)
            s = img.resize((bw, bh), Image.LANCZOS if bh > 24 else Image.BILINEAR)
            frame.paste(s, (int(round(x1)), int(round(y1))), sprite_alpha(bw, bh))
            records.append(dict(id=veh["id"], lane=veh["lane"], along_m=round(y, 3), east_m=round(veh["x"], 3), speed_mps=round(v, 3),
                                length_m=round(veh["length"], 3), bbox=[round(x1, 1), round(y1, 1), round(x2, 1), round(y2, 1)],
                                truncated=bool(x1 < 1 or y1 < 1 or x2 > WIDTH - 1 or y2 > HEIGHT - 1)))
        # Occlusion: share of each box covered by nearer vehicles' boxes.
        for r in records:
            a = r["bbox"]
            area = max((a[2] - a[0]) * (a[3] - a[1]), 1e-6)
            cover = 0.0
            for o in records:
                if abs(o["along_m"]) < abs(r["along_m"]):
                    b = o["bbox"]
                    cover += max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
            r["occlusion"] = round(min(1.0, cover / area), 3)
        arr = np.asarray(frame, float) * (1 + noise_rng.normal(0, 0.01)) + noise_rng.normal(0, 2.5, (HEIGHT, WIDTH, 3))
        enc.stdin.write(np.clip(arr, 0, 255).astype(np.uint8).tobytes())
        truth.write(json.dumps(dict(frame=fi, t_s=round(t, 4), vehicles=records)) + "\n")
    enc.stdin.close()
    enc.wait()
    truth.close()
    write_calibration_inputs(scene, cam, out_dir, rng)
    return cam


def to_wgs84(east, north):
    """Local metres → WGS84 on a sphere (mm-exact over a few hundred metres)."""
    r = 6371008.8
    lat = POLE[0] + math.degrees(north / r)
    lon = POLE[1] + math.degrees(east / (r * math.cos(math.radians(POLE[0]))))
    return lat, lon


def write_calibration_inputs(scene, cam, out_dir, rng):
    """What a field engineer brings back: surveyed ground points in two lanes with the pixels
    clicked on the frame (survey GNSS σ = 0.15 m per axis, clicks σ = 1 px), and the reference
    line clicked along the calibrated lane's centre."""
    rows = []
    for lane in (0, 1):
        for y in np.arange(8.0, 100.0, 6.0):
            x = scene["lane_offset_m"] + lane * LANE_WIDTH_M
            p, z = cam.project([[x, y, 0.0]])
            u, v = p[0][0] + rng.normal(0, 1.0), p[0][1] + rng.normal(0, 1.0)
            if z[0] < 1 or not (0 <= u < WIDTH and 0 <= v < HEIGHT):
                continue
            lat, lon = to_wgs84(x + rng.normal(0, 0.15), y + rng.normal(0, 0.15))
            # Lanes to the right of the direction of travel are negative (east of lane 0).
            rows.append(f"{lat:.9f},{lon:.9f},{u:.2f},{v:.2f},{-lane}")
    with open(os.path.join(out_dir, "points.csv"), "w") as f:
        f.write("# surveyed ground points (synthetic scene), lane 0 = the calibrated lane\nlat,lon,u,v,lane\n")
        f.write("\n".join(rows) + "\n")
    x0 = scene["lane_offset_m"]
    near, far = cam.project([[x0, 8.0, 0.0], [x0, 140.0, 0.0]])[0]
    near = (min(max(near[0], 0), WIDTH), min(max(near[1], 0), HEIGHT))
    line = f"{near[0]:.1f},{near[1]:.1f};{far[0]:.1f},{far[1]:.1f}"
    horizon_v = float(cam.project([[x0, 5000.0, 0.0]])[0][0][1])
    json.dump(dict(scene=scene, line=line, origin=f"{POLE[0]},{POLE[1]}", width=WIDTH, height=HEIGHT, fps=FPS, horizon_v=horizon_v,
                   lane_width_m=LANE_WIDTH_M), open(os.path.join(out_dir, "scene.json"), "w"), indent=1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(REPO, "out", "accuracy"))
    ap.add_argument("--scene", type=int, action="append", help="scene index (repeatable; default all)")
    ap.add_argument("--frames", type=int, help="frames per scene (default the whole drive-by)")
    a = ap.parse_args()
    sprites = cut_sprites(os.path.join(a.out, "sprites"))
    for i in a.scene if a.scene is not None else range(len(SCENES)):
        d = os.path.join(a.out, SCENES[i]["name"])
        render_scene(SCENES[i], d, sprites, a.frames)
        print(f"scene {SCENES[i]['name']}: {d}", flush=True)


if __name__ == "__main__":
    main()
