"""Gymnasium environments: check_env, seeding, registration, state-only frames."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lcbc
from lcbc.envs import Dubins, Pendulum


@pytest.mark.parametrize("cls", [Pendulum, Dubins])
@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_check_env_passes(cls, obs_mode):
    env = cls(render_mode="rgb_array", size=32, obs_mode=obs_mode)
    check_env(env, skip_render_check=False)


@pytest.mark.parametrize("env_id", ["lcbc/Pendulum-v0", "lcbc/Dubins-v0"])
def test_registered_and_seeded(env_id):
    a = gym.make(env_id, render_mode="rgb_array")
    b = gym.make(env_id, render_mode="rgb_array")
    oa, _ = a.reset(seed=123)
    ob, _ = b.reset(seed=123)
    assert np.array_equal(oa, ob)
    for _ in range(5):
        act = np.array([0.5], dtype=np.float32)
        ra = a.step(act)
        rb = b.step(act)
        assert np.array_equal(ra[0], rb[0])
    assert np.array_equal(a.render(), b.render())
    oc, _ = a.reset(seed=124)
    assert not np.array_equal(oa, oc)


@pytest.mark.parametrize("cls", [Pendulum, Dubins])
def test_frames_do_not_show_the_last_action(cls):
    a, b = cls(render_mode="rgb_array"), cls(render_mode="rgb_array")
    a.reset(seed=0)
    b.reset(seed=0)
    high = a.action_space.high
    a.step(high)
    b.step(-high)
    assert a.last_action != b.last_action
    b.state = a.state.copy()  # same state, different last action
    assert np.array_equal(a.render(), b.render())
    assert np.array_equal(a.render(), lcbc.render(a._name, a.state, a.size))


def test_env_matches_batched_functions():
    env = Pendulum()
    obs, info = env.reset(options={"state": [0.2, -0.1]})
    assert info == {"in_c": True, "in_u": False}
    obs2, reward, terminated, truncated, info = env.step(np.array([10.0], dtype=np.float32))
    assert np.array_equal(obs2, lcbc.step("pendulum", obs, [10.0]))
    assert env.last_action == 6.0
    assert reward < 0 and not terminated and not truncated


def test_reset_from_a_set_and_goal_termination():
    env = Dubins()
    for seed in range(20):
        obs, info = env.reset(seed=seed, options={"init": "U"})
        assert info["in_u"]
    env.reset(options={"state": [1.2, 1.15, 1.5]})
    _, _, terminated, _, _ = env.step(np.array([0.0], dtype=np.float32))
    assert terminated


@pytest.mark.parametrize(
    "kwargs,match",
    [({"render_mode": "human"}, "render_mode"), ({"obs_mode": "latent"}, "obs_mode"), ({"size": 4}, "frame size")],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Pendulum(**kwargs)


def test_bad_reset_and_step_arguments():
    env = Pendulum()
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"stat": [0, 0]})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"state": [0.0, np.nan]})
    with pytest.raises(ValueError, match="unknown set"):
        env.reset(options={"init": "Z"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="exactly one number"):
        env.step(np.zeros(2))
