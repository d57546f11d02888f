#!/usr/bin/env python3
"""The frontier's reference points: Ultralytics `YOLO(model).track()` (ByteTrack, its defaults
except the thresholds polecam uses) on the accuracy benchmark's rendered scenes, at `imgsz` 640
and 1280, same ONNX model, same machine. Writes each scene's tracks in the product's objects
layout (frame, track_id, bbox, reportable) so that bench/accuracy/run.py scores them with the
same ground-truth association, and the frame rate of the `track()` loop (first frame, with the
model load, excluded).

Run by bench/frontier.sh in `.venv-ultra` (Ultralytics + PyTorch from PyPI):
    .venv-ultra/bin/python bench/accuracy/ultralytics_tracks.py --out out/accuracy --scenes 0,1,2 --imgsz 640,1280
"""
import argparse
import json
import os
import time

VEHICLES = [2, 5, 7]  # COCO car, bus, truck: the benchmark's classes
HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
ASSETS = os.environ.get("POLECAM_ASSETS", os.path.join(REPO, "..", "shared"))
SCENES = ["pole6.5m-d455", "pole4m-narrow", "pole8m-d455-dim"]  # drive_by.SCENES order


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(REPO, "out", "accuracy"))
    ap.add_argument("--scenes", default="0,1,2")
    ap.add_argument("--imgsz", default="640,1280")
    a = ap.parse_args()
    from ultralytics import YOLO

    model = os.path.join(ASSETS, "models", "yolov8n-coco-fp32-dynamic.onnx")
    speed = {}
    for i in (int(s) for s in a.scenes.split(",")):
        d = os.path.join(a.out, SCENES[i])
        for size in (int(s) for s in a.imgsz.split(",")):
            m = YOLO(model, task="detect")
            rows, n, t0, shape = [], 0, None, None
            for f, r in enumerate(m.track(os.path.join(d, "drive-by.mp4"), tracker="bytetrack.yaml", stream=True, verbose=False, imgsz=size,
                                          conf=0.25, iou=0.45, classes=VEHICLES)):
                if t0 is None:
                    t0 = time.time()
                else:
                    n += 1
                shape = shape or list(r.speed.keys())
                b = r.boxes
                if b is None or b.id is None:
                    continue
                for xyxy, tid, cls in zip(b.xyxy.tolist(), b.id.int().tolist(), b.cls.int().tolist()):
                    rows.append({"frame": f, "track_id": tid, "bbox": [round(v, 1) for v in xyxy], "class_id": cls, "reportable": True,
                                 "distance_m": None, "speed_mps": None})
            fps = n / (time.time() - t0)
            with open(os.path.join(d, f"ultralytics-{size}.objects.jsonl"), "w") as fh:
                for row in rows:
                    fh.write(json.dumps(row) + "\n")
            speed.setdefault(str(size), []).append(round(fps, 2))
            print(f"{SCENES[i]} ultralytics imgsz {size}: {fps:.1f} fps, {len(rows)} track rows", flush=True)
    with open(os.path.join(a.out, "ultralytics-speed.json"), "w") as fh:
        json.dump(speed, fh)


if __name__ == "__main__":
    main()
