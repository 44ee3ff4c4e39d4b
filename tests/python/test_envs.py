"""Gymnasium environments: check_env, seeding, registration, state-only frames."""

import copy
import pickle
import subprocess
import sys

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
    assert info == {"in_c": True, "in_u": False, "cost": 0.0}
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


@pytest.mark.parametrize("cls", [Pendulum, Dubins])
def test_cost_is_one_in_u(cls):
    env = cls()
    for init, cost in (("U", 1.0), ("C", 0.0)):
        _, info = env.reset(seed=0, options={"init": init})
        assert info["cost"] == cost and info["in_u"] == (cost == 1.0)
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        assert info["cost"] == (1.0 if info["in_u"] else 0.0)


def test_dubins_terminates_on_leaving_the_arena_when_asked():
    for flag in (False, True):
        env = Dubins(terminate_on_leave=flag)
        env.reset(options={"state": [1.48, 0.0, 0.0]})  # heading out of the arena (x = 1.5)
        _, _, terminated, _, info = env.step(np.zeros(1, dtype=np.float32))
        assert terminated == flag
        assert not bool(lcbc.contains("dubins", "D", env.state))
    env = gym.make("lcbc/Dubins-v0", terminate_on_leave=True)
    assert env.unwrapped.terminate_on_leave
    # inside the arena nothing changes
    env.reset(options={"state": [1.0, -1.0, 0.5]})
    assert not env.step(np.zeros(1, dtype=np.float32))[2]


@pytest.mark.parametrize("make", [lambda: Pendulum(obs_mode="pixels", size=32), lambda: Dubins(render_mode="rgb_array"),
                                  lambda: gym.make("lcbc/Pendulum-v0")])
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_envs_pickle_and_deep_copy(make, how):
    env = make()
    env.reset(seed=4)
    env.step(np.array([0.3], dtype=np.float32))
    twin = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    assert twin is not env and np.array_equal(twin.unwrapped.state, env.unwrapped.state)
    for a in (0.5, -1.0, 2.0):
        act = np.array([a], dtype=np.float32)
        ra, rb = env.step(act), twin.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            assert np.array_equal(x["pixels"], y["pixels"]) if isinstance(x, dict) else np.array_equal(x, y)
        assert ra[4] == rb[4]
    if env.unwrapped.render_mode:
        assert np.array_equal(env.render(), twin.render())
    # the seeded generator is copied too: the next reset draws the same state
    env.reset()
    twin.reset()
    assert np.array_equal(env.unwrapped.state, twin.unwrapped.state)


@pytest.mark.parametrize("cls,state,k", [(Pendulum, [4.0, 0.5], 0), (Dubins, [0.1, 0.2, -7.0], 2)])
def test_reset_state_wraps_the_angle(cls, state, k):
    env = cls()
    obs, _ = env.reset(options={"state": state})
    assert -np.pi <= env.state[k] < np.pi
    assert np.isclose(np.cos(env.state[k]), np.cos(state[k])) and np.isclose(np.sin(env.state[k]), np.sin(state[k]))
    others = [i for i in range(len(state)) if i != k]
    assert np.array_equal(env.state[others], np.asarray(state)[others])
    assert env.observation_space.contains(obs)
    env.reset(options={"state": [np.pi] + [0.0] * (len(state) - 1)} if k == 0 else {"state": [0.0, 0.0, np.pi]})
    assert env.state[k] == -np.pi


@pytest.mark.parametrize("cls", [Pendulum, Dubins])
def test_docstrings_follow_gymnasiums_template(cls):
    doc = cls.__doc__ or ""
    sections = ["Description", "Action Space", "Observation Space", "Rewards", "Starting State", "Episode End",
                "Arguments", "Version History"]
    at = [doc.find(f"## {s}") for s in sections]
    assert all(i >= 0 for i in at), [s for s, i in zip(sections, at) if i < 0]
    assert at == sorted(at)


def test_gym_make_with_the_module_prefix_registers_on_its_own():
    code = ("import gymnasium as gym, sys; assert 'lcbc' not in sys.modules; "
            "env = gym.make('lcbc:lcbc/Pendulum-v0'); env.reset(seed=0); print(env.spec.id, env.spec.max_episode_steps)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["lcbc/Pendulum-v0", "200"]
    assert {"lcbc/Pendulum-v0", "lcbc/Dubins-v0"} <= set(gym.registry)


@pytest.mark.parametrize("cls", [Pendulum, Dubins])
def test_frame_and_proprio_for_a_monitor(cls):
    env = cls(size=32)
    env.reset(seed=0)
    assert np.array_equal(env.frame(), lcbc.render(env._name, env.state, 32))
    assert np.array_equal(env.frame(64), lcbc.render(env._name, env.state, 64))
    assert np.array_equal(env.proprio(), [lcbc.proprio(env._name, env.state)])
