"""Run directories, seeding, metrics and safetensors checkpoints.

A run directory holds one folder per stage (``encoder/``, ``dynamics/``,
``evaluate/``, ``export/``), each with ``config.json`` and ``metrics.json``;
checkpoints are safetensors (never pickles) with the config in their metadata.
"""

from __future__ import annotations

import json
import os
import platform
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from safetensors import safe_open



def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class DeviceUnavailable(ValueError):
    """A ``cuda`` request where torch sees no CUDA device (``lcbc-train``: exit code 2)."""


def cuda_missing() -> str | None:
    """Why ``--device cuda`` cannot run here (one line), or None when torch sees a CUDA device."""
    if torch.cuda.is_available():
        return None
    build = (f"torch {torch.__version__} is built with CUDA {torch.version.cuda} but"
             if torch.version.cuda else f"torch {torch.__version__} is a CPU-only build and")
    return (f"--device cuda: {build} sees no CUDA device (torch.cuda.is_available() is False); "
            "use --device cpu or auto")


def resolve_device(name: str) -> torch.device:
    """``cpu``, ``cuda`` or ``auto`` (CUDA when present) -> the device; ``cuda`` without one
    raises :class:`DeviceUnavailable`."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda":
        why = cuda_missing()
        if why:
            raise DeviceUnavailable(why)
    return torch.device(name)


def setup_torch(cfg: Any) -> torch.device:
    """Threads and device of ``cfg`` (a ``RunConfig`` or a ``SafetyConfig``: its ``threads`` and
    ``device``); deterministic algorithms where possible."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    return resolve_device(cfg.device)


def stage_dir(run: str | Path, stage: str) -> Path:
    d = Path(run) / stage
    d.mkdir(parents=True, exist_ok=True)
    return d


def environment() -> dict[str, Any]:
    return {"torch": torch.__version__, "numpy": np.__version__, "python": platform.python_version(),
            "threads": torch.get_num_threads(), "cuda": torch.cuda.is_available(),
            "host_cpus": os.cpu_count(), "load_average": list(os.getloadavg())}


def write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n")
    tmp.replace(path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, (np.ndarray, torch.Tensor)):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text())


def save_checkpoint(path: Path, module: torch.nn.Module, meta: dict[str, Any]) -> None:
    """The module's persistent state as safetensors; ``meta`` (JSON) in the header."""
    state = {k: v.detach().to("cpu").contiguous() for k, v in module.state_dict().items()}
    save_file(state, str(path), metadata={"lcbc": json.dumps(meta, sort_keys=True, default=_jsonable)})


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    if not Path(path).is_file():
        raise FileNotFoundError(f"no checkpoint at {str(path)!r} (run the previous stage first)")
    with safe_open(str(path), framework="pt") as f:
        meta = json.loads((f.metadata() or {}).get("lcbc", "{}"))
    return load_file(str(path)), meta


class Timer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.t0


def lr_at(step: int, total: int, peak: float, warmup: int) -> float:
    """Linear warm-up then cosine decay to 5 % of the peak."""
    if warmup and step < warmup:
        return peak * (step + 1) / warmup
    frac = (step - warmup) / max(1, total - warmup)
    return peak * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(1.0, frac))))
