"""Frozen encoders behind one interface: ``build_encoder(cfg)`` returns an
``nn.Module`` mapping uint8 frames ``[N,S,S,3]`` to patch tokens ``[N,T,D]``
with attributes ``kind``, ``frame_size``, ``num_tokens`` and ``dim``.

* ``small`` (:mod:`.small`): in-project ViT, pretrained by MAE, then frozen.
* ``dinov2`` (:mod:`.dinov2`): DINOv2 ViT-S/14 from a local weights file.
"""

from __future__ import annotations

from torch import nn

from ..config import EncoderConfig
from .dinov2 import DinoV2ViTS14, read_state_dict
from .small import MaskedAutoencoder, SmallViT


def build_encoder(cfg: EncoderConfig, load_weights: bool = True) -> nn.Module:
    """The encoder of ``cfg``. For ``dinov2`` with ``load_weights`` and a
    weights path, the local file is loaded (random weights when the path is empty)."""
    if cfg.kind == "small":
        return SmallViT(cfg.small)
    enc = DinoV2ViTS14(cfg.dinov2)
    if load_weights and cfg.dinov2.weights:
        enc.load_official(read_state_dict(cfg.dinov2.weights))
    return enc


def freeze(enc: nn.Module) -> nn.Module:
    """Eval mode, no gradients: the encoder is never trained with d."""
    enc.eval()
    for p in enc.parameters():
        p.requires_grad_(False)
    return enc


__all__ = ["build_encoder", "freeze", "SmallViT", "MaskedAutoencoder", "DinoV2ViTS14"]
