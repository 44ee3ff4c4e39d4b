#!/usr/bin/env bash
# Idempotent set-up: a virtual environment in .venv with the pinned
# dependencies of requirements-dev.txt and the lcbc wheel built from this
# checkout (maturin, release profile, incremental in target/).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
export VIRTUAL_ENV="$PWD/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
stamp=.venv/.requirements.sha256
want=$(cat requirements-dev.txt requirements-train.txt ${LCBC_EXTRA_REQUIREMENTS:-} | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    python -m pip install --quiet --upgrade pip
    python -m pip install --quiet -r requirements-dev.txt ${LCBC_EXTRA_REQUIREMENTS:+-r $LCBC_EXTRA_REQUIREMENTS}
    python -m pip install --quiet -r requirements-train.txt
    python -m pip install --quiet -e train
    echo "$want" > "$stamp"
fi
maturin develop --release --quiet 2>&1 | grep -v '^📦\|^🔗\|^🐍\|^💻\|^⚠️  Warning: missing' || true
python -c "import lcbc" || { echo "setup: the lcbc wheel did not install" >&2; exit 2; }
