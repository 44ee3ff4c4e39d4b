"""A user's script that ``mypy --strict`` must accept (run by test_typing.py).

It touches the public API the way the README does: the simulation functions,
the shipped bundles by name, the monitor and its errors, simulate and verify,
the Gymnasium envs and the safety wrapper. It is type-checked, not run.
"""

import gymnasium as gym
import numpy as np
import numpy.typing as npt

import lcbc
from lcbc.envs import Dubins, Pendulum, SafetyFilter


def simulation() -> npt.NDArray[np.uint8]:
    s: npt.NDArray[np.float64] = lcbc.sample("pendulum", "D", 100, seed=0)
    s1 = lcbc.step("pendulum", s, np.zeros(100))
    unsafe = lcbc.contains("pendulum", "U", s1)
    print(int(np.sum(unsafe)), lcbc.ENVS, lcbc.SETS, lcbc.__version__)
    return lcbc.render("pendulum", s1, 64)


def monitor(frames: npt.NDArray[np.uint8]) -> str:
    shipped: dict[str, str] = lcbc.bundles()
    mon = lcbc.Monitor(shipped["pendulum"], epsilon=0.0)
    mon = lcbc.Monitor("pendulum")
    mon.reset()
    d = mon.step(frames[0], np.array([0.0]), np.array([1.5]))
    applied: npt.NDArray[np.float32] = d["action"]
    print(applied, d["b_now"], d["residual_alarm"])
    try:
        lcbc.Monitor("no-such-bundle")
    except lcbc.BundleError as e:
        print(e)
    except lcbc.LcbcError:
        raise
    return d["reason"]


def reports() -> bool:
    r = lcbc.simulate("pendulum", controller="filtered", episodes=2, steps=20, bundle="pendulum")
    print(r["episodes"])
    v = lcbc.verify("pendulum", bundle="pendulum", grid=(21, 21))
    holds: bool = v["verdict"]["holds"]
    return holds


def rl_loop() -> float:
    env = SafetyFilter(gym.make("lcbc/Pendulum-v0"), epsilon=0.0)
    obs, info = env.reset(seed=0, options={"init": "C"})
    total = 0.0
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += float(reward) - float(info["cost"])
        if terminated or truncated:
            obs, info = env.reset()
    car = SafetyFilter(Dubins(terminate_on_leave=True), bundle="dubins")
    car.reset(seed=1)
    plain = Pendulum(obs_mode="pixels")
    frame: npt.NDArray[np.uint8] = plain.frame(64)
    print(frame.shape, plain.proprio())
    return total


if __name__ == "__main__":
    print(monitor(simulation()), reports(), rl_loop())
