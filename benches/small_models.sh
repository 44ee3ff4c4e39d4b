#!/usr/bin/env bash
# Do smaller models move the two speed-up ratios? Builds pendulum bundles with
# much smaller architectures than the shipped one, through the real training
# CLI on tiny budgets (timing only: the models are barely trained and are not
# usable certificates), then runs the monitor benchmark and the verify
# benchmark on each, side by side with their baselines as usual.
#
#   benches/small_models.sh [OUT_DIR] [RUST_STEPS] [TORCH_STEPS]
#
# Defaults: runs/bench-small, 10000 and 3000 steps. Variants (encoder patch,
# token dim, dynamics width, depth, B/π hidden width):
#   small: patch 32 (4 tokens), dim 32, width 32, 1 block, hidden 32
#   tiny:  patch 32 (4 tokens), dim 16, width 16, 1 block, hidden 16
# against the shipped bundle's patch 16 (16 tokens), dim 64, width 64,
# 3 blocks, hidden 128. Needs the venv that scripts/setup.sh fills (torch,
# lcbc, lcbc_train) and a release build of the latency example
# (crates/lcbc-core/benches/run_bench.sh builds it).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
out="${1:-runs/bench-small}"
rust_steps="${2:-10000}"
torch_steps="${3:-3000}"
py=.venv/bin/python
mkdir -p "$out"

build() {
    local name=$1 patch=$2 dim=$3 width=$4 depth=$5 hidden=$6
    local run="$out/$name"
    rm -rf "$run"
    .venv/bin/lcbc-train world-model --env pendulum --run "$run" --threads 1 \
        --set pretrain.steps=20 --set pretrain.batch_size=16 --set pretrain.data.episodes=8 \
        --set pretrain.data.steps=20 --set pretrain.warmup_steps=2 \
        --set dynamics.data.episodes=20 --set dynamics.data.steps=20 --set dynamics.steps=20 \
        --set dynamics.batch_size=16 --set dynamics.warmup_steps=2 --set dynamics.eval_windows=32 \
        --set encoder.small.patch="$patch" --set encoder.small.dim="$dim" \
        --set encoder.small.depth="$depth" --set encoder.small.heads=2 \
        --set dynamics.model.width="$width" --set dynamics.model.depth="$depth" \
        --set dynamics.model.heads=2 --set export.parity_batch=2 > "$run.world-model.log" 2>&1
    .venv/bin/lcbc-train safety --env pendulum --run "$run" --threads 1 \
        --set data.reference_episodes=10 --set data.reference_steps=20 \
        --set data.random_episodes=4 --set data.random_steps=8 --set data.samples_per_set=128 \
        --set data.predicted_episodes=4 --set data.predicted_reference_episodes=4 \
        --set data.held_out_predicted_episodes=4 --set data.held_out_per_set=64 \
        --set barrier.hidden="$hidden" --set policy.hidden="$hidden" \
        --set train.max_steps=100 --set train.batch_size=32 --set train.eval_every=20 \
        --set train.barrier_min_steps=10 --set train.barrier_patience=1 \
        --set eval.episodes=6 --set eval.steps=10 --set eval.settle_steps=3 \
        --set eval.verify_grid=3,3 --set parity_batch=2 \
        --set dagger.episodes=3 --set dagger.steps=5 --set dagger.train_steps=3 > "$run.safety.log" 2>&1
    echo "built $run/bundle ($(wc -c < "$run/bundle/dynamics.onnx") bytes of dynamics.onnx)"
}

build small 32 32 32 1 32
build tiny 32 16 16 1 16
for name in small tiny; do
    run="$out/$name"
    echo "== $name: monitor step (Rust vs torch eager vs Python + onnxruntime)"
    crates/lcbc-core/benches/run_bench.sh "$rust_steps" "$torch_steps" "$run/bundle" --run "$run" \
        --json-out "$run.monitor.json" > /dev/null
    echo "== $name: verify (lcbc verify vs the plain Python loop)"
    "$py" benches/verify_vs_python.py --bundle "$run/bundle" --json-out "$run.verify.json"
    echo "== $name: roofline"
    "$py" benches/roofline.py --bundle "$run/bundle" --reps 100 > "$run.roofline.json"
    echo "wrote $run.monitor.json $run.verify.json $run.roofline.json"
done
