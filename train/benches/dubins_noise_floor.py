"""How much read-out noise Dubins' exponential condition tolerates at the edge of the set.

    python train/benches/dubins_noise_floor.py [--states 10000] [--seed 9999] [--alpha 0.5]
                                               [--sigmas 0,0.001,0.003,0.01,0.03]
                                               [--shapes 0:0,0.1:0.2] [--out FILE]

The reference barrier (``probe.turning_circle_barrier``: B <= 0 where one constant full
turn keeps the car off U) meets B(x') <= alpha B(x) under the hard turn everywhere in its
set: the turn keeps its circle's centre, so B stays where it is. A barrier read from
frames reads the position with an error. Here that error is Gaussian, ``sigma`` metres in
x and y, drawn anew for x and for every successor x' (the heading is exact, as Dubins'
proprio is). For each sigma, over uniform states of D with B <= 0, the share where none
of the monitor's 21 grid candidates meets the condition under the true dynamics: a floor
under any barrier that reads a state estimate this noisy and has this barrier's level
sets, since near B = 0 the allowed rise (1 - alpha)|B| goes to zero and any noise exceeds
it. Prints JSON.

``--shapes m:k,...`` also measures other sets: ``B = m + k·τ − c``, where c is the
larger full-turn circle's clearance of U (``probe.turning_circle_clearances``; m = k =
0 is the reference barrier) and τ the cosine between the heading and the direction to
U's nearest point. m > 0 shrinks the set into the viability kernel; k > 0 shrinks it
more where the car heads at U, so that turning away lowers B by about k·0.1 per step at
the edge, where the reference barrier stays constant. Each row also gives the share of
the viable C states the set keeps (``viable_c_covered``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import lcbc
from lcbc_train.certify import action_grid
from lcbc_train.probe import DUBINS_U_HALF, turning_circle_clearances


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--states", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=9999)
    ap.add_argument("--alpha", type=float, default=0.5)
    ap.add_argument("--sigmas", default="0,0.001,0.003,0.01,0.03")
    ap.add_argument("--shapes", default="0:0", help="m:k pairs of B = m + k·τ − c (0:0 the reference barrier)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    params = lcbc.env_info("dubins")["params"]
    s = np.asarray(lcbc.sample("dubins", "D", a.states, seed=a.seed), dtype=np.float64)
    succ = [np.asarray(lcbc.step("dubins", s, np.full(len(s), u)), dtype=np.float64)
            for u in action_grid("dubins", 21)[:, 0]]
    rng = np.random.default_rng(a.seed)

    viable_c = np.asarray(lcbc.viable("dubins", s)) & np.asarray(lcbc.contains("dubins", "C", s))

    def barrier(y: np.ndarray, m: float, k: float) -> np.ndarray:
        left, right = turning_circle_clearances(y, params)
        dx = np.clip(y[:, 0], -DUBINS_U_HALF, DUBINS_U_HALF) - y[:, 0]
        dy = np.clip(y[:, 1], -DUBINS_U_HALF, DUBINS_U_HALF) - y[:, 1]
        tau = (np.cos(y[:, 2]) * dx + np.sin(y[:, 2]) * dy) / np.maximum(np.hypot(dx, dy), 1e-12)
        return m + k * tau - np.maximum(left, right)

    def read(x: np.ndarray, sigma: float, m: float, k: float) -> np.ndarray:
        y = x.copy()
        y[:, :2] += sigma * rng.standard_normal((len(x), 2))
        return barrier(y, m, k)

    rows = []
    for shape in a.shapes.split(","):
        m, k = (float(v) for v in shape.split(":"))
        covered = float((barrier(s, m, k) <= 0)[viable_c].mean())
        for sigma in (float(v) for v in a.sigmas.split(",")):
            b0 = read(s, sigma, m, k)
            b1 = np.stack([read(x1, sigma, m, k) for x1 in succ])
            inside = b0 <= 0
            none = inside & ~(b1 <= a.alpha * b0[None]).any(0)
            rows.append({"m": m, "k": k, "sigma_m": sigma, "certified": int(inside.sum()),
                         "no_candidate_meets": int(none.sum()), "share": float(none.sum() / max(1, inside.sum())),
                         "viable_c_covered": covered})
    out = {"states": a.states, "seed": a.seed, "alpha": a.alpha, "candidates": 21, "rows": rows}
    text = json.dumps(out, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
