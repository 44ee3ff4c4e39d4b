#!/usr/bin/env bash
# Idempotent set-up of the virtual environment .venv and the lcbc wheel built
# from this checkout (maturin, release profile, incremental in target/).
#
#   scripts/setup.sh --runtime   what the main job needs (scripts/demo.sh): the pins
#                                of requirements-runtime.txt (maturin, numpy,
#                                onnxruntime; no torch) and the wheel
#   scripts/setup.sh [--full]    everything (scripts/test.sh): also requirements-dev.txt
#                                (tests), requirements-train.txt (torch) and lcbc-train
#
# Each level is installed once per content of its requirement files (a stamp in
# .venv records it); a full set-up also satisfies --runtime.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=full
case "${1:-}" in
    --runtime) mode=runtime ;;
    --full | "") mode=full ;;
    *) echo "usage: scripts/setup.sh [--runtime | --full]" >&2; exit 2 ;;
esac
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
export VIRTUAL_ENV="$PWD/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
digest() { cat "$@" | sha256sum | cut -d' ' -f1; }
runtime_stamp=.venv/.requirements-runtime.sha256
full_stamp=.venv/.requirements.sha256
runtime_want=$(digest requirements-runtime.txt)
full_want=$(digest requirements-runtime.txt requirements-dev.txt requirements-train.txt ${LCBC_EXTRA_REQUIREMENTS:-})
stamped() { [ -f "$1" ] && [ "$(cat "$1")" = "$2" ]; }
if [ "$mode" = full ]; then
    if ! stamped "$full_stamp" "$full_want"; then
        python -m pip install --quiet --upgrade pip
        python -m pip install --quiet -r requirements-dev.txt ${LCBC_EXTRA_REQUIREMENTS:+-r $LCBC_EXTRA_REQUIREMENTS}
        python -m pip install --quiet -r requirements-train.txt
        python -m pip install --quiet -e train
        echo "$full_want" > "$full_stamp"
        echo "$runtime_want" > "$runtime_stamp"
    fi
elif ! stamped "$runtime_stamp" "$runtime_want"; then
    python -m pip install --quiet --upgrade pip
    python -m pip install --quiet -r requirements-runtime.txt
    echo "$runtime_want" > "$runtime_stamp"
fi
# the filter hides maturin's progress lines; its own exit status decides (a failed
# build must not leave the previous install in use)
# (pipefail: the pipeline's status is maturin's)
built=0
maturin develop --release --quiet 2>&1 | { grep -v '^📦\|^🔗\|^🐍\|^💻\|^⚠️  Warning: missing' || true; } || built=$?
if [ "$built" -ne 0 ]; then
    echo "setup: building the lcbc extension failed (maturin develop, above)" >&2
    exit 2
fi
python -c "import lcbc" || { echo "setup: the lcbc wheel did not install" >&2; exit 2; }
