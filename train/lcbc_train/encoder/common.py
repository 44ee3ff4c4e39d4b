"""Building blocks shared by both encoders (and the dynamics): a pre-norm
transformer block with plain, export-friendly attention."""

from __future__ import annotations

import torch
from torch import nn


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection.

    Written out (no ``scaled_dot_product_attention``) so that the ONNX graph is
    plain MatMul/Softmax and the key names match DINOv2's (``qkv``, ``proj``).
    """

    def __init__(self, dim: int, heads: int, bias: bool = True) -> None:
        super().__init__()
        self.heads = heads
        self.scale = (dim // heads) ** -0.5
        self.qkv = nn.Linear(dim, dim * 3, bias=bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                last: int | None = None, frame_tokens: int | None = None) -> torch.Tensor:
        """``x [B,N,C]`` -> ``[B,N,C]``.

        ``last``: only the last ``last`` tokens query (output ``[B,last,C]``, mask rows
        sliced to match); every token still gives keys and values. ``frame_tokens``
        (instead of ``mask``): frame-block causal attention computed block by block, the
        queries of frame i against the keys of frames <= i only, which is the additive
        frame-causal mask's result without the masked work. Both are the same arithmetic
        per output row as the plain form (the masked weights are exactly 0).
        """
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        if frame_tokens is not None:
            t = frame_tokens
            if mask is not None or last is not None or n % t:
                raise ValueError(f"Attention: frame_tokens={t} takes no mask or last and must divide "
                                 f"the {n} tokens")
            out = torch.cat([((q[:, :, i:i + t] * self.scale) @ k[:, :, :i + t].transpose(-2, -1))
                             .softmax(dim=-1) @ v[:, :, :i + t] for i in range(0, n, t)], dim=2)
            return self.proj(out.transpose(1, 2).reshape(b, n, c))
        if last is not None:
            q = q[:, :, n - last:]
            mask = None if mask is None else mask[n - last:]
        att = (q * self.scale) @ k.transpose(-2, -1)
        if mask is not None:
            att = att + mask  # additive: 0 where allowed, -inf-like where not
        att = att.softmax(dim=-1)
        out = (att @ v).transpose(1, 2).reshape(b, q.shape[2], c)
        return self.proj(out)

    # The split's two methods keep every dim but the batch a Python constant (``-1`` for the
    # batch): the exported graphs then hold no shape arithmetic, which at these sizes costs
    # about as much as the matrix products. The arithmetic is forward's, row by row.

    def heads_of(self, x: torch.Tensor, n: int) -> torch.Tensor:
        """``[B,n,C]`` -> ``[B,heads,n,C/heads]``."""
        c = self.qkv.in_features
        return x.reshape(-1, n, self.heads, c // self.heads).transpose(1, 2)

    def context(self, x: torch.Tensor, n: int, frame_tokens: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Frame-block causal attention of the ``n`` tokens ``x [B,n,C]`` (frames of
        ``frame_tokens``) and their keys and values ``[B,2,heads,n,C/heads]``: what a later
        frame's queries attend to."""
        c = self.qkv.in_features
        qkv = self.qkv(x)
        q, k, v = (self.heads_of(qkv[..., i * c:(i + 1) * c], n) for i in range(3))
        t = frame_tokens
        out = torch.cat([((q[:, :, i:i + t] * self.scale) @ k[:, :, :i + t].transpose(-2, -1))
                         .softmax(dim=-1) @ v[:, :, :i + t] for i in range(0, n, t)], dim=2)
        return self.proj(out.transpose(1, 2).reshape(-1, n, c)), torch.stack([k, v], dim=1)

    def kv(self, x: torch.Tensor, n: int) -> torch.Tensor:
        """The keys and values of ``x [B,n,C]``, ``[B,2,heads,n,C/heads]`` (no queries)."""
        c = self.qkv.in_features
        qkv = self.qkv(x)
        return torch.stack([self.heads_of(qkv[..., i * c:(i + 1) * c], n) for i in (1, 2)], dim=1)

    def step(self, x: torch.Tensor, cache: torch.Tensor, t: int) -> torch.Tensor:
        """The queries of one new frame's ``t`` tokens ``x [B,t,C]`` against the cached keys and
        values of the earlier frames ``cache [B,2,heads,M,C/heads]`` and the frame's own: the
        last frame block's rows of frame-block causal attention."""
        c = self.qkv.in_features
        qkv = self.qkv(x)
        q, k, v = (self.heads_of(qkv[..., i * c:(i + 1) * c], t) for i in range(3))
        k = torch.cat([cache[:, 0], k], dim=2)
        v = torch.cat([cache[:, 1], v], dim=2)
        att = ((q * self.scale) @ k.transpose(-2, -1)).softmax(dim=-1)
        return self.proj((att @ v).transpose(1, 2).reshape(-1, t, c))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init: float = 1.0) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Block(nn.Module):
    """Pre-norm transformer block; ``layerscale`` adds DINOv2's ls1/ls2."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, layerscale: bool = False,
                 eps: float = 1e-5) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = Attention(dim, heads)
        self.ls1 = LayerScale(dim) if layerscale else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim) if layerscale else nn.Identity()

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                last: int | None = None, frame_tokens: int | None = None) -> torch.Tensor:
        """``last``: compute only the last ``last`` output rows; ``frame_tokens``:
        frame-block causal attention without a mask (see :class:`Attention`)."""
        y = x if last is None else x[:, x.shape[1] - last:]
        y = y + self.ls1(self.attn(self.norm1(x), mask, last, frame_tokens))
        return y + self.ls2(self.mlp(self.norm2(y)))

    def context(self, x: torch.Tensor, n: int, frame_tokens: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward(x, frame_tokens=...)`` of ``n`` tokens and this block's keys and values
        ``[B,2,heads,n,C/heads]``."""
        a, kv = self.attn.context(self.norm1(x), n, frame_tokens)
        y = x + self.ls1(a)
        return y + self.ls2(self.mlp(self.norm2(y))), kv

    def step(self, x: torch.Tensor, cache: torch.Tensor, t: int) -> torch.Tensor:
        """One new frame's ``t`` tokens ``x [B,t,C]`` through the block, attending to ``cache``."""
        y = x + self.ls1(self.attn.step(self.norm1(x), cache, t))
        return y + self.ls2(self.mlp(self.norm2(y)))


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """Fixed 2-D sine-cosine position embedding, ``[grid*grid, dim]`` (MAE)."""
    if dim % 4:
        raise ValueError(f"sincos_2d: dim must be a multiple of 4, got {dim}")
    quarter = dim // 4
    omega = 1.0 / (10000 ** (torch.arange(quarter, dtype=torch.float64) / quarter))
    ys, xs = torch.meshgrid(torch.arange(grid, dtype=torch.float64),
                            torch.arange(grid, dtype=torch.float64), indexing="ij")
    out = []
    for pos in (ys.reshape(-1), xs.reshape(-1)):
        arg = pos[:, None] * omega[None, :]
        out += [torch.sin(arg), torch.cos(arg)]
    return torch.cat(out, dim=1).float()


def init_weights(module: nn.Module) -> None:
    """Truncated-normal linear weights, zero biases (ViT/MAE convention)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def frames_to_float(frames: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """uint8 ``[N,S,S,3]`` -> normalised float ``[N,3,S,S]`` (torch's; inside DINOv2's exported
    graph; the small encoder's written graph normalises the patches instead, to the same
    values: ``graphs.encoder_graph``).

    The layout changes first and the per-channel statistics broadcast as ``[3,1,1]``: the
    values are the same, element by element, as normalising ``[N,S,S,3]`` against a
    trailing ``[3]``, but ONNX Runtime's broadcast over a trailing axis of 3 is slow (it
    was over half of the small encoder's time; about 5x less this way).
    """
    x = frames.permute(0, 3, 1, 2).to(torch.float32) * (1.0 / 255.0)
    return (x - mean[:, None, None]) / std[:, None, None]

