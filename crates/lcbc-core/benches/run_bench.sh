#!/usr/bin/env bash
# One command for the monitor benchmark: builds the release latency example and
# runs it side by side with the torch-eager re-implementation.
#   crates/lcbc-core/benches/run_bench.sh [RUST_STEPS] [TORCH_STEPS]
# Needs a Python with torch==2.15.0 numpy onnx (benches/requirements-bench.txt),
# given by $BENCH_PYTHON (default: the repo venv, which scripts/setup.sh fills
# with requirements-train.txt, torch included).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
py="${BENCH_PYTHON:-$root/.venv/bin/python}"
(cd "$root" && CARGO_TARGET_DIR="$target" cargo build --release -j 1 -p lcbc-core --example latency)
"$py" "$here/monitor_vs_torch.py" "$target/release/examples/latency" "$here/../tests/fixtures/default" "${1:-100000}" "${2:-20000}"
