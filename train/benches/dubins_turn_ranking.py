"""Whether the lookahead backup can tell which full turn saves the Dubins car.

    python train/benches/dubins_turn_ranking.py [--bundle dubins] [--starts 1000] [--seed 5]
                                               [--lookahead-horizon 6] [--horizons 3,6,10,20,40]
                                               [--out FILE]

Of ``lcbc simulate``'s viable crossing starts (``--init crossing --viable``), the
*decisive* ones: one constant full turn's circle passes outside U and the other's does not
(``probe.turning_circle_clearances``); the margin is the safe circle's clearance. Two
measurements, each the share of decisive starts where the safe turn is ranked first,
by margin:

* ``lookahead_first_choice``: the monitor's lookahead (``backup="lookahead"``, the two
  full turns, ``--lookahead-horizon`` steps; ε = 100 so that no candidate passes and the lookahead
  decides) at the start, with the history padded from one frame as a fresh monitor pads
  it, and with a true history of two straight steps before the start (the car drove
  there, ``H = 3``).
* ``true_frames``: B of the rendered true states along each full turn held for
  ``horizon`` steps (no world model), the turn with the lower highest (``max``) or mean
  B along the way ranked first: what a perfect world model would give the lookahead's
  score.

A wrong first choice is not always fatal (the other circle may meet U only after many
steps, and the lookahead may switch later); below a margin of a few cm it usually is.
Prints JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import lcbc
from lcbc_train.probe import turning_circle_clearances

BINS = [(0.0, 0.03), (0.03, 0.06), (0.06, 0.1), (0.1, 0.2), (0.2, float("inf"))]


def _observe(mon: lcbc.Monitor, state: np.ndarray, size: int) -> None:
    s = np.asarray(state, dtype=np.float64).reshape(1, -1)
    mon.observe(lcbc.render("dubins", s, size)[0], np.asarray(lcbc.proprio("dubins", s), np.float32).reshape(-1))


def _by_margin(margin: np.ndarray, right: np.ndarray) -> list[dict]:
    rows = []
    for lo, hi in BINS:
        sel = (margin >= lo) & (margin < hi)
        rows.append({"margin_m": [lo, None if hi == float("inf") else hi], "starts": int(sel.sum()),
                     "right": float(right[sel].mean()) if sel.any() else None})
    rows.append({"margin_m": "all", "starts": int(len(right)), "right": float(right.mean()) if len(right) else None})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bundle", default="dubins")
    ap.add_argument("--starts", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--lookahead-horizon", type=int, default=6)
    ap.add_argument("--horizons", default="3,6,10,20,40")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    horizons = [int(h) for h in a.horizons.split(",")]
    params = lcbc.env_info("dubins")["params"]
    r = lcbc.simulate("dubins", controller="reference", init="crossing", viable=True,
                      episodes=a.starts, steps=1, seed=a.seed)
    starts = np.array([e["initial_state"] for e in r["per_episode"]], dtype=np.float64)
    left, right = turning_circle_clearances(starts, params)
    decisive = (left > 0) != (right > 0)
    s0, margin = starts[decisive], np.maximum(left, right)[decisive]
    w = float(params["max_turn_rate"])
    safe = np.where(left[decisive] > 0, w, -w)
    step = float(params["speed"]) * float(params["dt"])

    look = lcbc.Monitor(a.bundle, backup="lookahead", lookahead_points=2, lookahead_horizon=a.lookahead_horizon,
                        epsilon=100.0)
    size = look.manifest["frame_size"]
    zero = np.zeros(1, np.float32)
    padded, history = [], []
    for s in s0:
        look.reset()
        _observe(look, s, size)
        padded.append(look.filter(zero)["action"][0])
        look.reset()
        x, y, th = s
        for k in (2, 1):
            _observe(look, (x - k * step * np.cos(th), y - k * step * np.sin(th), th), size)
            look.commit(zero)
        _observe(look, s, size)
        history.append(look.filter(zero)["action"][0])

    mon = lcbc.Monitor(a.bundle)
    longest = max(horizons)
    b = np.empty((len(s0), 2, longest))
    for j, u in enumerate((w, -w)):
        x = s0.copy()
        for k in range(longest):
            x = np.asarray(lcbc.step("dubins", x, np.full(len(x), u)), dtype=np.float64)
            for i in range(len(x)):
                mon.reset()
                _observe(mon, x[i], size)
                b[i, j, k] = mon.barrier()
    true_frames = []
    for h in horizons:
        for name, f in (("max", np.max), ("mean", np.mean)):
            score = f(b[:, :, :h], axis=2)
            ranked = np.where(score[:, 0] <= score[:, 1], w, -w)
            true_frames.append({"horizon": h, "score": name, "by_margin": _by_margin(margin, ranked == safe)})
    out = {
        "bundle": a.bundle, "starts": a.starts, "seed": a.seed, "decisive": int(decisive.sum()),
        "lookahead_first_choice": {
            "horizon": a.lookahead_horizon,
            "padded": _by_margin(margin, np.asarray(padded) == safe),
            "true_history": _by_margin(margin, np.asarray(history) == safe),
        },
        "true_frames": true_frames,
    }
    text = json.dumps(out, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
