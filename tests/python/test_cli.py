"""The wheel's `lcbc` console script is the same command line as the Rust binary."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from _commands import console_script, rust_binary

ARGS = ["simulate", "--controller", "reference", "--env", "dubins", "--init", "C", "--episodes", "4", "--steps", "60", "--seed", "11", "--json"]


def test_console_script_and_binary_give_the_same_json():
    a = subprocess.run([console_script(), *ARGS], capture_output=True, text=True, check=True)
    b = subprocess.run([rust_binary(), *ARGS], capture_output=True, text=True, check=True)
    assert json.loads(a.stdout) == json.loads(b.stdout)
    assert a.stdout.count("\n") == 1  # exactly one JSON object


def test_python_m_lcbc_is_the_console_script():
    a = subprocess.run([console_script(), *ARGS], capture_output=True, text=True, check=True)
    b = subprocess.run([sys.executable, "-m", "lcbc", *ARGS], capture_output=True, text=True, check=True)
    assert json.loads(a.stdout) == json.loads(b.stdout)
    r = subprocess.run([sys.executable, "-m", "lcbc", "simulate", "--env", "nope"], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr


def test_console_script_bad_flag_exits_2_without_traceback():
    r = subprocess.run([console_script(), "simulate", "--env", "nope"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "unknown environment" in r.stderr
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr


def test_console_script_writes_outputs(tmp_path):
    r = subprocess.run([console_script(), "simulate", "--controller", "reference", "--env", "pendulum", "--episodes", "2", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "entered U" in r.stdout
    for name in ("trajectories.csv", "trajectories.png", "episode0.gif", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0


def test_onnxruntime_is_found_through_the_interpreter_outside_an_activated_venv(tmp_path):
    """No VIRTUAL_ENV, no python3 on PATH, not under the checkout: the console script and
    lcbc.verify find ONNX Runtime through the onnxruntime package of their own interpreter
    (as lcbc.Monitor does)."""
    env = {"HOME": os.environ.get("HOME", str(tmp_path)), "PATH": str(tmp_path / "empty")}
    r = subprocess.run([console_script(), "verify", "--env", "pendulum", "--grid", "3x3", "--json"],
                       capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr
    assert json.loads(r.stdout)["grid"]["cells"] == 9
    code = "import lcbc; print(lcbc.verify('pendulum', grid=[3, 3])['grid']['cells'])"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "9"
