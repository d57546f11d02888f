#!/usr/bin/env python3
"""Export YOLOv12n to ONNX for polecam (on a machine with internet access).

    python3 -m venv /tmp/export && /tmp/export/bin/pip install "ultralytics>=8.3" onnx onnxslim
    /tmp/export/bin/python models/export_yolo12n.py --weights yolo12n.pt --out models/yolo12n-dynamic.onnx

Writes an ONNX file in the Ultralytics detection layout (input `images` [1,3,H,W] float32 RGB
0..1 with dynamic H and W, output `output0` [1, 4+nc, N]), opset 17, and records its sha256
next to it (`<out>.sha256`). `yolo12n.pt` is downloaded by Ultralytics if absent; a site that
trained its own weights passes them with --weights. The file is not committed: point
`[model] path` in the site config at it. On the Jetson the TensorRT execution provider builds
an FP16 engine from it at first start and caches it (`model.tensorrt_engine_cache`).
"""
import argparse
import hashlib
import os
import shutil


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default="yolo12n.pt")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "yolo12n-dynamic.onnx"))
    ap.add_argument("--imgsz", type=int, default=640, help="trace size; H and W stay dynamic")
    args = ap.parse_args()

    from ultralytics import YOLO  # imported here so --help works without it

    model = YOLO(args.weights)
    exported = model.export(format="onnx", imgsz=args.imgsz, opset=17, simplify=True, dynamic=True, batch=1)
    shutil.move(exported, args.out)
    digest = hashlib.sha256(open(args.out, "rb").read()).hexdigest()
    with open(args.out + ".sha256", "w") as f:
        f.write(f"{digest}  {os.path.basename(args.out)}\n")
    print(f"{args.out}\nsha256 {digest}")


if __name__ == "__main__":
    main()
