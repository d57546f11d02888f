#!/usr/bin/env bash
# The speed/range frontier in one run (bench/RESULTS.md): polecam's input layouts (full frame
# 640/960/1280, near ROI 640 and 1280, near ROI 640 + far-field tiles, FP32 and INT8) on the accuracy
# benchmark's rendered scenes, then Ultralytics track() at 640 and 1280 on the same scenes,
# scored against the same ground truth; table + bench/frontier.png. ~25 min on 2 vCPUs.
#   bash bench/frontier.sh [--scenes 0,1,2]
set -euo pipefail
cd "$(dirname "$0")/.."
SCENES="0,1,2"
[ "${1:-}" = "--scenes" ] && SCENES="$2"
mkdir -p out/frontier out/models
# The INT8 point: YOLOv8n quantized by the product's own tool from the shared footage (the
# scenes' vehicles are cut from it; a site uses its own recordings).
ASSETS="${POLECAM_ASSETS:-../shared}"
if [ ! -f out/models/yolov8n-int8.onnx ]; then
  cargo build --release --quiet --bin polecam
  ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}" ./target/release/polecam model quantize \
    --model "$ASSETS/models/yolov8n-coco-fp32-dynamic.onnx" --frames "$ASSETS/data/videos" --out out/models/yolov8n-int8.onnx
fi
bash bench/accuracy.sh --scenes "$SCENES" --variants full-640,full-960,full-1280,roi-640,roi-640-far,roi-1280,roi-640-far-int8,roi-640-far128-int8,roi-512-far-int8 --json | tee out/frontier/polecam.log | tail -1 > out/frontier/polecam.json
# Ultralytics and PyTorch from PyPI into .venv-ultra (as bench/compare_ultralytics.py does).
if ! .venv-ultra/bin/python -c "import ultralytics, matplotlib" 2>/dev/null; then
  python3 -m venv .venv-ultra
  .venv-ultra/bin/python -m pip install -q --disable-pip-version-check ultralytics onnxruntime lap
fi
.venv-ultra/bin/python bench/accuracy/ultralytics_tracks.py --scenes "$SCENES" --imgsz 640,1280 | tee out/frontier/ultralytics.log
.venv-ultra/bin/python bench/accuracy/frontier.py --polecam out/frontier/polecam.json --scenes "$SCENES" | tee out/frontier/frontier.md
