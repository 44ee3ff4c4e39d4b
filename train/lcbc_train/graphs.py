"""Graphs written node by node: the split's two (docs/bundle.md, format 2) and the small
encoder's.

``dynamics_context.onnx`` runs once per history, ``dynamics_step.onnx`` once per candidate
chunk and ``encoder.onnx`` once per frame: the monitor's and verify's hot path. At their sizes
(16 tokens of width 64 a frame) the time goes to the number of nodes and the copies between
them more than to the matrix products. The torch exporter's graphs of
:meth:`LatentDynamics.context`, :meth:`LatentDynamics.step` and :class:`SmallViT` have 135,
155 and 157 nodes besides their constants (reshapes, slices, squeezes and a concatenation per
head split, shape arithmetic, the scale as its own multiply, the input normalisations one by
one, attention frame block by frame block); :func:`context_graph`, :func:`step_graph` and
:func:`encoder_graph` write the same functions in 68, 107 and 81 nodes of plain ONNX for the
pendulum bundle (71 and 115 with Dubins' periodic embedding; default domain; ONNX Runtime
fuses the GELU and the transposed products itself), with:

- the dynamics' input side as two products: ``token_in(cat(z, a_emb, p_emb))`` with the
  affine action and proprio embeddings is ``z @ Wz + u @ Wu + c`` with ``z`` the normalised
  tokens, ``u`` the normalised ``(actions, proprio)`` (``(sin p, cos p)`` under the periodic
  embedding), ``Wu`` the embeddings' products with ``token_in`` and the biases, position and
  frame embeddings in ``c``;
- the encoder's patch embedding as one product (the frame cut into patches by a reshape, a
  transpose and a reshape, normalised as torch does, times the kernel in the same order),
  its bias and the position table one constant;
- every block on its tokens flattened to ``[N·T,W]``, so that each product takes its bias
  in one ``Gemm`` (onnxruntime gives the same bits as ``MatMul`` then ``Add`` here: the
  dynamics' graphs of the shipped bundles did not change a bit when they were flattened,
  and are 1.07–1.10x faster at 1 and 4 rows);
- the attention scale folded into the query weights (a power of two for the shipped
  widths, so exact there), queries, keys and values split by one reshape, one transpose and
  one split; the context's frame-block causal attention as one product with an additive
  mask (the masked weights are exactly 0, as in the full graph), its cache one
  concatenation of every block's keys and values;
- the heads' output scale ``token_delta_std`` / ``proprio_delta_std`` folded into their
  weights.

The folds reassociate a few sums, so the graphs equal torch's functions to float rounding,
not to the bit; the export's parity checks (torch against onnxruntime), the split proof
(split against the full graph, ``SPLIT_ATOL``) and the encoder rewrite's proof hold them to
that. :func:`encoder_from_graph` is :func:`encoder_graph`'s inverse (for lifting the encoder
out of a bundle written this way).
"""

from __future__ import annotations

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from .dynamics import LatentDynamics, frame_causal_mask
from .encoder.small import SmallViT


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

    def linear(self, x: str, w: np.ndarray, b: np.ndarray | None, name: str, flat: bool = False) -> str:
        """``x @ w (+ b)``, ``w`` as ``[in, out]``; ``flat``: ``x`` is 2-D, one Gemm."""
        if flat:
            bias = [] if b is None else [self.const(f"{name}.b", b)]
            return self.op("Gemm", [x, self.const(f"{name}.w", w), *bias], name)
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


MIN_OPSET = 17
"""LayerNormalization's first opset; the graphs write Split with its sizes as an input and
ReduceMean's axes the way the opset wants them."""


def _check_blocks(blocks, opset: int, what: str) -> None:
    if opset < MIN_OPSET:
        raise ValueError(f"{what}: opset {opset} < {MIN_OPSET} (LayerNormalization)")
    for blk in blocks:
        if not (isinstance(blk.ls1, nn.Identity) and isinstance(blk.ls2, nn.Identity)
                and isinstance(blk.mlp.act, nn.GELU) and blk.mlp.act.approximate == "none"):
            raise ValueError(f"{what}: a block with layer scale or another activation than exact GELU")


def _check(model: LatentDynamics, opset: int) -> None:
    model.split_check()
    _check_blocks(model.blocks, opset, "split graphs")


def _embed(g: _Graph, model: LatentDynamics, first: int, frames: int | None) -> str:
    """The blocks' input ``[N·F·T,W]`` for the history's frames ``first..first+F`` from the
    graph inputs ``tokens [N,F,T,D]``, ``actions [N,F,A]``, ``proprio [N,F,P]``; with
    ``frames=None`` one frame without the frame axis (``[N,T,W]`` from ``[N,T,D]`` and so on:
    the step's)."""
    cfg, d = model.cfg, model.token_dim
    wt, bt = _np(model.token_in.weight), _np(model.token_in.bias)
    ea = model.action_embed.out_features
    wz, wa, wp = wt[:, :d], wt[:, d:d + ea], wt[:, d + ea:]
    wae, bae = _np(model.action_embed.weight), _np(model.action_embed.bias)
    wpe, bpe = _np(model.proprio_embed.weight), _np(model.proprio_embed.bias)
    # the normalisations stay ahead of the products (folded into the weights they would
    # cancel against the bias where a statistic's mean/std is large)
    center, spread = [_np(model.action_center)], [_np(model.action_half)]
    if cfg.proprio_periodic:
        pin = g.op("Concat", [g.op("Sin", ["proprio"], "p.sin"), g.op("Cos", ["proprio"], "p.cos")], "p.in", axis=-1)
        center.append(np.zeros(wpe.shape[1]))
        spread.append(np.ones(wpe.shape[1]))
    else:
        pin = "proprio"
        center.append(_np(model.proprio_mean))
        spread.append(_np(model.proprio_std))
    u = g.op("Concat", ["actions", pin], "u", axis=-1)
    u = g.op("Div", [g.op("Sub", [u, g.const("u.center", np.concatenate(center))], "u.c"),
                     g.const("u.spread", np.concatenate(spread))], "u.n")
    z = g.op("Div", [g.op("Sub", ["tokens", g.const("z.mean", _np(model.token_mean))], "z.c"),
                     g.const("z.std", _np(model.token_std))], "z.n")
    frame = _np(model.frame_embed)[0, first:first + (frames or 1)]             # [F,1,W]
    c = bt + bae @ wa.T + bpe @ wp.T + _np(model.pos_embed)[0] + frame          # [F,T,W]
    xu = g.linear(u, np.concatenate([wae.T @ wa.T, wpe.T @ wp.T]), None, "emb.u")
    xu = g.op("Unsqueeze", [xu, g.const("emb.axis", [-2], np.int64)], "emb.u1")
    x = g.op("Add", [g.op("Add", [g.linear(z, wz.T, None, "emb.z"), xu], "emb.zu"),
                     g.const("emb.c", c if frames else c[0])], "emb")
    if frames is None:
        return x
    # [N·F·T,W]: the blocks' products take their biases in one Gemm each
    return g.op("Reshape", [x, g.const("emb.shape", [-1, cfg.width], np.int64)], "x0")


def _qkv_scale(w: int, heads: int) -> np.ndarray:
    """The factor each qkv output column is scaled by in the written graphs: the attention
    scale on the queries, 1 on the keys and values (``encoder_from_graph`` divides it out)."""
    scale = np.ones(3 * w)
    scale[:w] = (w // heads) ** -0.5
    return scale


def _heads(g: _Graph, blk, x: str, n: int, name: str, kv_only: bool = False) -> str:
    """``norm1`` and the qkv projection of ``x [N·n,W]`` as ``[N,3·heads,n,dh]`` (queries
    scaled), or with ``kv_only`` the keys and values alone, ``[N,2·heads,n,dh]``."""
    w, heads = blk.attn.qkv.in_features, blk.attn.heads
    dh, parts = w // heads, 2 if kv_only else 3
    wq, bq = _np(blk.attn.qkv.weight).T, _np(blk.attn.qkv.bias)
    scale = _qkv_scale(w, heads)
    wq, bq = wq * scale[None, :], bq * scale
    if kv_only:
        wq, bq = wq[:, w:], bq[w:]
    y = g.linear(g.layer_norm(x, blk.norm1, f"{name}.ln1"), wq, bq, f"{name}.qkv", True)
    y = g.op("Reshape", [y, g.const(f"{name}.s5", [-1, n, parts, heads, dh], np.int64)], f"{name}.qkv5")
    y = g.op("Transpose", [y], f"{name}.qkvt", perm=[0, 2, 3, 1, 4])
    return g.op("Reshape", [y, g.const(f"{name}.s4", [-1, parts * heads, n, dh], np.int64)], f"{name}.qkv4")


def _rest(g: _Graph, blk, x: str, q: str, k: str, v: str, mask: str | None, name: str) -> str:
    """Attention of ``q`` against ``k``, ``v`` (``[N,heads,·,dh]``; ``mask`` additive), the
    projection, the residual and the MLP: the block's output ``[N·n,W]`` for ``x [N·n,W]``."""
    s = g.op("MatMul", [q, g.op("Transpose", [k], f"{name}.KT", perm=[0, 1, 3, 2])], f"{name}.s")
    if mask is not None:
        s = g.op("Add", [s, mask], f"{name}.sm")
    o = g.op("MatMul", [g.op("Softmax", [s], f"{name}.p", axis=-1), v], f"{name}.o")
    o = g.op("Transpose", [o], f"{name}.ot", perm=[0, 2, 1, 3])
    w = blk.attn.qkv.in_features
    o = g.op("Reshape", [o, g.const(f"{name}.s3", [-1, w], np.int64)], f"{name}.o3")
    at, mlp = blk.attn, blk.mlp
    y = g.op("Add", [x, g.linear(o, _np(at.proj.weight).T, _np(at.proj.bias), f"{name}.proj", True)], f"{name}.y")
    hid = g.gelu(g.linear(g.layer_norm(y, blk.norm2, f"{name}.ln2"), _np(mlp.fc1.weight).T, _np(mlp.fc1.bias),
                          f"{name}.fc1", True), f"{name}.gelu")
    return g.op("Add", [y, g.linear(hid, _np(mlp.fc2.weight).T, _np(mlp.fc2.bias), f"{name}.fc2", True)],
                f"{name}.out")


def _model(g: _Graph, name: str, inputs: list[tuple], outputs: list[tuple], opset: int) -> onnx.ModelProto:
    def io(n: str, shape: list[int], dtype: int = TensorProto.FLOAT) -> onnx.ValueInfoProto:
        return helper.make_tensor_value_info(n, dtype, ["N", *shape])
    graph = helper.make_graph(g.nodes, name, [io(*i) for i in inputs], [io(*o) for o in outputs], g.inits)
    ops = [helper.make_opsetid("", opset)]
    proto = helper.make_model(graph, opset_imports=ops, producer_name="lcbc-train",
                              ir_version=helper.find_min_ir_version_for(ops))
    onnx.checker.check_model(proto, full_check=True)
    return proto


def context_graph(model: LatentDynamics, opset: int) -> onnx.ModelProto:
    """The ONNX graph of ``model.context`` (inputs ``tokens, actions, proprio`` of the first
    H-1 frames, output ``cache [N,depth,2,heads,(H-1)·T,dh]``). See the module doc."""
    _check(model, opset)
    cfg, t, d = model.cfg, model.num_tokens, model.token_dim
    c, heads, depth = model.history - 1, cfg.heads, cfg.depth
    n, dh = c * t, cfg.width // heads
    g = _Graph()
    x = _embed(g, model, 0, c)
    mask = None  # where it masks something and a block attends
    if c > 1 and depth > 1:
        mask = g.const("mask", frame_causal_mask(c, t).numpy())
    kvs = []
    for i, blk in enumerate(model.blocks[:-1]):
        qkv = _heads(g, blk, x, n, f"b{i}")
        q, kv = g.op("Split", [qkv, g.const(f"b{i}.sizes", [heads, 2 * heads], np.int64)], [f"b{i}.q", f"b{i}.kv"],
                     axis=1)
        k, v = g.op("Split", [kv, g.const(f"b{i}.kv.sizes", [heads, heads], np.int64)], [f"b{i}.k", f"b{i}.v"],
                    axis=1)
        kvs.append(kv)
        x = _rest(g, blk, x, q, k, v, mask, f"b{i}")
    kvs.append(_heads(g, model.blocks[-1], x, n, f"b{depth - 1}", kv_only=True))
    cache = g.op("Concat", kvs, "cache.flat", axis=1)
    g.op("Reshape", [cache, g.const("cache.shape", [-1, depth, 2, heads, n, dh], np.int64)], "cache")
    p = model.proprio_dim
    return _model(g, "dynamics_context",
                  [("tokens", [c, t, d]), ("actions", [c, model.action_dim]), ("proprio", [c, p])],
                  [("cache", [depth, 2, heads, n, dh])], opset)


def step_graph(model: LatentDynamics, opset: int) -> onnx.ModelProto:
    """The ONNX graph of ``model.step`` (inputs ``cache, tokens, actions, proprio``, outputs
    ``next_tokens, next_proprio``). See the module doc."""
    _check(model, opset)
    cfg, t, d = model.cfg, model.num_tokens, model.token_dim
    heads, depth = cfg.heads, cfg.depth
    m, dh = (model.history - 1) * t, cfg.width // heads
    g = _Graph()
    x = _embed(g, model, model.history - 1, None)
    w = cfg.width
    x = g.op("Reshape", [x, g.const("flat", [-1, w], np.int64)], "x0.flat")  # [N·T,W], as _embed's
    # the cache's keys and values: [N, depth·2, heads, M, dh], one gather per block and kind
    cache = g.op("Reshape", ["cache", g.const("cache.shape", [-1, 2 * depth, heads, m, dh], np.int64)], "cache.r")
    past = [g.op("Gather", [cache, g.const(f"cache.i{j}", j, np.int64)], f"cache.{j}", axis=1)
            for j in range(2 * depth)]
    for i, blk in enumerate(model.blocks):
        q, k, v = g.op("Split", [_heads(g, blk, x, t, f"b{i}"), g.const(f"b{i}.sizes", [heads] * 3, np.int64)],
                       [f"b{i}.q", f"b{i}.k", f"b{i}.v"], axis=1)
        k = g.op("Concat", [past[2 * i], k], f"b{i}.K", axis=2)
        v = g.op("Concat", [past[2 * i + 1], v], f"b{i}.V", axis=2)
        x = _rest(g, blk, x, q, k, v, None, f"b{i}")

    # the heads, their output scale folded in
    xn = g.layer_norm(x, model.norm, "norm")
    zs = _np(model.token_delta_std)
    dz = g.linear(xn, _np(model.token_head.weight).T * zs[None, :], _np(model.token_head.bias) * zs, "head.z", True)
    dz = g.op("Reshape", [dz, g.const("dz.shape", [-1, t, d], np.int64)], "head.z3")
    g.op("Add", ["tokens", dz], "next_tokens")
    xn = g.op("Reshape", [xn, g.const("xn.shape", [-1, t, w], np.int64)], "norm3")
    ph = model.proprio_head
    if opset >= 18:  # ReduceMean's axes became an input
        pm = g.op("ReduceMean", [xn, g.const("axis1", [1], np.int64)], "head.mean", keepdims=0)
    else:
        pm = g.op("ReduceMean", [xn], "head.mean", axes=[1], keepdims=0)
    ph1 = g.gelu(g.linear(pm, _np(ph[0].weight).T, _np(ph[0].bias), "head.p0", True), "head.pgelu")
    ps = _np(model.proprio_delta_std)
    dp = g.linear(ph1, _np(ph[2].weight).T * ps[None, :], _np(ph[2].bias) * ps, "head.p2", True)
    if cfg.proprio_periodic:  # wrap_angle, op for op
        raw = g.op("Add", ["proprio", dp], "p.raw")
        two_pi = 2.0 * np.pi
        k = g.op("Floor", [g.op("Div", [g.op("Add", [raw, g.const("pi", np.pi)], "p.shift"),
                                        g.const("two_pi", two_pi)], "p.turns")], "p.k")
        g.op("Sub", [raw, g.op("Mul", [g.const("two_pi.m", two_pi), k], "p.wrap")], "next_proprio")
    else:
        g.op("Add", ["proprio", dp], "next_proprio")
    p = model.proprio_dim
    return _model(g, "dynamics_step",
                  [("cache", [depth, 2, heads, m, dh]), ("tokens", [t, d]), ("actions", [model.action_dim]),
                   ("proprio", [p])],
                  [("next_tokens", [t, d]), ("next_proprio", [p])], opset)


def encoder_graph(enc: SmallViT, opset: int) -> onnx.ModelProto:
    """The ONNX graph of the ``small`` encoder's ``forward`` (input ``frames`` uint8
    ``[N,S,S,3]``, output ``tokens [N,T,D]``). The patch embedding is one product: the frame
    cut into its patches (one reshape, one transpose, one reshape; each patch's pixels in
    ``(row, column, channel)`` order), normalised as :func:`frames_to_float` does (the same
    values, element by element), times the convolution's kernel laid out the same way; its
    bias and the position table are one constant. The blocks are the dynamics' (queries
    scaled in their weights). See the module doc."""
    _check_blocks(enc.blocks, opset, "encoder graph")
    s, p, gr, d = enc.frame_size, enc.cfg.patch, enc.grid, enc.dim
    t = enc.num_tokens
    g = _Graph()
    x = g.op("Cast", ["frames"], "f", to=TensorProto.FLOAT)
    x = g.op("Reshape", [x, g.const("patch.s6", [-1, gr, p, gr, p, 3], np.int64)], "f6")
    x = g.op("Transpose", [x], "f6t", perm=[0, 1, 3, 2, 4, 5])
    x = g.op("Reshape", [x, g.const("patch.s3", [-1, t, p * p * 3], np.int64)], "patches")
    mean = np.tile(enc.pixel_mean.numpy(), p * p)  # [p·p·3], channel fastest
    std = np.tile(enc.pixel_std.numpy(), p * p)
    x = g.op("Mul", [x, g.const("pix.scale", 1.0 / 255.0)], "pix.s")
    x = g.op("Div", [g.op("Sub", [x, g.const("pix.mean", mean)], "pix.c"), g.const("pix.std", std)], "pix.n")
    w = _np(enc.patch_embed.weight)                          # [D,3,p,p]
    w = w.transpose(2, 3, 1, 0).reshape(p * p * 3, d)        # rows in (row, column, channel) order
    c = _np(enc.patch_embed.bias)[None, :] + _np(enc.pos_embed)[0]  # [T,D]
    x = g.op("Add", [g.linear(x, w, None, "patch"), g.const("patch.c", c)], "x0")
    x = g.op("Reshape", [x, g.const("flat", [-1, d], np.int64)], "x0.flat")  # [N·T,D], as _embed's
    for i, blk in enumerate(enc.blocks):
        qkv = _heads(g, blk, x, t, f"b{i}")
        q, k, v = g.op("Split", [qkv, g.const(f"b{i}.sizes", [blk.attn.heads] * 3, np.int64)],
                       [f"b{i}.q", f"b{i}.k", f"b{i}.v"], axis=1)
        x = _rest(g, blk, x, q, k, v, None, f"b{i}")
    x = g.layer_norm(x, enc.norm, "norm")
    g.op("Reshape", [x, g.const("out.shape", [-1, t, d], np.int64)], "tokens")
    return _model(g, "encoder", [("frames", [s, s, 3], TensorProto.UINT8)], [("tokens", [t, d])], opset)


def encoder_from_graph(graph: onnx.GraphProto, enc: SmallViT) -> SmallViT:
    """``enc`` (the architecture) with the weights of a graph :func:`encoder_graph` wrote: its
    inverse, initializer by initializer (the patch bias is the patch constant less the position
    table, to float rounding; the queries' scale is divided out). Raises ``ValueError`` when a
    weight is missing or has another shape, or when the graph's blocks, heads or position table
    are not the architecture's."""
    w = {i.name: numpy_helper.to_array(i).astype(np.float64) for i in graph.initializer}
    p, d = enc.cfg.patch, enc.dim

    def get(name: str, shape: tuple[int, ...]) -> np.ndarray:
        if name not in w or w[name].shape != shape:
            got = list(w[name].shape) if name in w else "missing"
            raise ValueError(f"encoder graph: initializer {name}: {got}, expected {list(shape)}")
        return w[name]

    t, depth = enc.num_tokens, len(enc.blocks)
    bias = get("patch.c", (t, d)) - _np(enc.pos_embed)[0]  # every row: the patch bias
    if np.abs(bias - bias.mean(0)).max() > 1e-5:
        raise ValueError("encoder graph: the patch constant is not this encoder's position table plus a bias "
                         "(another frame size, patch or dim)")
    if f"b{depth}.qkv.w" in w or f"b{depth - 1}.qkv.w" not in w:
        raise ValueError(f"encoder graph: its blocks are not the architecture's {depth}")
    sd = {"patch_embed.weight": get("patch.w", (p * p * 3, d)).reshape(p, p, 3, d).transpose(3, 2, 0, 1),
          "patch_embed.bias": bias.mean(0), "norm.weight": get("norm.g", (d,)), "norm.bias": get("norm.b", (d,))}
    for i, blk in enumerate(enc.blocks):
        heads = blk.attn.heads
        if not np.array_equal(get(f"b{i}.s5", (5,)), [-1, t, 3, heads, d // heads]):
            raise ValueError(f"encoder graph: block {i} splits {int(w[f'b{i}.s5'][3])} heads, the architecture "
                             f"{heads}")
        scale = _qkv_scale(d, heads)
        hid = blk.mlp.fc1.out_features
        sd.update({f"blocks.{i}.norm1.weight": get(f"b{i}.ln1.g", (d,)), f"blocks.{i}.norm1.bias": get(f"b{i}.ln1.b", (d,)),
                   f"blocks.{i}.attn.qkv.weight": (get(f"b{i}.qkv.w", (d, 3 * d)) / scale[None, :]).T,
                   f"blocks.{i}.attn.qkv.bias": get(f"b{i}.qkv.b", (3 * d,)) / scale,
                   f"blocks.{i}.attn.proj.weight": get(f"b{i}.proj.w", (d, d)).T,
                   f"blocks.{i}.attn.proj.bias": get(f"b{i}.proj.b", (d,)),
                   f"blocks.{i}.norm2.weight": get(f"b{i}.ln2.g", (d,)), f"blocks.{i}.norm2.bias": get(f"b{i}.ln2.b", (d,)),
                   f"blocks.{i}.mlp.fc1.weight": get(f"b{i}.fc1.w", (d, hid)).T,
                   f"blocks.{i}.mlp.fc1.bias": get(f"b{i}.fc1.b", (hid,)),
                   f"blocks.{i}.mlp.fc2.weight": get(f"b{i}.fc2.w", (hid, d)).T,
                   f"blocks.{i}.mlp.fc2.bias": get(f"b{i}.fc2.b", (d,))})
    enc.load_state_dict({k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)) for k, v in sd.items()})
    return enc.eval()
