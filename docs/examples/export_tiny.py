"""Bring your own models: a tiny torch encoder, world model, barrier and policy,
exported to the bundle contract (docs/bundle.md) and loaded by lcbc.Monitor.

    python docs/examples/export_tiny.py OUT_DIR

Needs torch and onnx besides the lcbc wheel (``pip install torch onnx``). The
models are random (untrained): the point is the plumbing, each step of which a
trained model goes through the same way (docs/byo.md):

1. one ``torch.nn.Module`` per role, with the contract's inputs and outputs;
2. ``torch.onnx.export`` to a single file with the contract's tensor names and a
   dynamic batch dim ``N``; every other dim declared fixed;
3. ``parity.json``: inputs and the torch outputs, for lcbc's parity check;
4. ``manifest.json``: dims, env, history, alpha, signatures and sha256 hashes;
5. ``lcbc.Monitor(OUT_DIR)`` loads it (hashes and signatures are checked) and
   reproduces the torch outputs; ``lcbc.simulate`` and ``lcbc.verify`` run on it
   because its env (the pendulum) is one lcbc-sim has.
"""

import argparse
import contextlib
import hashlib
import io
import json
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn

import lcbc

ENV = "pendulum"  # must be an env of lcbc-sim for simulate / verify (docs/byo.md)
S, T, D, H = 32, 4, 8, 2  # frame size, tokens, token dim, history
INFO = lcbc.env_info(ENV)
A, P = INFO["action_dim"], INFO["proprio_dim"]
LOW, HIGH = float(INFO["action_low"]), float(INFO["action_high"])


class Encoder(nn.Module):
    """frames uint8 [N,S,S,3] -> tokens float32 [N,T,D]; normalisation inside the graph."""

    def __init__(self) -> None:
        super().__init__()
        self.pool = nn.AvgPool2d(8)
        self.proj = nn.Linear(3 * (S // 8) ** 2, T * D)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.to(torch.float32).div(255.0).permute(0, 3, 1, 2)  # NHWC uint8 -> NCHW in [0, 1]
        return self.proj(self.pool(x).flatten(1)).reshape(-1, T, D)


class Dynamics(nn.Module):
    """tokens [N,H,T,D], actions [N,H,A], proprio [N,H,P] -> next_tokens [N,T,D], next_proprio [N,P]."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(H * (T * D + A + P), 32), nn.Tanh(), nn.Linear(32, T * D + P))

    def forward(self, tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor):
        x = torch.cat([tokens.flatten(1), actions.flatten(1), proprio.flatten(1)], dim=1)
        y = 0.1 * self.net(x)
        # a residual step from the newest entry of the history (index H - 1)
        next_tokens = tokens[:, -1] + y[:, : T * D].reshape(-1, T, D)
        next_proprio = proprio[:, -1] + y[:, T * D :]
        return next_tokens, next_proprio


class Barrier(nn.Module):
    """tokens [N,T,D], proprio [N,P] -> barrier [N,1] (B <= 0: certified safe)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(T * D + P, 16), nn.Tanh(), nn.Linear(16, 1))

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([tokens.flatten(1), proprio], dim=1))


class Policy(nn.Module):
    """tokens [N,T,D], proprio [N,P] -> action [N,A], already inside the action box."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(T * D + P, 16), nn.Tanh(), nn.Linear(16, A))

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return LOW + (HIGH - LOW) * torch.sigmoid(self.net(torch.cat([tokens.flatten(1), proprio], dim=1)))


def sig(name: str, dtype: str, shape: list) -> dict:
    return {"name": name, "dtype": dtype, "shape": shape}


SIGNATURES = {
    "encoder": {"inputs": [sig("frames", "uint8", ["N", S, S, 3])], "outputs": [sig("tokens", "float32", ["N", T, D])]},
    "dynamics": {
        "inputs": [sig("tokens", "float32", ["N", H, T, D]), sig("actions", "float32", ["N", H, A]),
                   sig("proprio", "float32", ["N", H, P])],
        "outputs": [sig("next_tokens", "float32", ["N", T, D]), sig("next_proprio", "float32", ["N", P])],
    },
    "barrier": {"inputs": [sig("tokens", "float32", ["N", T, D]), sig("proprio", "float32", ["N", P])],
                "outputs": [sig("barrier", "float32", ["N", 1])]},
    "policy": {"inputs": [sig("tokens", "float32", ["N", T, D]), sig("proprio", "float32", ["N", P])],
               "outputs": [sig("action", "float32", ["N", A])]},
}


def export(module: nn.Module, role: str, feeds: dict[str, np.ndarray], out: Path) -> dict[str, np.ndarray]:
    """``<role>.onnx`` with the contract's names, batch ``N`` dynamic, other dims fixed; returns torch's outputs."""
    names_in = [s["name"] for s in SIGNATURES[role]["inputs"]]
    names_out = [s["name"] for s in SIGNATURES[role]["outputs"]]
    assert list(feeds) == names_in
    path = out / f"{role}.onnx"
    args = tuple(torch.from_numpy(v[:2]) for v in feeds.values())
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), args, str(path), input_names=names_in, output_names=names_out,
                          opset_version=18, dynamo=False,
                          dynamic_axes={n: {0: "N"} for n in names_in + names_out})
    # declare the contract's shapes exactly (the exporter may leave some dims symbolic)
    model = onnx.load(str(path))
    for vi, s in zip(list(model.graph.input) + list(model.graph.output),
                     SIGNATURES[role]["inputs"] + SIGNATURES[role]["outputs"]):
        dims = vi.type.tensor_type.shape.dim
        assert vi.name == s["name"] and len(dims) == len(s["shape"]), (vi.name, s)
        for d, want in zip(dims, s["shape"]):
            d.Clear()
            if isinstance(want, str):
                d.dim_param = want
            else:
                d.dim_value = want
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))  # small models: one file, no external data
    with torch.no_grad():
        ref = module(*(torch.from_numpy(v) for v in feeds.values()))
    ref = ref if isinstance(ref, tuple) else (ref,)
    return {n: r.numpy() for n, r in zip(names_out, ref)}


def tensor(x: np.ndarray) -> dict:
    return {"dtype": str(x.dtype), "shape": list(x.shape), "data": x.reshape(-1).tolist()}


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build(out: Path, seed: int = 0) -> Path:
    """Write the tiny bundle to ``out`` (created) and return it."""
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    models = {"encoder": Encoder(), "dynamics": Dynamics(), "barrier": Barrier(), "policy": Policy()}
    # parity inputs: real frames of states from D, then their tokens as the history
    n = 4
    states = lcbc.sample(ENV, "D", n * H, seed=seed)
    frames = lcbc.render(ENV, states, S)
    prop = np.asarray(lcbc.proprio(ENV, states), dtype=np.float32).reshape(n * H, P)
    rng = np.random.default_rng(seed)
    parity = {"format_version": 1, "atol": 1e-5, "rtol": 1e-5}
    outs = export(models["encoder"], "encoder", {"frames": frames}, out)
    tokens = outs["tokens"]
    parity["encoder"] = {"inputs": {"frames": tensor(frames)}, "outputs": {k: tensor(v) for k, v in outs.items()}}
    feeds = {
        "tokens": tokens.reshape(n, H, T, D),
        "actions": rng.uniform(LOW, HIGH, (n, H, A)).astype(np.float32),
        "proprio": prop.reshape(n, H, P),
    }
    for role, role_feeds in (("dynamics", feeds),
                             ("barrier", {"tokens": tokens, "proprio": prop}),
                             ("policy", {"tokens": tokens, "proprio": prop})):
        outs = export(models[role], role, role_feeds, out)
        parity[role] = {"inputs": {k: tensor(v) for k, v in role_feeds.items()},
                        "outputs": {k: tensor(v) for k, v in outs.items()}}
    (out / "parity.json").write_text(json.dumps(parity))
    files = [f"{r}.onnx" for r in models] + ["parity.json"]
    manifest = {
        "format_version": 1,
        "name": "pendulum-tiny-byo",
        "env": {"id": ENV, "params": INFO["params"]},
        "frame_size": S,
        "tokens": {"count": T, "dim": D},
        "proprio_dim": P,
        "action_dim": A,
        "action_box": {"low": [LOW] * A, "high": [HIGH] * A},
        "history": H,
        "alpha": 0.9,
        "models": {role: {"file": f"{role}.onnx", **s} for role, s in SIGNATURES.items()},
        "parity": "parity.json",
        "files": {f: sha256(out / f) for f in files},
        "training": {"config": {"example": "docs/examples/export_tiny.py", "seed": seed}, "metrics": {}},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


def check(bundle: Path) -> None:
    """Load the bundle in lcbc, compare with torch's outputs, run it in a loop, simulate and verify."""
    mon = lcbc.Monitor(bundle)  # hashes, signatures, ONNX Runtime sessions
    par = json.loads((bundle / "parity.json").read_text())

    def arr(t: dict) -> np.ndarray:
        return np.asarray(t["data"], dtype=t["dtype"]).reshape(t["shape"])

    def close(got: np.ndarray, ref: np.ndarray) -> None:
        np.testing.assert_allclose(got.reshape(ref.shape), ref, atol=par["atol"], rtol=par["rtol"])

    close(mon.encode(arr(par["encoder"]["inputs"]["frames"])), arr(par["encoder"]["outputs"]["tokens"]))
    dyn = par["dynamics"]
    z, p = mon.dynamics(*(arr(dyn["inputs"][k]) for k in ("tokens", "actions", "proprio")))
    close(z, arr(dyn["outputs"]["next_tokens"]))
    close(p, arr(dyn["outputs"]["next_proprio"]))
    for role, fn, name in (("barrier", mon.barrier_batch, "barrier"), ("policy", mon.policy_batch, "action")):
        close(fn(arr(par[role]["inputs"]["tokens"]), arr(par[role]["inputs"]["proprio"])),
              arr(par[role]["outputs"][name]))
    print(f"loaded {mon!r}; the Rust side reproduces the torch outputs (parity.json)")

    # the monitor in a loop on the true pendulum: render, observe, filter the PD's action
    state = np.array([0.2, 0.0])
    reasons: dict[str, int] = {}
    for _ in range(20):
        frame = lcbc.render(ENV, state, S)
        d = mon.step(frame, [lcbc.proprio(ENV, state)], [lcbc.reference_action(ENV, state)])
        reasons[d["reason"]] = reasons.get(d["reason"], 0) + 1
        state = lcbc.step(ENV, state, d["action"].astype(np.float64))
    print(f"20 monitor steps: {reasons}")

    s = lcbc.simulate(ENV, bundle=bundle, episodes=2, steps=20)
    v = lcbc.verify(ENV, bundle=bundle, grid=(11, 11))
    print(f"simulate: {s['summary']['episodes']} episodes; verify on 11x11: holds={v['verdict']['holds']} "
          "(random models certify nothing; a trained bundle is judged the same way)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="the bundle folder to write")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    check(build(args.out, args.seed))
    print(f"bundle written to {args.out}")


if __name__ == "__main__":
    main()
