#!/usr/bin/env bash
# The model table (issue 30): every shared model, FP32 and its INT8 from `polecam model
# quantize` (calibrated on the shared footage), through `polecam model evaluate`: agreement with
# YOLOv8n FP32 on real footage, inference rate at the product's 640 input, and the ground-truth
# accuracy bench in the product's roi-640-far layout. ~15 min on 2 vCPUs.
#   bash bench/models.sh [--scenes 0,1,2]
set -euo pipefail
cd "$(dirname "$0")/.."
SCENES="0,1,2"
[ "${1:-}" = "--scenes" ] && SCENES="$2"
if [ ! -x .venv/bin/python ] || ! command -v ffmpeg >/dev/null; then bash scripts/setup.sh >&2; fi
cargo build --release --quiet --bin polecam
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$(bash scripts/ort-path.sh)}"
ASSETS="${POLECAM_ASSETS:-../shared}"
mkdir -p out/models
for m in yolov8n-coco-fp32-dynamic:yolov8n-int8 yolo11n-coco-fp32-dynamic:yolo11n-int8 yolo12n-random-init-dynamic:yolo12n-random-int8; do
  src="${m%%:*}" dst="${m##*:}"
  # The random-weight YOLOv12n detects nothing: no agreement can choose its method.
  method=auto; [ "$dst" = yolo12n-random-int8 ] && method=minmax
  [ -f "out/models/$dst.onnx" ] || ./target/release/polecam model quantize --method "$method" \
    --model "$ASSETS/models/$src.onnx" --frames "$ASSETS/data/videos" --out "out/models/$dst.onnx"
done
./target/release/polecam model evaluate --accuracy --scenes "$SCENES" --json --frames 48 \
  --reference "$ASSETS/models/yolov8n-coco-fp32-dynamic.onnx" \
  "$ASSETS/models/yolov8n-coco-fp32-dynamic.onnx" out/models/yolov8n-int8.onnx \
  "$ASSETS/models/yolo11n-coco-fp32-dynamic.onnx" out/models/yolo11n-int8.onnx \
  "$ASSETS/models/yolo12n-random-init-dynamic.onnx" out/models/yolo12n-random-int8.onnx | tee out/models/table.md
