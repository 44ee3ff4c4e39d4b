#!/usr/bin/env python3
"""`lcbc verify` against a plain Python loop over the same cells, side by side.

The Rust side is the `lcbc verify` command line (the wheel's console script
unless --lcbc names a binary), timed end to end as a subprocess (bundle load,
sweep, report). The Python side is the obvious loop a user would write with
the same pieces: per cell, render the H history frames with `lcbc.render`,
run the bundle's encoder, barrier, policy, dynamics and barrier through
onnxruntime-Python, step the true dynamics with `lcbc.step`, render and encode
the true next frame, evaluate B again and the condition. The histories are
computed beforehand with vectorised numpy (not timed: generous to Python).
Both sides must produce the same pass/violation/error counts, which the
script checks.

A third run splits the speed-up: the same cells batched exactly as the Rust
sweep batches them (`--batch` cells per call, byte-identical frames encoded
once), driven from Python on one core. Its ratio to the plain loop is what
batching buys on these graphs; the Rust sweep's ratio to it is the rest (the
second core and the Rust-side overhead). It must give the same counts too.

    python benches/verify_vs_python.py [--bundle DIR] [--grid 101x101] [--python-cells N] [--batch 8]
        [--actions policy|grid]

With ``--actions grid`` both sides also check every candidate of the monitor's grid per
cell (the model's robust check and the true condition; the plain loop runs each candidate
through the bundle's full dynamics graph as the obvious loop would) and the Python side's
soundness counts must match the report's; the batched run is skipped.

Prints a table and one JSON line; --json-out writes it to a file.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

import lcbc

ROOT = Path(__file__).resolve().parents[1]


def pendulum_history(states: np.ndarray, h: int) -> np.ndarray:
    g, dt = 9.81, 0.05
    out = [states.copy()]
    th, w = states[:, 0].copy(), states[:, 1].copy()
    for _ in range(h - 1):
        om = w.copy()
        for _ in range(60):
            om = w - (g * np.sin(th - om * dt)) * dt
        th = np.mod(th - om * dt + np.pi, 2 * np.pi) - np.pi
        w = om
        out.append(np.stack([th, w], axis=1))
    return np.stack(out[::-1], axis=1)


def bundle_sessions(bundle: Path) -> tuple[tuple, tuple]:
    """(H, frame size, α) and the encoder, dynamics, barrier and policy sessions (one thread each)."""
    man = json.loads((bundle / "manifest.json").read_text())
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    ss = [ort.InferenceSession(str(bundle / f"{k}.onnx"), so, providers=["CPUExecutionProvider"])
          for k in ("encoder", "dynamics", "barrier", "policy")]
    return (man["history"], man["frame_size"], np.float32(man["alpha"])), tuple(ss)


def cell_now(hist: np.ndarray, s: int, enc, bar, pol) -> tuple:
    """One cell's history rendered and encoded, B now and π's action, as the plain loop runs
    them: (tokens [H,T,D], proprio [1,H,1], B now [1,1], action [1,1])."""
    (tok,) = enc.run(None, {"frames": lcbc.render("pendulum", hist, s)})
    p = hist[:, 1:2].astype(np.float32)[None]
    z_now = tok[-1:]
    (b_now,) = bar.run(None, {"tokens": z_now, "proprio": p[:, -1]})
    (a,) = pol.run(None, {"tokens": z_now, "proprio": p[:, -1]})
    return tok, p, b_now, a


def python_loop(bundle: Path, hist: np.ndarray, states: np.ndarray) -> tuple[float, dict]:
    (h, s, alpha), (enc, dyn, bar, pol) = bundle_sessions(bundle)
    counts = {"model": [0, 0, 0], "true": [0, 0, 0]}
    zeros = np.zeros((1, h - 1, 1), np.float32)

    def status(b0, b1):
        if not (np.isfinite(b0) and np.isfinite(b1)):
            return 2
        return 0 if b1 <= alpha * b0 else 1

    t0 = time.perf_counter()
    for i in range(states.shape[0]):
        tok, p, b_now, a = cell_now(hist[i], s, enc, bar, pol)
        acts = np.concatenate([zeros, a[:, None, :]], axis=1)
        nt, npr = dyn.run(None, {"tokens": tok[None], "actions": acts, "proprio": p})
        (b_model,) = bar.run(None, {"tokens": nt, "proprio": npr})
        nxt = lcbc.step("pendulum", states[i], float(a[0, 0]))
        (zn,) = enc.run(None, {"frames": lcbc.render("pendulum", nxt[None], s)})
        (b_true,) = bar.run(None, {"tokens": zn, "proprio": np.array([[nxt[1]]], np.float32)})
        b0 = b_now.reshape(-1)[0]
        counts["model"][status(b0, b_model.reshape(-1)[0])] += 1
        counts["true"][status(b0, b_true.reshape(-1)[0])] += 1
    return time.perf_counter() - t0, counts


def python_loop_grid(bundle: Path, hist: np.ndarray, states: np.ndarray, cands: list[float],
                     eps: float) -> tuple[float, dict]:
    """The plain loop with every candidate: per cell, B now and π; per candidate, the
    dynamics and B (the robust check ``B_model + ε <= α·B_now`` in float32) and the true
    next state, rendered, encoded and B again (the true condition). Counts the soundness
    pairs of verify's report: inside {B <= 0}, robust pass, and whether the truth fails."""
    (h, s, alpha), (enc, dyn, bar, pol) = bundle_sessions(bundle)
    counts = {"checked": 0, "violation": 0}
    zeros = np.zeros((1, h - 1, 1), np.float32)
    eps32 = np.float32(eps)
    t0 = time.perf_counter()
    for i in range(states.shape[0]):
        tok, p, b_now, _ = cell_now(hist[i], s, enc, bar, pol)
        b0 = np.float32(b_now.reshape(-1)[0])
        thr = np.float32(alpha * b0)
        for c in cands:
            acts = np.concatenate([zeros, np.full((1, 1, 1), c, np.float32)], axis=1)
            nt, npr = dyn.run(None, {"tokens": tok[None], "actions": acts, "proprio": p})
            (b_model,) = bar.run(None, {"tokens": nt, "proprio": npr})
            nxt = lcbc.step("pendulum", states[i], float(c))
            (zn,) = enc.run(None, {"frames": lcbc.render("pendulum", nxt[None], s)})
            (b_true,) = bar.run(None, {"tokens": zn, "proprio": np.array([[nxt[1]]], np.float32)})
            bm, bt = np.float32(b_model.reshape(-1)[0]), np.float32(b_true.reshape(-1)[0])
            robust = np.isfinite(b0) and np.isfinite(bm) and np.float32(bm + eps32) <= thr
            if np.isfinite(b0) and b0 <= 0 and robust:
                counts["checked"] += 1
                counts["violation"] += int(not (np.isfinite(bt) and bt <= thr))
    return time.perf_counter() - t0, counts


def batched_python(bundle: Path, hist: np.ndarray, states: np.ndarray, batch: int) -> tuple[float, dict]:
    """The same cells, batched as `lcbc verify` batches them, in one process.

    `batch` cells per model call, one onnxruntime intra-op thread, byte-identical
    frames encoded once (as `Models::encode_distinct`): the arithmetic of the Rust
    sweep on one core, driven from Python. It bounds what batching alone buys over
    the plain loop; the Rust sweep's ratio to it is then its use of the cores."""
    (h, s, alpha), (enc, dyn, bar, pol) = bundle_sessions(bundle)
    counts = {"model": [0, 0, 0], "true": [0, 0, 0]}

    def encode(frames: np.ndarray) -> np.ndarray:
        first: dict[bytes, int] = {}  # frame bytes -> slot among the distinct frames
        slot, distinct = [], []
        for i, f in enumerate(frames):
            key = f.tobytes()
            if key not in first:
                first[key] = len(distinct)
                distinct.append(i)
            slot.append(first[key])
        (tok,) = enc.run(None, {"frames": frames[distinct]})
        return tok[slot]

    def tally(key: str, b0: np.ndarray, b1: np.ndarray) -> None:
        fin = np.isfinite(b0) & np.isfinite(b1)
        ok = fin & (b1 <= alpha * b0)
        counts[key][0] += int(ok.sum())
        counts[key][1] += int((fin & ~ok).sum())
        counts[key][2] += int((~fin).sum())

    t0 = time.perf_counter()
    for lo in range(0, states.shape[0], batch):
        hs = hist[lo:lo + batch]
        n = hs.shape[0]
        tok = encode(lcbc.render("pendulum", hs.reshape(-1, 2), s))
        tok = tok.reshape(n, h, *tok.shape[1:])
        p = hs[:, :, 1:2].astype(np.float32)
        (b_now,) = bar.run(None, {"tokens": tok[:, -1], "proprio": p[:, -1]})
        (a,) = pol.run(None, {"tokens": tok[:, -1], "proprio": p[:, -1]})
        acts = np.concatenate([np.zeros((n, h - 1, 1), np.float32), a[:, None, :]], axis=1)
        nt, npr = dyn.run(None, {"tokens": tok, "actions": acts, "proprio": p})
        (b_model,) = bar.run(None, {"tokens": nt, "proprio": npr})
        nxt = lcbc.step("pendulum", states[lo:lo + n], a[:, 0].astype(np.float64))
        zn = encode(lcbc.render("pendulum", nxt, s))
        (b_true,) = bar.run(None, {"tokens": zn, "proprio": nxt[:, 1:2].astype(np.float32)})
        tally("model", b_now.reshape(-1), b_model.reshape(-1))
        tally("true", b_now.reshape(-1), b_true.reshape(-1))
    return time.perf_counter() - t0, counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", default=str(ROOT / "models" / "pendulum"))
    ap.add_argument("--grid", default="101x101")
    ap.add_argument("--python-cells", type=int, default=0, help="cells for the Python loop (0 = all)")
    ap.add_argument("--lcbc", default=None, help="lcbc binary (default: the console script next to python)")
    ap.add_argument("--threads", default=None)
    ap.add_argument("--batch", type=int, default=8, help="cells per call of the batched Python run (lcbc's default)")
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--actions", choices=("policy", "grid"), default="policy")
    args = ap.parse_args()
    if args.batch < 1:
        ap.error("--batch must be at least 1")
    exe = args.lcbc or shutil.which("lcbc", path=str(Path(sys.executable).parent)) or "lcbc"
    nx, ny = (int(v) for v in args.grid.split("x"))
    n = nx * ny

    cmd = [exe, "verify", "--env", "pendulum", "--bundle", args.bundle, "--grid", args.grid, "--json",
           "--actions", args.actions]
    if args.threads:
        cmd += ["--threads", args.threads]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode not in (0, 1):
        sys.exit(f"lcbc verify failed: {r.stderr}")
    rep = json.loads(r.stdout)

    # the grid exactly as lcbc verify builds it: lo + (hi - lo)·k/(n - 1), ends exact
    def axis(lo: float, hi: float, k: int) -> np.ndarray:
        v = lo + (hi - lo) * np.arange(k, dtype=np.float64) / (k - 1)
        v[-1] = hi
        return v

    th, thd = axis(-np.pi, np.pi, nx), axis(-3.5, 3.5, ny)
    states = np.stack(np.meshgrid(th, thd, indexing="ij"), -1).reshape(-1, 2)
    man = json.loads((Path(args.bundle) / "manifest.json").read_text())
    hist = pendulum_history(states, man["history"])
    m = args.python_cells or n
    if args.actions == "grid":
        act = rep["actions"]
        py_s, counts = python_loop_grid(Path(args.bundle), hist[:m], states[:m], act["candidate_actions"],
                                        act["epsilon"])
        result = {"bundle": args.bundle, "grid": args.grid, "cells": n, "actions": "grid",
                  "lcbc_verify": {"wall_seconds": wall, "cells_per_second": n / wall,
                                  "threads": rep["timing"]["threads"], "exit_code": r.returncode},
                  "python_loop": {"cells": m, "seconds": py_s, "cells_per_second": m / py_s,
                                  "extrapolated_seconds_all_cells": n / (m / py_s), "soundness": counts},
                  "speedup_cells_per_second": (n / wall) / (m / py_s)}
        if m == n:
            snd = rep["candidates"]["soundness"]
            result["same_counts"] = counts == {"checked": snd["checked"], "violation": snd["violation"]}
        print(json.dumps(result))
        if args.json_out:
            Path(args.json_out).write_text(json.dumps(result, indent=2) + "\n")
        return
    py_s, counts = python_loop(Path(args.bundle), hist[:m], states[:m])
    bt_s, bt_counts = batched_python(Path(args.bundle), hist[:m], states[:m], args.batch)

    rust_cps = n / wall
    py_cps = m / py_s
    bt_cps = m / bt_s
    result = {
        "bundle": args.bundle,
        "grid": args.grid,
        "cells": n,
        "cpus": os.cpu_count(),
        "lcbc_verify": {"wall_seconds": wall, "cells_per_second": rust_cps,
                        "sweep_cells_per_second": rep["timing"]["cells_per_second"],
                        "threads": rep["timing"]["threads"], "exit_code": r.returncode},
        "python_loop": {"cells": m, "seconds": py_s, "cells_per_second": py_cps,
                        "extrapolated_seconds_all_cells": n / py_cps},
        "batched_python": {"cells": m, "batch": args.batch, "seconds": bt_s, "cells_per_second": bt_cps},
        "speedup_cells_per_second": rust_cps / py_cps,
        # the speed-up, split: what batching buys on one core, and what the Rust sweep adds to that
        "batching_over_loop": bt_cps / py_cps,
        "rust_over_batched": rust_cps / bt_cps,
    }
    if m == n:
        want = {k: [rep[k]["all"][x] for x in ("pass", "violation", "error")] for k in ("model", "true")}
        result["same_counts"] = counts == want
        result["batched_same_counts"] = bt_counts == want
    print(f"{'':32}{'cells':>8}{'seconds':>10}{'cells/s':>10}")
    print(f"{'lcbc verify (Rust)':32}{n:>8}{wall:>10.2f}{rust_cps:>10.0f}")
    print(f"{'Python loop (ort-py)':32}{m:>8}{py_s:>10.2f}{py_cps:>10.0f}")
    print(f"{f'batched Python, 1 core (b={args.batch})':32}{m:>8}{bt_s:>10.2f}{bt_cps:>10.0f}")
    print(f"speed-up: {result['speedup_cells_per_second']:.1f}x"
          f" = batching {result['batching_over_loop']:.2f}x (one core)"
          f" x Rust over batched Python {result['rust_over_batched']:.2f}x ({rep['timing']['threads']} threads)"
          + (f"; same counts: {result['same_counts']}, batched: {result['batched_same_counts']}"
             if "same_counts" in result else ""))
    print(json.dumps(result))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
