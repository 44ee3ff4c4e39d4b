#!/usr/bin/env bash
# Every benchmark, one command: criterion benches of the Rust crates, then the
# cross-language comparison with Gymnasium. Results: target/criterion/ and
# bench-results/.
set -euo pipefail
cd "$(dirname "$0")/.."
LCBC_EXTRA_REQUIREMENTS=requirements-bench.txt scripts/setup.sh
mkdir -p bench-results
cargo bench -p lcbc-sim --bench sim -- --output-format bencher "$@" | tee bench-results/sim.txt
.venv/bin/python benches/compare_gymnasium.py
