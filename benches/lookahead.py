"""The monitor's step time by decision, and what the lookahead backup's grid costs.

    python benches/lookahead.py [--env dubins] [--bundle DIR] [--points 21,5] [--episodes 20]
                                [--steps 120] [--seed 3] [--rounds 2] [--out FILE]

Drives ``lcbc.Monitor.step`` (the filter, ``backup="lookahead"``) in a closed loop of the
true system from Dubins' viable crossing starts (pendulum: starts in C) with the
reference controller as the nominal, until U, the goal (Dubins) or ``--steps``, and
times every step (observe + filter, one
thread). Reported per ``lookahead_points`` setting and per decision reason: the
count and the median, p90 and max step time in ms. The settings are alternated
``--rounds`` times on the same starts, so the machine's drift is shared; the
decisions of one setting are the same in every round (the run is deterministic),
only the times differ. Prints JSON.

On the shipped Dubins bundle a lookahead step rolls out each maneuver of its grid
for 6 world-model steps: its cost grows with the grid, the other steps' does not.
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np

import lcbc


def _starts(env: str, episodes: int, seed: int) -> np.ndarray:
    if env == "dubins":
        r = lcbc.simulate(env, controller="reference", init="crossing", viable=True,
                          episodes=episodes, steps=1, seed=seed)
        return np.array([e["initial_state"] for e in r["per_episode"]], dtype=np.float64)
    return lcbc.sample(env, "C", episodes, seed=seed)


def run(env: str, bundle: str | None, points: int, starts: np.ndarray, steps: int) -> dict:
    mon = lcbc.Monitor(bundle or env, backup="lookahead", lookahead_points=points)
    size = mon.manifest["frame_size"]
    times: dict[str, list[float]] = collections.defaultdict(list)
    for s0 in starts:
        mon.reset()
        s = s0[None].copy()
        for _ in range(steps):
            frame = lcbc.render(env, s, size)[0]
            proprio = np.asarray(lcbc.proprio(env, s), np.float32).reshape(-1)
            nominal = np.asarray(lcbc.reference_action(env, s), np.float32).reshape(-1)
            t0 = time.perf_counter()
            d = mon.step(frame, proprio, nominal)
            times[d["reason"]].append((time.perf_counter() - t0) * 1e3)
            s = lcbc.step(env, s, np.asarray(d["action"], np.float64).reshape(1, -1))
            # an episode ends in U, or at the goal as lcbc simulate's Dubins episodes do
            # (the simulator's own goal test, the one lcbc_train.data.at_goal calls)
            if lcbc.contains(env, "U", s)[0] or (env == "dubins" and lcbc._lcbc._at_goal(env, s)[0]):
                break
    return {k: np.asarray(v) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="dubins", choices=lcbc.ENVS)
    ap.add_argument("--bundle", default=None, help="a bundle folder (default: the env's shipped bundle)")
    ap.add_argument("--points", default="21,5", help="lookahead_points settings, comma-separated")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    a = ap.parse_args()
    settings = [int(p) for p in a.points.split(",")]
    starts = _starts(a.env, a.episodes, a.seed)
    pooled: dict[int, dict[str, list[np.ndarray]]] = {p: collections.defaultdict(list) for p in settings}
    for _ in range(a.rounds):
        for p in settings:
            for reason, t in run(a.env, a.bundle, p, starts, a.steps).items():
                pooled[p][reason].append(t)
    out = {"env": a.env, "bundle": a.bundle or a.env, "episodes": len(starts), "steps": a.steps,
           "seed": a.seed, "rounds": a.rounds, "by_points": {}}
    for p in settings:
        rows = {}
        for reason, ts in sorted(pooled[p].items()):
            t = np.concatenate(ts)
            rows[reason] = {"steps_per_round": int(len(t) // a.rounds), "median_ms": round(float(np.median(t)), 3),
                            "p90_ms": round(float(np.quantile(t, 0.9)), 3), "max_ms": round(float(t.max()), 3)}
        out["by_points"][str(p)] = rows
    text = json.dumps(out, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
