#!/usr/bin/env bash
# The whole test suite on a fresh machine: set up, then the Rust tests
# (unit, integration, doc) and the Python tests against the built wheel.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cargo test --workspace --exclude lcbc-py
.venv/bin/python -m pytest -q tests/python
