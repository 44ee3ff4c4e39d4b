"""The monitor's residual in filtered closed loops, and what an online correction would buy.

    python benches/residuals.py --env pendulum [--bundle DIR] [--episodes 100] [--steps 200]
                                [--seed 7] [--gains 0.5,0.8,1.0] [--out FILE]

Runs ``lcbc.simulate`` with the filter and several nominals (pendulum from C: zero,
random, reference; Dubins from viable crossing starts: reference, random) and collects,
at every step whose B(now) <= 0, the residual the monitor records: B observed minus the
B(next) it predicted for the action it applied (positive: the world model was
optimistic). Reported: the residuals' quantiles, the share above the bundle's epsilon
(the margin was calibrated with delta on open-loop windows; a closed loop is another
distribution), and, on consecutive steps, the quantiles of ``r_t - k * r_{t-1}`` for
each gain k: what a disturbance-observer correction (predict the next residual as k
times the last one) would leave for epsilon to cover. Prints JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import lcbc

NOMINALS = {"pendulum": ("zero", "random", "reference"), "dubins": ("reference", "random")}
STARTS = {"pendulum": {"init": "C"}, "dubins": {"init": "crossing", "viable": True}}


def _quantiles(x: np.ndarray) -> dict:
    return {"n": int(len(x)), "mean": float(x.mean()), "q99": float(np.quantile(x, 0.99)),
            "q999": float(np.quantile(x, 0.999)), "max": float(x.max())}


def collect(trajectories: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """The residuals at steps with B(now) <= 0, and ``[r_t, r_{t-1}]`` rows of those whose
    previous step has a residual too (``lcbc.simulate``'s per-step ``residual`` and its
    ``(T+1,)`` ``b``)."""
    inside, pairs = [], []
    for t in trajectories:
        r = np.asarray(t["residual"], dtype=np.float64)
        b_now = np.asarray(t["b"], dtype=np.float64)[:-1]
        keep = np.isfinite(r) & (b_now <= 0.0)
        inside.append(r[keep])
        prev = np.r_[np.nan, r[:-1]]
        both = keep & np.isfinite(prev)
        pairs.append(np.c_[r[both], prev[both]])
    return np.concatenate(inside), np.concatenate(pairs).reshape(-1, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", choices=sorted(NOMINALS), required=True)
    ap.add_argument("--bundle", default=None, help="default: the shipped bundle of --env")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--gains", default="0.5,0.8,1.0")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    trajectories, eps = [], None
    for nominal in NOMINALS[a.env]:
        rep = lcbc.simulate(a.env, nominal=nominal, episodes=a.episodes, steps=a.steps, seed=a.seed,
                            bundle=a.bundle, **STARTS[a.env])
        eps = rep["epsilon"]
        trajectories += rep["trajectories"]
    r, p = collect(trajectories)
    if len(r) == 0 or len(p) < 2:
        raise SystemExit("no residual inside {B <= 0}: nothing to report")
    out = {
        "env": a.env, "bundle": a.bundle or f"models/{a.env}", "nominals": list(NOMINALS[a.env]),
        "episodes": a.episodes, "steps": a.steps, "seed": a.seed, "epsilon": eps,
        "residual_inside": _quantiles(r), "share_above_epsilon": float((r > eps).mean()),
        "lag1_correlation": float(np.corrcoef(p[:, 0], p[:, 1])[0, 1]),
        "consecutive": {"uncorrected": _quantiles(p[:, 0]),
                        **{f"k={k:g}": _quantiles(p[:, 0] - k * p[:, 1])
                           for k in (float(v) for v in a.gains.split(","))}},
    }
    text = json.dumps(out, indent=2)
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
