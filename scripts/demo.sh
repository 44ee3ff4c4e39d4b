#!/usr/bin/env bash
# The main job on a fresh machine: set up only what it needs (scripts/setup.sh
# --runtime: .venv with maturin, numpy and onnxruntime, no torch; the wheel), then
# simulate the pendulum under the shipped default bundle (filtered controller) and
# leave the trajectories, the state-plane plot and a GIF in out/pendulum.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh --runtime
# The learned policy through the safety filter, on the shipped bundle models/pendulum.
.venv/bin/lcbc simulate --env pendulum --init D --episodes 20 --out out/pendulum "$@"
