"""Stage 3: single-file ONNX of the encoder and the dynamics, with parity.

``encoder.onnx``: ``frames`` uint8 ``[N,S,S,3]`` -> ``tokens`` float32 ``[N,T,D]``
(normalisation inside the graph; the ``small`` encoder's graph written node by node by
:func:`graphs.encoder_graph`, DINOv2's by the torch exporter). ``dynamics.onnx``: ``tokens`` ``[N,H,T,D]``,
``actions`` ``[N,H,A]``, ``proprio`` ``[N,H,P]`` -> ``next_tokens`` ``[N,T,D]``,
``next_proprio`` ``[N,P]``. The batch dim is dynamic (checked at two batch
sizes); every export runs torch and onnxruntime on the same inputs and fails if
they differ by more than ``export.atol`` (max abs). The parity inputs and the
torch outputs are written in docs/bundle.md's ``parity.json`` layout.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from .config import RunConfig

ENCODER_IO = (["frames"], ["tokens"])
DYNAMICS_IO = (["tokens", "actions", "proprio"], ["next_tokens", "next_proprio"])


class ParityError(RuntimeError):
    pass


def export_onnx(module: torch.nn.Module, args: tuple[torch.Tensor, ...], path: Path,
                names: tuple[list[str], list[str]], opset: int, exporter: str) -> None:
    """Export ``module`` to one ONNX file with a dynamic batch dim ``N``."""
    inputs, outputs = names
    module = module.to("cpu").eval()
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        if exporter == "dynamo":
            n = torch.export.Dim("N", min=1, max=1 << 20)
            torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs,
                              opset_version=opset, dynamo=True, external_data=False,
                              dynamic_shapes=tuple({0: n} for _ in args), verbose=False)
        else:
            axes = {name: {0: "N"} for name in inputs + outputs}
            torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs,
                              opset_version=opset, dynamo=False, dynamic_axes=axes)
    model = onnx.load(str(path))  # single file: no external data may remain
    for init in model.graph.initializer:
        if init.data_location == onnx.TensorProto.EXTERNAL:
            raise RuntimeError(f"{path}: initializer {init.name} stored outside the file")
    # Declare the contract's shapes: batch "N", every other dim fixed (the
    # TorchScript exporter leaves some output dims symbolic).
    with torch.no_grad():
        ref = module(*args)
    ref = ref if isinstance(ref, tuple) else (ref,)
    for vi, t in list(zip(model.graph.input, args)) + list(zip(model.graph.output, ref)):
        dims = vi.type.tensor_type.shape.dim
        if len(dims) != t.ndim:
            raise RuntimeError(f"{path}: {vi.name} has rank {len(dims)}, expected {t.ndim}")
        for i, d in enumerate(dims):
            if i == 0:
                d.Clear()
                d.dim_param = "N"
            else:
                d.Clear()
                d.dim_value = int(t.shape[i])
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))


def session(path: Path, threads: int = 1) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


@torch.no_grad()
def parity(module: torch.nn.Module, path: Path, feeds: dict[str, np.ndarray], out_names: list[str],
           atol: float) -> tuple[float, dict[str, np.ndarray]]:
    """Max abs difference torch vs onnxruntime on ``feeds``; raises above ``atol``."""
    ref = module(*(torch.from_numpy(v) for v in feeds.values()))
    ref = ref if isinstance(ref, tuple) else (ref,)
    got = session(path).run(out_names, feeds)
    worst = 0.0
    outs = {}
    for name, r, g in zip(out_names, ref, got):
        r = r.numpy()
        if r.shape != g.shape:
            raise ParityError(f"{path.name}: {name} has shape {g.shape} in onnxruntime, {r.shape} in torch")
        worst = max(worst, float(np.abs(r - g).max()))
        outs[name] = r
    if not np.isfinite(worst) or worst > atol:
        raise ParityError(f"{path.name}: torch vs onnxruntime max abs {worst:.3g} > atol {atol:g}")
    return worst, outs


def parity_batch_and_row(module: torch.nn.Module, path: Path, feeds: dict[str, np.ndarray], out_names: list[str],
                         atol: float) -> tuple[float, dict[str, np.ndarray]]:
    """:func:`parity` on the whole batch of ``feeds`` and on its first row alone (a batch of
    one takes other kernels in onnxruntime); the larger max abs difference and the batch's
    torch outputs."""
    worst, outs = parity(module, path, feeds, out_names, atol)
    worst1, _ = parity(module, path, {k: v[:1] for k, v in feeds.items()}, out_names, atol)
    return max(worst, worst1), outs


def _tensor(x: np.ndarray) -> dict:
    return {"dtype": str(x.dtype), "shape": list(x.shape), "data": x.reshape(-1).tolist()}


def export_encoder(enc: torch.nn.Module, path: Path, cfg: RunConfig, frames: np.ndarray | None = None,
                   seed: int = 0) -> dict:
    """Export + parity at batch ``parity_batch`` and 1. ``frames`` (real ones) if given."""
    ec = cfg.export
    s = enc.frame_size
    rng = np.random.default_rng(seed)
    if frames is None:
        frames = rng.integers(0, 256, size=(ec.parity_batch, s, s, 3), dtype=np.uint8)
    frames = np.ascontiguousarray(frames[: ec.parity_batch])
    if getattr(enc, "kind", None) == "small":  # written node by node (graphs.encoder_graph)
        from .graphs import encoder_graph
        onnx.save(encoder_graph(enc.to("cpu").eval(), ec.opset), str(path))
    else:
        export_onnx(enc, (torch.from_numpy(frames[:2]),), path, ENCODER_IO, ec.opset, ec.exporter)
    worst, outs = parity(enc, path, {"frames": frames}, ENCODER_IO[1], ec.atol)
    worst1, _ = parity(enc, path, {"frames": frames[:1]}, ENCODER_IO[1], ec.atol)
    return {"max_abs": max(worst, worst1), "inputs": {"frames": frames}, "outputs": outs}


def export_dynamics(model: torch.nn.Module, path: Path, cfg: RunConfig,
                    feeds: dict[str, np.ndarray] | None = None, seed: int = 0) -> dict:
    ec = cfg.export
    if feeds is None:
        rng = np.random.default_rng(seed)
        b, h = ec.parity_batch, model.history
        lo = model.action_center - model.action_half
        feeds = {
            "tokens": (model.token_mean + model.token_std * torch.from_numpy(
                rng.standard_normal((b, h, model.num_tokens, model.token_dim)).astype(np.float32))).numpy(),
            "actions": (lo + 2 * model.action_half * torch.from_numpy(
                rng.random((b, h, model.action_dim)).astype(np.float32))).numpy(),
            "proprio": (model.proprio_mean + model.proprio_std * torch.from_numpy(
                rng.standard_normal((b, h, model.proprio_dim)).astype(np.float32))).numpy(),
        }
    feeds = {k: np.ascontiguousarray(v[: ec.parity_batch].astype(np.float32)) for k, v in feeds.items()}
    args = tuple(torch.from_numpy(v[:2]) for v in feeds.values())
    export_onnx(model, args, path, DYNAMICS_IO, ec.opset, ec.exporter)
    worst, outs = parity(model, path, feeds, DYNAMICS_IO[1], ec.atol)
    worst1, _ = parity(model, path, {k: v[:1] for k, v in feeds.items()}, DYNAMICS_IO[1], ec.atol)
    return {"max_abs": max(worst, worst1), "inputs": feeds, "outputs": outs}


def parity_json(results: dict[str, dict], atol: float = 1e-5, rtol: float = 1e-5) -> dict:
    """docs/bundle.md's parity layout for the exported roles."""
    out: dict = {"format_version": 1, "atol": atol, "rtol": rtol}
    for role, r in results.items():
        out[role] = {"inputs": {k: _tensor(v) for k, v in r["inputs"].items()},
                     "outputs": {k: _tensor(v) for k, v in r["outputs"].items()}}
    return out


def export_run(cfg: RunConfig, run: str | Path, log=print) -> dict:
    """Stage ``export``: ``<run>/export/{encoder.onnx, dynamics.onnx, parity.json, metrics.json}``."""
    import lcbc

    from .evaluate import load_dynamics
    from .pretrain_encoder import load_encoder
    from .runs import Timer, environment, seed_everything, setup_torch, stage_dir, write_json

    out = stage_dir(run, "export")
    setup_torch(cfg)
    seed_everything(cfg.seed)
    timer = Timer()
    enc = load_encoder(run).to("cpu")
    model = load_dynamics(run).to("cpu")
    dc = cfg.dynamics.data
    h = model.history
    b = cfg.export.parity_batch
    # Parity inputs from real held-out episodes: frames, then their tokens as history.
    ep = lcbc.generate(dc.env, policy="random", episodes=dc.episodes, steps=dc.steps, frame_size=dc.frame_size,
                       seed=dc.seed, start=dc.episodes - b, stop=dc.episodes)
    frames = np.ascontiguousarray(ep["frames"][:, :h].reshape(-1, dc.frame_size, dc.frame_size, 3))
    r_enc = export_encoder(enc, out / "encoder.onnx", cfg, frames=frames[::h])
    with torch.no_grad():
        toks = enc(torch.from_numpy(frames)).reshape(b, h, enc.num_tokens, enc.dim).numpy()
    acts = ep["actions"][:, :h]
    prop = ep["proprio"][:, :h]
    feeds = {"tokens": toks, "actions": (acts[..., None] if acts.ndim == 2 else acts),
             "proprio": (prop[..., None] if prop.ndim == 2 else prop)}
    r_dyn = export_dynamics(model, out / "dynamics.onnx", cfg, feeds=feeds)
    write_json(out / "parity.json", parity_json({"encoder": r_enc, "dynamics": r_dyn}))
    metrics = {"parity_max_abs": {"encoder": r_enc["max_abs"], "dynamics": r_dyn["max_abs"]},
               "atol": cfg.export.atol, "exporter": cfg.export.exporter, "opset": cfg.export.opset,
               "encoder": {"kind": enc.kind, "frame_size": enc.frame_size, "tokens": [enc.num_tokens, enc.dim]},
               "bytes": {"encoder.onnx": (out / "encoder.onnx").stat().st_size,
                         "dynamics.onnx": (out / "dynamics.onnx").stat().st_size},
               "seconds": timer(), "environment": environment()}
    write_json(out / "config.json", cfg.to_dict())
    write_json(out / "metrics.json", metrics)
    log(f"export: encoder parity {r_enc['max_abs']:.2e}, dynamics parity {r_dyn['max_abs']:.2e} "
        f"(atol {cfg.export.atol:g}) -> {out}")
    return metrics
