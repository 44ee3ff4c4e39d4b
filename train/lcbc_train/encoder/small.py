"""The ``small`` encoder: a compact ViT pretrained in-project by masked
auto-encoding (MAE) on frames rendered by ``lcbc``, then frozen.

Sized for the CPU: at 64 px with 16-px patches it yields 16 tokens of dim 64
from 3 blocks (about 5 MFLOP per frame), because it runs inside every monitor
step and every verify cell. The MAE decoder exists only during pretraining.
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import SmallEncoderConfig
from .common import Block, frames_to_float, init_weights, sincos_2d


class SmallViT(nn.Module):
    """uint8 frames ``[N,S,S,3]`` -> patch tokens ``[N,(S/p)^2,D]``."""

    kind = "small"

    def __init__(self, cfg: SmallEncoderConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.frame_size = cfg.frame_size
        self.grid = cfg.frame_size // cfg.patch
        self.num_tokens = self.grid ** 2
        self.dim = cfg.dim
        self.register_buffer("pixel_mean", torch.full((3,), 0.5), persistent=False)
        self.register_buffer("pixel_std", torch.full((3,), 0.25), persistent=False)
        self.patch_embed = nn.Conv2d(3, cfg.dim, kernel_size=cfg.patch, stride=cfg.patch)
        self.register_buffer("pos_embed", sincos_2d(self.grid, cfg.dim)[None], persistent=False)
        self.blocks = nn.ModuleList(Block(cfg.dim, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.dim)
        init_weights(self)
        w = self.patch_embed.weight.data
        nn.init.xavier_uniform_(w.view(w.shape[0], -1))

    def embed(self, frames: torch.Tensor) -> torch.Tensor:
        """Patch embedding plus position: ``[N,T,D]`` before the blocks."""
        x = frames_to_float(frames, self.pixel_mean, self.pixel_std)
        x = self.patch_embed(x).flatten(2).transpose(1, 2)
        return x + self.pos_embed

    def encode_tokens(self, x: torch.Tensor) -> torch.Tensor:
        for blk in self.blocks:
            x = blk(x)
        return self.norm(x)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.encode_tokens(self.embed(frames))


class MaskedAutoencoder(nn.Module):
    """MAE around a :class:`SmallViT` (He et al. 2022): encode a random 25 %
    of the patches, reconstruct the pixels of the hidden ones."""

    def __init__(self, encoder: SmallViT, decoder_dim: int, decoder_depth: int,
                 heads: int = 4) -> None:
        super().__init__()
        self.encoder = encoder
        d = encoder.dim
        p = encoder.cfg.patch
        self.patch = p
        self.decoder_embed = nn.Linear(d, decoder_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, decoder_dim))
        self.register_buffer("decoder_pos", sincos_2d(encoder.grid, decoder_dim)[None], persistent=False)
        self.decoder_blocks = nn.ModuleList(Block(decoder_dim, heads, 2.0) for _ in range(decoder_depth))
        self.decoder_norm = nn.LayerNorm(decoder_dim)
        self.decoder_pred = nn.Linear(decoder_dim, p * p * 3)
        init_weights(self.decoder_blocks)
        init_weights(self.decoder_pred)
        init_weights(self.decoder_embed)
        nn.init.normal_(self.mask_token, std=0.02)

    def patchify(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 ``[N,S,S,3]`` -> normalised pixels per patch ``[N,T,p*p*3]``."""
        enc = self.encoder
        x = (frames.to(torch.float32) / 255.0 - enc.pixel_mean) / enc.pixel_std
        n, s, _, c = x.shape
        g, p = enc.grid, self.patch
        x = x.reshape(n, g, p, g, p, c).permute(0, 1, 3, 2, 4, 5)
        return x.reshape(n, g * g, p * p * c)

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        """Every patch's pixels ``[N,T,p*p*3]`` from the tokens of the whole frame."""
        y = self.decoder_embed(tokens) + self.decoder_pos
        for blk in self.decoder_blocks:
            y = blk(y)
        return self.decoder_pred(self.decoder_norm(y))

    def forward(self, frames: torch.Tensor, mask_ratio: float,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (predicted pixels ``[N,T,p*p*3]``, mask ``[N,T]`` 1 = in the loss).

        ``mask_ratio = 0`` is a plain auto-encoder: nothing is hidden and every
        patch is in the loss (the mask is all ones)."""
        if mask_ratio == 0.0:
            pred = self.decode(self.encoder(frames))
            return pred, torch.ones(pred.shape[:2], device=pred.device)
        enc = self.encoder
        x = enc.embed(frames)
        n, t, d = x.shape
        keep = max(1, int(round(t * (1.0 - mask_ratio))))
        noise = torch.rand(n, t, device=x.device, generator=generator)
        order = noise.argsort(dim=1)
        restore = order.argsort(dim=1)
        kept = order[:, :keep]
        x = torch.gather(x, 1, kept[..., None].expand(-1, -1, d))
        x = enc.encode_tokens(x)
        y = self.decoder_embed(x)
        y = torch.cat([y, self.mask_token.expand(n, t - keep, -1)], dim=1)
        y = torch.gather(y, 1, restore[..., None].expand(-1, -1, y.shape[-1]))
        y = y + self.decoder_pos
        for blk in self.decoder_blocks:
            y = blk(y)
        pred = self.decoder_pred(self.decoder_norm(y))
        mask = torch.ones(n, t, device=x.device)
        mask[:, :keep] = 0
        mask = torch.gather(mask, 1, restore)
        return pred, mask
