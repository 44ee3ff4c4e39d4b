"""Stage 1: the frozen encoder.

``small``: masked auto-encoding on random-action frames rendered by ``lcbc``
(a different seed than the world-model data), then frozen. ``dinov2``: the
local ViT-S/14 weights are loaded, the position table resampled to the input
grid, and the result stored in the same checkpoint format (no training).
Writes ``<run>/encoder/{encoder.safetensors, config.json, metrics.json}``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .config import EncoderConfig, RunConfig
from .data import pretrain_frames
from .encoder import MaskedAutoencoder, SmallViT, build_encoder, freeze
from .losses import mae_loss
from .runs import (Timer, environment, load_checkpoint, lr_at, save_checkpoint, seed_everything,
                   setup_torch, stage_dir, write_json)


def _background(frames: np.ndarray) -> np.ndarray:
    """The most common colour (the background), ``uint8 [3]``."""
    sample = frames[:: max(1, len(frames) // 64)].reshape(-1, 3)
    colours, counts = np.unique(sample, axis=0, return_counts=True)
    return colours[counts.argmax()]


def pretrain_encoder(cfg: RunConfig, run: str | Path, log=print) -> dict:
    out = stage_dir(run, "encoder")
    device = setup_torch(cfg)
    seed_everything(cfg.seed)
    timer = Timer()
    write_json(out / "config.json", cfg.to_dict())
    if cfg.encoder.kind == "dinov2":
        enc = build_encoder(cfg.encoder)
        metrics = {"kind": "dinov2", "weights": cfg.encoder.dinov2.weights or "random (no file named)",
                   "trained": False, "seconds": timer(), "environment": environment()}
        if not cfg.encoder.dinov2.weights:
            log("warning: encoder.dinov2.weights is empty: using RANDOM weights (tests/benchmarks only)")
    else:
        pc = cfg.pretrain
        frames = pretrain_frames(pc.data)
        n_val = max(1, len(frames) // 10)
        train, val = frames[:-n_val], frames[-n_val:]
        bg = torch.from_numpy(_background(frames).astype(np.int16))
        enc = SmallViT(cfg.encoder.small)
        mae = MaskedAutoencoder(enc, pc.decoder_dim, pc.decoder_depth).to(device)
        opt = torch.optim.AdamW(mae.parameters(), lr=pc.lr, weight_decay=pc.weight_decay, betas=(0.9, 0.95))
        rng = np.random.default_rng(cfg.seed)
        gen = torch.Generator(device=device).manual_seed(cfg.seed)
        p = cfg.encoder.small.patch

        def loss_on(batch: np.ndarray, generator: torch.Generator) -> torch.Tensor:
            x = torch.from_numpy(batch).to(device)
            pred, mask = mae(x, pc.mask_ratio, generator)
            target = mae.patchify(x)
            fg = (x.to(torch.int16) - bg.to(device)).abs().amax(dim=-1) > 8  # [N,S,S]
            n, g = fg.shape[0], enc.grid
            fg = fg.reshape(n, g, p, g, p).permute(0, 1, 3, 2, 4).reshape(n, g * g, p * p)
            fg = fg.repeat_interleave(3, dim=-1)
            return mae_loss(pred, target, mask, fg, pc.foreground_weight)

        history = []
        mae.train()
        for step in range(pc.steps):
            for group in opt.param_groups:
                group["lr"] = lr_at(step, pc.steps, pc.lr, pc.warmup_steps)
            batch = train[rng.integers(0, len(train), size=pc.batch_size)]
            loss = loss_on(batch, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if step % pc.log_every == 0 or step == pc.steps - 1:
                history.append({"step": step, "loss": float(loss.detach()), "seconds": timer()})
                log(f"pretrain-encoder step {step:5d}  mae {float(loss.detach()):.4f}  {timer():.0f}s")
        mae.eval()
        with torch.no_grad():
            vgen = torch.Generator(device=device).manual_seed(999)
            vals = [float(loss_on(val[i:i + 256], vgen)) for i in range(0, len(val), 256)]
        enc = mae.encoder.to("cpu")
        metrics = {"kind": "small", "trained": True, "objective": "masked auto-encoding",
                   "frames": int(len(train)), "held_out_frames": int(n_val),
                   "final_loss": history[-1]["loss"], "held_out_loss": float(np.mean(vals)),
                   "history": history, "seconds": timer(), "environment": environment()}
    freeze(enc)
    save_checkpoint(out / "encoder.safetensors", enc, {"encoder": cfg.encoder.to_dict()})
    write_json(out / "metrics.json", metrics)
    log(f"pretrain-encoder: {metrics['kind']} encoder written to {out} in {timer():.1f}s")
    return metrics


def load_encoder(run: str | Path) -> torch.nn.Module:
    """The frozen encoder stored by :func:`pretrain_encoder` in ``run``."""
    state, meta = load_checkpoint(Path(run) / "encoder" / "encoder.safetensors")
    ecfg = EncoderConfig.from_dict(meta["encoder"])
    enc = build_encoder(ecfg, load_weights=False)
    enc.load_state_dict(state)
    return freeze(enc)
