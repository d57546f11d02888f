#!/usr/bin/env python3
"""Ground-truth accuracy benchmark: render the drive-by scenes (drive_by.py), calibrate each
with the product's wizard from the scene's surveyed points, run the pipeline on the video,
and score its objects against the scene's ground truth.

Variants per scene: the default (Kalman estimator, ground-plane model, ROI-shaped input), the
seed paper's three-point estimator, the 1-D line model, and full-frame input. Association
with the truth is by image-box IoU (>= 0.3), so the scoring uses no geometry of the product.

    bash bench/accuracy.sh [--json] [--scenes 0,1,2] [--frames N]

With --json the last line printed is one JSON object (the default variant, all scenes and
lanes together).
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import drive_by  # noqa: E402

REPO = drive_by.REPO
POLECAM = os.path.join(REPO, "target", "release", "polecam")

VARIANTS = {
    "kalman-plane-roi": dict(estimator="kalman", ground="plane", roi=True),
    "three-point-plane-roi": dict(estimator="three-point", ground="plane", roi=True),
    "kalman-line-roi": dict(estimator="kalman", ground="line", roi=True),
    "kalman-plane-full": dict(estimator="kalman", ground="plane", roi=False),
}
# The speed/range frontier (bench/frontier.sh): input sizes and ROI layouts, default estimator;
# one stream with both cores (intra_threads = 2), as Ultralytics' ONNX Runtime session has them,
# and the tracker at Ultralytics' ByteTrack defaults (new tracks from score 0.25, confirmed on
# their second hit) so that the layouts, not the birth thresholds, make the difference.
_F = dict(estimator="kalman", ground="plane", threads=2, high=0.25, min_hits=2)
FRONTIER = {
    "full-640": dict(_F, roi=False, input=640),
    "full-960": dict(_F, roi=False, input=960),
    "full-1280": dict(_F, roi=False, input=1280),
    "roi-640": dict(_F, roi=True, input=640),
    "roi-640-far": dict(_F, roi=True, input=640, far="auto"),
    "roi-1280": dict(_F, roi=True, input=1280),
    # The INT8 point (issue 30): the model `polecam model quantize` makes from the shared footage
    # (bench/frontier.sh makes it first), at the default far-field budget and at a smaller one
    # (640 x 128: the tiles start at 45 m instead of 34 m).
    "roi-640-far-int8": dict(_F, roi=True, input=640, far="auto", model="out/models/yolov8n-int8.onnx"),
    "roi-640-far128-int8": dict(_F, roi=True, input=640, far="auto", far_budget=640 * 128, model="out/models/yolov8n-int8.onnx"),
    # The near field at 512 (gain 0.4): the far tiles start nearer (35 m) at a smaller input.
    "roi-512-far-int8": dict(_F, roi=True, input=512, far="auto", far_budget=512 * 160, model="out/models/yolov8n-int8.onnx"),
}
VARIANTS.update(FRONTIER)
DEFAULT = "kalman-plane-roi"
# Rows kept above the horizon: small far vehicles right at the crop edge lose the context the
# detector needs (16 px: recall 40-80 m 0.78 vs 0.90 full frame).
ROI_MARGIN_PX = int(os.environ.get("ROI_MARGIN_PX", "64"))
BANDS = [(0, 40), (40, 80), (80, 120), (120, 160)]


MODEL = "${assets}/models/yolov8n-coco-fp32-dynamic.onnx"


def config_text(scene_dir, meta, variant, extra_geometry="", model=MODEL):
    w, h = meta["width"], meta["height"]
    # ROI-shaped input: the rows from just above the horizon to the bottom, all columns.
    roi_y = max(0, int(meta["horizon_v"]) - ROI_MARGIN_PX) // 2 * 2 if variant["roi"] else 0
    interval = 200 if variant["estimator"] == "three-point" else 0
    size = variant.get("input", 1280)
    far = f'far_field = "{variant["far"]}"\n' if variant.get("far") else ""
    budget = f'far_field_budget_px = {variant["far_budget"]}\n' if variant.get("far_budget") else ""
    # A variant may name its own model (the frontier's INT8 point); paths relative to the repo.
    model = os.path.join(REPO, variant["model"]) if variant.get("model") else model
    return f"""# accuracy benchmark: {variant}
[model]
path = "{model}"
max_input_width = {size}
max_input_height = {size}
confidence = 0.25
nms_iou = 0.45
classes = ["car", "bus", "truck"]
execution_providers = ["cpu"]
intra_threads = {variant.get("threads", 1)}
{budget}
[tracker]
high_threshold = {variant.get("high", 0.45)}
low_threshold = 0.1
match_iou = 0.2
min_hits = {variant.get("min_hits", 3)}
max_lost_frames = 30

[geometry]
speed_estimator = "{variant['estimator']}"
ground_model = "{variant['ground']}"
speed_sample_interval_ms = {interval}
{extra_geometry}

[pole]
lat_deg = {drive_by.POLE[0]}
lon_deg = {drive_by.POLE[1]}
station_id = 9001

[[camera]]
name = "bench"
sensor_id = 1
heading_deg = 0.0
hfov_deg = {meta['scene']['hfov_deg']}
calibration = "{os.path.join(scene_dir, 'calibration.toml')}"
source = {{ kind = "file", path = "{os.path.join(scene_dir, 'drive-by.mp4')}", realtime = false }}
roi = {{ x = 0, y = {roi_y}, width = {w}, height = {h - roi_y} }}
{far}queue_capacity = 4
"""


def run_speed(stderr):
    """(fps, median inference ms, input) from `polecam run`'s summary lines."""
    import re
    cam = re.search(r"(\d+) processed.*?input Some\(\((\d+), (\d+)\)\).*?inference ([\d.]+)", stderr)
    wall = re.search(r"CPM: .*?, ([\d.]+) s$", stderr.strip(), re.M)
    if not cam or not wall:
        raise SystemExit("polecam run printed no summary:\n" + stderr[-2000:])
    return int(cam.group(1)) / float(wall.group(1)), float(cam.group(4)), f"{cam.group(2)}x{cam.group(3)}"


def run(cmd, **kw):
    env = dict(os.environ)
    env.setdefault("ORT_DYLIB_PATH", subprocess.run(["bash", os.path.join(REPO, "scripts", "ort-path.sh")], capture_output=True, text=True).stdout.strip())
    return subprocess.run(cmd, check=True, env=env, cwd=REPO, **kw)


def calibrate(scene_dir, meta):
    out = os.path.join(scene_dir, "calibration.toml")
    run([POLECAM, "calibrate", "--frame", os.path.join(scene_dir, "frame0.png"), "--line", meta["line"], "--origin", meta["origin"],
         "--points", os.path.join(scene_dir, "points.csv"), "--lane-width", str(meta["lane_width_m"]), "--camera", "bench", "--out", out,
         # The points lie in two lanes; the road the pole reports is all four (0 and three east).
         f"--road-lanes=-{drive_by.LANES - 1}..0",
         "--max-line-offset-px", "60"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out


iou = drive_by.iou


def load_jsonl(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def match_frame(objs, vehicles):
    """One frame's association: greedy by image-box IoU (>= 0.3), one to one; truth index →
    the matched object."""
    cands = sorted(((iou(o["bbox"], g["bbox"]), i, j) for i, o in enumerate(objs) for j, g in enumerate(vehicles)), reverse=True)
    used_o, used_g, matched = set(), set(), {}
    for s, i, j in cands:
        if s < 0.3:
            break
        if i in used_o or j in used_g:
            continue
        used_o.add(i)
        used_g.add(j)
        matched[j] = objs[i]
    return matched


def score_rows(truth, objects, fps):
    """Per-row pairs (object, truth vehicle) by frame and IoU, plus recall counters."""
    by_frame = {}
    for o in objects:
        by_frame.setdefault(o["frame"], []).append(o)
    first_frame = {}
    for o in sorted(objects, key=lambda o: o["frame"]):
        first_frame.setdefault(o["track_id"], o["frame"])
    pairs, recall = [], {b: [0, 0] for b in BANDS}
    first_det, id_seq = {}, {}
    for t in truth:
        matched = match_frame(by_frame.get(t["frame"], []), t["vehicles"])
        for j, g in enumerate(t["vehicles"]):
            clean = not g["truncated"] and g["occlusion"] < 0.5
            o = matched.get(j)
            if o is not None:
                first_det.setdefault(g["id"], (g["along_m"], g["speed_mps"]))
                id_seq.setdefault(g["id"], []).append(o["track_id"])
            if not clean:
                continue
            for b in BANDS:
                if b[0] <= g["along_m"] < b[1]:
                    recall[b][1] += 1
                    recall[b][0] += int(o is not None and o["reportable"])
            if o is not None and o["reportable"]:
                pairs.append((o, g, (o["frame"] - first_frame[o["track_id"]]) / fps))
    switches = sum(sum(1 for a, b in zip(s, s[1:]) if a != b) for s in id_seq.values())
    return pairs, recall, first_det, switches


def metrics(results, fps):
    """All scenes of one variant together."""
    pairs, recall, first, switches, implausible, rows = [], {b: [0, 0] for b in BANDS}, [], 0, 0, 0
    for truth, objects in results:
        p, r, f, s = score_rows(truth, objects, fps)
        pairs += p
        for b in BANDS:
            recall[b][0] += r[b][0]
            recall[b][1] += r[b][1]
        # First detection of vehicles coming towards the camera from beyond its range.
        first += [d for d, v in f.values() if v < 0]
        switches += s
        implausible += sum(1 for o in objects if o["speed_mps"] is not None and abs(o["speed_mps"]) > 70.0)
        rows += len(objects)
    out = dict(rows=rows, pairs=len(pairs), id_switches=switches, implausible_speeds=implausible)
    for b in BANDS:
        n, d = recall[b]
        out[f"recall_{b[0]}_{b[1]}"] = round(n / d, 4) if d else None
        errs = np.array([abs(o["distance_m"] - g["along_m"]) for o, g, _ in pairs if b[0] <= g["along_m"] < b[1]])
        pct = np.array([100 * abs(o["distance_m"] - g["along_m"]) / max(g["along_m"], 1.0) for o, g, _ in pairs if b[0] <= g["along_m"] < b[1]])
        out[f"distance_median_m_{b[0]}_{b[1]}"] = round(float(np.median(errs)), 3) if len(errs) else None
        out[f"distance_p95_m_{b[0]}_{b[1]}"] = round(float(np.percentile(errs, 95)), 3) if len(errs) else None
        out[f"distance_p95_pct_{b[0]}_{b[1]}"] = round(float(np.percentile(pct, 95)), 2) if len(pct) else None
    n80 = sum(recall[b][1] for b in BANDS[:2])
    out["recall_0_80"] = round(sum(recall[b][0] for b in BANDS[:2]) / n80, 4) if n80 else None
    sp = [(o, g) for o, g, age in pairs if age >= 1.0 and o["speed_mps"] is not None and g["along_m"] < 80]
    e = np.array([abs(o["speed_mps"] - g["speed_mps"]) * 3.6 for o, g in sp])
    out["speed_values"] = len(e)
    out["speed_mae_kmh"] = round(float(e.mean()), 3) if len(e) else None
    out["speed_p95_kmh"] = round(float(np.percentile(e, 95)), 3) if len(e) else None
    reported = [(o, g) for o, g, _ in pairs if o["speed_mps"] is not None and g["along_m"] < 80]
    out["speed_reported_share_0_80"] = round(len(reported) / max(1, sum(1 for _, g, _ in pairs if g["along_m"] < 80)), 4)
    # Confidence coverage within 80 m: the truth inside the reported 95 % interval (1.96 σ).
    inside, total = 0, 0
    for o, g, _ in pairs:
        if g["along_m"] >= 80:
            continue
        total += 1
        inside += abs(o["distance_m"] - g["along_m"]) <= 1.96 * o["distance_sd_m"]
        if o["speed_mps"] is not None and o.get("speed_sd_mps") is not None:
            total += 1
            inside += abs(o["speed_mps"] - g["speed_mps"]) <= 1.96 * o["speed_sd_mps"]
    out["confidence_coverage"] = round(inside / total, 4) if total else None
    dist_cov = [abs(o["distance_m"] - g["along_m"]) <= 1.96 * o["distance_sd_m"] for o, g, _ in pairs if g["along_m"] < 80]
    out["distance_coverage"] = round(float(np.mean(dist_cov)), 4) if dist_cov else None
    out["first_detection_m"] = round(float(np.mean(first)), 1) if first else None
    out["first_detection_sd_m"] = round(float(np.std(first)), 1) if first else None
    return out


TARGETS = [
    ("speed_mae_kmh", "<=", 3.0), ("speed_p95_kmh", "<=", 8.0), ("distance_p95_m_0_40", "<=", 2.0),
    ("distance_p95_pct_40_80", "<=", 5.0), ("recall_0_80", ">=", 0.9), ("implausible_speeds", "<=", 0),
    ("confidence_coverage", ">=", 0.90), ("confidence_coverage", "<=", 0.99),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scenes", default="0,1,2")
    ap.add_argument("--frames", type=int)
    ap.add_argument("--variants", default=",".join(v for v in VARIANTS if v not in FRONTIER), help="default: the four of the accuracy table; the frontier adds " + ",".join(FRONTIER))
    ap.add_argument("--out", default=os.path.join(REPO, "out", "accuracy"))
    ap.add_argument("--geometry", default="", help="extra [geometry] lines for every variant, ';'-separated (tuning)")
    ap.add_argument("--regenerate", action="store_true", help="render the scenes again even if present")
    ap.add_argument("--model", default=MODEL, help="the ONNX model every variant runs (polecam model evaluate passes each candidate)")
    a = ap.parse_args()
    scenes = [int(s) for s in a.scenes.split(",")]
    variants = a.variants.split(",")
    t0 = time.time()
    sprites = drive_by.cut_sprites(os.path.join(a.out, "sprites"))
    per_variant = {v: [] for v in variants}
    speed = {v: [] for v in variants}
    for i in scenes:
        scene = drive_by.SCENES[i]
        d = os.path.join(a.out, scene["name"])
        stamp = os.path.join(d, "frames.txt")
        want = str(a.frames or int(drive_by.DURATION_S * drive_by.FPS))
        if a.regenerate or not os.path.exists(stamp) or open(stamp).read() != want:
            drive_by.render_scene(scene, d, sprites, a.frames)
            open(stamp, "w").write(want)
        meta = json.load(open(os.path.join(d, "scene.json")))
        calibrate(d, meta)
        truth = load_jsonl(os.path.join(d, "truth.jsonl"))
        for v in variants:
            cfg = os.path.join(d, f"{v}.toml")
            open(cfg, "w").write(config_text(d, meta, VARIANTS[v], a.geometry.replace(";", "\n"), a.model))
            objs = os.path.join(d, f"{v}.objects.jsonl")
            r = run([POLECAM, "run", "--config", cfg, "--fast", "--objects-out", objs], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            speed[v].append(run_speed(r.stderr))
            rows = load_jsonl(objs)
            per_variant[v].append((truth, rows))
            m = metrics([(truth, rows)], drive_by.FPS)
            print(f"{scene['name']:18s} {v:22s} recall0-80 {m['recall_0_80']}  dist p95 0-40 {m['distance_p95_m_0_40']} m  "
                  f"40-80 {m['distance_p95_pct_40_80']} %  speed MAE {m['speed_mae_kmh']} p95 {m['speed_p95_kmh']} km/h  "
                  f"coverage {m['confidence_coverage']}  implausible {m['implausible_speeds']}", flush=True)
    summary = {v: metrics(per_variant[v], drive_by.FPS) for v in variants}
    for v in variants:
        # Median over the scenes of the pipeline's frame rate (frames processed / wall time of
        # `polecam run --fast`, model load included) and of the median inference time.
        summary[v]["fps"] = round(float(np.median([x[0] for x in speed[v]])), 1)
        summary[v]["inference_ms"] = round(float(np.median([x[1] for x in speed[v]])), 1)
        summary[v]["input"] = speed[v][0][2]
    print("\nall scenes and lanes together:")
    keys = ["recall_0_40", "recall_40_80", "recall_80_120", "recall_120_160", "distance_median_m_0_40", "distance_p95_m_0_40",
            "distance_p95_pct_40_80", "speed_mae_kmh", "speed_p95_kmh", "speed_reported_share_0_80", "implausible_speeds", "id_switches",
            "first_detection_m", "confidence_coverage", "distance_coverage", "fps", "inference_ms", "input"]
    print("| metric | " + " | ".join(variants) + " |\n|---|" + "---|" * len(variants))
    for k in keys:
        print(f"| {k} | " + " | ".join(str(summary[v].get(k)) for v in variants) + " |")
    if DEFAULT in summary:
        print("\ntargets (default variant):")
        for k, op, lim in TARGETS:
            val = summary[DEFAULT].get(k)
            ok = val is not None and (val <= lim if op == "<=" else val >= lim)
            print(f"  {k} {op} {lim}: {val} {'met' if ok else 'MISSED'}")
    print(f"\n({time.time() - t0:.0f} s)")
    if a.json:
        best = dict(summary.get(DEFAULT, next(iter(summary.values()))))
        best["variant"] = DEFAULT if DEFAULT in summary else variants[0]
        best["variants"] = summary
        print(json.dumps(best))


if __name__ == "__main__":
    main()
