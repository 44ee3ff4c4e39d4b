"""The context/candidate split of the dynamics (docs/bundle.md, format version 2).

Under the frame-block causal mask only the last frame's tokens depend on the candidate
action, so the world model's step is two graphs: ``dynamics_context.onnx`` runs the first
H-1 frames once per history and returns every block's keys and values (the *cache*),
``dynamics_step.onnx`` runs the last frame's T tokens against that cache, once per
candidate. :func:`export_split` exports both from a torch :class:`LatentDynamics`, checks
torch against onnxruntime for each (the parity cases), and proves on real inputs that
``step(context(x[:, :H-1]), x[:, H-1])`` in onnxruntime equals the full graph
``dynamics.onnx`` in onnxruntime to ``SPLIT_ATOL`` (the proof is written to the manifest).

:func:`split_bundle` (``lcbc-train split-bundle``) upgrades a format-1 bundle written by
``lcbc-train`` (or exports a format-2 bundle's split again, e.g. after the exporter improved):
it rebuilds d in torch from the manifest's training config, lifts its weights out of
``dynamics.onnx`` (:func:`lift_dynamics`, checked against that graph), exports the split and
writes a format-2 bundle. Every other file is copied unchanged.

:func:`encoder_bundle` (``lcbc-train encoder-graph``) writes a bundle's small-encoder graph
anew (:func:`graphs.encoder_graph`), lifted by :func:`lift_encoder` and proved against the
previous graph. Both rewrite a bundle through :func:`rewrite_bundle` (a failed run changes
nothing).
"""

from __future__ import annotations

import copy
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from .config import DynamicsConfig, EncoderConfig
from .dynamics import DynamicsContext, DynamicsStep, LatentDynamics
from .encoder import SmallViT, build_encoder
from .export import DYNAMICS_IO, ENCODER_IO, ParityError, export_onnx, parity, parity_batch_and_row, session
from .graphs import context_graph, encoder_from_graph, encoder_graph, step_graph

CONTEXT_IO = (["tokens", "actions", "proprio"], ["cache"])
STEP_IO = (["cache", "tokens", "actions", "proprio"], ["next_tokens", "next_proprio"])
SPLIT_FILES = ("dynamics_context.onnx", "dynamics_step.onnx")
SPLIT_ATOL = 1e-5
"""Largest |split - full| (onnxruntime against onnxruntime) an export may show."""
PARITY_SPLIT_ROWS = 1
"""Rows of the split's two cases in ``parity.json`` (see :func:`add_split`)."""
PROOF_WINDOWS = 256
"""Real windows (rendered, encoded, random actions) the proof runs on, besides the parity rows."""


def split_inputs(feeds: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The full graph's ``tokens/actions/proprio [N,H,...]`` as the context's inputs (the first
    H-1 frames) and the step's last-frame inputs (without the cache)."""
    ctx = {k: np.ascontiguousarray(feeds[k][:, :-1]) for k in CONTEXT_IO[0]}
    last = {k: np.ascontiguousarray(feeds[k][:, -1]) for k in CONTEXT_IO[0]}
    return ctx, last


def run_split(context: Path, step: Path, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    """``step(context(...))`` in onnxruntime on full-graph ``feeds``."""
    ctx, last = split_inputs(feeds)
    (cache,) = session(context).run(CONTEXT_IO[1], ctx)
    return session(step).run(STEP_IO[1], {"cache": cache, **last})


def prove_split(full: Path, context: Path, step: Path, feeds: dict[str, np.ndarray],
                barrier: Path | None = None) -> dict:
    """Max |split - full| of both outputs (and of B at them, given ``barrier``) on ``feeds``;
    raises :class:`ParityError` above :data:`SPLIT_ATOL`."""
    want = session(full).run(DYNAMICS_IO[1], feeds)
    got = run_split(context, step, feeds)
    proof = {"rows": int(feeds["tokens"].shape[0]), "atol": SPLIT_ATOL}
    for name, w, g in zip(DYNAMICS_IO[1], want, got):
        proof[f"max_abs_{name}"] = float(np.abs(w - g).max())
    if barrier is not None:
        b = session(barrier)
        bw, bg = (b.run(["barrier"], {"tokens": o[0], "proprio": o[1]})[0] for o in (want, got))
        proof["max_abs_barrier"] = float(np.abs(bw - bg).max())
    worst = max(v for k, v in proof.items() if k.startswith("max_abs_"))
    if not np.isfinite(worst) or worst > SPLIT_ATOL:
        raise ParityError(f"split vs full dynamics: max abs {worst:.3g} > {SPLIT_ATOL:g} on {proof['rows']} rows")
    return proof


def export_split(model: LatentDynamics, out: Path, feeds: dict[str, np.ndarray], opset: int,
                 atol: float) -> dict:
    """Write ``dynamics_context.onnx`` and ``dynamics_step.onnx`` (:mod:`graphs`) into
    ``out`` with torch vs onnxruntime parity on ``feeds`` (full-graph inputs, the parity rows)
    and at batch 1.

    Returns ``{"dynamics_context": {max_abs, inputs, outputs}, "dynamics_step": {...}}``
    (the layout :func:`export.parity_json` takes).
    """
    model = model.to("cpu").eval()
    ctx, last = split_inputs(feeds)
    results = {}

    def one(role: str, graph, module: torch.nn.Module, io: tuple[list[str], list[str]], ins: dict) -> dict:
        path = out / f"{role}.onnx"
        onnx.save(graph(model, opset), str(path))
        worst, outs = parity_batch_and_row(module, path, ins, io[1], atol)
        return {"max_abs": worst, "inputs": ins, "outputs": outs}

    results["dynamics_context"] = one("dynamics_context", context_graph, DynamicsContext(model), CONTEXT_IO, ctx)
    cache = np.ascontiguousarray(results["dynamics_context"]["outputs"]["cache"])
    results["dynamics_step"] = one("dynamics_step", step_graph, DynamicsStep(model), STEP_IO,
                                    {"cache": cache, **last})
    return results


def split_signatures(t: int, d: int, h: int, a: int, p: int, cache: list[int]) -> dict:
    """The manifest entries of the two split models (docs/bundle.md)."""
    def sig(name: str, shape: list) -> dict:
        return {"name": name, "dtype": "float32", "shape": ["N", *shape]}
    return {
        "dynamics_context": {"file": SPLIT_FILES[0],
                             "inputs": [sig("tokens", [h - 1, t, d]), sig("actions", [h - 1, a]),
                                        sig("proprio", [h - 1, p])],
                             "outputs": [sig("cache", cache)]},
        "dynamics_step": {"file": SPLIT_FILES[1],
                          "inputs": [sig("cache", cache), sig("tokens", [t, d]), sig("actions", [a]),
                                     sig("proprio", [p])],
                          "outputs": [sig("next_tokens", [t, d]), sig("next_proprio", [p])]},
    }


# ---- lifting d out of a format-1 bundle ----

def _model_of(manifest: dict) -> LatentDynamics:
    """An untrained d with the architecture the manifest's training config records."""
    try:
        mcfg = manifest["training"]["config"]["world_model"]["dynamics"]["model"]
    except (KeyError, TypeError) as e:
        raise ValueError("the manifest has no training.config.world_model.dynamics.model: "
                         "only bundles written by lcbc-train can be split") from e
    box = manifest["action_box"]
    return LatentDynamics(DynamicsConfig.from_dict(mcfg), manifest["tokens"]["count"], manifest["tokens"]["dim"],
                          manifest["action_dim"], manifest["proprio_dim"], box["low"], box["high"]).eval()


def _initializer_map(module: torch.nn.Module, args: tuple[torch.Tensor, ...], io: tuple[list[str], list[str]],
                     exporter: str, opset: int) -> dict[str, tuple[str, bool]]:
    """ONNX initializer name -> (state-dict key, transposed) for ``module``'s architecture: a
    copy with distinct random weights is exported the same way (on ``args``) and each
    initializer is matched to the one parameter it equals (weights of a MatMul appear
    transposed and unnamed; the exporter numbers them the same way for the same architecture
    and torch)."""
    probe = copy.deepcopy(module)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in probe.state_dict().values():
            if p.dtype.is_floating_point:
                p.copy_(torch.randn(p.shape, generator=gen))
    state = {k: v.numpy() for k, v in probe.state_dict().items()}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "probe.onnx"
        export_onnx(probe, args, path, io, opset, exporter)
        graph = onnx.load(str(path)).graph
    out = {}
    for init in graph.initializer:
        value = numpy_helper.to_array(init)
        hits = [(k, tr) for k, v in state.items() for tr in (False, True)
                if v.ndim == value.ndim and (v.T if tr else v).shape == value.shape
                and np.array_equal(v.T if tr else v, value)]
        hits = [h for h in hits if not (h[1] and (h[0], False) in hits)]  # a vector is its own transpose
        if len(hits) == 1:
            out[init.name] = hits[0]
        elif hits or value.size > 8:
            raise ValueError(f"initializer {init.name} {list(value.shape)} matches {len(hits)} parameters")
        # else: a constant of the graph (shapes, scales), not a parameter
    return out


def _export_config(manifest: dict, exporter: str | None = None, opset: int | None = None) -> tuple[str, int]:
    """The exporter and opset the manifest's training config records (torch's defaults of this
    lcbc-train where it records none), unless given."""
    cfg = manifest.get("training", {}).get("config", {}).get("world_model", {}).get("export", {})
    return exporter or cfg.get("exporter", "torchscript"), int(opset or cfg.get("opset", 18))


def _lift(module: torch.nn.Module, args: tuple[torch.Tensor, ...], io: tuple[list[str], list[str]], path: Path,
          exporter: str, opset: int) -> torch.nn.Module:
    """``module`` with the weights of the graph ``path`` (see :func:`_initializer_map`). Every
    parameter the graph uses must be found under its name: a graph whose exporter merged two
    equal statistics, or renumbered its weights, is refused here, and whatever is lifted must
    still reproduce the graph (the caller's parity check)."""
    names = _initializer_map(module, args, io, exporter, opset)
    graph = onnx.load(str(path)).graph
    state = module.state_dict()
    seen = set()
    for init in graph.initializer:
        if init.name not in names:
            continue
        key, tr = names[init.name]
        value = torch.from_numpy(numpy_helper.to_array(init).copy())
        value = value.T if tr else value
        if value.shape != state[key].shape:
            raise ValueError(f"{init.name}: shape {list(value.shape)}, {key} is {list(state[key].shape)}")
        state[key] = value.contiguous()
        seen.add(key)
    # every parameter the graph uses (the probe's map) must be found; the others (Dubins'
    # proprio_mean/std under the periodic embedding) reach no output and keep their values
    missing = sorted({key for key, _ in names.values()} - seen)
    if missing:
        raise ValueError(f"{path.name} does not hold {missing} by name: it was not exported by this "
                         "lcbc-train from this architecture")
    module.load_state_dict(state)
    return module.eval()


def lift_dynamics(bundle: Path, manifest: dict, exporter: str | None = None, opset: int | None = None
                  ) -> LatentDynamics:
    """d in torch with the weights of ``bundle/dynamics.onnx`` (:func:`_lift`; the exporter
    and opset the manifest's training config records unless given)."""
    exporter, opset = _export_config(manifest, exporter, opset)
    model = _model_of(manifest)
    h, t, d = manifest["history"], model.num_tokens, model.token_dim
    args = (torch.zeros(2, h, t, d), torch.zeros(2, h, model.action_dim), torch.zeros(2, h, model.proprio_dim))
    return _lift(model, args, DYNAMICS_IO, bundle / "dynamics.onnx", exporter, opset)


def lift_encoder(bundle: Path, manifest: dict, exporter: str | None = None, opset: int | None = None) -> SmallViT:
    """The ``small`` encoder in torch with the weights of ``bundle/encoder.onnx``: the torch
    exporter's graph by :func:`_lift` (the exporter and opset the manifest records unless
    given), one written by :func:`graphs.encoder_graph` by its inverse
    :func:`graphs.encoder_from_graph`."""
    exporter, opset = _export_config(manifest, exporter, opset)
    try:
        ecfg = EncoderConfig.from_dict(manifest["training"]["config"]["world_model"]["encoder"])
    except (KeyError, TypeError) as e:
        raise ValueError("the manifest has no training.config.world_model.encoder: only bundles written by "
                         "lcbc-train can be rewritten") from e
    if ecfg.kind != "small":
        raise ValueError(f"the bundle's encoder is {ecfg.kind!r}: only the small encoder's graph is written node "
                         "by node")
    enc = build_encoder(ecfg, load_weights=False)
    proto = onnx.load(str(bundle / "encoder.onnx"))
    if proto.producer_name == "lcbc-train" and proto.graph.name == "encoder":  # written by encoder_graph
        return encoder_from_graph(proto.graph, enc)
    s = enc.frame_size
    return _lift(enc, (torch.zeros(2, s, s, 3, dtype=torch.uint8),), ENCODER_IO, bundle / "encoder.onnx",
                 exporter, opset)


def proof_feeds(bundle: Path, manifest: dict, parity_inputs: dict[str, np.ndarray], windows: int,
                seed: int = 12345) -> dict[str, np.ndarray]:
    """Real full-graph inputs: the parity rows plus ``windows`` windows of rendered random-policy
    episodes encoded by the bundle's own encoder."""
    import lcbc
    h = manifest["history"]
    env, s = manifest["env"]["id"], manifest["frame_size"]
    ep = lcbc.generate(env, policy="random", episodes=windows, steps=h, frame_size=s, seed=seed)
    frames = np.ascontiguousarray(ep["frames"][:, :h].reshape(-1, s, s, 3))
    (tok,) = session(bundle / "encoder.onnx").run(["tokens"], {"frames": frames})
    t, d = manifest["tokens"]["count"], manifest["tokens"]["dim"]
    acts = np.asarray(ep["actions"][:, :h], dtype=np.float32).reshape(windows, h, manifest["action_dim"])
    prop = np.asarray(ep["proprio"][:, :h], dtype=np.float32).reshape(windows, h, manifest["proprio_dim"])
    real = {"tokens": tok.reshape(windows, h, t, d), "actions": acts, "proprio": prop}
    return {k: np.ascontiguousarray(np.concatenate([parity_inputs[k], real[k]]).astype(np.float32))
            for k in DYNAMICS_IO[0]}


def add_split(bundle: Path, manifest: dict, parity_set: dict, model: LatentDynamics, opset: int, atol: float,
              windows: int = PROOF_WINDOWS) -> dict:
    """Export the split into ``bundle`` (which holds ``dynamics.onnx``, ``encoder.onnx`` and
    ``barrier.onnx``), prove it against the full graph, and return the manifest with format
    version 2, the two model entries and the proof (``training.metrics.split``); ``parity_set``
    gains the two cases. Hashes are left to the caller."""
    from .export import parity_json
    ins = parity_set["dynamics"]["inputs"]
    feeds = {k: np.asarray(ins[k]["data"], dtype=np.float32).reshape(ins[k]["shape"]) for k in DYNAMICS_IO[0]}
    results = export_split(model, bundle, feeds, opset, atol)
    proof = prove_split(bundle / "dynamics.onnx", bundle / SPLIT_FILES[0], bundle / SPLIT_FILES[1],
                        proof_feeds(bundle, manifest, feeds, windows), barrier=bundle / "barrier.onnx")
    proof["parity_max_abs"] = {r: v["max_abs"] for r, v in results.items()}
    cache = list(results["dynamics_context"]["outputs"]["cache"].shape[1:])
    # the stored cases keep PARITY_SPLIT_ROWS rows: a cache row is (H-1)·T·W floats twice
    # (the context's output is the step's input), four rows would triple the parity file;
    # the export checked parity on all rows and at batch 1 already
    rows = {r: {"inputs": {k: x[:PARITY_SPLIT_ROWS] for k, x in v["inputs"].items()},
                "outputs": {k: x[:PARITY_SPLIT_ROWS] for k, x in v["outputs"].items()}}
            for r, v in results.items()}
    cases = parity_json(rows)
    parity_set.update({r: cases[r] for r in rows})  # the set's own tolerances stay
    man = copy.deepcopy(manifest)
    man["format_version"] = max(2, int(manifest.get("format_version", 1)))
    man["models"].update(split_signatures(man["tokens"]["count"], man["tokens"]["dim"], man["history"],
                                          man["action_dim"], man["proprio_dim"], cache))
    man.setdefault("training", {}).setdefault("metrics", {})["split"] = proof
    return man


def rewrite_bundle(bundle: str | Path, out: str | Path, label: str,
                   change: Callable[[Path, dict, dict], tuple[dict, tuple[str, ...]]]) -> dict:
    """Write ``bundle`` changed by ``change`` into ``out`` (a new folder, or ``bundle`` itself).
    ``change(work, manifest, parity_set)`` rewrites files of the copy ``work`` and returns the
    new manifest and the names of the files it changed (``parity_set`` may be changed in place;
    it is written back). The copy is hashed and loaded by ``lcbc.Monitor`` in a temporary
    folder next to ``out`` before anything is replaced, so a failed export or proof changes
    nothing (also when ``out`` is ``bundle``; an in-place rewrite interrupted while the files
    are moved in may leave hashes that fail to load, never a bundle that loads wrong).
    ``out`` may not lie inside ``bundle`` unless it is ``bundle``. ``training.metrics.bytes``, where
    the manifest has it, is set to the files' sizes. Returns the new manifest."""
    import lcbc

    from .bundle import rehash
    from .runs import read_json, write_json
    bundle, out = Path(bundle).resolve(), Path(out).resolve()
    manifest = read_json(bundle / "manifest.json")
    if manifest.get("format_version") not in (1, 2, 3):
        raise ValueError(f"{bundle}: format_version {manifest.get('format_version')!r}, expected 1, 2 or 3")
    in_place = out == bundle
    if not in_place and out.exists():
        raise ValueError(f"{out} exists: choose a new folder")
    if not in_place and bundle in out.parents:
        raise ValueError(f"{out} is inside the bundle {bundle}: choose a folder outside it (or the bundle itself)")
    lcbc.Monitor(bundle)  # hashes, signatures: the bundle is whole before it is changed
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.{label}-", dir=out.parent) as tmp:
        work = Path(tmp) / "bundle"
        shutil.copytree(bundle, work)
        par = read_json(work / manifest["parity"])
        man, changed = change(work, manifest, par)
        write_json(work / manifest["parity"], par)
        metrics = man.get("training", {}).get("metrics", {})
        if "bytes" in metrics:  # the sizes of every model file and the parity file, as they are now
            names = (*[m["file"] for m in man["models"].values()], man["parity"])
            metrics["bytes"] = {name: (work / name).stat().st_size for name in names}
            metrics["bytes"]["total"] = sum(metrics["bytes"].values())
        man["files"] = {}
        write_json(work / "manifest.json", man)
        man = rehash(work)
        lcbc.Monitor(work)
        if in_place:  # the changed files, the manifest (which hashes them) last
            for name in (*changed, manifest["parity"], "manifest.json"):
                os.replace(work / name, out / name)
        else:
            os.replace(work, out)
    lcbc.Monitor(out)  # what was moved into place is whole
    return man




def split_bundle(bundle: str | Path, out: str | Path, log=print) -> Path:
    """``lcbc-train split-bundle``: the format-2 version of a format-1 bundle in ``out``; a
    format-2 bundle gets its split exported again (by this exporter). A failed export or proof
    changes nothing (:func:`rewrite_bundle`)."""
    def change(work: Path, manifest: dict, par: dict) -> tuple[dict, tuple[str, ...]]:
        _, opset = _export_config(manifest)
        model = lift_dynamics(work, manifest)
        # the lifted d against the graph it came from (torch vs onnxruntime on the parity inputs)
        ins = par["dynamics"]["inputs"]
        feeds = {k: np.asarray(ins[k]["data"], dtype=np.float32).reshape(ins[k]["shape"]) for k in DYNAMICS_IO[0]}
        lifted, _ = parity(model, work / "dynamics.onnx", feeds, DYNAMICS_IO[1], SPLIT_ATOL)
        man = add_split(work, manifest, par, model, opset, float(par.get("atol", 1e-5)))
        man["training"]["metrics"]["split"]["lifted_max_abs"] = lifted
        return man, SPLIT_FILES

    man = rewrite_bundle(bundle, out, "split", change)
    p = man["training"]["metrics"]["split"]
    log(f"split-bundle: {out} (format 2): split vs full max abs next_tokens {p['max_abs_next_tokens']:.2e}, "
        f"next_proprio {p['max_abs_next_proprio']:.2e}, B {p['max_abs_barrier']:.2e} on {p['rows']} rows; "
        f"lifted d vs dynamics.onnx {p['lifted_max_abs']:.2e}")
    return Path(out)


ENCODER_PROOF_FRAMES = 1024
"""Rendered frames of states drawn in D on which :func:`encoder_bundle` compares the graphs."""
ENCODER_B_ATOL = 1e-3
"""Largest |B(new tokens) - B(previous tokens)| :func:`encoder_bundle` accepts. B amplifies the
tokens' float rounding about a hundredfold on the shipped bundles: on the pendulum proof's
frames the exporter's own graph is 3.3e-4 off torch in B, for 3e-6 in the tokens."""


def encoder_bundle(bundle: str | Path, out: str | Path, frames: int = ENCODER_PROOF_FRAMES, log=print) -> Path:
    """``lcbc-train encoder-graph``: ``bundle`` with its ``small`` encoder's graph written anew
    by :func:`graphs.encoder_graph` (what ``export`` now writes), in ``out``. The encoder is
    lifted out of ``encoder.onnx`` (:func:`lift_encoder`, checked against that graph), the new
    graph is checked against the parity set (torch's outputs, the set's ``atol``) and proved
    equal to the previous graph on ``frames`` rendered frames of states drawn in D, to
    :data:`SPLIT_ATOL` in the tokens and :data:`ENCODER_B_ATOL` in B at them (B's distance from
    B at torch's tokens is recorded for both graphs); the proof is
    ``training.metrics.encoder_graph``.
    Every other file but the manifest is kept; a failed lift, check or proof changes nothing
    (:func:`rewrite_bundle`)."""
    import lcbc

    def change(work: Path, manifest: dict, par: dict) -> tuple[dict, tuple[str, ...]]:
        _, opset = _export_config(manifest)
        enc = lift_encoder(work, manifest)
        ins = par["encoder"]["inputs"]["frames"]
        fr = np.asarray(ins["data"], dtype=np.uint8).reshape(ins["shape"])
        atol = float(par.get("atol", 1e-5))
        lifted, _ = parity(enc, work / "encoder.onnx", {"frames": fr}, ENCODER_IO[1], atol)
        env, s = manifest["env"]["id"], manifest["frame_size"]
        states = np.asarray(lcbc.sample(env, "D", frames, seed=4321), dtype=np.float64)
        real = np.ascontiguousarray(lcbc.render(env, states, s), dtype=np.uint8)
        prop = np.asarray(lcbc.proprio(env, states), dtype=np.float32).reshape(frames, -1)
        (before,) = session(work / "encoder.onnx").run(ENCODER_IO[1], {"frames": real})
        nodes_before = len(onnx.load(str(work / "encoder.onnx")).graph.node)
        proto = encoder_graph(enc, opset)
        onnx.save(proto, str(work / "encoder.onnx"))
        worst, _ = parity_batch_and_row(enc, work / "encoder.onnx", {"frames": fr}, ENCODER_IO[1], atol)
        stored = np.asarray(par["encoder"]["outputs"]["tokens"]["data"], dtype=np.float32)
        (got,) = session(work / "encoder.onnx").run(ENCODER_IO[1], {"frames": fr})
        stored_err = float(np.abs(got.reshape(-1) - stored).max())
        (after,) = session(work / "encoder.onnx").run(ENCODER_IO[1], {"frames": real})
        b = session(work / "barrier.onnx")
        bb, ba = (b.run(["barrier"], {"tokens": x, "proprio": prop})[0] for x in (before, after))
        with torch.no_grad():
            bt = b.run(["barrier"], {"tokens": enc(torch.from_numpy(real)).numpy(), "proprio": prop})[0]
        proof = {"frames": frames, "atol_tokens": SPLIT_ATOL, "atol_barrier": ENCODER_B_ATOL,
                 "nodes_before": nodes_before, "nodes": len(proto.graph.node),
                 "max_abs_tokens": float(np.abs(after - before).max()), "max_abs_barrier": float(np.abs(ba - bb).max()),
                 "torch_max_abs_barrier": {"before": float(np.abs(bb - bt).max()), "after": float(np.abs(ba - bt).max())},
                 "parity_max_abs": worst, "stored_parity_max_abs": stored_err, "lifted_max_abs": lifted}
        for key, tol in (("max_abs_tokens", SPLIT_ATOL), ("max_abs_barrier", ENCODER_B_ATOL)):
            if not np.isfinite(proof[key]) or proof[key] > tol:
                raise ParityError(f"encoder graph vs the bundle's: {key} {proof[key]:.3g} > {tol:g} on {frames} frames")
        if not np.isfinite(stored_err) or stored_err > atol:
            raise ParityError(f"encoder graph vs the parity set's tokens: max abs {stored_err:.3g} > {atol:g}")
        man = copy.deepcopy(manifest)
        metrics = man.setdefault("training", {}).setdefault("metrics", {})
        metrics["encoder_graph"] = proof
        return man, ("encoder.onnx",)

    man = rewrite_bundle(bundle, out, "encoder", change)
    p = man["training"]["metrics"]["encoder_graph"]
    log(f"encoder-graph: {out}: {p['nodes_before']} -> {p['nodes']} nodes; new vs previous graph max abs tokens "
        f"{p['max_abs_tokens']:.2e}, B {p['max_abs_barrier']:.2e} on {p['frames']} frames; parity "
        f"{p['parity_max_abs']:.2e}; lifted encoder vs encoder.onnx {p['lifted_max_abs']:.2e}")
    return Path(out)
