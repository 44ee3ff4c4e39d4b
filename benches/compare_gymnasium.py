"""Cross-language benchmark: lcbc's renderer and stepper against Gymnasium's
``Pendulum-v1`` (pygame, ``render_mode="rgb_array"``), side by side in one run.

Both sides are called from Python the way a user would call them and return a
fresh ``(S, S, 3)`` uint8 array; calls alternate between the two so that
machine noise hits both alike. Prints a table and writes JSON to
``bench-results/compare_gymnasium.json``. Run with ``scripts/bench.sh``.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import lcbc  # noqa: E402


def timed(fn, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t)
    return out


def side_by_side(a, b, rounds: int, reps: int) -> tuple[float, float]:
    """Median ns per call of a and b, interleaved in rounds."""
    ta: list[float] = []
    tb: list[float] = []
    for _ in range(rounds):
        ta += timed(a, reps)
        tb += timed(b, reps)
    return statistics.median(ta), statistics.median(tb)


def main() -> int:
    rounds = int(os.environ.get("LCBC_BENCH_ROUNDS", "10"))
    gym_env = gym.make("Pendulum-v1", render_mode="rgb_array")
    gym_env.reset(seed=0)
    state = np.array([0.7, -1.3])
    gym_env.unwrapped.state = np.array([0.7, -1.3])
    gym_env.unwrapped.last_u = 1.0  # Gymnasium draws the torque arrow; lcbc never does
    for _ in range(20):
        gym_env.render()
        lcbc.render("pendulum", state, 500)
    g_frame = gym_env.render()
    assert g_frame.shape == (500, 500, 3), g_frame.shape

    results: dict[str, object] = {"python": sys.version.split()[0], "rounds": rounds}
    gym_ns, lcbc_ns = side_by_side(gym_env.render, lambda: lcbc.render("pendulum", state, 500), rounds, 30)
    results["render_500"] = {"gymnasium_ns": gym_ns, "lcbc_ns": lcbc_ns, "speedup": gym_ns / lcbc_ns}

    for size in (64, 224):
        results[f"lcbc_render_{size}_ns"] = statistics.median(
            sum((timed(lambda: lcbc.render("pendulum", state, size), 200) for _ in range(rounds)), [])
        )

    for env in ("pendulum", "dubins"):
        n = 100_000
        states = lcbc.sample(env, "D", n, seed=0)
        actions = np.random.default_rng(0).uniform(-1, 1, n)
        ns = statistics.median(sum((timed(lambda: lcbc.step(env, states, actions), 5) for _ in range(rounds)), []))
        results[f"step_{env}_states_per_s"] = n / (ns * 1e-9)
        frames = lcbc.sample(env, "D", 256, seed=0)
        ns = statistics.median(sum((timed(lambda: lcbc.render(env, frames, 64), 3) for _ in range(rounds)), []))
        results[f"render_batch_{env}_64_frames_per_s"] = 256 / (ns * 1e-9)

    r = results["render_500"]
    print(f"render 500x500, median per call: gymnasium {r['gymnasium_ns'] / 1e3:9.1f} us"
          f" | lcbc {r['lcbc_ns'] / 1e3:7.1f} us | speedup {r['speedup']:.0f}x")
    for size in (64, 224):
        print(f"lcbc render {size}x{size} from Python: {results[f'lcbc_render_{size}_ns'] / 1e3:.1f} us")
    for env in ("pendulum", "dubins"):
        print(f"lcbc.step {env}: {results[f'step_{env}_states_per_s'] / 1e6:.1f} M states/s;"
              f" lcbc.render batch of 256 at 64 px: {results[f'render_batch_{env}_64_frames_per_s']:.0f} frames/s")
    out = Path(__file__).resolve().parents[1] / "bench-results"
    out.mkdir(exist_ok=True)
    (out / "compare_gymnasium.json").write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
