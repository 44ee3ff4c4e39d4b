#!/usr/bin/env python3
"""Generate the small test bundles of lcbc-core (``tests/fixtures/``).

The bundles follow the contract in ``docs/bundle.md``: ``manifest.json`` plus
``encoder.onnx``, ``dynamics.onnx``, ``barrier.onnx``, ``policy.onnx`` and a
parity set ``parity.json`` whose reference outputs are computed here with
onnxruntime (a trained bundle stores its torch outputs instead).

Bundles written:

* ``tiny``     -- random weights, S=16, T=16 tokens x D=8, H=3, A=P=1 (pendulum).
* ``analytic`` -- same encoder, but dynamics ``p' = p + 0.1 a``, ``z' = z_last``,
                  barrier ``B = p^2 - 1`` and policy ``a = 6 (2 sigmoid(-p) - 1)``:
                  the filter's answers can be computed by hand.
* ``default``  -- random weights at the default size (S=64, T=64 x D=64), used by
                  the benchmarks.
* ``dubins``   -- random weights, S=16, T=16 x D=8, H=3, A=P=1, for the Dubins car
                  (turn rate box [-2, 2]); used by lcbc-cli's verify/simulate tests.
* ``positive`` -- the analytic bundle with ``B = p^2 + 1 > 0`` everywhere: an empty
                  certified set, which ``lcbc verify`` reports as violated (exit 1).
* ``split``    -- the tiny bundle in format version 2: ``dynamics_context.onnx`` packs
                  the first H-1 frames into the cache, ``dynamics_step.onnx`` unpacks it,
                  joins the last frame and runs tiny's dynamics graph (so split = full).
* ``values``   -- the analytic bundle in format version 3 (split dynamics as ``split``'s) with
                  maneuver values over the maneuvers -6 and +6:
                  ``V = [1 - (p - 0.3)^2, 1 - (p + 0.3)^2]`` and margin κ = 0.9, so the
                  recovery at a prediction p' is ``1 - (|p'| - 0.3)^2``.
* ``variants`` -- single ONNX files for the bad-input catalogue (wrong dtype,
                  wrong output shape, wrong output name, NaN barrier, NaN
                  dynamics).

Everything is seeded and deterministic: running the script twice gives the same
bytes (the test suite checks the committed files against their manifests).

Usage: python make_fixtures.py [OUT_DIR]   (default: ../tests/fixtures)
"""

from __future__ import annotations

import hashlib
import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8
U8 = TensorProto.UINT8
F32 = TensorProto.FLOAT


def _init(name: str, arr: np.ndarray) -> onnx.TensorProto:
    return numpy_helper.from_array(np.array(arr, order="C", copy=True), name)


def _model(nodes, inputs, outputs, inits, name: str) -> bytes:
    graph = helper.make_graph(nodes, name, inputs, outputs, initializer=inits)
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="lcbc-core/make_fixtures.py",
        producer_version="1",
    )
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    return model.SerializeToString()


def _vi(name, elem, shape):
    return helper.make_tensor_value_info(name, elem, shape)


def encoder(rng, s: int, patch: int, d: int, in_dtype=U8) -> bytes:
    """uint8 [N,S,S,3] -> float32 [N,T,D]: normalise, patchify, linear, tanh."""
    g = s // patch
    t = g * g
    w = (rng.standard_normal((patch * patch * 3, d)) / np.sqrt(patch * patch * 3)).astype(np.float32)
    b = (0.1 * rng.standard_normal(d)).astype(np.float32)
    nodes = [
        helper.make_node("Cast", ["frames"], ["xf"], to=F32),
        helper.make_node("Mul", ["xf", "scale"], ["xs"]),
        helper.make_node("Sub", ["xs", "half"], ["xn"]),
        helper.make_node("Reshape", ["xn", "shape6"], ["x6"]),
        helper.make_node("Transpose", ["x6"], ["xt"], perm=[0, 1, 3, 2, 4, 5]),
        helper.make_node("Reshape", ["xt", "shape3"], ["patches"]),
        helper.make_node("MatMul", ["patches", "w"], ["h"]),
        helper.make_node("Add", ["h", "b"], ["hb"]),
        helper.make_node("Tanh", ["hb"], ["tokens"]),
    ]
    inits = [
        _init("scale", np.array(1.0 / 255.0, dtype=np.float32)),
        _init("half", np.array(0.5, dtype=np.float32)),
        _init("shape6", np.array([0, g, patch, g, patch, 3], dtype=np.int64)),
        _init("shape3", np.array([0, t, patch * patch * 3], dtype=np.int64)),
        _init("w", w),
        _init("b", b),
    ]
    return _model(
        nodes,
        [_vi("frames", in_dtype, ["N", s, s, 3])],
        [_vi("tokens", F32, ["N", t, d])],
        inits,
        "encoder",
    )


def dynamics(rng, t: int, d: int, h: int, a: int, p: int) -> bytes:
    """(tokens [N,H,T,D], actions [N,H,A], proprio [N,H,P]) -> (next_tokens, next_proprio)."""
    c = h * (a + p)
    r = lambda *shape, k=1.0: (k * rng.standard_normal(shape) / np.sqrt(shape[0])).astype(np.float32)
    nodes = [
        helper.make_node("Gather", ["tokens", "last"], ["z_last"], axis=1),
        helper.make_node("ReduceMean", ["tokens"], ["z_mean"], axes=[1], keepdims=0),
        helper.make_node("Reshape", ["actions", "flat"], ["a_flat"]),
        helper.make_node("Reshape", ["proprio", "flat"], ["p_flat"]),
        helper.make_node("Concat", ["a_flat", "p_flat"], ["ctx"], axis=1),
        helper.make_node("MatMul", ["ctx", "wc"], ["ctx_d"]),
        helper.make_node("Unsqueeze", ["ctx_d", "ax1"], ["ctx_b"]),
        helper.make_node("MatMul", ["z_last", "wz"], ["hz"]),
        helper.make_node("MatMul", ["z_mean", "wm"], ["hm"]),
        helper.make_node("Add", ["hz", "hm"], ["h1"]),
        helper.make_node("Add", ["h1", "ctx_b"], ["h2"]),
        helper.make_node("Tanh", ["h2"], ["hh"]),
        helper.make_node("MatMul", ["hh", "wo"], ["dz"]),
        helper.make_node("Add", ["z_last", "dz"], ["next_tokens"]),
        helper.make_node("Gather", ["proprio", "last"], ["p_last"], axis=1),
        helper.make_node("ReduceMean", ["hh"], ["pooled"], axes=[1], keepdims=0),
        helper.make_node("MatMul", ["pooled", "wp"], ["dp1"]),
        helper.make_node("MatMul", ["ctx", "wpc"], ["dp2"]),
        helper.make_node("Add", ["dp1", "dp2"], ["dp"]),
        helper.make_node("Add", ["p_last", "dp"], ["next_proprio"]),
    ]
    inits = [
        _init("last", np.array(h - 1, dtype=np.int64)),
        _init("flat", np.array([0, -1], dtype=np.int64)),
        _init("ax1", np.array([1], dtype=np.int64)),
        _init("wc", r(c, d)),
        _init("wz", r(d, d)),
        _init("wm", r(d, d)),
        _init("wo", r(d, d, k=0.3)),
        _init("wp", r(d, p, k=0.3)),
        _init("wpc", r(c, p, k=0.3)),
    ]
    return _model(
        nodes,
        [
            _vi("tokens", F32, ["N", h, t, d]),
            _vi("actions", F32, ["N", h, a]),
            _vi("proprio", F32, ["N", h, p]),
        ],
        [_vi("next_tokens", F32, ["N", t, d]), _vi("next_proprio", F32, ["N", p])],
        inits,
        "dynamics",
    )


def analytic_dynamics(t: int, d: int, h: int, a: int, p: int, nan: bool = False) -> bytes:
    """z' = z_last, p' = p_last + 0.1 * a_last (A = P = 1); with ``nan``, p' is NaN."""
    nodes = [
        helper.make_node("Gather", ["tokens", "last"], ["next_tokens"], axis=1),
        helper.make_node("Gather", ["proprio", "last"], ["p_last"], axis=1),
        helper.make_node("Gather", ["actions", "last"], ["a_last"], axis=1),
        helper.make_node("Mul", ["a_last", "k"], ["da"]),
        helper.make_node("Add", ["p_last", "da"], ["p_next" if nan else "next_proprio"]),
    ]
    inits = [_init("last", np.array(h - 1, dtype=np.int64)), _init("k", np.array(0.1, dtype=np.float32))]
    if nan:
        nodes.append(helper.make_node("Add", ["p_next", "nanc"], ["next_proprio"]))
        inits.append(_init("nanc", np.array(np.nan, dtype=np.float32)))
    return _model(
        nodes,
        [
            _vi("tokens", F32, ["N", h, t, d]),
            _vi("actions", F32, ["N", h, a]),
            _vi("proprio", F32, ["N", h, p]),
        ],
        [_vi("next_tokens", F32, ["N", t, d]), _vi("next_proprio", F32, ["N", p])],
        inits,
        "dynamics",
    )


def head(rng, t: int, d: int, p: int, out: int, kind: str, low=None, high=None, out_name=None, nan=False) -> bytes:
    """(tokens [N,T,D], proprio [N,P]) -> barrier [N,1] (kind='barrier') or action [N,A] (kind='policy')."""
    hid = 32
    out_name = out_name or ("barrier" if kind == "barrier" else "action")
    w1 = (rng.standard_normal((d + p, hid)) / np.sqrt(d + p)).astype(np.float32)
    b1 = (0.1 * rng.standard_normal(hid)).astype(np.float32)
    w2 = (rng.standard_normal((hid, out)) / np.sqrt(hid)).astype(np.float32)
    b2 = (0.1 * rng.standard_normal(out)).astype(np.float32)
    nodes = [
        helper.make_node("ReduceMean", ["tokens"], ["pooled"], axes=[1], keepdims=0),
        helper.make_node("Concat", ["pooled", "proprio"], ["x"], axis=1),
        helper.make_node("MatMul", ["x", "w1"], ["h1"]),
        helper.make_node("Add", ["h1", "b1"], ["h1b"]),
        helper.make_node("Tanh", ["h1b"], ["h"]),
        helper.make_node("MatMul", ["h", "w2"], ["o1"]),
    ]
    inits = [_init("w1", w1), _init("b1", b1), _init("w2", w2), _init("b2", b2)]
    if kind == "barrier":
        if nan:
            nodes += [
                helper.make_node("Add", ["o1", "b2"], ["o2"]),
                helper.make_node("Add", ["o2", "nanc"], [out_name]),
            ]
            inits.append(_init("nanc", np.array(np.nan, dtype=np.float32)))
        else:
            nodes.append(helper.make_node("Add", ["o1", "b2"], [out_name]))
    else:
        nodes += [
            helper.make_node("Add", ["o1", "b2"], ["o2"]),
            helper.make_node("Sigmoid", ["o2"], ["sg"]),
            helper.make_node("Mul", ["sg", "span"], ["sc"]),
            helper.make_node("Add", ["sc", "low"], [out_name]),
        ]
        inits += [
            _init("span", (np.asarray(high) - np.asarray(low)).astype(np.float32)),
            _init("low", np.asarray(low, dtype=np.float32)),
        ]
    return _model(
        nodes,
        [_vi("tokens", F32, ["N", t, d]), _vi("proprio", F32, ["N", p])],
        [_vi(out_name, F32, ["N", out])],
        inits,
        kind,
    )


def analytic_barrier(t: int, d: int, one: float = 1.0) -> bytes:
    """B = p^2 - one + 0 * mean(tokens) -> [N,1]."""
    nodes = [
        helper.make_node("ReduceMean", ["tokens"], ["m1"], axes=[1, 2], keepdims=0),
        helper.make_node("Unsqueeze", ["m1", "ax1"], ["m"]),
        helper.make_node("Mul", ["m", "zero"], ["m0"]),
        helper.make_node("Mul", ["proprio", "proprio"], ["p2"]),
        helper.make_node("Sub", ["p2", "one"], ["b0"]),
        helper.make_node("Add", ["b0", "m0"], ["barrier"]),
    ]
    inits = [
        _init("ax1", np.array([1], dtype=np.int64)),
        _init("zero", np.array(0.0, dtype=np.float32)),
        _init("one", np.array(one, dtype=np.float32)),
    ]
    return _model(
        nodes,
        [_vi("tokens", F32, ["N", t, d]), _vi("proprio", F32, ["N", 1])],
        [_vi("barrier", F32, ["N", 1])],
        inits,
        "barrier",
    )


def analytic_policy(t: int, d: int) -> bytes:
    """a = 12 sigmoid(-p) - 6 (a stabilising torque in [-6, 6])."""
    nodes = [
        helper.make_node("ReduceMean", ["tokens"], ["m1"], axes=[1, 2], keepdims=0),
        helper.make_node("Unsqueeze", ["m1", "ax1"], ["m"]),
        helper.make_node("Mul", ["m", "zero"], ["m0"]),
        helper.make_node("Neg", ["proprio"], ["np_"]),
        helper.make_node("Add", ["np_", "m0"], ["x"]),
        helper.make_node("Sigmoid", ["x"], ["sg"]),
        helper.make_node("Mul", ["sg", "span"], ["sc"]),
        helper.make_node("Add", ["sc", "low"], ["action"]),
    ]
    inits = [
        _init("ax1", np.array([1], dtype=np.int64)),
        _init("zero", np.array(0.0, dtype=np.float32)),
        _init("span", np.array([12.0], dtype=np.float32)),
        _init("low", np.array([-6.0], dtype=np.float32)),
    ]
    return _model(
        nodes,
        [_vi("tokens", F32, ["N", t, d]), _vi("proprio", F32, ["N", 1])],
        [_vi("action", F32, ["N", 1])],
        inits,
        "policy",
    )


def _tensor(arr: np.ndarray) -> dict:
    dtype = {np.dtype(np.uint8): "uint8", np.dtype(np.float32): "float32"}[arr.dtype]
    data = arr.reshape(-1).tolist()
    if dtype == "float32":
        # repr of a Python float round-trips the float32 exactly
        data = [float(x) for x in arr.reshape(-1)]
    return {"dtype": dtype, "shape": list(arr.shape), "data": data}


def parity_set(files: dict, rng, n: int, s: int, t: int, d: int, h: int, a: int, p: int, low, high) -> dict:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = {k: ort.InferenceSession(v, so, providers=["CPUExecutionProvider"]) for k, v in files.items()}
    frames = rng.integers(0, 256, size=(n, s, s, 3), dtype=np.uint8)
    (tokens,) = sess["encoder"].run(None, {"frames": frames})
    hist_frames = rng.integers(0, 256, size=(n * h, s, s, 3), dtype=np.uint8)
    (hist,) = sess["encoder"].run(None, {"frames": hist_frames})
    hist = hist.reshape(n, h, t, d)
    actions = rng.uniform(low, high, size=(n, h, a)).astype(np.float32)
    proprio_h = rng.uniform(-3.0, 3.0, size=(n, h, p)).astype(np.float32)
    nt, np_ = sess["dynamics"].run(None, {"tokens": hist, "actions": actions, "proprio": proprio_h})
    proprio = rng.uniform(-3.0, 3.0, size=(n, p)).astype(np.float32)
    (b,) = sess["barrier"].run(None, {"tokens": tokens, "proprio": proprio})
    (pi,) = sess["policy"].run(None, {"tokens": tokens, "proprio": proprio})
    split = {}
    if "maneuver_value" in sess:
        (v,) = sess["maneuver_value"].run(None, {"tokens": tokens, "proprio": proprio})
        split["maneuver_value"] = {"inputs": {"tokens": _tensor(tokens), "proprio": _tensor(proprio)},
                                   "outputs": {"value": _tensor(v)}}
    if "dynamics_context" in sess:
        ctx_in = {"tokens": hist[:, :-1].copy(), "actions": actions[:, :-1].copy(), "proprio": proprio_h[:, :-1].copy()}
        (cache,) = sess["dynamics_context"].run(None, ctx_in)
        step_in = {"cache": cache, "tokens": hist[:, -1].copy(), "actions": actions[:, -1].copy(),
                   "proprio": proprio_h[:, -1].copy()}
        snt, snp = sess["dynamics_step"].run(None, step_in)
        split |= {
            "dynamics_context": {"inputs": {k: _tensor(v) for k, v in ctx_in.items()},
                                 "outputs": {"cache": _tensor(cache)}},
            "dynamics_step": {"inputs": {k: _tensor(v) for k, v in step_in.items()},
                              "outputs": {"next_tokens": _tensor(snt), "next_proprio": _tensor(snp)}},
        }
    return {
        "format_version": 1,
        "source": "onnxruntime (python) on the bundle's own ONNX files",
        "atol": 1e-5,
        "rtol": 1e-5,
        "encoder": {"inputs": {"frames": _tensor(frames)}, "outputs": {"tokens": _tensor(tokens)}},
        "dynamics": {
            "inputs": {"tokens": _tensor(hist), "actions": _tensor(actions), "proprio": _tensor(proprio_h)},
            "outputs": {"next_tokens": _tensor(nt), "next_proprio": _tensor(np_)},
        },
        "barrier": {
            "inputs": {"tokens": _tensor(tokens), "proprio": _tensor(proprio)},
            "outputs": {"barrier": _tensor(b)},
        },
        "policy": {
            "inputs": {"tokens": _tensor(tokens), "proprio": _tensor(proprio)},
            "outputs": {"action": _tensor(pi)},
        },
        **split,
    }


def io(name, dtype, shape):
    return {"name": name, "dtype": dtype, "shape": shape}


PENDULUM_ENV = {"id": "pendulum", "params": {"m": 1.0, "l": 1.0, "g": 9.81, "dt": 0.05, "max_torque": 6.0}}
DUBINS_ENV = {
    "id": "dubins",
    "params": {"speed": 1.0, "dt": 0.05, "max_turn_rate": 2.0, "arena_half": 1.5,
               "obstacle_radius": 0.5, "goal": [1.2, 1.2], "goal_radius": 0.1},
}


def manifest(s, t, d, h, a, p, low, high, alpha, hashes, name, b_out=1, env=None, cache=None) -> dict:
    m = _manifest(s, t, d, h, a, p, low, high, alpha, hashes, name, b_out, env)
    if cache is not None:
        m["format_version"] = 2
        m["models"]["dynamics_context"] = {
            "file": "dynamics_context.onnx",
            "inputs": [io("tokens", "float32", ["N", h - 1, t, d]), io("actions", "float32", ["N", h - 1, a]),
                       io("proprio", "float32", ["N", h - 1, p])],
            "outputs": [io("cache", "float32", ["N", cache])],
        }
        m["models"]["dynamics_step"] = {
            "file": "dynamics_step.onnx",
            "inputs": [io("cache", "float32", ["N", cache]), io("tokens", "float32", ["N", t, d]),
                       io("actions", "float32", ["N", a]), io("proprio", "float32", ["N", p])],
            "outputs": [io("next_tokens", "float32", ["N", t, d]), io("next_proprio", "float32", ["N", p])],
        }
    return m


def _manifest(s, t, d, h, a, p, low, high, alpha, hashes, name, b_out=1, env=None) -> dict:
    return {
        "format_version": 1,
        "name": name,
        "env": env or PENDULUM_ENV,
        "frame_size": s,
        "tokens": {"count": t, "dim": d},
        "proprio_dim": p,
        "action_dim": a,
        "action_box": {"low": list(low), "high": list(high)},
        "history": h,
        "alpha": alpha,
        "models": {
            "encoder": {
                "file": "encoder.onnx",
                "inputs": [io("frames", "uint8", ["N", s, s, 3])],
                "outputs": [io("tokens", "float32", ["N", t, d])],
            },
            "dynamics": {
                "file": "dynamics.onnx",
                "inputs": [
                    io("tokens", "float32", ["N", h, t, d]),
                    io("actions", "float32", ["N", h, a]),
                    io("proprio", "float32", ["N", h, p]),
                ],
                "outputs": [io("next_tokens", "float32", ["N", t, d]), io("next_proprio", "float32", ["N", p])],
            },
            "barrier": {
                "file": "barrier.onnx",
                "inputs": [io("tokens", "float32", ["N", t, d]), io("proprio", "float32", ["N", p])],
                "outputs": [io("barrier", "float32", ["N", b_out])],
            },
            "policy": {
                "file": "policy.onnx",
                "inputs": [io("tokens", "float32", ["N", t, d]), io("proprio", "float32", ["N", p])],
                "outputs": [io("action", "float32", ["N", a])],
            },
        },
        "parity": "parity.json",
        "files": hashes,
        "training": {"config": {"generator": "crates/lcbc-core/scripts/make_fixtures.py"}, "metrics": {}},
    }


def split_dynamics(full: bytes, t: int, d: int, h: int, a: int, p: int) -> tuple[bytes, bytes]:
    """The context and step models of the full dynamics graph ``full``: the cache is the first
    H-1 frames' inputs flattened, ``[N, (H-1)(T D + A + P)]``; the step model rebuilds the full
    inputs from it and the last frame, then runs ``full``'s nodes unchanged."""
    c = h - 1
    sizes = [c * t * d, c * a, c * p]
    cache = sum(sizes)
    names = ["tokens", "actions", "proprio"]
    ctx_nodes = [helper.make_node("Reshape", [n, "flat"], [f"{n}_flat"]) for n in names]
    ctx_nodes.append(helper.make_node("Concat", [f"{n}_flat" for n in names], ["cache"], axis=1))
    context = _model(
        ctx_nodes,
        [_vi("tokens", F32, ["N", c, t, d]), _vi("actions", F32, ["N", c, a]), _vi("proprio", F32, ["N", c, p])],
        [_vi("cache", F32, ["N", cache])],
        [_init("flat", np.array([0, -1], dtype=np.int64))],
        "dynamics_context",
    )
    g = onnx.load_from_string(full).graph
    nodes, inits = [], [_init("sizes", np.array(sizes, dtype=np.int64)), _init("ax1", np.array([1], dtype=np.int64))]
    nodes.append(helper.make_node("Split", ["cache", "sizes"], [f"{n}_ctx_flat" for n in names], axis=1))
    for n, shape in zip(names, ([0, c, t, d], [0, c, a], [0, c, p])):
        inits.append(_init(f"{n}_ctx_shape", np.array(shape, dtype=np.int64)))
        nodes.append(helper.make_node("Reshape", [f"{n}_ctx_flat", f"{n}_ctx_shape"], [f"{n}_ctx"]))
        nodes.append(helper.make_node("Unsqueeze", [n, "ax1"], [f"{n}_last"]))
        nodes.append(helper.make_node("Concat", [f"{n}_ctx", f"{n}_last"], [f"full_{n}"], axis=1))
    rename = {n: f"full_{n}" for n in names}
    for node in g.node:
        node = copy_node(node)
        node.input[:] = [rename.get(x, x) for x in node.input]
        nodes.append(node)
    taken = {i.name for i in inits}
    inits += [i for i in g.initializer if i.name not in taken]
    step = _model(
        nodes,
        [_vi("cache", F32, ["N", cache]), _vi("tokens", F32, ["N", t, d]), _vi("actions", F32, ["N", a]),
         _vi("proprio", F32, ["N", p])],
        [_vi("next_tokens", F32, ["N", t, d]), _vi("next_proprio", F32, ["N", p])],
        inits,
        "dynamics_step",
    )
    return context, step


def copy_node(node: onnx.NodeProto) -> onnx.NodeProto:
    out = onnx.NodeProto()
    out.CopyFrom(node)
    return out


def analytic_values(t: int, d: int) -> bytes:
    """V = [1 - (p - 0.3)^2, 1 - (p + 0.3)^2] + 0 * mean(tokens) -> [N, 2]."""
    nodes = [
        helper.make_node("ReduceMean", ["tokens"], ["m1"], axes=[1, 2], keepdims=0),
        helper.make_node("Unsqueeze", ["m1", "ax1"], ["m"]),
        helper.make_node("Mul", ["m", "zero"], ["m0"]),
        helper.make_node("Sub", ["proprio", "shift"], ["q"]),
        helper.make_node("Mul", ["q", "q"], ["q2"]),
        helper.make_node("Sub", ["one", "q2"], ["v0"]),
        helper.make_node("Add", ["v0", "m0"], ["value"]),
    ]
    inits = [
        _init("ax1", np.array([1], dtype=np.int64)),
        _init("zero", np.array(0.0, dtype=np.float32)),
        _init("one", np.array(1.0, dtype=np.float32)),
        _init("shift", np.array([[0.3, -0.3]], dtype=np.float32)),
    ]
    return _model(
        nodes,
        [_vi("tokens", F32, ["N", t, d]), _vi("proprio", F32, ["N", 1])],
        [_vi("value", F32, ["N", 2])],
        inits,
        "maneuver_value",
    )


def kernel_error_policy(t: int, d: int, p: int, a: int) -> bytes:
    """``action = Gather(proprio, [5], axis=1)``: shapes check, the index does not."""
    nodes = [helper.make_node("Gather", ["proprio", "idx"], ["action"], axis=1)]
    inits = [_init("idx", np.array([5], dtype=np.int64))]
    return _model(
        nodes,
        [_vi("tokens", F32, ["N", t, d]), _vi("proprio", F32, ["N", p])],
        [_vi("action", F32, ["N", a])],
        inits,
        "policy_kernel_error",
    )


def write_bundle(out: str, name: str, models: dict, dims: dict, alpha: float, seed: int, n_parity: int,
                 env=None, cache=None, maneuvers=None) -> None:
    os.makedirs(out, exist_ok=True)
    for k, v in models.items():
        with open(os.path.join(out, f"{k}.onnx"), "wb") as f:
            f.write(v)
    par = parity_set(models, np.random.default_rng(seed + 1000), n_parity, **dims)
    with open(os.path.join(out, "parity.json"), "w") as f:
        json.dump(par, f, separators=(",", ":"))
        f.write("\n")
    hashes = {}
    for fname in [f"{k}.onnx" for k in models] + ["parity.json"]:
        with open(os.path.join(out, fname), "rb") as f:
            hashes[fname] = hashlib.sha256(f.read()).hexdigest()
    m = manifest(alpha=alpha, hashes=hashes, name=name, env=env, cache=cache, **dims)
    if maneuvers is not None:
        k = len(maneuvers["actions"])
        m["format_version"] = 3
        m["models"]["maneuver_value"] = {
            "file": "maneuver_value.onnx",
            "inputs": [io("tokens", "float32", ["N", dims["t"], dims["d"]]),
                       io("proprio", "float32", ["N", dims["p"]])],
            "outputs": [io("value", "float32", ["N", k])],
        }
        m["maneuver_values"] = maneuvers
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(m, f, indent=2)
        f.write("\n")


def main() -> None:
    here = os.path.dirname(os.path.abspath(__file__))
    root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "tests", "fixtures")
    low, high = [-6.0], [6.0]

    # tiny: random weights
    rng = np.random.default_rng(0)
    dims = dict(s=16, t=16, d=8, h=3, a=1, p=1, low=low, high=high)
    tiny = {
        "encoder": encoder(rng, 16, 4, 8),
        "dynamics": dynamics(rng, 16, 8, 3, 1, 1),
        "barrier": head(rng, 16, 8, 1, 1, "barrier"),
        "policy": head(rng, 16, 8, 1, 1, "policy", low=low, high=high),
    }
    write_bundle(os.path.join(root, "tiny"), "tiny", tiny, dims, 0.9, 0, 4)

    # analytic: hand-checkable filter behaviour
    analytic = {
        "encoder": tiny["encoder"],
        "dynamics": analytic_dynamics(16, 8, 3, 1, 1),
        "barrier": analytic_barrier(16, 8),
        "policy": analytic_policy(16, 8),
    }
    write_bundle(os.path.join(root, "analytic"), "analytic", analytic, dims, 0.5, 1, 4)

    # default size: for the benchmarks
    rng = np.random.default_rng(2)
    ddims = dict(s=64, t=64, d=64, h=3, a=1, p=1, low=low, high=high)
    default = {
        "encoder": encoder(rng, 64, 8, 64),
        "dynamics": dynamics(rng, 64, 64, 3, 1, 1),
        "barrier": head(rng, 64, 64, 1, 1, "barrier"),
        "policy": head(rng, 64, 64, 1, 1, "policy", low=low, high=high),
    }
    write_bundle(os.path.join(root, "default"), "default", default, ddims, 0.9, 2, 1)

    # variants for the bad-input catalogue (same dims as tiny)
    vdir = os.path.join(root, "variants")
    os.makedirs(vdir, exist_ok=True)
    rng = np.random.default_rng(3)
    variants = {
        "encoder_float_input.onnx": encoder(rng, 16, 4, 8, in_dtype=F32),
        "barrier_wrong_shape.onnx": head(rng, 16, 8, 1, 2, "barrier"),
        "barrier_nan.onnx": head(rng, 16, 8, 1, 1, "barrier", nan=True),
        "policy_wrong_name.onnx": head(rng, 16, 8, 1, 1, "policy", low=low, high=high, out_name="act"),
        "encoder_wrong_size.onnx": encoder(rng, 32, 4, 8),
        # a world model that predicts NaN everywhere (the analytic bundle's dynamics)
        "dynamics_nan.onnx": analytic_dynamics(16, 8, 3, 1, 1, nan=True),
        # a policy that passes every contract check and fails inside an ONNX
        # Runtime kernel when run (ONNX Runtime logs such failures itself)
        "policy_kernel_error.onnx": kernel_error_policy(16, 8, 1, 1),
    }
    for k, v in variants.items():
        with open(os.path.join(vdir, k), "wb") as f:
            f.write(v)

    # dubins: random weights at the tiny size, for the Dubins car
    rng = np.random.default_rng(4)
    dlow, dhigh = [-2.0], [2.0]
    dub_dims = dict(s=16, t=16, d=8, h=3, a=1, p=1, low=dlow, high=dhigh)
    dub = {
        "encoder": encoder(rng, 16, 4, 8),
        "dynamics": dynamics(rng, 16, 8, 3, 1, 1),
        "barrier": head(rng, 16, 8, 1, 1, "barrier"),
        "policy": head(rng, 16, 8, 1, 1, "policy", low=dlow, high=dhigh),
    }
    write_bundle(os.path.join(root, "dubins"), "dubins", dub, dub_dims, 0.9, 4, 4, env=DUBINS_ENV)

    # positive: B > 0 everywhere (an empty certified set: verify says violated)
    positive = dict(analytic, barrier=analytic_barrier(16, 8, one=-1.0))
    write_bundle(os.path.join(root, "positive"), "positive", positive, dims, 0.5, 5, 4)

    # split: the tiny bundle in format version 2
    ctx, step = split_dynamics(tiny["dynamics"], 16, 8, 3, 1, 1)
    split = dict(tiny, dynamics_context=ctx, dynamics_step=step)
    write_bundle(os.path.join(root, "split"), "split", split, dims, 0.9, 0, 4, cache=2 * (16 * 8 + 1 + 1))

    # values: the analytic bundle in format version 3 with maneuver values
    actx, astep = split_dynamics(analytic["dynamics"], 16, 8, 3, 1, 1)
    values = dict(analytic, dynamics_context=actx, dynamics_step=astep, maneuver_value=analytic_values(16, 8))
    write_bundle(os.path.join(root, "values"), "values", values, dims, 0.5, 6, 4, cache=2 * (16 * 8 + 1 + 1),
                 maneuvers={"actions": [[-6.0], [6.0]], "hold_steps": 10, "margin": 0.9,
                            "definition": {"value": "hand-written: 1 - (p -+ 0.3)^2"}})


if __name__ == "__main__":
    main()
