"""docs/examples/export_tiny.py (docs/byo.md): your own torch models exported to
the bundle contract, loaded by lcbc.Monitor, run by simulate and verify."""

import hashlib
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lcbc

pytest.importorskip("torch")
pytest.importorskip("onnx")

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "docs" / "examples" / "export_tiny.py"


@pytest.fixture(scope="module")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("byo") / "tiny"
    # as a user runs it: the script builds, checks parity, loops, simulates and verifies
    run = subprocess.run([sys.executable, str(SCRIPT), str(out)], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "the Rust side reproduces the torch outputs" in run.stdout
    assert "20 monitor steps" in run.stdout and "verify on 11x11" in run.stdout
    return out


def test_the_bundle_follows_the_contract(bundle):
    man = json.loads((bundle / "manifest.json").read_text())
    assert man["format_version"] == 1 and man["env"]["id"] == "pendulum"
    assert set(man["files"]) == {"encoder.onnx", "dynamics.onnx", "barrier.onnx", "policy.onnx", "parity.json"}
    for name, digest in man["files"].items():
        assert hashlib.sha256((bundle / name).read_bytes()).hexdigest() == digest
    par = json.loads((bundle / "parity.json").read_text())
    assert {"encoder", "dynamics", "barrier", "policy"} <= par.keys()
    # single-file models: nothing but the listed files and the manifest
    assert {p.name for p in bundle.iterdir()} == set(man["files"]) | {"manifest.json"}


def test_monitor_loads_and_steps_it(bundle):
    mon = lcbc.Monitor(bundle)
    m = mon.manifest
    assert (m["frame_size"], m["token_count"], m["token_dim"], m["history"]) == (32, 4, 8, 2)
    state = np.array([0.1, 0.0])
    d = mon.step(lcbc.render("pendulum", state, 32), [0.0], [0.5])
    assert np.all(np.isfinite(d["action"])) and -6.0 <= float(d["action"][0]) <= 6.0
    # the batch dim is dynamic: 1 and 7 rows
    for n in (1, 7):
        z = mon.encode(lcbc.render("pendulum", lcbc.sample("pendulum", "D", n, seed=n), 32))
        assert z.shape == (n, 4, 8)
        assert mon.barrier_batch(z, np.zeros((n, 1))).shape == (n,)
        assert mon.policy_batch(z, np.zeros((n, 1))).shape == (n, 1)


def test_a_damaged_export_is_refused(bundle, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(bundle, bad)
    (bad / "policy.onnx").write_bytes((bundle / "policy.onnx").read_bytes() + b"\0")
    with pytest.raises(lcbc.BundleError, match="policy.onnx"):
        lcbc.Monitor(bad)


def test_the_export_is_reproducible(bundle, tmp_path):
    spec = importlib.util.spec_from_file_location("export_tiny", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    again = mod.build(tmp_path / "again")
    a = json.loads((bundle / "manifest.json").read_text())["files"]
    b = json.loads((again / "manifest.json").read_text())["files"]
    assert a == b
