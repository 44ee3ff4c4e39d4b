#!/usr/bin/env bash
# Rebuild the shipped default bundles models/pendulum and models/dubins from
# nothing, seeded (train/README.md, "Rebuilding the shipped bundles"):
#   1. the world model: lcbc-train world-model (MAE encoder, d, evaluate, export)
#   2. the barrier and the policy: lcbc-train safety (train B and pi, bundle, evaluate)
#   3. copy <run>/bundle to models/<env> (the wheel ships models/ as lcbc/models/).
# Usage: scripts/build_models.sh [pendulum] [dubins]   (default: both)
# Env vars: RUNS (default runs/build), THREADS (torch threads; default 2: what both shipped
#           bundles were built with), SEED (default 0),
#           REUSE_WORLD_MODEL=1 to keep an existing <run>/export world model.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin}
RUNS=${RUNS:-runs/build}
SEED=${SEED:-0}
envs=("$@")
[ ${#envs[@]} -eq 0 ] && envs=(pendulum dubins)
for env in "${envs[@]}"; do
  run="$RUNS/$env-cpu"
  threads=${THREADS:-2}
  t0=$(date +%s)
  if [ "${REUSE_WORLD_MODEL:-0}" = 1 ] && [ -f "$run/export/dynamics.onnx" ]; then
    echo "build_models: $env: reusing the world model in $run" >&2
  else
    rm -rf "$run"
    "$PY/lcbc-train" world-model --env "$env" --run "$run" --threads "$threads" --seed "$SEED"
  fi
  t1=$(date +%s)
  "$PY/lcbc-train" safety --env "$env" --run "$run" --threads "$threads" --seed "$SEED" --name "$env-small"
  t2=$(date +%s)
  rm -rf "models/$env"
  mkdir -p models
  cp -r "$run/bundle" "models/$env"
  "$PY/python" -c "import lcbc, sys; lcbc.Monitor(sys.argv[1])" "models/$env"
  echo "build_models: $env: world model $((t1 - t0)) s, barrier/policy/bundle/evaluation $((t2 - t1)) s," \
       "$(du -sh "models/$env" | cut -f1) in models/$env (load $(cut -d' ' -f1-3 /proc/loadavg))" >&2
done
