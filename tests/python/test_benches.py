"""The cross-language benchmark scripts still measure what they claim: on a small
grid, both Python sides of `benches/verify_vs_python.py` (the plain loop and the
batched one that splits the ratio) reproduce `lcbc verify`'s counts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from _commands import console_script

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("onnxruntime")


@pytest.mark.parametrize("batch", [1, 4])
def test_verify_benchmark_sides_agree_with_lcbc_verify(tmp_path, batch):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(ROOT / "benches" / "verify_vs_python.py"), "--grid", "7x5", "--batch", str(batch),
           "--lcbc", console_script(), "--json-out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["cells"] == 35
    assert res["python_loop"]["cells"] == res["batched_python"]["cells"] == 35
    assert res["batched_python"]["batch"] == batch
    assert res["same_counts"] is True
    assert res["batched_same_counts"] is True
