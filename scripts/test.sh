#!/usr/bin/env bash
# The whole test suite on a fresh machine: set up, then the Rust tests
# (unit, integration, doc) and the Python tests against the built wheel.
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
