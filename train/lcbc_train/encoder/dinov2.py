"""The ``dinov2`` encoder: the paper's DINOv2 ViT-S/14 (Oquab et al.), frozen.

Weights come from a local file the user names (``.safetensors`` or a ``.pth``
state dict with the official key names, e.g. ``dinov2_vits14_pretrain.pth``);
nothing is ever downloaded. The official checkpoint's position embedding is for
518 px (37x37 patches + CLS). It is resampled once, in torch, at load time to the
fixed input grid (224 px -> 16x16) exactly as DINOv2's
``interpolate_pos_encoding`` does (bicubic, the 0.1 scale-factor offset,
optional anti-aliasing); the resampled table is a plain buffer, so the ONNX
graph has no interpolation and works at the fixed size only.

Output: the final-norm patch tokens (``x_norm_patchtokens``), ``[N,256,384]``.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from ..config import Dinov2Config
from .common import Block, frames_to_float

DIM, DEPTH, HEADS, PATCH, MLP_RATIO = 384, 12, 6, 14, 4.0
PRETRAIN_GRID = 37  # official checkpoints: 518 px / 14
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class PatchEmbed(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, DIM, kernel_size=PATCH, stride=PATCH)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


def resample_pos_embed(pos_embed: torch.Tensor, grid: int, antialias: bool, offset: float) -> torch.Tensor:
    """DINOv2's ``interpolate_pos_encoding`` for a square input of ``grid`` patches.

    ``pos_embed`` is ``[1, 1 + M*M, D]`` (CLS first); returns ``[1, 1 + grid^2, D]``.
    """
    n = pos_embed.shape[1] - 1
    m = int(math.isqrt(n))
    if m * m != n:
        raise ValueError(f"pos_embed: {n} patch positions is not a square grid")
    if m == grid:
        return pos_embed.clone()
    cls_pos = pos_embed[:, :1].float()
    patch_pos = pos_embed[:, 1:].float().reshape(1, m, m, -1).permute(0, 3, 1, 2)
    if offset:
        s = float(grid + offset) / m
        kwargs = {"scale_factor": (s, s)}
    else:
        kwargs = {"size": (grid, grid)}
    patch_pos = nn.functional.interpolate(patch_pos, mode="bicubic", antialias=antialias, **kwargs)
    if patch_pos.shape[-2:] != (grid, grid):
        raise ValueError(f"pos_embed: resampled to {tuple(patch_pos.shape[-2:])}, expected {(grid, grid)}")
    patch_pos = patch_pos.permute(0, 2, 3, 1).reshape(1, grid * grid, -1)
    return torch.cat([cls_pos, patch_pos], dim=1)


class DinoV2ViTS14(nn.Module):
    """uint8 frames ``[N,S,S,3]`` -> patch tokens ``[N,(S/14)^2,384]``.

    Parameter names equal the official ones (``cls_token``, ``pos_embed``,
    ``patch_embed.proj``, ``blocks.i.{norm1,attn.qkv,attn.proj,ls1.gamma,norm2,
    mlp.fc1,mlp.fc2,ls2.gamma}``, ``norm``); ``pos_embed`` here is the table
    already resampled to the input grid.
    """

    kind = "dinov2"

    def __init__(self, cfg: Dinov2Config) -> None:
        super().__init__()
        self.cfg = cfg
        self.frame_size = cfg.frame_size
        self.grid = cfg.frame_size // PATCH
        self.num_tokens = self.grid ** 2
        self.dim = DIM
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD), persistent=False)
        self.patch_embed = PatchEmbed()
        self.cls_token = nn.Parameter(torch.zeros(1, 1, DIM))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + self.num_tokens, DIM))
        self.blocks = nn.ModuleList(Block(DIM, HEADS, MLP_RATIO, layerscale=True, eps=1e-6)
                                    for _ in range(DEPTH))
        self.norm = nn.LayerNorm(DIM, eps=1e-6)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames_to_float(frames, self.pixel_mean, self.pixel_std)
        x = self.patch_embed(x)
        x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1), x], dim=1) + self.pos_embed
        for blk in self.blocks:
            x = blk(x)
        return self.norm(x)[:, 1:]

    def load_official(self, state: dict[str, torch.Tensor]) -> None:
        """Load an official ViT-S/14 state dict (pos_embed at any square grid)."""
        state = map_official_keys(state)
        pe = state.pop("pos_embed")
        state["pos_embed"] = resample_pos_embed(pe, self.grid, self.cfg.interpolate_antialias,
                                                self.cfg.interpolate_offset)
        own = self.state_dict()
        missing = sorted(set(own) - set(state))
        if missing:
            raise ValueError(f"dinov2 weights: missing {len(missing)} tensors, e.g. {missing[:3]}")
        for k, v in state.items():
            if tuple(v.shape) != tuple(own[k].shape):
                raise ValueError(f"dinov2 weights: {k} has shape {tuple(v.shape)}, "
                                 f"expected {tuple(own[k].shape)} (is this ViT-S/14?)")
        self.load_state_dict({k: v.float() for k, v in state.items()})


_IGNORED = ("mask_token",)  # used by DINOv2's iBOT masking only


def map_official_keys(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Official DINOv2 key names -> this module's names.

    Strips ``module.`` / ``backbone.`` / ``teacher.backbone.`` prefixes, flattens
    chunked blocks (``blocks.c.i.`` with ``block_chunks > 0``), drops
    ``mask_token``, and rejects variants this module does not implement
    (register tokens, SwiGLU MLPs) with a clear error.
    """
    out: dict[str, torch.Tensor] = {}
    for key, value in state.items():
        k = key
        for prefix in ("module.", "teacher.", "student.", "backbone."):
            if k.startswith(prefix):
                k = k[len(prefix):]
        if k.startswith("dino_head") or k.startswith("ibot_head"):
            continue
        if k in _IGNORED:
            continue
        if k == "register_tokens":
            raise ValueError("dinov2 weights: register tokens (vits14_reg) are not supported; use ViT-S/14")
        if "mlp.w12" in k or "mlp.w3" in k:
            raise ValueError("dinov2 weights: SwiGLU MLP (not ViT-S/14) is not supported")
        parts = k.split(".")
        if len(parts) > 3 and parts[0] == "blocks" and parts[1].isdigit() and parts[2].isdigit():
            k = ".".join(["blocks", parts[2]] + parts[3:])
        out[k] = value
    return out


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a ``.safetensors`` or ``.pth``/``.pt`` state dict (tensors only)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"dinov2 weights: no such file {str(p)!r} (set encoder.dinov2.weights)")
    if p.suffix == ".safetensors":
        from safetensors.torch import load_file
        return load_file(str(p))
    obj = torch.load(str(p), map_location="cpu", weights_only=True)  # tensors only, no code
    if isinstance(obj, dict) and "model" in obj and isinstance(obj["model"], dict):
        obj = obj["model"]
    if not isinstance(obj, dict):
        raise ValueError(f"dinov2 weights: {str(p)!r} is not a state dict")
    return obj


def official_random_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """A randomly initialised ViT-S/14 state dict with the *official* layout
    (518-px position table, ``mask_token``): stands in for the real weights in
    tests and benchmarks."""
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape: int, std: float = 0.02) -> torch.Tensor:
        return torch.randn(*shape, generator=g) * std

    sd: dict[str, torch.Tensor] = {
        "cls_token": rnd(1, 1, DIM), "pos_embed": rnd(1, 1 + PRETRAIN_GRID ** 2, DIM),
        "mask_token": torch.zeros(1, DIM),
        "patch_embed.proj.weight": rnd(DIM, 3, PATCH, PATCH), "patch_embed.proj.bias": rnd(DIM),
        "norm.weight": 1 + rnd(DIM), "norm.bias": rnd(DIM),
    }
    for i in range(DEPTH):
        b = f"blocks.{i}."
        hidden = int(DIM * MLP_RATIO)
        sd.update({
            b + "norm1.weight": 1 + rnd(DIM), b + "norm1.bias": rnd(DIM),
            b + "attn.qkv.weight": rnd(3 * DIM, DIM), b + "attn.qkv.bias": rnd(3 * DIM),
            b + "attn.proj.weight": rnd(DIM, DIM), b + "attn.proj.bias": rnd(DIM),
            b + "ls1.gamma": 0.1 + rnd(DIM),
            b + "norm2.weight": 1 + rnd(DIM), b + "norm2.bias": rnd(DIM),
            b + "mlp.fc1.weight": rnd(hidden, DIM), b + "mlp.fc1.bias": rnd(hidden),
            b + "mlp.fc2.weight": rnd(DIM, hidden), b + "mlp.fc2.bias": rnd(DIM),
            b + "ls2.gamma": 0.1 + rnd(DIM),
        })
    return sd
