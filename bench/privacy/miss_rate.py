#!/usr/bin/env python3
"""How many people and number plates the privacy mask misses on real footage, measured against
an independent reference: YOLO11n (not the pipeline's YOLOv8n) at a 1280 letterbox on the
original, full video frame (the pipeline sees its ROI at 512-576 px), person and vehicle boxes
at confidence > 0.25 after NMS (tests/golden/reference.py's decode, its own code, no project
code). For every frame a recording kept as an image, each reference person box, and each
reference vehicle's plate band (lower half), is looked up in the recorded (masked) image: it
counts as masked when at least 90 % of the 16-px grid blocks it touches are flat (grey
standard deviation <= 3, tests/record/check_recording.py's measure).

    sed "s#\\.\\./calibration/#$PWD/calibration/#; s/image_hz = 2.0/image_hz = 5.0/" configs/demo.toml > /tmp/privacy.toml
    polecam run --config /tmp/privacy.toml --frames 300 --fast --record /tmp/privacy.mcap
    python3 bench/privacy/miss_rate.py --mcap /tmp/privacy.mcap --assets ../shared [--json]
"""
import argparse
import base64
import io
import json
import os
import subprocess
import sys
import tempfile
import tomllib

import numpy as np
import onnxruntime as ort
from mcap.reader import make_reader
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "tests", "golden"))
sys.path.insert(0, os.path.join(HERE, "..", "..", "tests", "record"))
import reference  # noqa: E402  (letterbox, bilinear resize, IoU: independent of the product)
from check_recording import flat_share  # noqa: E402

MASKED = 0.90
VEHICLES = (2, 3, 5, 7)


def detect(session, rgb, size, conf):
    """reference.detect at another input size."""
    h, w = rgb.shape[:2]
    x, r, left, top = reference.letterbox(rgb, size)
    out = session.run(None, {session.get_inputs()[0].name: x})[0][0]
    scores = out[4:]
    cls, best = scores.argmax(0), scores.max(0)
    dets = []
    for j in np.nonzero(best > conf)[0]:
        cx, cy, bw, bh = out[:4, j]
        box = [float(np.clip((cx - bw / 2 - left) / r, 0, w)), float(np.clip((cy - bh / 2 - top) / r, 0, h)),
               float(np.clip((cx + bw / 2 - left) / r, 0, w)), float(np.clip((cy + bh / 2 - top) / r, 0, h))]
        dets.append((float(best[j]), int(cls[j]), box))
    dets.sort(key=lambda d: -d[0])
    kept = []
    for d in dets:
        if all(k[1] != d[1] or reference.iou(k[2], d[2]) <= reference.IOU for k in kept):
            kept.append(d)
    return kept


def frames_of(video, indices, tmp):
    """The frames (RGB arrays) at these indices, decoded losslessly by ffmpeg."""
    out = {}
    for i in sorted(set(indices)):
        p = os.path.join(tmp, f"f{i}.png")
        reference.extract_frame(video, i, p)
        out[i] = np.asarray(Image.open(p).convert("RGB"))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mcap", required=True)
    ap.add_argument("--assets", required=True)
    ap.add_argument("--model", default="models/yolo11n-coco-fp32-dynamic.onnx", help="the reference (relative to --assets)")
    ap.add_argument("--size", type=int, default=1280)
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    session_doc, dets, images = None, {}, []
    with open(a.mcap, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            name = schema.name if schema else ""
            if channel.topic == "/polecam/session":
                session_doc = json.loads(message.data)
            elif name == "polecam.FrameDetections":
                d = json.loads(message.data)
                dets[(d["camera"], message.log_time)] = d
            elif "CompressedImage" in name:
                images.append((channel.topic.strip("/").split("/")[0], message.log_time, json.loads(message.data)["data"]))
    cfg = tomllib.loads(session_doc["config_text"])
    videos = {c["name"]: c["source"]["path"].replace("${assets}", a.assets) for c in cfg["camera"]}
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    model = ort.InferenceSession(os.path.join(a.assets, a.model), so, providers=["CPUExecutionProvider"])
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for camera, video in videos.items():
            mine = [(t, d) for (c, t), d in dets.items() if c == camera]
            by_time = dict(mine)
            shots = [(t, data) for c, t, data in images if c == camera and t in by_time]
            frames = frames_of(video, [by_time[t]["frame"] for t, _ in shots], tmp)
            people = plates = people_masked = plates_masked = 0
            for t, data in shots:
                d = by_time[t]
                grey = np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("L")).astype(float)
                for _, cls, b in detect(model, frames[d["frame"]], a.size, a.conf):
                    if cls == 0:
                        s = flat_share(grey, b)
                        if s is not None:
                            people += 1
                            people_masked += s >= MASKED
                    elif cls in VEHICLES:
                        s = flat_share(grey, [b[0], b[1] + 0.5 * (b[3] - b[1]), b[2], b[3]])
                        if s is not None:
                            plates += 1
                            plates_masked += s >= MASKED
            result[camera] = dict(images=len(shots), reference_people=people, people_masked=people_masked,
                                  people_miss_rate=round(1 - people_masked / people, 3) if people else None,
                                  reference_plate_bands=plates, plate_bands_masked=plates_masked,
                                  plate_band_miss_rate=round(1 - plates_masked / plates, 3) if plates else None)
    tot = lambda k: sum(r[k] for r in result.values())  # noqa: E731
    summary = dict(per_camera=result, reference=f"{os.path.basename(a.model)} at {a.size}, conf > {a.conf}",
                   people_miss_rate=round(1 - tot("people_masked") / tot("reference_people"), 3) if tot("reference_people") else None,
                   plate_band_miss_rate=round(1 - tot("plate_bands_masked") / tot("reference_plate_bands"), 3) if tot("reference_plate_bands") else None)
    print(json.dumps(summary) if a.json else json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
