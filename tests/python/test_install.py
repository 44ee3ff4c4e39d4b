"""What the wheel declares and what the set-up installs: ONNX Runtime is a
dependency of the wheel (a range lcbc-core's loader accepts), torch is not, and
the main job's pins (requirements-runtime.txt) are a subset of the test pins."""

import importlib.metadata
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ORT_SPEC = "onnxruntime>=1.31,<2"  # ort's api-31: ONNX Runtime 1.31 or newer (crates/lcbc-core/src/runtime.rs tests)


def pins(name: str) -> dict[str, str]:
    out = {}
    for line in (ROOT / name).read_text().splitlines():
        line = line.split("#")[0].strip()
        if line and not line.startswith("-r"):
            pkg, _, version = line.partition("==")
            out[pkg.lower()] = version
    return out


def version_tuple(v: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", v)[:3])


def test_pyproject_declares_onnxruntime_and_no_torch():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"]
    assert ORT_SPEC in deps
    assert any(d.startswith("numpy") for d in deps)
    assert not any(d.startswith(("torch", "gymnasium")) for d in deps)
    assert project["optional-dependencies"]["gym"] == ["gymnasium>=1.0"]


def test_the_installed_wheel_declares_it_too():
    requires = importlib.metadata.requires("lcbc") or []
    assert any(r.replace(" ", "").startswith(ORT_SPEC) for r in requires), requires
    assert not any(r.startswith("torch") for r in requires), requires


def test_the_installed_onnxruntime_is_in_the_range():
    v = version_tuple(importlib.metadata.version("onnxruntime"))
    assert (1, 31) <= v[:2] and v[0] < 2, v


def test_the_main_jobs_pins_are_light_and_within_the_declared_ranges():
    runtime = pins("requirements-runtime.txt")
    assert set(runtime) == {"maturin", "numpy", "onnxruntime"}
    assert (1, 31) <= version_tuple(runtime["onnxruntime"])[:2] and version_tuple(runtime["onnxruntime"])[0] < 2
    dev_text = (ROOT / "requirements-dev.txt").read_text()
    assert "-r requirements-runtime.txt" in dev_text
    dev = pins("requirements-dev.txt")
    assert "mypy" in dev and "torch" not in dev and not set(runtime) & set(dev)
    train = pins("requirements-train.txt")
    assert "torch" in train
    # one version of each package across the files
    for pkg, version in train.items():
        assert runtime.get(pkg, version) == version and dev.get(pkg, version) == version, pkg


def test_demo_sets_up_the_runtime_only_and_test_sets_up_everything():
    demo = (ROOT / "scripts" / "demo.sh").read_text()
    test = (ROOT / "scripts" / "test.sh").read_text()
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    assert "scripts/setup.sh --runtime" in demo
    assert re.search(r"^scripts/setup\.sh$", test, re.M)
    runtime_branch = setup.split("elif ! stamped")[1].split("fi\n")[0]
    assert "requirements-runtime.txt" in runtime_branch and "train" not in runtime_branch
