#!/usr/bin/env python3
"""Independent reference detections for the golden tests.

Uses only onnxruntime, numpy and Pillow (no code of this project): Ultralytics-style
letterbox (aspect kept, grey 114, centred, `round(pad - 0.1)`), bilinear resize with pixel
centres at +0.5 (OpenCV INTER_LINEAR's convention, written out in numpy), decode of the
`[1, 84, N]` head, class-aware NMS (IoU 0.45, conf > 0.25), boxes back in image pixels.

Regenerate (from the repository root, after `pip install onnxruntime numpy pillow`):

    python3 tests/golden/reference.py --assets ../shared --out tests/golden

Video frames are first extracted losslessly with ffmpeg (frame numbers below), to PNG files
that the Rust test extracts the same way.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import onnxruntime as ort
from PIL import Image

MODELS = {
    "yolov8n": "models/yolov8n-coco-fp32-dynamic.onnx",
    "yolo11n": "models/yolo11n-coco-fp32-dynamic.onnx",
}
IMAGES = ["data/images/bus.jpg", "data/images/zidane.jpg"]
# (video, frame index): one per shared video, plus a second busy one.
FRAMES = [
    ("data/videos/roadside-along-road-1.mp4", 100),
    ("data/videos/roadside-along-road-1.mp4", 400),
    ("data/videos/elevated-along-road-1.mp4", 100),
    ("data/videos/elevated-along-road-1.mp4", 700),
    ("data/videos/roadside-along-road-2.mp4", 40),
]
COCO = [
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat", "traffic light",
    "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse", "sheep", "cow",
    "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella", "handbag", "tie", "suitcase", "frisbee",
    "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove", "skateboard", "surfboard",
    "tennis racket", "bottle", "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple",
    "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch",
    "potted plant", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors", "teddy bear",
    "hair drier", "toothbrush",
]
CONF, IOU, SIZE = 0.25, 0.45, 640


def resize_bilinear(img, new_w, new_h):
    """HWC uint8 → HWC float32, half-pixel centres, edge-clamped (cv2.INTER_LINEAR semantics)."""
    h, w = img.shape[:2]
    sx = (np.arange(new_w) + 0.5) * (w / new_w) - 0.5
    sy = (np.arange(new_h) + 0.5) * (h / new_h) - 0.5
    x0 = np.floor(sx).astype(np.int64)
    y0 = np.floor(sy).astype(np.int64)
    fx = (sx - x0).astype(np.float32)
    fy = (sy - y0).astype(np.float32)
    # Below 0 OpenCV takes the first pixel with weight 1.
    fx[x0 < 0] = 0
    fy[y0 < 0] = 0
    x0 = np.clip(x0, 0, w - 1)
    y0 = np.clip(y0, 0, h - 1)
    x1 = np.clip(x0 + 1, 0, w - 1)
    y1 = np.clip(y0 + 1, 0, h - 1)
    f = img.astype(np.float32)
    top = f[y0][:, x0] * (1 - fx)[None, :, None] + f[y0][:, x1] * fx[None, :, None]
    bot = f[y1][:, x0] * (1 - fx)[None, :, None] + f[y1][:, x1] * fx[None, :, None]
    out = top * (1 - fy)[:, None, None] + bot * fy[:, None, None]
    return np.clip(np.round(out), 0, 255)


def letterbox(rgb, size=SIZE):
    h, w = rgb.shape[:2]
    r = min(size / w, size / h)
    nw, nh = int(round(w * r)), int(round(h * r))
    left = int(round((size - nw) / 2 - 0.1))
    top = int(round((size - nh) / 2 - 0.1))
    canvas = np.full((size, size, 3), 114.0, dtype=np.float32)
    canvas[top:top + nh, left:left + nw] = resize_bilinear(rgb, nw, nh)
    x = (canvas / 255.0).transpose(2, 0, 1)[None].astype(np.float32)
    return x, r, left, top


def iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def detect(session, rgb):
    h, w = rgb.shape[:2]
    x, r, left, top = letterbox(rgb)
    out = session.run(None, {session.get_inputs()[0].name: x})[0][0]  # [84, N]
    scores = out[4:]
    cls = scores.argmax(0)
    conf = scores.max(0)
    keep = conf > CONF
    dets = []
    for j in np.nonzero(keep)[0]:
        cx, cy, bw, bh = out[:4, j]
        x1 = (cx - bw / 2 - left) / r
        y1 = (cy - bh / 2 - top) / r
        x2 = (cx + bw / 2 - left) / r
        y2 = (cy + bh / 2 - top) / r
        box = [float(np.clip(x1, 0, w)), float(np.clip(y1, 0, h)), float(np.clip(x2, 0, w)), float(np.clip(y2, 0, h))]
        dets.append((float(conf[j]), int(cls[j]), box))
    dets.sort(key=lambda d: -d[0])
    kept = []
    for d in dets:
        if all(k[1] != d[1] or iou(k[2], d[2]) <= IOU for k in kept):
            kept.append(d)
    return [{"class": COCO[c], "class_id": c, "confidence": round(s, 4), "bbox": [round(v, 1) for v in b]} for s, c, b in kept]


def extract_frame(video, index, dest):
    subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-y", "-i", video, "-vf", f"select=eq(n\\,{index})", "-vframes", "1", dest],
        check=True,
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--assets", default=os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared"))
    ap.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    args = ap.parse_args()
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    cases = []
    with tempfile.TemporaryDirectory() as tmp:
        inputs = [(os.path.basename(p), os.path.join(args.assets, p)) for p in IMAGES]
        for video, idx in FRAMES:
            name = f"{os.path.splitext(os.path.basename(video))[0]}_f{idx}.png"
            dest = os.path.join(tmp, name)
            extract_frame(os.path.join(args.assets, video), idx, dest)
            inputs.append((name, dest))
        for model_key, model_rel in MODELS.items():
            session = ort.InferenceSession(os.path.join(args.assets, model_rel), so, providers=["CPUExecutionProvider"])
            for name, path in inputs:
                rgb = np.asarray(Image.open(path).convert("RGB"))
                dets = detect(session, rgb)
                out = os.path.join(args.out, f"{model_key}__{os.path.splitext(name)[0]}.json")
                with open(out, "w") as f:
                    json.dump(dets, f, indent=1)
                    f.write("\n")
                cases.append(out)
                print(f"{out}: {len(dets)} detections", file=sys.stderr)


if __name__ == "__main__":
    main()
