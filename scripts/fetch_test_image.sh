#!/usr/bin/env bash
# Fetch the street photo used by the ONNX detection tests: ultralytics/assets/bus.jpg from the
# PyPI `ultralytics` wheel (AGPL-3.0, so it is fetched at test time and never committed).
# Writes fusion/tests/downloads/bus.jpg (git-ignored). Needs python3 with pip and unzip or python.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
dest="$root/fusion/tests/downloads"
mkdir -p "$dest"
if [ -s "$dest/bus.jpg" ]; then echo "$dest/bus.jpg"; exit 0; fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download --quiet --no-deps --only-binary=:all: -d "$tmp" "ultralytics==8.3.40" >&2
whl="$(ls "$tmp"/ultralytics-*.whl)"
python3 - "$whl" "$dest/bus.jpg" <<'PY'
import sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    open(sys.argv[2], "wb").write(z.read("ultralytics/assets/bus.jpg"))
PY
echo "$dest/bus.jpg"
