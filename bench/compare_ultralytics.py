#!/usr/bin/env python3
"""Side by side with the tool people would use instead: Ultralytics `YOLO(model).track()` with
ByteTrack, against `polecam bench`, same ONNX model, same video, same machine, one run.

    python3 bench/compare_ultralytics.py [--frames 300] [--video ../shared/data/videos/roadside-along-road-1.mp4]

Not in CI (heavy). Sets up `.venv-ultra` on first use (Ultralytics and PyTorch from PyPI,
a few GB with PyTorch's CUDA libraries; only the CPU path runs here), then
1. "same job": polecam with the ROI crop off and the same 640x640 letterbox as Ultralytics;
2. "product": polecam with the demo's ROI-shaped input;
and the agreement of their detections on the same frames (share of Ultralytics boxes that a
polecam box of the same class matches at IoU >= 0.9; for the product setting, the Ultralytics
vehicle boxes lying inside the ROI, matched at IoU >= 0.5 since the ROI input has another scale).
Both detect the whole frame at the same input size for the agreement: the stride-aligned
rectangle Ultralytics letterboxes a dynamic-shape model into (640x352 for this video).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ASSETS = os.environ.get("POLECAM_ASSETS", os.path.join(REPO, "..", "shared"))
VENV = os.path.join(REPO, ".venv-ultra")
PY = os.path.join(VENV, "bin", "python")
VEHICLES = {1, 2, 3, 5, 7}
# configs/demo.toml, camera 'left'
ROI = (128, 96, 512, 256)


def sh(cmd, **kw):
    return subprocess.run(cmd, check=True, **kw)


def ensure_venv():
    if os.path.exists(PY) and subprocess.run([PY, "-c", "import ultralytics, torch"], capture_output=True).returncode == 0:
        return
    sh([sys.executable, "-m", "venv", VENV])
    pip = [PY, "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    # PyTorch from PyPI brings its CUDA libraries (a few GB); `import torch` needs them even on
    # a CPU, so they are installed as PyTorch asks.
    sh(pip + ["ultralytics", "onnxruntime", "lap"])


ULTRA = r"""
import json, sys, time
from ultralytics import YOLO
model, video, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
m = YOLO(model, task="detect")
boxes, n, t0 = [], 0, None
for r in m.track(video, tracker="bytetrack.yaml", stream=True, verbose=False, imgsz=640, conf=0.25, iou=0.45):
    if t0 is None:
        t0 = time.time()  # exclude model load and the first frame's warm-up
    else:
        n += 1
    b = r.boxes
    boxes.append([[float(v) for v in xy] + [int(c), float(p)] for xy, c, p in zip(b.xyxy.tolist(), b.cls.tolist(), b.conf.tolist())])
    if len(boxes) >= frames:
        break
print(json.dumps({"fps": n / (time.time() - t0), "frames": len(boxes), "sample": {i: boxes[i] for i in range(0, len(boxes), 25)}}))
"""

ULTRA_PREDICT = r"""
import json, sys
from ultralytics import YOLO
m = YOLO(sys.argv[1], task="detect")
out = {}
for p in sys.argv[2:]:
    r = m.predict(p, imgsz=640, conf=0.25, iou=0.45, verbose=False)[0]
    out[p] = [[float(v) for v in xy] + [int(c), float(s)] for xy, c, s in zip(r.boxes.xyxy.tolist(), r.boxes.cls.tolist(), r.boxes.conf.tolist())]
print(json.dumps(out))
"""


def iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / u if u > 0 else 0.0


def matched(ultra, ours, thr):
    hit = 0
    for u in ultra:
        if any(o["class_id"] == u[4] and iou(o["bbox"], u[:4]) >= thr for o in ours):
            hit += 1
    return hit


def png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def ultralytics_rect(w, h, size=640, stride=32):
    """The letterbox Ultralytics uses for a dynamic-shape model: long side `size`, short side
    rounded up to the stride (verified: it reports (352, 640) for this 640x352 video)."""
    r = size / max(w, h)
    up = lambda v: -(-round(v * r) // stride) * stride
    return up(w), up(h)


def polecam_fps(cfg_text, frames, env):
    with tempfile.NamedTemporaryFile("w", suffix=".toml", dir=os.path.join(REPO, "configs"), delete=False) as f:
        f.write(cfg_text)
        path = f.name
    try:
        out = subprocess.run([os.path.join(REPO, "target", "release", "polecam"), "bench", "--config", path, "--frames", str(frames),
                              "--realtime-seconds", "0", "--json"], check=True, capture_output=True, text=True, env=env).stdout
        return json.loads(out)
    finally:
        os.unlink(path)


def sample_frames(args, tmp):
    """Every 25th frame of the first 300 as PNG files in `tmp` (the agreement's frames)."""
    frames = []
    for i in range(0, min(args.frames, 300), 25):
        p = os.path.join(tmp, f"f{i:04d}.png")
        sh(["ffmpeg", "-loglevel", "error", "-y", "-i", args.video, "-vf", f"select=eq(n\\,{i})", "-vframes", "1", p])
        frames.append(p)
    return frames


def explain_misses(args, env):
    """For every Ultralytics vehicle box inside the ROI that polecam's ROI-shaped run does not
    match: its size, Ultralytics' confidence, its distance to the ROI border, the best IoU of a
    polecam box of the same class, and whether polecam finds it at a lower threshold (0.1) —
    measured on the same frames as the agreement figure."""
    misses, total = [], 0
    x, y, w, h = ROI
    with tempfile.TemporaryDirectory() as tmp:
        frames = sample_frames(args, tmp)
        ultra_det = json.loads(subprocess.run([PY, "-c", ULTRA_PREDICT, args.model] + frames, check=True, capture_output=True, text=True, env=env).stdout.strip().splitlines()[-1])
        pc = os.path.join(REPO, "target", "release", "polecam")
        for p in frames:
            det = lambda extra: json.loads(subprocess.run([pc, "detect", "--json", "--model", args.model, "--image", p] + extra, check=True, capture_output=True, text=True, env=env).stdout)
            roi = det(["--roi", ",".join(map(str, ROI)), "--input", "512x256"])
            low = det(["--roi", ",".join(map(str, ROI)), "--input", "512x256", "--confidence", "0.1"])
            for b in ultra_det[p]:
                if not (b[4] in VEHICLES and b[0] >= x and b[1] >= y and b[2] <= x + w and b[3] <= y + h):
                    continue
                total += 1
                if any(o["class_id"] == b[4] and iou(o["bbox"], b[:4]) >= 0.5 for o in roi):
                    continue
                best = max([iou(o["bbox"], b[:4]) for o in roi if o["class_id"] == b[4]] or [0.0])
                any_class = max([(round(iou(o["bbox"], b[:4]), 2), o["class_id"], round(o["confidence"], 3)) for o in roi] or [(0.0, None, None)])
                at_low = max([(round(iou(o["bbox"], b[:4]), 2), round(o["confidence"], 3)) for o in low if o["class_id"] == b[4]] or [(0.0, None)])
                misses.append({
                    "frame": os.path.basename(p), "class_id": b[4], "ultralytics_confidence": round(b[5], 3),
                    "box_wh_px": [round(b[2] - b[0], 1), round(b[3] - b[1], 1)],
                    "px_to_roi_border": round(min(b[0] - x, b[1] - y, x + w - b[2], y + h - b[3]), 1),
                    "best_iou_same_class": round(best, 2), "best_any_class_iou_class_conf": any_class,
                    "polecam_at_conf_0.1_iou_conf": at_low,
                })
    return {"roi_vehicle_boxes": total, "missed": len(misses), "misses": misses}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--video", default=os.path.join(ASSETS, "data", "videos", "roadside-along-road-1.mp4"))
    ap.add_argument("--model", default=os.path.join(ASSETS, "models", "yolov8n-coco-fp32-dynamic.onnx"))
    ap.add_argument("--misses-only", action="store_true", help="skip the frame-rate runs; explain the ROI vehicle boxes polecam misses")
    args = ap.parse_args()
    # The ONNX Runtime library and the build come from the project's own set-up: say so in one
    # line instead of a traceback when it has not run.
    if not os.path.exists(os.path.join(REPO, ".venv", "bin", "python")) or shutil.which("cargo") is None:
        sys.exit("compare_ultralytics: run `bash scripts/setup.sh` first (it installs the ONNX Runtime wheel into .venv; cargo is needed too)")
    ort = subprocess.run(["bash", os.path.join(REPO, "scripts", "ort-path.sh")], capture_output=True, text=True)
    if ort.returncode != 0 or not ort.stdout.strip():
        sys.exit("compare_ultralytics: no ONNX Runtime library in .venv: run `bash scripts/setup.sh` first")
    ensure_venv()
    env = dict(os.environ, ORT_DISABLE_TELEMETRY="1", YOLO_OFFLINE="1")
    env["ORT_DYLIB_PATH"] = ort.stdout.strip()
    sh(["cargo", "build", "--release", "--bin", "polecam"], cwd=REPO, stdout=subprocess.DEVNULL)

    if args.misses_only:
        print(json.dumps(explain_misses(args, env), indent=1))
        return
    ultra = json.loads(subprocess.run([PY, "-c", ULTRA, args.model, args.video, str(args.frames)], check=True, capture_output=True, text=True, env=env).stdout.strip().splitlines()[-1])

    demo = open(os.path.join(REPO, "configs", "demo.toml")).read().replace("../calibration/", os.path.join(REPO, "calibration") + "/")
    left_only = demo[: demo.index("[[camera]]\nname = \"right\"")]
    left_only = left_only.replace(f'path = "${{assets}}/data/videos/roadside-along-road-1.mp4"', f'path = "{args.video}"')
    # One stream gets both cores, as Ultralytics' ONNX Runtime session does (the two-camera
    # product setting gives each camera one).
    left_only = left_only.replace("intra_threads = 1", "intra_threads = 2")
    full_frame = left_only.replace("roi = { x = 128, y = 96, width = 512, height = 256 }", "roi = { x = 0, y = 0, width = 640, height = 352 }")
    # Same job: the whole frame, letterboxed to a 640x640 square, or to the stride-aligned
    # 640x352 rectangle Ultralytics uses for a dynamic-shape ONNX model.
    ours_square = polecam_fps(full_frame.replace("max_input_height = 640", "max_input_height = 640\nroi_shaped_input = false"), args.frames, env)
    ours_same = polecam_fps(full_frame, args.frames, env)
    ours_product = polecam_fps(left_only, args.frames, env)

    # Agreement of detections on the same frames.
    with tempfile.TemporaryDirectory() as tmp:
        frames = sample_frames(args, tmp)
        ultra_det = json.loads(subprocess.run([PY, "-c", ULTRA_PREDICT, args.model] + frames, check=True, capture_output=True, text=True, env=env).stdout.strip().splitlines()[-1])
        tot = hit = roi_tot = roi_hit = 0
        for p in frames:
            det = lambda extra: json.loads(subprocess.run([os.path.join(REPO, "target", "release", "polecam"), "detect", "--json", "--model", args.model, "--image", p] + extra,
                                                          check=True, capture_output=True, text=True, env=env).stdout)
            iw, ih = ultralytics_rect(*png_size(p))
            full = det(["--input", f"{iw}x{ih}"])
            roi = det(["--roi", ",".join(map(str, ROI)), "--input", "512x256"])
            u = ultra_det[p]
            tot += len(u)
            hit += matched(u, full, 0.9)
            x, y, w, h = ROI
            inside = [b for b in u if b[4] in VEHICLES and b[0] >= x and b[1] >= y and b[2] <= x + w and b[3] <= y + h]
            roi_tot += len(inside)
            roi_hit += matched(inside, roi, 0.5)
    result = {
        "frames": args.frames,
        "ultralytics_fps": round(ultra["fps"], 2),
        "polecam_fps_full_frame_640x640": ours_square["pipeline_fps"],
        "polecam_fps_same_job": ours_same["pipeline_fps"],
        "ratio_same_job": round(ours_same["pipeline_fps"] / ultra["fps"], 2),
        "polecam_fps_product_roi": ours_product["pipeline_fps"],
        "ratio_product": round(ours_product["pipeline_fps"] / ultra["fps"], 2),
        "agreement_same_frames_iou_0.9": round(hit / tot, 3) if tot else None,
        "boxes_compared": tot,
        "roi_vehicle_boxes_matched": f"{roi_hit}/{roi_tot}",
        "polecam_inference_ms_same_job": ours_same["inference_ms_roi"],
        "polecam_inference_ms_product": ours_product["inference_ms_roi"],
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
