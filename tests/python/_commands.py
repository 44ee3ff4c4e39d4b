"""Where the tests find the two faces of the `lcbc` command line."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def console_script() -> str:
    """The wheel's `lcbc` console script next to this interpreter."""
    found = shutil.which("lcbc", path=str(Path(sys.executable).parent))
    assert found, "the lcbc console script is not installed next to this interpreter"
    return found


def rust_binary() -> str:
    """The cargo-built `lcbc` binary ($LCBC_BIN, else target/debug or target/release)."""
    env = os.environ.get("LCBC_BIN")
    if env:
        return env
    for profile in ("debug", "release"):
        p = ROOT / "target" / profile / "lcbc"
        if p.exists():
            return str(p)
    pytest.fail("no lcbc binary: run `cargo build -p lcbc-cli` (scripts/test.sh does) or set LCBC_BIN")
