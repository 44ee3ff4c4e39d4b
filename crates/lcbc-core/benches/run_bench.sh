#!/usr/bin/env bash
# One command for the monitor benchmark: builds the release latency example and
# runs it side by side with the same models in torch eager (lcbc_train's
# modules; see monitor_vs_torch.py for where their weights come from).
#   crates/lcbc-core/benches/run_bench.sh [RUST_STEPS] [TORCH_STEPS] [BUNDLE] [extra args of monitor_vs_torch.py]
# Defaults: 100000 steps each, the shipped models/pendulum bundle.
# Needs a Python with torch, numpy, onnx, lcbc and lcbc_train, given by
# $BENCH_PYTHON (default: the repo venv that scripts/setup.sh fills).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
py="${BENCH_PYTHON:-$root/.venv/bin/python}"
(cd "$root" && CARGO_TARGET_DIR="$target" cargo build --release -j "${CARGO_BUILD_JOBS:-1}" -p lcbc-core --example latency)
"$py" "$here/monitor_vs_torch.py" "$target/release/examples/latency" \
    --rust-steps "${1:-100000}" --torch-steps "${2:-100000}" --bundle "${3:-$root/models/pendulum}" "${@:4}"
