"""Stage 5: the bundle of docs/bundle.md.

``<run>/bundle/``: ``encoder.onnx`` and ``dynamics.onnx`` (copied from
``<run>/export/``), ``barrier.onnx`` and ``policy.onnx`` (exported here with the
contract's names ``tokens``, ``proprio`` -> ``barrier [N,1]`` / ``action [N,A]``,
batch ``N`` dynamic, single file, torch vs onnxruntime parity checked),
``dynamics_context.onnx`` and ``dynamics_step.onnx`` (the split dynamics, exported and
proved equal to ``dynamics.onnx`` by :mod:`.split`; when H >= 2 and ``token_velocity`` is
off), ``parity.json`` (every role's inputs and torch outputs) and ``manifest.json``
(format version 2 with the split, else 1; env id and params, frame size, token shape,
dims, action box, H, alpha, sha256 of every file, training config and metrics).
The manifest itself is not hashed, so the evaluation stage can add its numbers.

The stage runs on the CPU whatever ``--device`` / ``SafetyConfig.device`` says: B, pi and d are
loaded from their safetensors onto the CPU and exported from there (ONNX export and the
onnxruntime parity check are CPU work), so a bundle does not depend on where its models trained.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import torch

import lcbc

from .barrier_policy import load_safety
from .data import encode_frames, env_dims
from .export import DYNAMICS_IO, export_onnx, parity_batch_and_row, parity_json
from .runs import Timer, read_json, write_json

FORMAT_VERSION = 1
"""The format written before the split is added (:func:`.split.add_split` makes it 2)."""
BARRIER_IO = (["tokens", "proprio"], ["barrier"])
POLICY_IO = (["tokens", "proprio"], ["action"])


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _sig(name: str, dtype: str, shape: list) -> dict:
    return {"name": name, "dtype": dtype, "shape": shape}


def signatures(s: int, t: int, d: int, h: int, a: int, p: int) -> dict:
    return {
        "encoder": {"file": "encoder.onnx", "inputs": [_sig("frames", "uint8", ["N", s, s, 3])],
                    "outputs": [_sig("tokens", "float32", ["N", t, d])]},
        "dynamics": {"file": "dynamics.onnx",
                     "inputs": [_sig("tokens", "float32", ["N", h, t, d]), _sig("actions", "float32", ["N", h, a]),
                                _sig("proprio", "float32", ["N", h, p])],
                     "outputs": [_sig("next_tokens", "float32", ["N", t, d]),
                                 _sig("next_proprio", "float32", ["N", p])]},
        "barrier": {"file": "barrier.onnx",
                    "inputs": [_sig("tokens", "float32", ["N", t, d]), _sig("proprio", "float32", ["N", p])],
                    "outputs": [_sig("barrier", "float32", ["N", 1])]},
        "policy": {"file": "policy.onnx",
                   "inputs": [_sig("tokens", "float32", ["N", t, d]), _sig("proprio", "float32", ["N", p])],
                   "outputs": [_sig("action", "float32", ["N", a])]},
    }


def rehash(bundle: Path) -> dict:
    """Recompute ``files`` of ``bundle``'s manifest (every model and the parity file)."""
    man = read_json(bundle / "manifest.json")
    names = [m["file"] for m in man["models"].values()]
    man["files"] = {name: sha256(bundle / name) for name in (*names, man["parity"])}
    write_json(bundle / "manifest.json", man)
    return man


def write_bundle(run: str | Path, log=print, name: str | None = None) -> Path:
    """Stage ``bundle``: export B and pi, assemble ``<run>/bundle/`` and validate it with lcbc.Monitor
    (on the CPU: see the module docs)."""
    from .pretrain_encoder import load_encoder

    from .config import RunConfig
    from .evaluate import load_dynamics
    from .export import export_dynamics

    run = Path(run)
    timer = Timer()
    # the certify stage's B, pi and d when it ran (its robust.json is written last)
    certified = (run / "certify" / "robust.json").is_file()
    barrier, policy, cfg = load_safety(run, "certify" if certified else "safety")  # on the CPU
    if cfg.threads:  # the run's own thread count: the torch parity outputs depend on it
        torch.set_num_threads(cfg.threads)
    enc = load_encoder(run)
    exp = run / "export"
    for f in ("encoder.onnx", "dynamics.onnx", "parity.json"):
        if not (exp / f).is_file():
            raise FileNotFoundError(f"no {exp / f} (run `lcbc-train export` first)")
    out = run / "bundle"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    shutil.copyfile(exp / "encoder.onnx", out / "encoder.onnx")
    wm_parity = read_json(exp / "parity.json")
    dyn = load_dynamics(run, run / "certify" / "dynamics.safetensors" if certified else None)
    if certified:
        # d fine-tuned for B-consistency: exported again, parity on the world model's own inputs
        ins = wm_parity["dynamics"]["inputs"]  # in the graph's input order (the JSON's is sorted)
        feeds = {k: np.asarray(ins[k]["data"], dtype=np.float32).reshape(ins[k]["shape"]) for k in DYNAMICS_IO[0]}
        r_dyn = export_dynamics(dyn, out / "dynamics.onnx", RunConfig.from_dict(read_json(exp / "config.json")),
                                feeds=feeds)
        wm_parity = {**wm_parity, "dynamics": parity_json({"dynamics": r_dyn})["dynamics"]}
    else:
        shutil.copyfile(exp / "dynamics.onnx", out / "dynamics.onnx")
    env = cfg.env
    dims = env_dims(env)
    # Parity inputs: real frames of states in C and U, encoded.
    b = cfg.parity_batch
    states = np.concatenate([lcbc.sample(env, "C", (b + 1) // 2, seed=cfg.seed + 50),
                             lcbc.sample(env, "U", b // 2, seed=cfg.seed + 51)])
    with torch.no_grad():
        tok = encode_frames(enc, lcbc.render(env, states, enc.frame_size), torch.device("cpu")).numpy()
    prop = np.asarray(lcbc.proprio(env, states), dtype=np.float32).reshape(len(states), -1)
    feeds = {"tokens": np.ascontiguousarray(tok), "proprio": np.ascontiguousarray(prop)}
    results = {}
    for role, module, io in (("barrier", barrier, BARRIER_IO), ("policy", policy, POLICY_IO)):
        path = out / f"{role}.onnx"
        export_onnx(module, tuple(torch.from_numpy(v[:2]) for v in feeds.values()), path, io, 18, "torchscript")
        worst, outs = parity_batch_and_row(module, path, feeds, io[1], cfg.atol)
        results[role] = {"max_abs": worst, "inputs": feeds, "outputs": outs}
    par = parity_json(results)
    par = {**{k: wm_parity[k] for k in ("format_version", "atol", "rtol", "encoder", "dynamics")},
           "barrier": par["barrier"], "policy": par["policy"]}
    write_json(out / "parity.json", par)
    wm_cfg = read_json(run / "export" / "config.json")
    # the safety section is recorded once, resolved, under "barrier_policy"
    wm_cfg.pop("safety", None)
    wm_metrics = {stage: read_json(run / stage / "metrics.json") for stage in ("encoder", "dynamics", "export")
                  if (run / stage / "metrics.json").is_file()}
    for m in wm_metrics.values():
        m.pop("history", None)
    safety_metrics = read_json(run / "safety" / "metrics.json")
    safety_metrics.pop("history", None)
    if certified:
        certify_metrics = read_json(run / "certify" / "metrics.json")
        robust = read_json(run / "certify" / "robust.json")
    h = int(wm_cfg["dynamics"]["model"]["history"])
    manifest = {
        "format_version": FORMAT_VERSION,
        "name": name or f"{env}-{enc.kind}",
        "env": {"id": env, "params": dict(dims["params"])},
        "frame_size": enc.frame_size,
        "tokens": {"count": enc.num_tokens, "dim": enc.dim},
        "proprio_dim": dims["proprio_dim"], "action_dim": dims["action_dim"],
        "action_box": {"low": dims["action_low"], "high": dims["action_high"]},
        "history": h,
        "alpha": cfg.certify.alpha if certified else cfg.loss.alpha,
        "models": signatures(enc.frame_size, enc.num_tokens, enc.dim, h, dims["action_dim"], dims["proprio_dim"]),
        "parity": "parity.json",
        "files": {},
        "training": {
            "config": {"world_model": wm_cfg, "barrier_policy": cfg.to_dict()},
            "metrics": {"world_model": wm_metrics, "barrier_policy": safety_metrics,
                        "export_parity_max_abs": {r: v["max_abs"] for r, v in results.items()},
                        "bytes": {}},
        },
    }
    if certified:
        manifest["training"]["metrics"]["certify"] = certify_metrics
        manifest["robust"] = robust
    if h >= 2 and not dyn.cfg.token_velocity:
        from .split import add_split
        ec = RunConfig.from_dict(wm_cfg).export
        manifest = add_split(out, manifest, par, dyn, ec.opset, ec.atol)
        write_json(out / "parity.json", par)
    write_json(out / "manifest.json", manifest)
    man = rehash(out)
    files = [m["file"] for m in man["models"].values()]
    man["training"]["metrics"]["bytes"] = {f: (out / f).stat().st_size for f in (*files, "parity.json")}
    man["training"]["metrics"]["bytes"]["total"] = sum(man["training"]["metrics"]["bytes"].values())
    write_json(out / "manifest.json", man)
    mon = lcbc.Monitor(out)  # checks hashes, signatures, and reproduces parity.json
    del mon
    log(f"bundle: {out} ({man['training']['metrics']['bytes']['total'] / 1e6:.2f} MB) loads in lcbc.Monitor; "
        f"parity {json.dumps(man['training']['metrics']['export_parity_max_abs'])} in {timer():.1f}s")
    return out
