#!/usr/bin/env bash
# Runs every roadctx test on a fresh machine: installs what the tests need (Debian packages,
# the ONNX Runtime library and the Python packages from PyPI, the street photo of the
# detection test), then the whole workspace's tests, the rule files' own tests and the Python
# bindings' tests.
set -euo pipefail
# A missing tool fails the tests that need it, here and everywhere else; none skips.
export CI="${CI:-true}"
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

# Debian packages some tests drive for real (listed in scripts/apt-packages.txt).
pkgs=$(grep -v '^#' scripts/apt-packages.txt | xargs || true)
missing=""
for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "warning: missing Debian packages:$missing (tests that need them will fail)" >&2
  fi
fi

# ONNX Runtime for the ONNX detector tests (ort loads it at run time).
if ORT_DYLIB_PATH="$(scripts/install_onnxruntime.sh)"; then
  export ORT_DYLIB_PATH
else
  echo "warning: could not install ONNX Runtime; ONNX tests will fail" >&2
fi
# pyarrow and DuckDB for the Parquet export's independent cross-check (tests/export_parquet.rs),
# in the same venv; the test fails without them.
venv_py="$root/.venv/bin/python"
[ -x "$venv_py" ] || python3 -m venv "$root/.venv"
"$venv_py" -c "import pyarrow, duckdb" 2>/dev/null ||
  "$venv_py" -m pip install --quiet --disable-pip-version-check "pyarrow==18.1.0" "duckdb==1.1.3"
export ROADCTX_PYTHON="$venv_py"
# The independent references of the fusion fixtures, pinned, in the same venv: ensemble-boxes
# (box fusion) and numpy/filterpy (estimation). Each fixture script's `--check` fails unless
# its committed file is what the pinned reference computes on this machine.
"$venv_py" -c "import ensemble_boxes, filterpy, numpy" 2>/dev/null ||
  "$venv_py" -m pip install --quiet --disable-pip-version-check "numpy==2.2.6" \
    "ensemble-boxes==1.0.9" "numba==0.68.1" "filterpy==2.0.0" "scipy==1.17.1"
"$venv_py" fusion/tests/fixtures/boxes/make_boxes_cli.py --check
"$venv_py" fusion/tests/fixtures/estimate/make_estimate_cli.py --check
# The Python bindings' tests (python/tests): pytest, maturin to build the wheel, and what
# examples/fleet_backtest.py drives for real: PySpark (its JRE, openjdk-17-jre-headless, is in
# scripts/apt-packages.txt), DataFusion and pandas; pinned, in the same venv (checked by
# version: another pandas would not do for PySpark).
py_pins=("pyspark==4.0.1" "datafusion==50.1.0" "maturin==1.9.6" "pytest==9.0.2" "pandas==2.3.3")
"$venv_py" - "${py_pins[@]}" 2>/dev/null <<'PY' ||
import importlib.metadata as m, sys
sys.exit(any(m.version(n) != v for n, v in (p.split("==") for p in sys.argv[1:])))
PY
  "$venv_py" -m pip install --quiet --disable-pip-version-check "${py_pins[@]}"
# The street photo of the detection test (AGPL, fetched, never committed).
scripts/fetch_test_image.sh >/dev/null || echo "warning: could not fetch bus.jpg; that test will fail" >&2

cargo test --workspace --locked

# The rule files' own unit tests (test blocks), through the CLI a rule author uses.
cargo run --quiet --locked --bin roadctx -- check rules/
cargo run --quiet --locked --bin roadctx -- test rules/
cargo run --quiet --locked --bin roadctx -- test bench/contract.rules

# The Python package: one abi3 wheel (debug build) installed into the venv, then its tests,
# which compare it with the CLI built above and run the fleet backtest on Spark.
wheels="$(mktemp -d)"
"$(dirname "$venv_py")/maturin" build --quiet --locked -m python/Cargo.toml -i "$venv_py" -o "$wheels"
"$venv_py" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps "$wheels"/roadctx-*-abi3-*.whl
rm -rf "$wheels"
cargo build --quiet --locked --bin roadctx
ROADCTX_BIN="$root/target/debug/roadctx" "$venv_py" -m pytest -q -p no:cacheprovider python/tests

# MQTT over TLS (feature `tls`, off by default: rustls with the ring provider) against a real
# mosquitto, and the HTTP API over HTTPS (curl and the CLI), with certificates made at test
# time (last: the feature rebuilds the crate).
cargo test --locked --features tls --test serve_tls --test serve_https
