"""The latent transition model d (paper §III-A, after DINO-WM).

``d(z_{t-H+1..t}, a_{t-H+1..t}, p_{t-H+1..t}) -> (z_{t+1}, p_{t+1})``: a
transformer over the patch tokens of H frames. Every token of frame i is
concatenated with the embedding of the action applied at frame i and of the
proprioception at frame i, then projected to the model width; a learned
per-token position and per-frame embedding are added (with ``token_velocity``
each token also carries its change since the previous frame). The attention
mask is frame-block causal: a token of frame i attends to every token of frames <= i, so
the output block of frame i predicts frame i + 1 from frames <= i (this gives H
teacher-forced targets per pass in training; the exported model returns the last
block's prediction).

Prediction is residual and normalised: ``z_{t+1} = z_t + s_z * head(x)`` with
``s_z`` the per-dimension spread of one-step latent changes, and likewise for p;
with ``proprio_periodic`` (Dubins' heading) p is embedded as (sin p, cos p) and
the prediction is wrapped to [-pi, pi). All statistics are buffers, so the
exported ONNX graph contains them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import DynamicsConfig
from .encoder.common import Block, init_weights


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Wrap to [-pi, pi) with floor (exports to plain ONNX ops)."""
    two_pi = 2.0 * math.pi
    return x - two_pi * torch.floor((x + math.pi) / two_pi)


def frame_causal_mask(frames: int, tokens: int) -> torch.Tensor:
    """Additive ``[F*T, F*T]`` mask: 0 where frame(query) >= frame(key), else -1e9."""
    f = torch.arange(frames).repeat_interleave(tokens)
    allowed = f[:, None] >= f[None, :]
    return torch.where(allowed, 0.0, -1e9).float()


class LatentDynamics(nn.Module):
    """Transformer world model over ``[N,H,T,D]`` tokens (see module doc)."""

    def __init__(self, cfg: DynamicsConfig, num_tokens: int, token_dim: int, action_dim: int,
                 proprio_dim: int, action_low: list[float], action_high: list[float]) -> None:
        super().__init__()
        self.cfg = cfg
        self.history, self.num_tokens, self.token_dim = cfg.history, num_tokens, token_dim
        self.action_dim, self.proprio_dim = action_dim, proprio_dim
        w = cfg.width
        lo = torch.tensor(action_low, dtype=torch.float32)
        hi = torch.tensor(action_high, dtype=torch.float32)
        # Normalisation statistics (set from training data by set_stats; saved).
        self.register_buffer("action_center", (hi + lo) / 2)
        self.register_buffer("action_half", (hi - lo) / 2)
        self.register_buffer("token_mean", torch.zeros(token_dim))
        self.register_buffer("token_std", torch.ones(token_dim))
        self.register_buffer("token_delta_std", torch.ones(token_dim))
        self.register_buffer("proprio_mean", torch.zeros(proprio_dim))
        self.register_buffer("proprio_std", torch.ones(proprio_dim))
        self.register_buffer("proprio_delta_std", torch.ones(proprio_dim))
        self.register_buffer("mask", frame_causal_mask(cfg.history, num_tokens), persistent=False)
        p_in = 2 * proprio_dim if cfg.proprio_periodic else proprio_dim
        self.action_embed = nn.Linear(action_dim, cfg.action_embed)
        self.proprio_embed = nn.Linear(p_in, cfg.proprio_embed)
        z_in = 2 * token_dim if cfg.token_velocity else token_dim
        self.token_in = nn.Linear(z_in + cfg.action_embed + cfg.proprio_embed, w)
        self.pos_embed = nn.Parameter(torch.randn(1, 1, num_tokens, w) * 0.02)
        self.frame_embed = nn.Parameter(torch.randn(1, cfg.history, 1, w) * 0.02)
        self.blocks = nn.ModuleList(Block(w, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(w)
        self.token_head = nn.Linear(w, token_dim)
        self.proprio_head = nn.Sequential(nn.Linear(w, w), nn.GELU(), nn.Linear(w, proprio_dim))
        init_weights(self)
        nn.init.zeros_(self.token_head.weight)
        nn.init.zeros_(self.proprio_head[2].weight)

    @torch.no_grad()
    def set_stats(self, stats: dict[str, torch.Tensor]) -> None:
        for k, v in stats.items():
            getattr(self, k).copy_(v.to(getattr(self, k)))

    def _embed_proprio(self, p: torch.Tensor) -> torch.Tensor:
        if self.cfg.proprio_periodic:
            return torch.cat([torch.sin(p), torch.cos(p)], dim=-1)
        return (p - self.proprio_mean) / self.proprio_std

    def _embed(self, tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor,
               first: int = 0) -> torch.Tensor:
        """The blocks' input ``[N,h*T,W]``: tokens joined with their frame's action and
        proprio embeddings, projected, plus position and frame embeddings (the frames are
        the history's frames ``first..first+h``)."""
        n, h, t, d = tokens.shape
        z = (tokens - self.token_mean) / self.token_std
        if self.cfg.token_velocity:
            dz = (tokens[:, 1:] - tokens[:, :-1]) / self.token_delta_std
            dz = torch.cat([torch.zeros_like(tokens[:, :1]), dz], dim=1)
            z = torch.cat([z, dz], dim=-1)
        a = self.action_embed((actions - self.action_center) / self.action_half)
        p = self.proprio_embed(self._embed_proprio(proprio))
        ap = torch.cat([a, p], dim=-1)[:, :, None, :].expand(-1, -1, t, -1)
        x = self.token_in(torch.cat([z, ap], dim=-1))
        x = x + self.pos_embed + self.frame_embed[:, first:first + h]
        return x.reshape(n, h * t, -1)

    def _predict(self, x: torch.Tensor, tokens: torch.Tensor,
                 proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Heads on normalised block outputs ``x [...,T,W]`` of the frames ``tokens
        [...,T,D]``, ``proprio [...,P]``: the residual next tokens and proprio."""
        next_tokens = tokens + self.token_delta_std * self.token_head(x)
        next_proprio = proprio + self.proprio_delta_std * self.proprio_head(x.mean(dim=-2))
        if self.cfg.proprio_periodic:
            next_proprio = wrap_angle(next_proprio)
        return next_tokens, next_proprio

    def forward_all(self, tokens: torch.Tensor, actions: torch.Tensor,
                    proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictions of every block: frame i's block predicts frame i + 1.

        tokens ``[N,h,T,D]``, actions ``[N,h,A]``, proprio ``[N,h,P]`` with
        h <= H -> (``[N,h,T,D]``, ``[N,h,P]``).
        """
        n, h, t, _ = tokens.shape
        x = self._embed(tokens, actions, proprio)
        mask = self.mask[: h * t, : h * t]
        for blk in self.blocks:
            x = blk(x, mask)
        return self._predict(self.norm(x).reshape(n, h, t, -1), tokens, proprio)

    def forward(self, tokens: torch.Tensor, actions: torch.Tensor,
                proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ONNX signature: ``[N,H,T,D]``, ``[N,H,A]``, ``[N,H,P]`` ->
        ``next_tokens [N,T,D]``, ``next_proprio [N,P]`` (the last block).

        In torch this is ``forward_all(...)[:, -1]``, every block over every frame: the
        path training and evaluation use. Under ``torch.onnx.export`` it is
        :meth:`next_step`, so the exported graph does only the work its output needs.
        """
        if torch.onnx.is_in_onnx_export():
            return self.next_step(tokens, actions, proprio)
        nt, np_ = self.forward_all(tokens, actions, proprio)
        return nt[:, -1], np_[:, -1]

    def next_step(self, tokens: torch.Tensor, actions: torch.Tensor,
                  proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward`'s numbers with less work (for inference and the export):
        attention is computed frame block by frame block (the queries of frame i against
        the keys of frames <= i, no additive mask and none of the masked work), the last
        transformer block computes only the last frame's rows (every frame still gives keys
        and values) and the heads run on that frame only. The same arithmetic row by row,
        so it agrees with ``forward`` to float rounding; whether to the bit depends on the
        kernels. For the shipped bundles' shapes the exported graph gives the same bits as
        the full one (in onnxruntime, at batch 1, 21 and 666) and is 1.3-1.6x faster on
        the filter's 21-candidate batch.
        """
        t = tokens.shape[2]
        x = self._embed(tokens, actions, proprio)
        for blk in self.blocks[:-1]:
            x = blk(x, frame_tokens=t)
        x = self.blocks[-1](x, None, last=t)
        return self._predict(self.norm(x), tokens[:, -1], proprio[:, -1])

    # ---- the context/candidate split (docs/bundle.md, format version 2) ----

    def split_check(self) -> None:
        """The split needs H >= 2 and no ``token_velocity`` (the last frame's input must not
        depend on the frame before it)."""
        if self.history < 2 or self.cfg.token_velocity:
            raise ValueError(f"the context/candidate split needs history >= 2 and token_velocity off "
                             f"(history {self.history}, token_velocity {self.cfg.token_velocity})")

    def _embed_frames(self, tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor,
                      first: int, frames: int) -> torch.Tensor:
        """:meth:`_embed` of ``frames`` frames (the history's ``first..first+frames``) with every
        dim but the batch a Python constant (see :class:`Attention`'s split methods)."""
        t, w = self.num_tokens, self.cfg.width
        z = (tokens - self.token_mean) / self.token_std
        a = self.action_embed((actions - self.action_center) / self.action_half)
        p = self.proprio_embed(self._embed_proprio(proprio))
        ap = torch.cat([a, p], dim=-1)[:, :, None, :].expand(-1, -1, t, -1)
        x = self.token_in(torch.cat([z, ap], dim=-1))
        x = x + self.pos_embed + self.frame_embed[:, first:first + frames]
        return x.reshape(-1, frames * t, w)

    def context(self, tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """The cache of the first H-1 frames: ``tokens [N,H-1,T,D]``, ``actions [N,H-1,A]``,
        ``proprio [N,H-1,P]`` -> every block's keys and values of those frames,
        ``[N,depth,2,heads,(H-1)*T,W/heads]``. Under the frame-block causal mask these frames
        never see the last one, so they are the same whatever the candidate action is."""
        self.split_check()
        t, c = self.num_tokens, self.history - 1
        x = self._embed_frames(tokens, actions, proprio, 0, c)
        caches = []
        for blk in self.blocks[:-1]:
            x, kv = blk.context(x, c * t, t)
            caches.append(kv)
        # the last block: only its keys and values (no query of these frames is used)
        blk = self.blocks[-1]
        caches.append(blk.attn.kv(blk.norm1(x), c * t))
        return torch.stack(caches, dim=1)

    def step(self, cache: torch.Tensor, tokens: torch.Tensor, actions: torch.Tensor,
             proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The last frame given the cache: ``cache`` from :meth:`context`, ``tokens [N,T,D]``,
        ``actions [N,A]`` (the candidate), ``proprio [N,P]`` -> ``next_tokens [N,T,D]``,
        ``next_proprio [N,P]``: :meth:`next_step`'s numbers, to float rounding."""
        self.split_check()
        h, t = self.history, self.num_tokens
        x = self._embed_frames(tokens[:, None], actions[:, None], proprio[:, None], h - 1, 1)
        for i, blk in enumerate(self.blocks):
            x = blk.step(x, cache[:, i], t)
        return self._predict(self.norm(x), tokens, proprio)


class DynamicsContext(nn.Module):
    """The exported context model (``dynamics_context.onnx``): :meth:`LatentDynamics.context`."""

    def __init__(self, model: LatentDynamics) -> None:
        super().__init__()
        model.split_check()
        self.model = model

    def forward(self, tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.model.context(tokens, actions, proprio)


class DynamicsStep(nn.Module):
    """The exported candidate model (``dynamics_step.onnx``): :meth:`LatentDynamics.step`."""

    def __init__(self, model: LatentDynamics) -> None:
        super().__init__()
        model.split_check()
        self.model = model

    def forward(self, cache: torch.Tensor, tokens: torch.Tensor, actions: torch.Tensor,
                proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model.step(cache, tokens, actions, proprio)
