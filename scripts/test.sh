#!/usr/bin/env bash
# The whole test suite on a fresh machine: set up everything (scripts/setup.sh:
# the test and training pins, torch included), then the Rust tests (unit,
# integration, doc) and the Python tests against the built wheel. With CI=true
# also the wheel test: build the wheel, install it into a fresh venv with only its
# declared dependencies and run the main commands there (network; a few minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# The venv's interpreter first on PATH: lcbc-core finds ONNX Runtime's shared
# library through the installed onnxruntime package.
export VIRTUAL_ENV="$PWD/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
cargo test --workspace --exclude lcbc-py
python -m pytest -q tests/python
python -m pytest -q train/tests
if [ "${CI:-}" = true ]; then
    LCBC_WHEEL_TEST=1 python -m pytest -q tests/python/test_wheel.py
fi
