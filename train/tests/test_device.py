"""``--device cpu|cuda|auto`` on every subcommand: parsing, the configs' ``device`` field, the
one-line exit-2 error for a CUDA request without a GPU, and a tiny run with ``--device cpu``."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file

import lcbc
from lcbc_train import cli
from lcbc_train.config import DEVICES, RunConfig, SafetyConfig, apply_overrides, preset, safety_preset
from lcbc_train.runs import DeviceUnavailable, resolve_device, setup_torch
from test_barrier_policy import SAFE_TINY, WM_TINY

COMMANDS = (*cli.WORLD_MODEL_COMMANDS, *cli.SAFETY_COMMANDS)
NO_CUDA = not torch.cuda.is_available()


def test_every_subcommand_is_covered():
    # every registered subcommand (a new one must take --device too), except split-bundle and
    # encoder-graph: bundle tools with no configuration that only export and check ONNX on the CPU
    sub = next(a for a in cli.parser()._actions if a.dest == "command")
    assert set(sub.choices) - {"split-bundle", "encoder-graph"} == set(COMMANDS) and len(COMMANDS) == 13
    for tool in ("split-bundle", "encoder-graph"):
        with pytest.raises(SystemExit):
            cli.parser().parse_args([tool, "b", "--out", "o", "--device", "cuda"])


@pytest.mark.parametrize("command", COMMANDS)
def test_device_flag_parses_for_every_subcommand(command):
    assert cli.parser().parse_args([command]).device is None  # the config's own default
    assert cli.build_config(cli.parser().parse_args([command])).device == "auto"
    for device in DEVICES:
        args = cli.parser().parse_args([command, "--device", device])
        assert args.device == device
        assert cli.build_config(args).device == device
    with pytest.raises(SystemExit) as e:
        cli.parser().parse_args([command, "--device", "gpu"])
    assert e.value.code == 2


def test_device_field_validated_and_old_configs_load():
    for cls in (RunConfig, SafetyConfig):
        with pytest.raises(ValueError, match=rf"{cls.__name__}\.device"):
            cls(device="gpu")
    for env in ("pendulum", "dubins"):
        cfg = safety_preset(env)
        assert cfg.device == "auto"
        assert SafetyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
        old = cfg.to_dict()
        del old["device"]  # config.json / checkpoints / manifests written before the field
        assert SafetyConfig.from_dict(old) == cfg
    assert apply_overrides(safety_preset("pendulum"), ["device=cpu"]).device == "cpu"
    assert apply_overrides(preset("pendulum"), ["device=cpu"]).device == "cpu"


def test_config_prints_device(capsys):
    assert cli.main(["config", "--device", "cpu"]) == 0
    assert json.loads(capsys.readouterr().out)["device"] == "cpu"
    assert cli.main(["config", "--doc"]) == 0
    assert any(ln.startswith("device (str, default 'auto'): ") for ln in capsys.readouterr().out.splitlines())
    # the safety stages run on the run's device (their config is derived from it)
    assert cli.build_config(cli.parser().parse_args(["certify", "--device", "cpu"])).safety_config().device == "cpu"


def test_cpu_and_auto_resolve():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")


def _check_cuda_error(err: str, command: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # one line, no traceback
    assert lines[0].startswith(f"lcbc-train {command}: error: --device cuda: "), lines[0]
    assert "sees no CUDA device (torch.cuda.is_available() is False)" in lines[0]
    assert lines[0].endswith("use --device cpu or auto")


@pytest.mark.skipif(not NO_CUDA, reason="a CUDA device is present")
@pytest.mark.parametrize("command", COMMANDS)
def test_cuda_without_gpu_is_exit_2_and_one_line(command, tmp_path, capsys):
    run = tmp_path / "run"
    assert cli.main([command, "--device", "cuda", "--run", str(run)]) == 2
    out, err = capsys.readouterr()
    _check_cuda_error(err, command)
    assert out == "" and not run.exists()  # refused before any stage (or printing) starts


@pytest.mark.skipif(not NO_CUDA, reason="a CUDA device is present")
def test_cuda_without_gpu_from_the_command_line(tmp_path):
    # the real entry point: exit status 2, one stderr line; --set device=cuda is refused the same way
    for argv in (["barrier-policy", "--device", "cuda"], ["world-model", "--set", "device=cuda"]):
        p = subprocess.run([sys.executable, "-m", "lcbc_train.cli", *argv, "--run", str(tmp_path / "r")],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        _check_cuda_error(p.stderr, argv[0])
    assert not (tmp_path / "r").exists()


@pytest.mark.skipif(not NO_CUDA, reason="a CUDA device is present")
def test_cuda_without_gpu_raises_in_the_library():
    with pytest.raises(DeviceUnavailable, match="torch.cuda.is_available"):
        resolve_device("cuda")
    for cfg in (SafetyConfig(device="cuda"), RunConfig(device="cuda")):
        with pytest.raises(ValueError, match="--device cuda"):  # DeviceUnavailable is a ValueError
            setup_torch(cfg)


def _tiny_pendulum_run(root: Path, device: str) -> Path:
    run = root / "run"
    assert cli.main(["world-model", "--env", "pendulum", "--run", str(run), "--device", device, *WM_TINY]) == 0
    assert cli.main(["safety", "--env", "pendulum", "--run", str(run), "--device", device, *SAFE_TINY]) == 0
    return run


def _same_weights(a: Path, b: Path) -> bool:
    wa, wb = load_file(str(a)), load_file(str(b))
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_tiny_run_on_cpu(tmp_path):
    """World model and safety stages (barrier-policy, certify, bundle, evaluate-bundle) with --device cpu."""
    run = _tiny_pendulum_run(tmp_path, "cpu")
    for stage in ("safety", "certify"):
        assert json.loads((run / stage / "config.json").read_text())["device"] == "cpu"
        assert json.loads((run / stage / "metrics.json").read_text())["device"] == "cpu"  # where it ran
        with safe_open(str(run / stage / "barrier.safetensors"), "pt") as f:
            assert json.loads(f.metadata()["lcbc"])["config"]["device"] == "cpu"
    man = json.loads((run / "bundle" / "manifest.json").read_text())
    assert man["training"]["config"]["barrier_policy"]["device"] == "cpu"
    assert "evaluation" in man["training"]["metrics"]
    lcbc.Monitor(run / "bundle")  # hashes, signatures, parity
    if NO_CUDA:
        # auto is the CPU here: the same weights as --device cpu (the device is not in the numbers)
        other = tmp_path / "auto"
        for stage in ("encoder", "dynamics", "export"):
            shutil.copytree(run / stage, other / stage)
        assert cli.main(["barrier-policy", "--env", "pendulum", "--run", str(other), "--device", "auto",
                         *SAFE_TINY]) == 0
        for f in ("barrier.safetensors", "policy.safetensors"):
            assert _same_weights(run / "safety" / f, other / "safety" / f), f


@pytest.mark.skipif(NO_CUDA, reason="needs a CUDA device")
def test_tiny_run_on_cuda(tmp_path):
    """The same stages on the GPU: weights saved from CPU copies, the bundle loads and passes parity."""
    run = _tiny_pendulum_run(tmp_path, "cuda")
    for stage in ("safety", "certify"):
        for f in ("barrier.safetensors", "policy.safetensors"):
            w = load_file(str(run / stage / f))
            assert all(t.device.type == "cpu" and bool(torch.isfinite(t).all()) for t in w.values())
    lcbc.Monitor(run / "bundle")
