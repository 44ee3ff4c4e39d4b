"""Every bad input raises ValueError or TypeError with a message that says what was expected."""

from __future__ import annotations

import numpy as np
import pytest

import lcbc

OK2 = np.zeros((3, 2))


@pytest.mark.parametrize(
    "call,exc,match",
    [
        (lambda: lcbc.step("cartpole", OK2, np.zeros(3)), ValueError, "unknown environment"),
        (lambda: lcbc.step("pendulum", np.zeros((3, 3)), np.zeros(3)), ValueError, r"expected shape \(N, 2\)"),
        (lambda: lcbc.step("dubins", OK2, np.zeros(3)), ValueError, r"expected shape \(N, 3\)"),
        (lambda: lcbc.step("pendulum", np.zeros((2, 2, 2)), np.zeros(2)), ValueError, "expected shape"),
        (lambda: lcbc.step("pendulum", OK2, np.zeros(4)), ValueError, r"actions: expected shape \(3,\)"),
        (lambda: lcbc.step("pendulum", OK2, np.zeros((3, 2))), ValueError, "actions"),
        (lambda: lcbc.step("pendulum", OK2.astype(np.complex128), np.zeros(3)), TypeError, "float or integer"),
        (lambda: lcbc.step("pendulum", OK2.astype(bool), np.zeros(3)), TypeError, "float or integer"),
        (lambda: lcbc.step("pendulum", "abc", np.zeros(3)), TypeError, "float or integer"),
        (lambda: lcbc.step("pendulum", OK2, np.array(["a", "b", "c"])), TypeError, "actions"),
        (lambda: lcbc.step("pendulum", [[0.0, np.nan]], [0.0]), ValueError, "not finite"),
        (lambda: lcbc.step("pendulum", [[0.0, 0.0]], [np.inf]), ValueError, "not finite"),
        (lambda: lcbc.render("pendulum", OK2, 8), ValueError, "frame size 8"),
        (lambda: lcbc.render("pendulum", OK2, 5000), ValueError, "frame size 5000"),
        (lambda: lcbc.render("pendulum", OK2, -1), ValueError, "size must be >= 0"),
        (lambda: lcbc.render("pendulum", OK2, 64.5), TypeError, "size"),
        (lambda: lcbc.render("dubins", [[0.0, np.inf, 0.0]], 32), ValueError, "not finite"),
        (lambda: lcbc.contains("pendulum", "X", OK2), ValueError, "unknown set"),
        (lambda: lcbc.sample("pendulum", "C", -1), ValueError, "n must be >= 0"),
        (lambda: lcbc.sample("pendulum", "C", 10**12), ValueError, "at most 2"),
        (lambda: lcbc.render("pendulum", np.zeros((40_000, 2)), 4096), ValueError, "exceed 16 GiB"),
        (lambda: lcbc.generate("pendulum", episodes=400, steps=100, frame_size=2048, stop=400), ValueError, "exceed 16 GiB"),
        (lambda: lcbc.sample("pendulum", "C", 3, seed=-5), ValueError, "seed must be >= 0"),
        (lambda: lcbc.step("pendulum", OK2, np.zeros(3), params={"mas": 1.0}), ValueError, "unknown pendulum parameter"),
        (lambda: lcbc.step("pendulum", OK2, np.zeros(3), params={"length": 0.0}), ValueError, "length"),
        (lambda: lcbc.step("pendulum", OK2, np.zeros(3), params={"length": "long"}), TypeError, "must be a number"),
        (lambda: lcbc.env_info("dubins", {"goal": (3.0, 0.0)}), ValueError, "inside the arena"),
        (lambda: lcbc.generate("pendulum", policy="greedy", episodes=1, steps=1), ValueError, "unknown policy"),
        (lambda: lcbc.generate("pendulum", episodes=1, steps=0), ValueError, "steps must be >= 1"),
        (lambda: lcbc.generate("pendulum", episodes=2, steps=1, start=1, stop=5), ValueError, "episode range"),
        (lambda: lcbc.generate("pendulum", episodes=1, steps=1, frame_size=3), ValueError, "frame size 3"),
        (lambda: lcbc.generate("pendulum", episodes=10**9, steps=10**3), ValueError, "exceeds"),
        (lambda: lcbc.EpisodeStream("pendulum", episodes=4, steps=2, chunk=0), ValueError, "chunk must be >= 1"),
    ],
)
def test_bad_inputs_raise(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_every_error_is_an_lcbc_error_and_the_builtin_a_caller_catches():
    # simulator, engine and monitor input errors are one class: an lcbc error and a ValueError
    assert issubclass(lcbc.InputError, lcbc.LcbcError) and issubclass(lcbc.InputError, ValueError)
    assert issubclass(lcbc.SamplingError, lcbc.LcbcError) and issubclass(lcbc.SamplingError, RuntimeError)
    for bad in (
        lambda: lcbc.step("pendulum", np.zeros((3, 3)), np.zeros(3)),
        lambda: lcbc.render("pendulum", OK2, 8),
        lambda: lcbc.verify("pendulum", grid=(0, 5)),
        lambda: lcbc.step("cartpole", OK2, np.zeros(3)),
    ):
        with pytest.raises(lcbc.InputError):
            bad()
