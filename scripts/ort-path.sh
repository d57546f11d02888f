#!/usr/bin/env bash
# Prints the path of the libonnxruntime.so.1.* shipped in .venv's onnxruntime wheel.
cd "$(dirname "$0")/.."
.venv/bin/python - <<'PY'
import glob, os, sys
import onnxruntime
libs = sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so.1*")))
if not libs:
    sys.exit("onnxruntime wheel ships no libonnxruntime.so.1.*")
print(libs[-1])
PY
