#!/usr/bin/env python3
"""Monitor step latency: Rust (lcbc-core + ONNX Runtime) vs the same models in
torch eager from Python, side by side in one run.

The torch side is the real ``lcbc_train`` modules (``SmallViT`` encoder,
``LatentDynamics``, ``Barrier``, ``Policy``), with weights taken, in order of
preference, from

1. the run directory that produced the bundle (``runs/<env>-cpu``:
   ``load_encoder``, ``load_dynamics``, ``load_safety``), if its modules
   reproduce the bundle's parity set;
2. the bundle's own ONNX initializers, mapped onto the modules built from the
   manifest's ``training.config`` (d by ``lcbc_train.split.lift_dynamics``, the
   encoder by ``lift_encoder``; the others: named initializers by name, the
   exporter's unnamed transposed ``MatMul`` weights in graph order onto the Linear
   weights that have no named initializer), if that reproduces the parity set;
3. a seeded random initialisation of the same architectures (same cost, other
   numbers; the decision traces are then not compared).

The output says which one was used and the parity error. The Python monitor
step does what ``Monitor::step`` does: encode + B(now), the dynamics +
B(next) check of the nominal, and when it fails the candidate batch and the
nearest passing candidate (else the argmin). Both sides use one thread and the
same inputs: frames rendered by ``lcbc`` for states sampled from D, written
to a file that the Rust example reads. The first decisions of both sides are
compared (agreement fraction: near the boundary float rounding can flip one).

A third side runs the same Python step on the bundle's own graphs through
onnxruntime-Python (one thread). It splits the speed-up into the runtime
(torch eager -> onnxruntime, same Python glue) and the driver (the Python step
-> lcbc-core); its decisions are compared with Rust's as well.

With ``--rounds R`` the sides alternate R times, in reverse order every other round, each
running its steps / R per round (every round replays the streams' first steps / R steps),
and every speed-up is the median of the R rounds' ratios, so a machine whose speed drifts
within the run does not favour the side that ran first. The decisions compared are those
of the first round (at most 2000 a stream).

Usage: monitor_vs_torch.py RUST_LATENCY_BINARY [--bundle DIR] [--run DIR]
       [--rust-steps N] [--torch-steps N] [--rounds R] [--json-out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import lcbc

torch.set_num_threads(1)
torch.set_grad_enabled(False)

ROOT = Path(__file__).resolve().parents[3]
TRACE = 2000  # decisions compared between the two sides, per stream
STATES = 64  # distinct (frame, proprio) inputs, cycled


def parity_tensors(bundle: Path) -> dict:
    ps = json.loads((bundle / "parity.json").read_text())

    def t(x):
        dt = np.uint8 if x["dtype"] == "uint8" else np.float32
        return torch.from_numpy(np.array(x["data"], dtype=dt).reshape(x["shape"]))

    return {role: ({k: t(v) for k, v in ps[role]["inputs"].items()}, {k: t(v) for k, v in ps[role]["outputs"].items()})
            for role in ("encoder", "dynamics", "barrier", "policy")}


def parity_error(mods: dict, par: dict) -> float:
    """Max abs error on the parity set of the models the step runs (encoder,
    dynamics, barrier; the step is given its nominal, so pi is not timed)."""
    enc, dyn, bar = mods["encoder"], mods["dynamics"], mods["barrier"]
    i, o = par["encoder"]
    err = [float((enc(i["frames"]) - o["tokens"]).abs().max())]
    i, o = par["dynamics"]
    nt, npr = dyn.next_step(i["tokens"], i["actions"], i["proprio"])
    err += [float((nt - o["next_tokens"]).abs().max()), float((npr - o["next_proprio"]).abs().max())]
    i, o = par["barrier"]
    err.append(float((bar(i["tokens"], i["proprio"]) - o["barrier"]).abs().max()))
    return max(err)


def from_run(run: Path) -> dict:
    from lcbc_train.barrier_policy import load_safety
    from lcbc_train.evaluate import load_dynamics
    from lcbc_train.pretrain_encoder import load_encoder

    b, p, _ = load_safety(run)
    return {"encoder": load_encoder(run), "dynamics": load_dynamics(run), "barrier": b, "policy": p}


def from_manifest(man: dict, seed: int = 0) -> dict:
    """The bundle's architectures from ``training.config``, seeded random weights."""
    from lcbc_train.barrier_policy import build_models
    from lcbc_train.config import DynamicsConfig, EncoderConfig
    from lcbc_train.dynamics import LatentDynamics
    from lcbc_train.encoder import build_encoder, freeze
    from lcbc_train.config import SafetyConfig

    torch.manual_seed(seed)
    cfg = man["training"]["config"]
    enc = freeze(build_encoder(EncoderConfig.from_dict(cfg["world_model"]["encoder"]), load_weights=False))
    box = man["action_box"]
    dyn = LatentDynamics(DynamicsConfig.from_dict(cfg["world_model"]["dynamics"]["model"]), man["tokens"]["count"],
                         man["tokens"]["dim"], man["action_dim"], man["proprio_dim"], box["low"], box["high"])
    b, p = build_models(SafetyConfig.from_dict(cfg["barrier_policy"]), enc)
    return {"encoder": enc, "dynamics": dyn.eval(), "barrier": b.eval(), "policy": p.eval()}


def load_onnx_weights(mods: dict, bundle: Path) -> None:
    """Copy the ONNX initializers into the modules (see the module docs); raises on any mismatch."""
    import onnx
    from onnx import numpy_helper

    from lcbc_train.split import lift_dynamics, lift_encoder

    lifts = {"dynamics": lift_dynamics, "encoder": lift_encoder}
    for role, mod in mods.items():
        if role in lifts:  # the project's own lifts (d by value against a probe export, the encoder
            # by the written graph's inverse)
            mod.load_state_dict(lifts[role](bundle, json.loads((bundle / "manifest.json").read_text())).state_dict())
            continue
        g = onnx.load(str(bundle / f"{role}.onnx")).graph
        init = {i.name: numpy_helper.to_array(i) for i in g.initializer}
        state = mod.state_dict()
        new, missing = {}, []
        for k, v in state.items():
            if k in init and tuple(init[k].shape) == tuple(v.shape):
                new[k] = torch.from_numpy(init[k].copy())
            else:
                missing.append(k)
        # unnamed MatMul weights, in the order the graph uses them
        order = []
        for node in g.node:
            if node.op_type == "MatMul":
                order += [x for x in node.input if x in init and x.startswith("onnx::MatMul_") and x not in order]
        linear = [k for k in missing if k.endswith(".weight") and state[k].ndim == 2]
        if len(linear) != len(order):
            raise ValueError(f"{role}: {len(linear)} unnamed Linear weights, {len(order)} unnamed MatMul initializers")
        for k, name in zip(linear, order):
            w = init[name].T
            if tuple(w.shape) != tuple(state[k].shape):
                raise ValueError(f"{role}: {name} {w.shape} does not fit {k} {tuple(state[k].shape)}")
            new[k] = torch.from_numpy(np.array(w, dtype=np.float32, order="C"))
        rest = [k for k in missing if k not in new]
        if role == "policy" and rest == ["action_high"]:
            # the exporter folds (high - low) into one constant
            span = [v for n, v in init.items() if n.startswith("onnx::Mul_") and v.shape == state["action_low"].shape]
            if len(span) != 1:
                raise ValueError("policy: cannot find the folded action span")
            new["action_high"] = new["action_low"] + torch.from_numpy(span[0].copy())
            rest = []
        if rest:
            raise ValueError(f"{role}: no initializer for {rest}")
        mod.load_state_dict(new)


def torch_models(bundle: Path, man: dict, run: Path | None) -> tuple[dict, str, float]:
    par = parity_tensors(bundle)
    tol = 1e-4
    notes = []
    if run is not None and (run / "safety" / "barrier.safetensors").is_file():
        try:
            mods = from_run(run)
            err = parity_error(mods, par)
            if err <= tol:
                return mods, f"trained checkpoints of {run}", err
            notes.append(f"{run} does not reproduce the bundle's parity set (max abs err {err:.2e})")
        except Exception as e:  # a run dir from another version of the code
            notes.append(f"cannot load {run}: {e}")
    mods = from_manifest(man)
    try:
        load_onnx_weights(mods, bundle)
        err = parity_error(mods, par)
        if err <= tol:
            return mods, "; ".join(notes + [f"the bundle's ONNX initializers mapped onto lcbc_train modules"]), err
        notes.append(f"ONNX initializers do not reproduce the parity set (max abs err {err:.2e})")
    except Exception as e:
        notes.append(f"cannot map the ONNX initializers: {e}")
    mods = from_manifest(man, seed=0)
    return mods, "; ".join(notes + ["seeded random init (seed 0) of the manifest's architectures"]), float("nan")


class OrtModels:
    """The bundle's ONNX graphs through onnxruntime-Python (one thread), called like
    the torch modules (torch tensors in and out), for the same Python step."""

    def __init__(self, bundle: Path) -> None:
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1

        def fn(role: str):
            sess = ort.InferenceSession(str(bundle / f"{role}.onnx"), so, providers=["CPUExecutionProvider"])
            names = [i.name for i in sess.get_inputs()]

            def call(*xs):
                out = sess.run(None, {n: x.numpy() for n, x in zip(names, xs)})
                t = [torch.from_numpy(o) for o in out]
                return t[0] if len(t) == 1 else tuple(t)

            return call

        self.encoder, self.barrier, self.next_step = fn("encoder"), fn("barrier"), fn("dynamics")
        self.policy = fn("policy")


class PythonMonitor:
    """The same step as lcbc_core::Monitor::step, in Python, batch 1: the models are
    lcbc_train's torch modules in eager mode (or compiled), or (``OrtModels``) the bundle's
    graphs in onnxruntime-Python, with the same glue. The step is the monitor's Simplex
    switch (docs/monitor.md): while the history is padded, π's action; else the nominal if
    its robust check ``B(next) + ε <= α·B(now)`` passes, else the nearest candidate that
    passes, else π's action (clipped); π's action is checked too, as the monitor records
    its verdict. ε is the bundle's (``robust.epsilon``, rounded up into float32). The calls
    are the monitor's: π's action rides in the candidate batch, and after a refusal the
    nominal is checked inside that batch instead of on its own (``Monitor::choose``)."""

    def __init__(self, enc, bar, dyn, pol, man: dict, grid_points: int = 21) -> None:
        # dyn: for torch, LatentDynamics.next_step, the computation the exported dynamics
        # graph does (block-wise frame-causal attention, the last block for the last frame
        # only), so that every side does the same arithmetic
        self.enc, self.bar, self.dyn, self.pol = enc, bar, dyn, pol
        self.h = man["history"]
        self.alpha = np.float32(man["alpha"])
        eps = float(man.get("robust", {}).get("epsilon", 0.0))
        e32 = np.float32(eps)
        self.eps = e32 if float(e32) >= eps else np.nextafter(e32, np.float32(np.inf))
        lo, hi = man["action_box"]["low"][0], man["action_box"]["high"][0]
        self.lo, self.hi = lo, hi
        g = lo + (np.arange(grid_points, dtype=np.float64) / (grid_points - 1)) * (hi - lo)  # as filter::grid
        self.cands = torch.from_numpy(g.astype(np.float32)).reshape(-1, 1)
        self.fallback = torch.tensor([0.5 * (lo + hi)], dtype=torch.float32)
        self.reset()

    def reset(self) -> None:
        self.z, self.p, self.a = [], [], []
        self.rejected_last = False

    def passes(self, b_now: float, b_next: torch.Tensor) -> torch.Tensor:
        thr = np.float32(self.alpha * np.float32(b_now))  # alpha * b_now in f32, as in Rust
        bn = b_next.to(torch.float32)
        return torch.isfinite(bn) & ((bn + torch.tensor(self.eps)) <= torch.tensor(thr))

    def predict(self, zs, ps, past_slots, acts_last: torch.Tensor) -> torch.Tensor:
        """B at the prediction for each row of ``acts_last [k,1]`` (padded slots of the current
        entry take the candidate, as the monitor's full-graph path)."""
        k = acts_last.shape[0]
        acts = torch.empty(k, self.h, acts_last.shape[1])
        for j, a in enumerate(past_slots):
            acts[:, j] = acts_last if a is None else a
        acts[:, -1] = acts_last
        zn, pn = self.dyn(zs.expand(k, -1, -1, -1), acts, ps.expand(k, -1, -1))
        return self.bar(zn, pn)[:, 0]

    def step(self, frame: torch.Tensor, proprio: torch.Tensor, nominal: float):
        z = self.enc(frame[None])  # [1,T,D]
        p = proprio[None]  # [1,P]
        b_now = float(self.bar(z, p)[0, 0])
        if self.a and self.a[-1] is None:
            self.a[-1] = self.fallback
        self.z.append(z[0])
        self.p.append(proprio)
        self.a.append(None)
        self.z, self.p, self.a = self.z[-self.h:], self.p[-self.h:], self.a[-self.h:]
        pad = self.h - len(self.z)
        zs = torch.stack([self.z[0]] * pad + self.z)[None]
        ps = torch.stack([self.p[0]] * pad + self.p)[None]
        nom = torch.tensor([min(max(nominal, self.lo), self.hi)], dtype=torch.float32)
        past_slots = ([self.a[0]] * pad + self.a)[:-1]
        if not np.isfinite(b_now):
            self.a[-1], self.rejected_last = self.fallback, False
            return self.fallback, "non_finite_output"
        if pad:
            # warm-up: pi's action (its verdict recorded)
            a = self.pol(z, p)[0].clamp(self.lo, self.hi)
            self.predict(zs, ps, past_slots, a[None])
            self.a[-1], self.rejected_last = a, False
            return a, "backup_policy"
        # as Monitor::choose: after a refusal the nominal rides in the candidate batch;
        # pi's action rides along in the batch (its last chunk has room for it)
        pi = None
        if self.rejected_last:
            pi = self.pol(z, p)[0].clamp(self.lo, self.hi)
            ok = self.passes(b_now, self.predict(zs, ps, past_slots, torch.cat([nom[None], self.cands, pi[None]])))
            nom_ok, cand_ok = bool(ok[0]), ok[1:-1]
        else:
            nom_ok = bool(self.passes(b_now, self.predict(zs, ps, past_slots, nom[None]))[0])
            cand_ok = None
            if not nom_ok:
                pi = self.pol(z, p)[0].clamp(self.lo, self.hi)
                cand_ok = self.passes(b_now, self.predict(zs, ps, past_slots, torch.cat([self.cands, pi[None]])))[:-1]
        if nom_ok:
            action, reason = nom, "nominal_ok"
        elif bool(cand_ok.any()):
            dist = torch.where(cand_ok, (self.cands[:, 0] - nom[0]).abs(),
                               torch.full_like(cand_ok, float("inf"), dtype=torch.float32))
            action, reason = self.cands[int(dist.argmin())], "nominal_unsafe"
        else:
            action, reason = pi, "backup_policy"
        self.rejected_last = reason != "nominal_ok"
        self.a[-1] = action
        return action, reason


def nominal_of(stream: str, i: int, hi: float) -> float:
    # the same f32 arithmetic as examples/latency.rs
    if stream == "mixed":
        return float(np.float32(np.sin(np.float32(i) * np.float32(0.37))) * np.float32(hi))
    return 0.0


def pct(x, q):
    s = np.sort(np.asarray(x))
    return float(s[min(len(s) - 1, int(round((len(s) - 1) * q)))])


def python_bench(mon: PythonMonitor, frames, proprio, steps: int, stream: str, hi: float, warm: int) -> dict:
    mon.reset()
    for i in range(warm):
        mon.step(frames[i % len(frames)], proprio[i % len(frames)], nominal_of(stream, i, hi))
    mon.reset()
    lat, not_kept, trace = np.empty(steps), 0, []
    for i in range(steps):
        nominal = nominal_of(stream, i, hi)
        t0 = time.perf_counter()
        action, reason = mon.step(frames[i % len(frames)], proprio[i % len(frames)], nominal)
        lat[i] = (time.perf_counter() - t0) * 1e6
        not_kept += reason != "nominal_ok"
        if i < TRACE:
            trace.append((float(action[0]), reason))
    return {
        "steps": steps,
        "p50_us": pct(lat, 0.5),
        "p99_us": pct(lat, 0.99),
        "p999_us": pct(lat, 0.999),
        "max_us": float(lat.max()),
        "mean_us": float(lat.mean()),
        "not_kept_fraction": not_kept / steps,
        "trace": trace,
    }


def merged(rounds: list[dict]) -> dict:
    """One side's stats over the rounds: steps and wall time summed, the mean of the means
    (equal steps per round), the largest max, the median of every other number."""
    out = {"steps": sum(r["steps"] for r in rounds), "mean_us": float(np.mean([r["mean_us"] for r in rounds])),
           "max_us": max(r.get("max_us", 0.0) for r in rounds)}
    if "wall_s" in rounds[0]:
        out["wall_s"] = sum(r["wall_s"] for r in rounds)
    for k, v in rounds[0].items():
        if k not in out and isinstance(v, (int, float)):
            out[k] = float(np.median([r[k] for r in rounds]))
    return out


def loadavg() -> list[float]:
    try:
        return [float(v) for v in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("binary", help="the built examples/latency binary")
    ap.add_argument("--bundle", default=str(ROOT / "models" / "pendulum"))
    ap.add_argument("--run", default=None, help="run dir with the torch checkpoints (default runs/<env>-cpu)")
    ap.add_argument("--rust-steps", type=int, default=100_000)
    ap.add_argument("--torch-steps", type=int, default=100_000, help="steps of each Python side (torch, onnxruntime)")
    ap.add_argument("--warm-up", type=int, default=1000)
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile side")
    ap.add_argument("--rounds", type=int, default=1,
                    help="alternate the sides this many times (in reverse order every other round), each running "
                         "its steps / rounds per round; the speed-ups are the medians of the rounds' ratios")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    bundle = Path(args.bundle).resolve()
    man = json.loads((bundle / "manifest.json").read_text())
    env = man["env"]["id"]
    run = Path(args.run) if args.run else ROOT / "runs" / f"{env}-cpu"
    mods, source, perr = torch_models(bundle, man, run)
    print(f"torch weights: {source} (parity max abs err {perr:.2e})", file=sys.stderr)

    states = lcbc.sample(env, "D", STATES, seed=0)
    frames_np = np.ascontiguousarray(lcbc.render(env, states, man["frame_size"]), dtype=np.uint8)
    prop_np = np.ascontiguousarray(np.asarray(lcbc.proprio(env, states), dtype=np.float32).reshape(STATES, -1))
    hi = float(man["action_box"]["high"][0])
    frames = [torch.from_numpy(f.copy()) for f in frames_np]
    proprio = [torch.from_numpy(p.copy()) for p in prop_np]
    monitors = {"torch_eager": PythonMonitor(mods["encoder"], mods["barrier"], mods["dynamics"].next_step,
                                             mods["policy"], man)}
    sides = [("rust+ort", "rust"), ("torch eager", "torch_eager"), ("python+ort", "ort_python")]
    if not args.no_compile:
        # torch.compile (inductor, static shapes: batch 1 and the candidate batch) of the same
        # modules and the same full-graph next_step; compilation happens in the first warm-up
        monitors["torch_compile"] = PythonMonitor(torch.compile(mods["encoder"], dynamic=False),
                                                  torch.compile(mods["barrier"], dynamic=False),
                                                  torch.compile(mods["dynamics"].next_step, dynamic=False),
                                                  torch.compile(mods["policy"], dynamic=False), man)
        sides.append(("torch.compile", "torch_compile"))
    ortm = OrtModels(bundle)
    monitors["ort_python"] = PythonMonitor(ortm.encoder, ortm.barrier, ortm.next_step, ortm.policy, man)
    res = {"bundle": str(bundle), "torch": torch.__version__, "torch_weights": source,
           "torch_parity_max_abs_err": perr, "rounds": args.rounds}
    keys = [k for _, k in sides]
    per_round = {k: {s: [] for s in ("zero", "mixed")} for k in keys}
    loads = [loadavg()]
    rust_steps, py_steps = max(1, args.rust_steps // args.rounds), max(1, args.torch_steps // args.rounds)
    with tempfile.TemporaryDirectory() as tmp:
        fpath, ppath = Path(tmp) / "frames.u8", Path(tmp) / "proprio.f32"
        frames_np.tofile(fpath)
        prop_np.astype("<f4").tofile(ppath)
        cmd = [args.binary, str(bundle), str(rust_steps), "1", str(fpath), str(ppath), str(args.warm_up), str(TRACE)]
        for r in range(args.rounds):
            # the sides alternate, in reverse order every other round (A B C D, D C B A, ...),
            # so a drift of the machine, within a round or across, hits them alike
            t0 = time.perf_counter()
            for key in keys if r % 2 == 0 else keys[::-1]:
                t1 = time.perf_counter()
                if key == "rust":
                    rust = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
                    res.setdefault("rust_run", {k: v for k, v in rust.items() if k not in ("zero", "mixed")})
                    for stream in ("zero", "mixed"):
                        per_round["rust"][stream].append(rust[stream])
                    continue
                for stream in ("zero", "mixed"):
                    per_round[key][stream].append(python_bench(monitors[key], frames, proprio, py_steps, stream, hi,
                                                               args.warm_up))
                if key == "torch_compile" and r == 0:
                    res["torch_compile_seconds_with_warm_up"] = time.perf_counter() - t1
            loads.append(loadavg())
            print(f"round {r + 1}/{args.rounds}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    res["loadavg"] = loads
    ratios = {"speedup_p50": ("torch_eager", "rust", "p50_us"), "speedup_mean": ("torch_eager", "rust", "mean_us"),
              "runtime_factor_mean": ("torch_eager", "ort_python", "mean_us"),
              "driver_factor_mean": ("ort_python", "rust", "mean_us")}
    if "torch_compile" in monitors:
        ratios["speedup_mean_over_torch_compile"] = ("torch_compile", "rust", "mean_us")
    for stream in ("zero", "mixed"):
        # the speed-up, split: the runtime (torch eager -> onnxruntime, both driven by the
        # same Python step) and the driver (that Python step -> lcbc-core); each the median
        # of the rounds' ratios
        for name, (num, den, field) in ratios.items():
            each = [n[field] / d[field] for n, d in zip(per_round[num][stream], per_round[den][stream])]
            res[f"{stream}_{name}"] = float(np.median(each))
            res[f"{stream}_{name}_rounds"] = each
        rt = per_round["rust"][stream][0].get("trace", [])
        for key in keys[1:]:
            trace = per_round[key][stream][0]["trace"]
            same = sum(1 for (ta, tr), (ra, rr) in zip(trace, rt) if tr == rr and abs(ta - ra) <= 1e-6)
            name = {"torch_eager": "trace_agreement"}.get(key, f"{key}_trace_agreement")
            res[f"{stream}_{name}"] = same / max(1, min(len(trace), len(rt)))
        res[f"{stream}_trace_compared"] = min(len(per_round["torch_eager"][stream][0]["trace"]), len(rt))
    for key in keys:
        res[key] = {stream: merged(per_round[key][stream]) for stream in ("zero", "mixed")}
    res["rust"].update(res.pop("rust_run"))  # the Rust run's own fields (library, threads, chunks)
    rust = res["rust"]
    print(json.dumps(res, indent=2))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(res, indent=2) + "\n")
    e = sys.stderr
    print(f"\nbundle {bundle}; per monitor step (observe + check + filter), one thread, µs", file=e)
    print(f"{'stream':8} {'side':12} {'steps':>7} {'p50':>9} {'p99':>9} {'p99.9':>9} {'mean':>9} {'not kept':>9}", file=e)
    for stream in ["zero", "mixed"]:
        for side, key in sides:
            r = rust[stream] if key == "rust" else res[key][stream]
            print(f"{stream:8} {side:12} {r['steps']:7d} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {r['p999_us']:9.1f} "
                  f"{r['mean_us']:9.1f} {r['not_kept_fraction']:9.3f}", file=e)
        r = rust[stream]
        print(f"{stream:8} speed-up p50 {res[f'{stream}_speedup_p50']:.1f}x, mean {res[f'{stream}_speedup_mean']:.1f}x; "
              f"rust overhead over its ORT session runs {100 * r['overhead_over_session_runs']:.1f} % "
              f"({r['session_runs_per_step']:.2f} runs/step); same decisions in the first "
              f"{res[f'{stream}_trace_compared']}: "
              f"{100 * res[f'{stream}_trace_agreement']:.1f} %", file=e)
        print(f"{stream:8} mean split: torch eager -> onnxruntime (same Python step) "
              f"{res[f'{stream}_runtime_factor_mean']:.2f}x, Python step -> lcbc-core "
              f"{res[f'{stream}_driver_factor_mean']:.2f}x; python+ort same decisions as rust: "
              f"{100 * res[f'{stream}_ort_python_trace_agreement']:.1f} %", file=e)
    if args.rounds > 1:
        for stream in ("zero", "mixed"):
            each = ", ".join(f"{x:.2f}" for x in res[f"{stream}_speedup_mean_rounds"])
            print(f"{stream:8} mean speed-up over torch eager by round: {each} (median {res[f'{stream}_speedup_mean']:.2f}x)",
                  file=e)
    print(f"load average before and after each round: {res['loadavg']}", file=e)


if __name__ == "__main__":
    main()
