#!/usr/bin/env bash
# Install the ONNX Runtime shared library that roadctx's ONNX detectors load at run time
# (`ort` with `load-dynamic`). It comes from the PyPI wheel `onnxruntime` (MIT), installed
# into the project venv `.venv/` (git-ignored). Prints the library path on stdout; use it as
#   export ORT_DYLIB_PATH="$(scripts/install_onnxruntime.sh)"
# roadctx also finds the library under `.venv/` of the working directory without the variable.
# ort 2.0.0-rc.15 needs ONNX Runtime >= 1.23; tested with 1.31.1.
set -euo pipefail
version="${ORT_VERSION:-1.31.1}"
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" >&2
fi
lib="$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* 2>/dev/null | head -n1 || true)"
if [ -z "$lib" ]; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "onnxruntime==$version" >&2
  lib="$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* | head -n1)"
fi
echo "$lib"
