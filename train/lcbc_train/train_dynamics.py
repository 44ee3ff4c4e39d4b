"""Stage 2: the latent transition model d on the frozen encoder's tokens.

Random-action episodes (paper: 1000 x 50 = 50 000 transitions) are rendered,
encoded once by the frozen encoder, split by episode, and d is trained on
:func:`lcbc_train.losses.world_model_loss` (eq. 7, teacher forcing + 3-step
rollout). The held-out evaluation (:mod:`lcbc_train.evaluate`) runs at the end.
Writes ``<run>/dynamics/{dynamics.safetensors, config.json, metrics.json}``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from .config import RunConfig
from .data import WindowSampler, encode_episodes, env_dims, split, statistics
from .dynamics import LatentDynamics
from .evaluate import evaluate_model, summary
from .losses import world_model_loss
from .pretrain_encoder import load_encoder
from .runs import (Timer, environment, lr_at, save_checkpoint, seed_everything, setup_torch,
                   stage_dir, write_json)


def train_dynamics(cfg: RunConfig, run: str | Path, log=print) -> dict:
    tc = cfg.dynamics
    out = stage_dir(run, "dynamics")
    write_json(out / "config.json", cfg.to_dict())
    device = setup_torch(cfg)
    seed_everything(cfg.seed)
    timer = Timer()
    enc = load_encoder(run).to(device)
    dtype = torch.float16 if cfg.encoder.kind == "dinov2" else torch.float32
    eps = encode_episodes(tc.data, enc, device, dtype=dtype)
    t_encode = timer()
    train, held = split(tc.data, eps)
    log(f"train-dynamics: encoded {eps.tokens.shape[0]} x {eps.tokens.shape[1]} frames "
        f"-> tokens {tuple(eps.tokens.shape[2:])} in {t_encode:.1f}s")
    dims = env_dims(cfg.env)
    dims.update({"num_tokens": enc.num_tokens, "token_dim": enc.dim})
    torch.manual_seed(cfg.seed)
    model = LatentDynamics(tc.model, enc.num_tokens, enc.dim, dims["action_dim"], dims["proprio_dim"],
                           dims["action_low"], dims["action_high"])
    model.set_stats(statistics(train, tc.model.proprio_periodic))
    model.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    sampler = WindowSampler(train, tc.model.history + tc.horizon, seed=cfg.seed, windows=tc.data.windows)
    log(f"train-dynamics: {sampler.count} of {sampler.total} training windows ({tc.data.windows})")
    history = []
    run_avg: dict[str, float] = {}
    model.train()
    t_train0 = timer()
    for step in range(tc.steps):
        for group in opt.param_groups:
            group["lr"] = lr_at(step, tc.steps, tc.lr, tc.warmup_steps)
        z, a, p = (t.to(device) for t in sampler.sample(tc.batch_size))
        loss, parts = world_model_loss(model, z, a, p, tc.horizon, tc.proprio_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        opt.step()
        for k, v in parts.items():
            run_avg[k] = v if k not in run_avg else 0.9 * run_avg[k] + 0.1 * v
        if step % tc.log_every == 0 or step == tc.steps - 1:
            history.append({"step": step, **{k: round(v, 6) for k, v in run_avg.items()}, "seconds": timer()})
            log(f"train-dynamics step {step:5d}  loss {run_avg['loss']:.4f}  latent {run_avg['latent']:.4f}  "
                f"proprio {run_avg['proprio']:.4f}  {timer():.0f}s")
    t_train = timer() - t_train0
    held_metrics = evaluate_model(model, held, tc.horizon, tc.eval_windows, device, windows=tc.data.windows)
    log(summary(held_metrics))
    model.to("cpu").eval()
    save_checkpoint(out / "dynamics.safetensors", model, {"model": tc.model.to_dict(), "dims": dims})
    metrics = {"held_out": held_metrics, "history": history,
               "train_episodes": len(train), "train_windows": int(sampler.count),
               "train_windows_total": int(sampler.total), "held_out_episodes": len(held),
               "transitions": int(len(eps) * tc.data.steps),
               "seconds": {"encode_data": t_encode, "train": t_train, "total": timer()},
               "parameters": int(sum(p.numel() for p in model.parameters())),
               "environment": environment()}
    write_json(out / "metrics.json", metrics)
    return metrics


