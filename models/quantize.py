#!/usr/bin/env python3
"""Static INT8 (QDQ) quantization of an Ultralytics-layout YOLO ONNX model, run by
`polecam model quantize` (which embeds this file and runs it with the project's venv).

Why Python: ONNX Runtime's quantization tooling (QDQ insertion, the MinMax/Entropy/Percentile
calibrators, the TensorRT calibration table writer) exists only in its Python package; the Rust
side feeds it the exact model inputs the pipeline builds (ROI letterbox + far tiles) as raw
float32 tensors, so the calibration sees what the appliance will see.

- Weights per channel (QInt8), activations per tensor (QUInt8: ORT's U8S8 kernels on x86).
- The detection head's decode (everything of the last module but its cv2/cv3 convolutions:
  DFL softmax, anchors, strides, the class sigmoid, the concatenations) stays in FP32:
  quantizing it zeroes YOLO's confidences (published experience, and the box coordinates
  need more than 8 bits over a 1280-px input).
- The calibration method is chosen by measurement: each candidate is calibrated on the
  calibration tensors and scored on the hold-back tensors by its detections' agreement with
  the FP32 model's (IoU >= 0.5, same class, confidence > 0.25): F1 of the matches.

Writes OUT (the INT8 model), OUT.json (source hash, frames, excluded nodes, method, each
candidate's agreement) and, for TensorRT's INT8 builder on the FP32 model, the calibration table
OUT.calibration.flatbuffers (+ .json), the format ONNX Runtime's TensorRT provider reads
(`trt_int8_calibration_table_name`).

    python quantize.py --manifest DIR/manifest.json --model FP32.onnx --out INT8.onnx [--method auto]
"""
import argparse
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import time

import numpy as np

METHODS = ("minmax", "minmax-moving-average", "entropy", "percentile")


def fail(msg):
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(2)


try:
    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.calibrate import create_calibrator
    from onnxruntime.quantization.quant_utils import write_calibration_table
except ImportError as e:  # the venv lacks the quantization tooling
    fail(f"{e}: the quantizer needs onnxruntime and onnx in the Python it runs (bash scripts/setup.sh installs both into .venv)")


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_tensors(manifest):
    base = os.path.dirname(os.path.abspath(manifest))
    m = json.load(open(manifest))
    out = {"calibration": [], "holdback": []}
    for t in m["tensors"]:
        path = os.path.join(base, t["file"])
        a = np.fromfile(path, dtype="<f4")
        if a.size != int(np.prod(t["shape"])):
            fail(f"{path}: {a.size} floats, shape {t['shape']} needs {int(np.prod(t['shape']))}")
        out[t["split"]].append((a.reshape(t["shape"]), t["source"]))
    if not out["calibration"]:
        fail(f"{manifest}: no calibration tensors")
    return m, out


class Reader(CalibrationDataReader):
    def __init__(self, input_name, tensors):
        self.input_name, self.tensors, self.i = input_name, tensors, 0

    def get_next(self):
        if self.i >= len(self.tensors):
            return None
        self.i += 1
        return {self.input_name: self.tensors[self.i - 1][0]}

    def rewind(self):
        self.i = 0


def head_decode_nodes(model):
    """The nodes of the module that writes the output, except its cv2/cv3 convolution branches
    (Ultralytics names them /model.N/...); a graph without that naming keeps the nodes between
    the output and the last convolutions."""
    producer = {o: n for n in model.graph.node for o in n.output}
    out = producer[model.graph.output[0].name]
    m = re.match(r"(/model\.\d+/)", out.name)
    if m:
        mod = m.group(1)
        return [n.name for n in model.graph.node if n.name.startswith(mod) and not re.match(re.escape(mod) + r"(cv2|cv3|one2one_cv2|one2one_cv3)\.", n.name)]
    excluded, todo = set(), [out]
    while todo:
        n = todo.pop()
        if n.name in excluded or n.op_type == "Conv":
            continue
        excluded.add(n.name)
        todo += [producer[i] for i in n.input if i in producer]
    return sorted(excluded)


def decode(out, conf=0.25, iou_thr=0.45):
    o = out[0]
    scores = o[4:]
    cls, best = scores.argmax(0), scores.max(0)
    keep = best > conf
    b, cls, best = o[:4, keep].T, cls[keep], best[keep]
    boxes = np.c_[b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2]
    kept = []
    for i in best.argsort()[::-1]:
        if all(cls[j] != cls[i] or iou(boxes[i], boxes[j]) <= iou_thr for j in kept):
            kept.append(i)
    return boxes[kept], cls[kept]


def iou(a, b):
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    return inter / max(1e-9, (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def agreement(reference, candidate, tensors, input_name):
    """Matches of the candidate's detections to the reference's (greedy, IoU >= 0.5, same
    class): (reference count, candidate count, matched)."""
    n_ref = n_cand = matched = 0
    for x, _ in tensors:
        rb, rc = decode(reference.run(None, {input_name: x})[0])
        cb, cc = decode(candidate.run(None, {input_name: x})[0])
        n_ref, n_cand = n_ref + len(rb), n_cand + len(cb)
        used = set()
        for i in range(len(rb)):
            for j in range(len(cb)):
                if j not in used and cc[j] == rc[i] and iou(rb[i], cb[j]) >= 0.5:
                    used.add(j)
                    matched += 1
                    break
    return n_ref, n_cand, matched


def session(path):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.log_severity_level = 3
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def calibrate_method(name):
    if name.startswith("minmax"):
        return CalibrationMethod.MinMax, {"CalibMovingAverage": name.endswith("moving-average")}
    if name == "entropy":
        return CalibrationMethod.Entropy, {}
    return CalibrationMethod.Percentile, {"CalibPercentile": 99.999}


def calibration_set(name, tensors):
    """The calibration tensors a method can take: the histogram calibrators (entropy,
    percentile) stack every tensor's activations and need one input shape, so they get the
    most common one when the cameras' inputs differ."""
    if name.startswith("minmax"):
        return tensors
    shapes = [x.shape for x, _ in tensors]
    common = max(set(shapes), key=shapes.count)
    return [t for t in tensors if t[0].shape == common]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--manifest", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--method", default="auto", choices=("auto",) + METHODS)
    a = ap.parse_args()
    t0 = time.time()
    manifest, tensors = load_tensors(a.manifest)
    try:
        model = onnx.load(a.model)
    except Exception as e:  # noqa: BLE001 - any parse failure is the file's
        fail(f"{a.model}: not an ONNX model: {e}")
    input_name = model.graph.input[0].name
    excluded = head_decode_nodes(model)
    reference = session(a.model)
    holdback = tensors["holdback"] or tensors["calibration"]
    candidates = METHODS if a.method == "auto" else (a.method,)
    work = tempfile.mkdtemp(prefix="polecam-quantize-")
    results = []
    try:
        for name in candidates:
            method, extra = calibrate_method(name)
            path = os.path.join(work, f"{name}.onnx")
            t = time.time()
            calib = calibration_set(name, tensors["calibration"])
            quantize_static(a.model, path, Reader(input_name, calib), quant_format=QuantFormat.QDQ, per_channel=True,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, nodes_to_exclude=excluded,
                            calibrate_method=method, extra_options=extra)
            n_ref, n_cand, matched = agreement(reference, session(path), holdback, input_name)
            recall = matched / n_ref if n_ref else None
            precision = matched / n_cand if n_cand else None
            f1 = 2 * matched / (n_ref + n_cand) if n_ref + n_cand else None
            results.append(dict(method=name, calibration_inputs=len(calib), reference_detections=n_ref, detections=n_cand, matched=matched, recall_vs_fp32=recall,
                                precision_vs_fp32=precision, f1_vs_fp32=f1, seconds=round(time.time() - t, 1)))
            print(json.dumps({"candidate": results[-1]}), flush=True)
        best = max(results, key=lambda r: (r["f1_vs_fp32"] or 0.0))
        shutil.copyfile(os.path.join(work, f"{best['method']}.onnx"), a.out)
        # TensorRT's table: the chosen method's ranges of every tensor of the FP32 graph.
        method, extra = calibrate_method(best["method"])
        cal = create_calibrator(a.model, [], augmented_model_path=os.path.join(work, "augmented.onnx"), calibrate_method=method,
                                extra_options={"moving_average": extra.get("CalibMovingAverage", False)})
        cal.collect_data(Reader(input_name, calibration_set(best["method"], tensors["calibration"])))
        table_dir = os.path.join(work, "table")
        os.makedirs(table_dir)
        write_calibration_table(cal.compute_data().data, dir=table_dir)
        table = a.out + ".calibration.flatbuffers"
        shutil.copyfile(os.path.join(table_dir, "calibration.flatbuffers"), table)
        shutil.copyfile(os.path.join(table_dir, "calibration.json"), a.out + ".calibration.json")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    meta = dict(
        source_model=os.path.abspath(a.model), source_sha256=sha256(a.model), model=os.path.abspath(a.out), sha256=sha256(a.out),
        format="QDQ", weights="QInt8 per channel", activations="QUInt8 per tensor", method=best["method"],
        chosen_by="F1 of the detections' agreement with the FP32 model on the hold-back inputs (IoU >= 0.5, same class, confidence > 0.25)",
        candidates=results, excluded_nodes=excluded, input_shapes=sorted({str(list(x.shape)) for x, _ in tensors["calibration"]}),
        calibration_frames=[s for _, s in tensors["calibration"]], holdback_frames=[s for _, s in tensors["holdback"]],
        tensorrt_calibration_table=os.path.abspath(table), onnxruntime=ort.__version__, onnx=onnx.__version__, seconds=round(time.time() - t0, 1),
        frames_from=manifest.get("frames_from"),
    )
    json.dump(meta, open(a.out + ".json", "w"), indent=1)
    print(json.dumps({"result": {k: meta[k] for k in ("model", "method", "candidates", "tensorrt_calibration_table", "seconds")}}), flush=True)


if __name__ == "__main__":
    main()
