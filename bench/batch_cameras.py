#!/usr/bin/env python3
"""Does batching the two cameras into one inference call pay on this CPU? The same ONNX Runtime
library the product loads (the PyPI wheel), the same model, random inputs of the product's
input sizes; one run, medians of interleaved rounds:

- "parallel": the product today — two sessions, one intra-op thread each, one per camera
  thread, running at the same time (2 frames per round);
- "batch-2": one session, two intra-op threads, both cameras' inputs in one [2, 3, H, W] call;
- "sequential-2t": one session, two threads, the two frames one after the other.

    .venv/bin/python bench/batch_cameras.py [--sizes 640x256,640x416] [--rounds 30]
"""
import argparse
import json
import os
import statistics
import threading
import time

import numpy as np
import onnxruntime as ort

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ASSETS = os.environ.get("POLECAM_ASSETS", os.path.join(REPO, "..", "shared"))


def session(model, threads):
    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(model, o, providers=["CPUExecutionProvider"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=os.path.join(ASSETS, "models", "yolov8n-coco-fp32-dynamic.onnx"))
    ap.add_argument("--sizes", default="640x256,640x416")
    ap.add_argument("--rounds", type=int, default=30)
    a = ap.parse_args()
    one = [session(a.model, 1), session(a.model, 1)]
    two = session(a.model, 2)
    rng = np.random.default_rng(1)
    out = {}
    for size in a.sizes.split(","):
        w, h = map(int, size.split("x"))
        x = [rng.random((1, 3, h, w), dtype=np.float32) for _ in range(2)]
        xb = np.concatenate(x)
        for s in one + [two]:
            s.run(None, {"images": x[0]})
        two.run(None, {"images": xb})
        times = {"parallel": [], "batch-2": [], "sequential-2t": []}
        for _ in range(a.rounds):
            t = time.perf_counter()
            th = [threading.Thread(target=lambda i=i: one[i].run(None, {"images": x[i]})) for i in range(2)]
            for t_ in th:
                t_.start()
            for t_ in th:
                t_.join()
            times["parallel"].append(time.perf_counter() - t)
            t = time.perf_counter()
            two.run(None, {"images": xb})
            times["batch-2"].append(time.perf_counter() - t)
            t = time.perf_counter()
            two.run(None, {"images": x[0]})
            two.run(None, {"images": x[1]})
            times["sequential-2t"].append(time.perf_counter() - t)
        med = {k: round(statistics.median(v) * 1e3, 1) for k, v in times.items()}
        out[size] = {"ms_per_two_frames": med, "batch_gain_vs_parallel": round(med["parallel"] / med["batch-2"], 3)}
        print(f"{size}: two frames, median ms: " + ", ".join(f"{k} {v}" for k, v in med.items()) + f"; parallel/batch-2 = {out[size]['batch_gain_vs_parallel']}", flush=True)
    print(json.dumps({"onnxruntime": ort.__version__, "cpus": os.cpu_count(), "results": out}))


if __name__ == "__main__":
    main()
