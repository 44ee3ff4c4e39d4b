"""Stage 1: the frozen encoder.

``small``: masked auto-encoding (or, with ``mask_ratio = 0``, plain
auto-encoding) on random-action frames rendered by ``lcbc``
(a different seed than the world-model data), then frozen. ``dinov2``: the
local ViT-S/14 weights are loaded, the position table resampled to the input
grid, and the result stored in the same checkpoint format (no training).
Writes ``<run>/encoder/{encoder.safetensors, config.json, metrics.json}``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

import lcbc

from .config import EncoderConfig, RunConfig
from .data import encode_frames, linear_probe, pretrain_frames, state_features
from .encoder import MaskedAutoencoder, SmallViT, build_encoder, freeze
from .losses import mae_loss
from .probe import resolution_probe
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
        frames, states = pretrain_frames(pc.data, with_states=True)
        n_val = max(1, len(frames) // 10)
        train, val = frames[:-n_val], frames[-n_val:]
        feats = state_features(pc.data.env, states[:-n_val])
        feats = torch.from_numpy((feats - feats.mean(0)) / (feats.std(0) + 1e-6)).to(device)
        # the probe reads frames of states in D only (outside, a Dubins frame shows an empty arena)
        in_d = torch.from_numpy(np.asarray(lcbc.contains(pc.data.env, "D", states[:-n_val]), dtype=bool)).to(device)
        bg = torch.from_numpy(_background(frames).astype(np.int16))
        enc = SmallViT(cfg.encoder.small)
        mae = MaskedAutoencoder(enc, pc.decoder_dim, pc.decoder_depth).to(device)
        params = list(mae.parameters())
        if pc.probe_weight > 0:  # created only when used: the torch seed stream stays the one without it
            probe = torch.nn.Linear(enc.num_tokens * cfg.encoder.small.dim, feats.shape[1]).to(device)
            params += list(probe.parameters())
        opt = torch.optim.AdamW(params, lr=pc.lr, weight_decay=pc.weight_decay, betas=(0.9, 0.95))
        rng = np.random.default_rng(cfg.seed)
        gen = torch.Generator(device=device).manual_seed(cfg.seed)
        p = cfg.encoder.small.patch

        def loss_on(batch: np.ndarray, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None]:
            """The reconstruction loss, and the whole frame's tokens when it computed them."""
            x = torch.from_numpy(batch).to(device)
            tokens = None
            if pc.mask_ratio == 0.0:  # a plain auto-encoder: every patch seen and reconstructed
                tokens = enc(x)
                pred = mae.decode(tokens)
                mask = torch.ones(pred.shape[:2], device=device)
            else:
                pred, mask = mae(x, pc.mask_ratio, generator)
            target = mae.patchify(x)
            fg = (x.to(torch.int16) - bg.to(device)).abs().amax(dim=-1) > 8  # [N,S,S]
            n, g = fg.shape[0], enc.grid
            fg = fg.reshape(n, g, p, g, p).permute(0, 1, 3, 2, 4).reshape(n, g * g, p * p)
            fg = fg.repeat_interleave(3, dim=-1)
            return mae_loss(pred, target, mask, fg, pc.foreground_weight), tokens

        history = []
        mae.train()
        for step in range(pc.steps):
            for group in opt.param_groups:
                group["lr"] = lr_at(step, pc.steps, pc.lr, pc.warmup_steps)
            idx = rng.integers(0, len(train), size=pc.batch_size)
            batch = train[idx]
            loss, tokens = loss_on(batch, gen)
            if pc.probe_weight > 0:
                if tokens is None:
                    tokens = enc(torch.from_numpy(batch).to(device))
                z = tokens.reshape(len(idx), -1)
                ti = torch.from_numpy(idx)
                w = in_d[ti].float()[:, None]
                err = ((probe(z) - feats[ti]) ** 2 * w).sum() / (w.sum() * feats.shape[1]).clamp_min(1.0)
                loss = loss + pc.probe_weight * err
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if step % pc.log_every == 0 or step == pc.steps - 1:
                history.append({"step": step, "loss": float(loss.detach()), "seconds": timer()})
                log(f"pretrain-encoder step {step:5d}  mae {float(loss.detach()):.4f}  {timer():.0f}s")
        mae.eval()
        with torch.no_grad():
            vgen = torch.Generator(device=device).manual_seed(999)
            vals = [float(loss_on(val[i:i + 256], vgen)[0]) for i in range(0, len(val), 256)]
        enc = mae.encoder.to("cpu")
        # the probe: the state read linearly from the frozen tokens, fitted on training
        # frames and scored on the held-out ones (never the head trained above)
        k = min(len(train), 4000)
        with torch.no_grad():
            probe_metrics = linear_probe(encode_frames(enc, train[-k:], torch.device("cpu")).numpy(),
                                         states[:-n_val][-k:],
                                         encode_frames(enc, val, torch.device("cpu")).numpy(),
                                         states[-n_val:], pc.data.env)
        log(f"pretrain-encoder: linear probe on held-out frames {probe_metrics}")
        resolution = None
        if pc.probe_states > 0:
            held = pc.probe_states // 7
            resolution = resolution_probe(enc, pc.data.env, seed=cfg.seed, states=pc.probe_states, held_out=held,
                                          steps=pc.probe_steps, moves=min(1000, held), log=log)
        metrics = {"kind": "small", "trained": True,
                   "objective": ("masked auto-encoding" if pc.mask_ratio > 0 else "auto-encoding")
                   + (" + state probe" if pc.probe_weight > 0 else ""),
                   "probe": probe_metrics, "resolution_probe": resolution,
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
