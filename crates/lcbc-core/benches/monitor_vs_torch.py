#!/usr/bin/env python3
"""Monitor step latency: Rust (lcbc-core + ONNX Runtime) vs the same models in
torch eager from Python, side by side in one run.

The torch models are rebuilt from the bundle's ONNX weights (so both sides
compute the same functions; checked against the parity set first), and the
Python monitor step does what ``Monitor::step`` does: encode + B(now), the
dynamics + B(next) check of the nominal, and when it fails the 21-candidate
batch and the nearest passing candidate. Both sides use one thread.

Usage: monitor_vs_torch.py RUST_LATENCY_BINARY [BUNDLE] [RUST_STEPS] [TORCH_STEPS]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import onnx
import torch
from onnx import numpy_helper

torch.set_num_threads(1)
torch.set_grad_enabled(False)


def weights(path):
    m = onnx.load(path)
    return {i.name: torch.from_numpy(numpy_helper.to_array(i).copy()) for i in m.graph.initializer}


class Models:
    def __init__(self, bundle, man):
        self.m = man
        self.e = weights(os.path.join(bundle, "encoder.onnx"))
        self.d = weights(os.path.join(bundle, "dynamics.onnx"))
        self.b = weights(os.path.join(bundle, "barrier.onnx"))
        self.p = weights(os.path.join(bundle, "policy.onnx"))

    def encode(self, frames):  # uint8 [N,S,S,3]
        e = self.e
        x = frames.to(torch.float32) * e["scale"] - e["half"]
        sh6 = [int(v) for v in e["shape6"]]
        sh3 = [int(v) for v in e["shape3"]]
        n = x.shape[0]
        x = x.reshape([n] + sh6[1:]).permute(0, 1, 3, 2, 4, 5).reshape([n] + sh3[1:])
        return torch.tanh(x @ e["w"] + e["b"])

    def dynamics(self, tokens, actions, proprio):
        d = self.d
        last = int(d["last"])
        z_last = tokens[:, last]
        z_mean = tokens.mean(dim=1)
        n = tokens.shape[0]
        ctx = torch.cat([actions.reshape(n, -1), proprio.reshape(n, -1)], dim=1)
        h = torch.tanh(z_last @ d["wz"] + z_mean @ d["wm"] + (ctx @ d["wc"]).unsqueeze(1))
        nt = z_last + h @ d["wo"]
        npr = proprio[:, last] + (h.mean(dim=1) @ d["wp"] + ctx @ d["wpc"])
        return nt, npr

    def _head(self, w, tokens, proprio):
        x = torch.cat([tokens.mean(dim=1), proprio], dim=1)
        return torch.tanh(x @ w["w1"] + w["b1"]) @ w["w2"] + w["b2"]

    def barrier(self, tokens, proprio):
        return self._head(self.b, tokens, proprio).reshape(-1)

    def policy(self, tokens, proprio):
        return torch.sigmoid(self._head(self.p, tokens, proprio)) * self.p["span"] + self.p["low"]


def check_parity(models, bundle):
    ps = json.load(open(os.path.join(bundle, "parity.json")))

    def t(x):
        dt = np.uint8 if x["dtype"] == "uint8" else np.float32
        return torch.from_numpy(np.array(x["data"], dtype=dt).reshape(x["shape"]))

    c = ps["encoder"]
    err = [float((models.encode(t(c["inputs"]["frames"])) - t(c["outputs"]["tokens"])).abs().max())]
    c = ps["dynamics"]
    nt, npr = models.dynamics(*(t(c["inputs"][k]) for k in ["tokens", "actions", "proprio"]))
    err += [float((nt - t(c["outputs"]["next_tokens"])).abs().max()), float((npr - t(c["outputs"]["next_proprio"])).abs().max())]
    c = ps["barrier"]
    err.append(float((models.barrier(t(c["inputs"]["tokens"]), t(c["inputs"]["proprio"])) - t(c["outputs"]["barrier"]).reshape(-1)).abs().max()))
    c = ps["policy"]
    err.append(float((models.policy(t(c["inputs"]["tokens"]), t(c["inputs"]["proprio"])) - t(c["outputs"]["action"])).abs().max()))
    return max(err)


class TorchMonitor:
    """The same step as lcbc_core::Monitor::step, in torch eager."""

    def __init__(self, models, man, grid_points=21):
        self.md = models
        self.h = man["history"]
        self.alpha = man["alpha"]
        lo, hi = man["action_box"]["low"][0], man["action_box"]["high"][0]
        self.lo, self.hi = lo, hi
        self.cands = torch.linspace(lo, hi, grid_points).reshape(-1, 1)
        self.fallback = torch.tensor([0.5 * (lo + hi)])
        self.z, self.p, self.a = [], [], []

    def step(self, frame, proprio, nominal):
        z = self.md.encode(frame[None])[0]
        p = torch.tensor([proprio], dtype=torch.float32)
        b_now = float(self.md.barrier(z[None], p[None])[0])
        self.z.append(z)
        self.p.append(p)
        self.a.append(self.fallback)
        self.z, self.p, self.a = self.z[-self.h :], self.p[-self.h :], self.a[-self.h :]
        pad = self.h - len(self.z)
        zs = torch.stack([self.z[0]] * pad + self.z)
        ps = torch.stack([self.p[0]] * pad + self.p)
        past = torch.stack([self.a[0]] * pad + self.a[:-1]) if self.h > 1 else torch.zeros(0, 1)
        nom = torch.tensor([min(max(nominal, self.lo), self.hi)], dtype=torch.float32)
        acts = torch.cat([past, nom[None]], dim=0)
        zn, pn = self.md.dynamics(zs[None], acts[None], ps[None])
        b_next = float(self.md.barrier(zn, pn)[0])
        if np.isfinite(b_now) and np.isfinite(b_next) and b_next <= self.alpha * b_now:
            action, reason = nom, "nominal_ok"
        else:
            k = self.cands.shape[0]
            acts = torch.cat([past[None].expand(k, -1, -1), self.cands[:, None, :]], dim=1)
            zn, pn = self.md.dynamics(zs[None].expand(k, -1, -1, -1), acts, ps[None].expand(k, -1, -1))
            bn = self.md.barrier(zn, pn)
            ok = torch.isfinite(bn) & (bn <= self.alpha * b_now)
            if bool(ok.any()) and np.isfinite(b_now):
                dist = torch.where(ok, (self.cands[:, 0] - nom[0]).abs(), torch.full_like(bn, float("inf")))
                action, reason = self.cands[int(dist.argmin())], "nominal_unsafe"
            else:
                action, reason = self.cands[int(torch.nan_to_num(bn, nan=float("inf")).argmin())], "no_certified_action"
        self.a[-1] = action
        return action, reason


def pct(x, q):
    return float(np.percentile(np.asarray(x), q * 100, method="nearest"))


def torch_bench(mon, man, steps, stream):
    s = man["frame_size"]
    rng = np.random.default_rng(0)
    frames = [torch.from_numpy(rng.integers(0, 256, (s, s, 3), dtype=np.uint8)) for _ in range(32)]
    lat, not_kept = [], 0
    for i in range(steps):
        nominal = np.sin(i * 0.37) * man["action_box"]["high"][0] if stream == "mixed" else 0.0
        t0 = time.perf_counter()
        _, reason = mon.step(frames[i % 32], float(np.sin(i * 0.05)), nominal)
        lat.append((time.perf_counter() - t0) * 1e6)
        not_kept += reason != "nominal_ok"
    return {
        "steps": steps,
        "p50_us": pct(lat, 0.5),
        "p99_us": pct(lat, 0.99),
        "p999_us": pct(lat, 0.999),
        "mean_us": float(np.mean(lat)),
        "not_kept_fraction": not_kept / steps,
    }


def main():
    binary = sys.argv[1]
    here = os.path.dirname(os.path.abspath(__file__))
    bundle = sys.argv[2] if len(sys.argv) > 2 else os.path.join(here, "..", "tests", "fixtures", "default")
    rust_steps = int(sys.argv[3]) if len(sys.argv) > 3 else 100_000
    torch_steps = int(sys.argv[4]) if len(sys.argv) > 4 else 20_000
    man = json.load(open(os.path.join(bundle, "manifest.json")))
    models = Models(bundle, man)
    perr = check_parity(models, bundle)
    print(f"torch re-implementation vs parity set: max abs err {perr:.2e}", file=sys.stderr)
    rust = json.loads(subprocess.run([binary, bundle, str(rust_steps), "1"], check=True, capture_output=True, text=True).stdout)
    res = {"bundle": os.path.abspath(bundle), "torch": torch.__version__, "torch_parity_max_abs_err": perr, "rust": rust, "torch_eager": {}}
    for stream in ["zero", "mixed"]:
        mon = TorchMonitor(models, man)
        torch_bench(mon, man, 500, stream)  # warm-up
        res["torch_eager"][stream] = torch_bench(mon, man, torch_steps, stream)
    print(json.dumps(res, indent=2))
    print("\nper monitor step (observe + check + filter), one thread, µs", file=sys.stderr)
    print(f"{'stream':8} {'side':12} {'p50':>9} {'p99':>9} {'p99.9':>9} {'mean':>9} {'not kept':>9}", file=sys.stderr)
    for stream in ["zero", "mixed"]:
        for side, r in [("rust+ort", rust[stream]), ("torch eager", res["torch_eager"][stream])]:
            print(
                f"{stream:8} {side:12} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {r['p999_us']:9.1f} {r['mean_us']:9.1f} {r['not_kept_fraction']:9.3f}",
                file=sys.stderr,
            )
        t, r = res["torch_eager"][stream], rust[stream]
        print(
            f"{stream:8} speed-up p50 {t['p50_us'] / r['p50_us']:.1f}x, mean {t['mean_us'] / r['mean_us']:.1f}x; "
            f"rust overhead over its ORT session runs {100 * r['overhead_over_session_runs']:.1f} %",
            file=sys.stderr,
        )


if __name__ == "__main__":
    main()
