"""The wheel on its own (LCBC_WHEEL_TEST=1; scripts/test.sh runs it when CI=true):
build it, install it into a fresh venv with only its declared dependencies (from
the package index: network), and run the main job's commands there, outside the
checkout: ``lcbc simulate``, ``lcbc verify`` and a ``Monitor("pendulum")`` loop."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(
    os.environ.get("LCBC_WHEEL_TEST") != "1", reason="set LCBC_WHEEL_TEST=1 (needs network and a few minutes)"
)

LOOP = """
import numpy as np, lcbc
assert "pendulum" in lcbc.bundles(), lcbc.bundles()
mon = lcbc.Monitor("pendulum")
state = np.array([0.2, 0.0])
reasons = {}
for _ in range(20):
    d = mon.step(lcbc.render("pendulum", state, mon.manifest["frame_size"]), [lcbc.proprio("pendulum", state)],
                 [lcbc.reference_action("pendulum", state)])
    reasons[d["reason"]] = reasons.get(d["reason"], 0) + 1
    state = lcbc.step("pendulum", state, d["action"].astype(np.float64))
print(sum(reasons.values()), lcbc.bundles()["pendulum"])
"""


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str], Path]:
    tmp = tmp_path_factory.mktemp("wheel")
    maturin = shutil.which("maturin", path=str(Path(sys.executable).parent)) or shutil.which("maturin")
    assert maturin, "maturin is not installed"
    subprocess.run([maturin, "build", "--release", "--out", str(tmp / "dist")], cwd=ROOT, check=True,
                   capture_output=True)
    (wheel,) = (tmp / "dist").glob("lcbc-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(wheel)], check=True)
    # only the wheel's own environment: no checkout venv, no overrides
    env = {k: v for k, v in os.environ.items()
           if k not in ("VIRTUAL_ENV", "PYTHONPATH", "LCBC_MODELS", "ORT_DYLIB_PATH", "PYTHONHOME")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}/usr/bin{os.pathsep}/bin"
    work = tmp / "work"  # outside the checkout: no models/ or .venv above it
    work.mkdir()
    return venv, env, work


def run(fresh, *args: str) -> subprocess.CompletedProcess[str]:
    venv, env, work = fresh
    return subprocess.run(list(args), capture_output=True, text=True, env=env, cwd=work)


def test_only_the_declared_dependencies_are_installed(fresh):
    venv = fresh[0]
    out = run(fresh, str(venv / "bin" / "python"), "-m", "pip", "list", "--format", "json")
    names = {p["name"].lower() for p in json.loads(out.stdout)}
    assert {"lcbc", "numpy", "onnxruntime"} <= names
    assert not names & {"torch", "gymnasium", "maturin"}, names


def test_simulate(fresh):
    out = run(fresh, "lcbc", "simulate", "--env", "pendulum", "--episodes", "2", "--steps", "20", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["summary"]["episodes"] == 2
    assert "site-packages" in report["bundle"]["path"]  # the wheel's own copy


def test_verify(fresh):
    out = run(fresh, "lcbc", "verify", "--env", "pendulum", "--grid", "21x21", "--json")
    assert out.returncode in (0, 1), out.stderr  # 1: the certificate is violated; 2 would be an error
    report = json.loads(out.stdout)
    assert report["verdict"]["holds"] == (out.returncode == 0)


def test_a_monitor_loop(fresh):
    out = run(fresh, str(fresh[0] / "bin" / "python"), "-c", LOOP)
    assert out.returncode == 0, out.stderr
    steps, path = out.stdout.split()
    assert steps == "20" and "site-packages" in path
