"""``dynamics_step.onnx`` written node by node from d's weights (docs/bundle.md, format 2).

The step runs once per candidate chunk, so it is the monitor's and verify's hot path. At its
sizes (16 tokens of width 64 a row) the time goes to the number of nodes and the copies
between them, not to the matrix products: the graph the torch exporter writes for
:meth:`LatentDynamics.step` has 155 compute nodes (reshapes, slices, squeezes and a
concatenation per head split, the scale as its own multiply, the input normalisations one by
one). :func:`step_graph` writes the same function in plain ONNX (default domain; ONNX Runtime
fuses the GELU and the transposed products itself) with:

- the input side folded into two products: ``token_in(cat(z, a_emb, p_emb))`` with
  ``z = (tokens - mean) / std`` and the affine action and proprio embeddings is
  ``tokens @ Wz' + cat(actions, proprio') @ Wu' + c`` (position and last-frame embeddings
  in ``c``; ``proprio'`` is ``(sin p, cos p)`` under the periodic embedding);
- the attention scale folded into the query weights (a power of two for the shipped
  widths, so exact there), queries, keys and values split by one reshape, one transpose and
  one split, and the cache's keys and values taken by one gather each;
- the heads' output scale ``token_delta_std`` / ``proprio_delta_std`` folded into their
  weights.

The folds reassociate a few sums, so the graph equals torch's step to float rounding, not to
the bit; the export's parity check (torch against onnxruntime) and the split proof
(split against the full graph, ``SPLIT_ATOL``) hold it to that.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from .dynamics import LatentDynamics


class _Graph:
    """Nodes and initializers under construction."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []

    def const(self, name: str, x, dtype=np.float32) -> str:
        self.inits.append(numpy_helper.from_array(np.array(x, dtype=dtype, order="C"), name))
        return name

    def op(self, op: str, ins: list[str], out: str | list[str], **attrs) -> str | list[str]:
        outs = [out] if isinstance(out, str) else out
        self.nodes.append(helper.make_node(op, ins, outs, name=f"{op}_{len(self.nodes)}", **attrs))
        return out

    def linear(self, x: str, w: np.ndarray, b: np.ndarray | None, name: str) -> str:
        """``x @ w (+ b)``, ``w`` as ``[in, out]``."""
        y = self.op("MatMul", [x, self.const(f"{name}.w", w)], f"{name}.mm")
        return y if b is None else self.op("Add", [y, self.const(f"{name}.b", b)], name)

    def layer_norm(self, x: str, norm: nn.LayerNorm, name: str) -> str:
        g, b = (p.detach().numpy() for p in (norm.weight, norm.bias))
        return self.op("LayerNormalization", [x, self.const(f"{name}.g", g), self.const(f"{name}.b", b)], name,
                       axis=-1, epsilon=float(norm.eps))

    def gelu(self, x: str, name: str) -> str:
        """torch's exact GELU, ``x · (1 + erf(x / √2)) / 2``."""
        e = self.op("Erf", [self.op("Div", [x, self.const(f"{name}.r2", np.sqrt(2.0))], f"{name}.d")], f"{name}.e")
        one = self.op("Add", [e, self.const(f"{name}.one", 1.0)], f"{name}.a")
        return self.op("Mul", [self.op("Mul", [x, one], f"{name}.m"), self.const(f"{name}.h", 0.5)], name)


def _np(t) -> np.ndarray:
    return t.detach().double().numpy()


def step_graph(model: LatentDynamics, opset: int) -> onnx.ModelProto:
    """The ONNX graph of ``model.step`` (inputs ``cache, tokens, actions, proprio``, outputs
    ``next_tokens, next_proprio``; batch ``N``, every other dim fixed). See the module doc."""
    model.split_check()
    cfg = model.cfg
    t, d, w, heads, depth = model.num_tokens, model.token_dim, cfg.width, cfg.heads, cfg.depth
    m, dh = (model.history - 1) * t, w // heads
    for blk in model.blocks:
        if not (isinstance(blk.ls1, nn.Identity) and isinstance(blk.ls2, nn.Identity)
                and isinstance(blk.mlp.act, nn.GELU) and blk.mlp.act.approximate == "none"):
            raise ValueError("step_graph: a block with layer scale or another activation than exact GELU")
    g = _Graph()

    # the input side: tokens @ Wz' + u @ Wu' + c (module doc)
    wt, bt = _np(model.token_in.weight), _np(model.token_in.bias)
    ea = model.action_embed.out_features
    wz, wa, wp = wt[:, :d], wt[:, d:d + ea], wt[:, d + ea:]
    mean, std = _np(model.token_mean), _np(model.token_std)
    c = bt - (mean / std) @ wz.T
    wae, bae = _np(model.action_embed.weight), _np(model.action_embed.bias)
    center, half = _np(model.action_center), _np(model.action_half)
    wu_a = (wae / half[None, :]).T @ wa.T
    c = c + (bae - (center / half) @ wae.T) @ wa.T
    wpe, bpe = _np(model.proprio_embed.weight), _np(model.proprio_embed.bias)
    if cfg.proprio_periodic:
        wu_p = wpe.T @ wp.T
        c = c + bpe @ wp.T
        pin = g.op("Concat", [g.op("Sin", ["proprio"], "p.sin"), g.op("Cos", ["proprio"], "p.cos")], "p.in", axis=1)
    else:
        pmean, pstd = _np(model.proprio_mean), _np(model.proprio_std)
        wu_p = (wpe / pstd[None, :]).T @ wp.T
        c = c + (bpe - (pmean / pstd) @ wpe.T) @ wp.T
        pin = "proprio"
    c = c[None, :] + _np(model.pos_embed)[0, 0] + _np(model.frame_embed)[0, model.history - 1, 0]  # [T,W]
    xu = g.linear(g.op("Concat", ["actions", pin], "u", axis=1), np.concatenate([wu_a, wu_p]), None, "emb.u")
    xu = g.op("Unsqueeze", [xu, g.const("axis1", [1], np.int64)], "emb.u3")
    x = g.op("Add", [g.op("Add", [g.linear("tokens", (wz / std[None, :]).T, None, "emb.z"), xu], "emb.zu"),
                     g.const("emb.c", c)], "x0")

    # the cache's keys and values: [N, depth·2, heads, M, dh], one gather per block and kind
    cache = g.op("Reshape", ["cache", g.const("cache.shape", [-1, 2 * depth, heads, m, dh], np.int64)], "cache.r")
    past = [g.op("Gather", [cache, g.const(f"cache.i{j}", j, np.int64)], f"cache.{j}", axis=1)
            for j in range(2 * depth)]

    scale = np.ones(3 * w)
    scale[:w] = dh ** -0.5
    for i, blk in enumerate(model.blocks):
        at = blk.attn
        qkv = g.linear(g.layer_norm(x, blk.norm1, f"b{i}.ln1"), _np(at.qkv.weight).T * scale[None, :],
                       _np(at.qkv.bias) * scale, f"b{i}.qkv")
        qkv = g.op("Reshape", [qkv, g.const(f"b{i}.s5", [-1, t, 3, heads, dh], np.int64)], f"b{i}.qkv5")
        qkv = g.op("Transpose", [qkv], f"b{i}.qkvt", perm=[0, 2, 3, 1, 4])
        qkv = g.op("Reshape", [qkv, g.const(f"b{i}.s4", [-1, 3 * heads, t, dh], np.int64)], f"b{i}.qkv4")
        q, k, v = g.op("Split", [qkv], [f"b{i}.q", f"b{i}.k", f"b{i}.v"], axis=1, num_outputs=3)
        k = g.op("Concat", [past[2 * i], k], f"b{i}.K", axis=2)
        v = g.op("Concat", [past[2 * i + 1], v], f"b{i}.V", axis=2)
        s = g.op("MatMul", [q, g.op("Transpose", [k], f"b{i}.KT", perm=[0, 1, 3, 2])], f"b{i}.s")
        o = g.op("MatMul", [g.op("Softmax", [s], f"b{i}.p", axis=-1), v], f"b{i}.o")
        o = g.op("Transpose", [o], f"b{i}.ot", perm=[0, 2, 1, 3])
        o = g.op("Reshape", [o, g.const(f"b{i}.s3", [-1, t, w], np.int64)], f"b{i}.o3")
        y = g.op("Add", [x, g.linear(o, _np(at.proj.weight).T, _np(at.proj.bias), f"b{i}.proj")], f"b{i}.y")
        mlp = blk.mlp
        hid = g.gelu(g.linear(g.layer_norm(y, blk.norm2, f"b{i}.ln2"), _np(mlp.fc1.weight).T, _np(mlp.fc1.bias),
                              f"b{i}.fc1"), f"b{i}.gelu")
        x = g.op("Add", [y, g.linear(hid, _np(mlp.fc2.weight).T, _np(mlp.fc2.bias), f"b{i}.fc2")], f"x{i + 1}")

    # the heads, their output scale folded in
    xn = g.layer_norm(x, model.norm, "norm")
    zs = _np(model.token_delta_std)
    dz = g.linear(xn, _np(model.token_head.weight).T * zs[None, :], _np(model.token_head.bias) * zs, "head.z")
    g.op("Add", ["tokens", dz], "next_tokens")
    ph = model.proprio_head
    pm = g.op("ReduceMean", [xn, g.const("axis1b", [1], np.int64)], "head.mean", keepdims=0)
    ph1 = g.gelu(g.linear(pm, _np(ph[0].weight).T, _np(ph[0].bias), "head.p0"), "head.pgelu")
    ps = _np(model.proprio_delta_std)
    dp = g.linear(ph1, _np(ph[2].weight).T * ps[None, :], _np(ph[2].bias) * ps, "head.p2")
    if cfg.proprio_periodic:  # wrap_angle, op for op
        raw = g.op("Add", ["proprio", dp], "p.raw")
        two_pi = 2.0 * np.pi
        k = g.op("Floor", [g.op("Div", [g.op("Add", [raw, g.const("pi", np.pi)], "p.shift"),
                                        g.const("two_pi", two_pi)], "p.turns")], "p.k")
        g.op("Sub", [raw, g.op("Mul", [g.const("two_pi.m", two_pi), k], "p.wrap")], "next_proprio")
    else:
        g.op("Add", ["proprio", dp], "next_proprio")

    def io(name: str, shape: list[int]) -> onnx.ValueInfoProto:
        return helper.make_tensor_value_info(name, TensorProto.FLOAT, ["N", *shape])

    graph = helper.make_graph(
        g.nodes, "dynamics_step",
        [io("cache", [depth, 2, heads, m, dh]), io("tokens", [t, d]), io("actions", [model.action_dim]),
         io("proprio", [model.proprio_dim])],
        [io("next_tokens", [t, d]), io("next_proprio", [model.proprio_dim])], g.inits)
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)], producer_name="lcbc-train",
                              ir_version=8)  # what the torch exporter writes for opset 18
    onnx.checker.check_model(proto, full_check=True)
    return proto
