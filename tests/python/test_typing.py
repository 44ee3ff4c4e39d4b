"""The public surface: ``lcbc.__all__`` is complete and documented, ``dir(lcbc)``
has no stray names, and ``mypy --strict`` accepts a user's script and the package."""

import importlib.util
import subprocess
import sys
import types
from pathlib import Path

import pytest

import lcbc

ROOT = Path(__file__).resolve().parents[2]
PUBLIC = {
    "Monitor", "LcbcError", "BundleError", "RuntimeLoadError", "InputError", "InferenceError", "ConfigError", "SamplingError",
    "simulate", "verify", "bundles", "step", "render", "Renderer", "contains", "sample", "reference_action",
    "proprio", "env_info", "generate", "EpisodeStream", "viable", "onnx_runtime_log", "verify_merge", "ENVS", "SETS", "envs",
    "__version__",
}


def test_all_lists_every_public_name_and_nothing_else():
    assert set(lcbc.__all__) == PUBLIC
    assert len(lcbc.__all__) == len(set(lcbc.__all__))
    for name in lcbc.__all__:
        assert hasattr(lcbc, name), name


def test_no_stray_names_in_dir():
    public = {n for n in dir(lcbc) if not n.startswith("_")}
    stray = public - set(lcbc.__all__)
    # submodules appear once imported (the console script imports lcbc.cli)
    stray = {n for n in stray if not isinstance(getattr(lcbc, n), types.ModuleType)}
    assert not stray, stray
    assert "annotations" not in dir(lcbc)


def test_public_names_are_documented():
    for name in lcbc.__all__:
        obj = getattr(lcbc, name)
        if isinstance(obj, (str, tuple)):
            continue
        assert (obj.__doc__ or "").strip(), name
    for name in lcbc.envs.__all__:
        assert (getattr(lcbc.envs, name).__doc__ or "").strip(), name


def test_errors_are_one_hierarchy():
    for cls in (lcbc.BundleError, lcbc.RuntimeLoadError, lcbc.InputError, lcbc.InferenceError, lcbc.ConfigError):
        assert issubclass(cls, lcbc.LcbcError) and issubclass(cls, Exception)


def mypy(*args: str) -> subprocess.CompletedProcess[str]:
    cache = ROOT / "target" / "mypy-cache"
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--cache-dir", str(cache), *args],
        capture_output=True, text=True, cwd=ROOT / "tests" / "python",
    )


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed")
def test_mypy_strict_accepts_a_user_script():
    out = mypy("typing_user_script.py")
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed")
def test_mypy_strict_accepts_the_package():
    # errors inside an installed package are hidden from a user's run; check the
    # modules a user imports directly (lcbc.cli is the console script's)
    out = mypy("-m", "lcbc", "-m", "lcbc.envs")
    assert out.returncode == 0, out.stdout + out.stderr
