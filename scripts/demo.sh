#!/usr/bin/env bash
# The main job on a fresh machine: set up, then simulate the pendulum and
# leave the trajectories, the state-plane plot and a GIF in out/pendulum.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# The reference controller until the trained default bundles ship (models/).
.venv/bin/lcbc simulate --env pendulum --controller reference --init D --episodes 20 --out out/pendulum "$@"
