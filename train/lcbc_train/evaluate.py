"""Held-out evaluation of the world model against the copy-last baseline.

On windows of never-trained-on episodes: the k-step latent MSE of the model's
autoregressive rollout (k = 1..horizon) and of the baseline that copies the last
observed latent, their ratio, and the next-proprioception RMSE against the
spread of the proprioception (angles compared on the circle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .config import RunConfig
from .data import WindowSampler, encode_episodes
from .dynamics import LatentDynamics, wrap_angle
from .runs import Timer, environment, load_checkpoint, seed_everything, setup_torch, stage_dir, write_json


@torch.no_grad()
def rollout(model: LatentDynamics, tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor,
            horizon: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Autoregressive predictions of frames H..H+horizon-1 of each window."""
    h = model.history
    hz, ha, hp = tokens[:, :h], actions, proprio[:, :h]
    zs, ps = [], []
    for k in range(horizon):
        z1, p1 = model(hz, ha[:, k:k + h], hp)
        zs.append(z1)
        ps.append(p1)
        hz = torch.cat([hz[:, 1:], z1[:, None]], dim=1)
        hp = torch.cat([hp[:, 1:], p1[:, None]], dim=1)
    return zs, ps


@torch.no_grad()
def evaluate_model(model: LatentDynamics, eps, horizon: int, n_windows: int,
                   device: torch.device, batch: int = 256, windows: str = "all") -> dict:
    model.eval()
    h = model.history
    sampler = WindowSampler(eps, h + horizon, seed=0, windows=windows)
    idx = sampler.fixed(n_windows)
    periodic = model.cfg.proprio_periodic
    se_model = np.zeros(horizon)
    se_copy = np.zeros(horizon)
    pe_model = np.zeros(horizon)
    pe_copy = np.zeros(horizon)
    count = 0
    for i in range(0, len(idx), batch):
        z, a, p = (t.to(device) for t in sampler.index(idx[i:i + batch]))
        zs, ps = rollout(model, z, a, p, horizon)
        last_z, last_p = z[:, h - 1], p[:, h - 1]
        for k in range(horizon):
            tz, tp = z[:, h + k], p[:, h + k]
            se_model[k] += float(((zs[k] - tz) ** 2).mean(dim=(1, 2)).sum())
            se_copy[k] += float(((last_z - tz) ** 2).mean(dim=(1, 2)).sum())
            dm, dc = ps[k] - tp, last_p - tp
            if periodic:
                dm, dc = wrap_angle(dm), wrap_angle(dc)
            pe_model[k] += float((dm ** 2).mean(dim=1).sum())
            pe_copy[k] += float((dc ** 2).mean(dim=1).sum())
        count += z.shape[0]
    mse, base = se_model / count, se_copy / count
    prmse, pbase = np.sqrt(pe_model / count), np.sqrt(pe_copy / count)
    p_all = eps.proprio.double()
    # spread of the proprioception on the held-out episodes (angles: of the
    # wrapped values, which is about 1.8 rad for a uniform heading)
    p_std = float(eps.proprio.double().std())
    out = {
        "windows": int(count), "window_filter": windows, "windows_available": int(sampler.count),
        "windows_total": int(sampler.total), "episodes": int(len(eps)),
        "latent_mse": {f"{k + 1}_step": float(mse[k]) for k in range(horizon)},
        "copy_last_mse": {f"{k + 1}_step": float(base[k]) for k in range(horizon)},
        "ratio_to_copy": {f"{k + 1}_step": float(mse[k] / base[k]) for k in range(horizon)},
        "proprio_rmse": {f"{k + 1}_step": float(prmse[k]) for k in range(horizon)},
        "proprio_copy_rmse": {f"{k + 1}_step": float(pbase[k]) for k in range(horizon)},
        "proprio_std": p_std,
        "proprio_rmse_over_std": float(prmse[0] / p_std),
    }
    k = min(3, horizon)
    out["targets"] = {
        "one_step_ratio_le_0.5": out["ratio_to_copy"]["1_step"] <= 0.5,
        f"{k}_step_ratio_le_0.5": out["ratio_to_copy"][f"{k}_step"] <= 0.5,
        "proprio_rmse_le_0.1_std": out["proprio_rmse_over_std"] <= 0.1,
    }
    return out


def load_dynamics(run: str | Path, path: str | Path | None = None) -> LatentDynamics:
    """The run's trained d (``<run>/dynamics/dynamics.safetensors``, or ``path``)."""
    from .config import DynamicsConfig
    state, meta = load_checkpoint(Path(path) if path else Path(run) / "dynamics" / "dynamics.safetensors")
    dims = meta["dims"]
    model = LatentDynamics(DynamicsConfig.from_dict(meta["model"]), dims["num_tokens"], dims["token_dim"],
                           dims["action_dim"], dims["proprio_dim"], dims["action_low"], dims["action_high"])
    model.load_state_dict(state)
    return model.eval()


def save_dynamics(run: str | Path, model: LatentDynamics, path: str | Path) -> None:
    """``model``'s weights at ``path``, with the run's d checkpoint header (config, dims)."""
    from .runs import save_checkpoint
    _, meta = load_checkpoint(Path(run) / "dynamics" / "dynamics.safetensors")
    save_checkpoint(Path(path), model, meta)


def evaluate_run(cfg: RunConfig, run: str | Path, log=print) -> dict:
    """Stage ``evaluate``: re-render and re-encode the held-out episodes only
    and score the stored dynamics; writes ``<run>/evaluate/metrics.json``."""
    from .pretrain_encoder import load_encoder
    out = stage_dir(run, "evaluate")
    device = setup_torch(cfg)
    seed_everything(cfg.seed)
    timer = Timer()
    enc = load_encoder(run).to(device)
    model = load_dynamics(run).to(device)
    dc = cfg.dynamics.data
    held = encode_episodes(dc, enc, device, start=dc.episodes - dc.val_episodes())
    metrics = evaluate_model(model, held, cfg.dynamics.horizon, cfg.dynamics.eval_windows, device,
                             windows=dc.windows)
    metrics.update({"seconds": timer(), "environment": environment()})
    write_json(out / "config.json", cfg.to_dict())
    write_json(out / "metrics.json", metrics)
    log(summary(metrics))
    return metrics


def summary(m: dict) -> str:
    r, lm, cm = m["ratio_to_copy"], m["latent_mse"], m["copy_last_mse"]
    lines = [f"held-out ({m['windows']} windows of {m['episodes']} episodes):"]
    for k in r:
        lines.append(f"  {k}: latent mse {lm[k]:.4g} vs copy-last {cm[k]:.4g} (ratio {r[k]:.3f}); "
                     f"proprio rmse {m['proprio_rmse'][k]:.4g} (copy {m['proprio_copy_rmse'][k]:.4g})")
    lines.append(f"  proprio spread {m['proprio_std']:.4g}; 1-step rmse/spread {m['proprio_rmse_over_std']:.4f}")
    return "\n".join(lines)
