"""lcbc.envs.SafetyFilter: the monitor's filter in a Gymnasium loop (info keys,
reset, determinism, check_env, the same decisions as a hand-written loop)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lcbc
from lcbc.envs import Dubins, Pendulum, SafetyFilter

KEYS = {"b_now", "b_next", "reason", "overridden", "residual", "residual_alarm", "action"}


@pytest.fixture(autouse=True)
def _shipped():
    for name in ("pendulum", "dubins"):
        if name not in lcbc.bundles():
            pytest.skip(f"the shipped bundle {name} is not there (being rebuilt?)")


def run(env: gym.Env, seed: int, steps: int, options=None) -> list[dict]:
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed, options=options)
    infos = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        infos.append({**info, "obs": np.asarray(obs), "reward": reward})
        if terminated or truncated:
            break
    return infos


def same(a: list[dict], b: list[dict]) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x.keys() != y.keys():
            return False
        for k in x:
            if isinstance(x[k], np.ndarray):
                if not np.array_equal(x[k], y[k]):
                    return False
            elif x[k] != y[k]:
                return False
    return True


def test_info_carries_the_decision_and_the_cost():
    env = SafetyFilter(gym.make("lcbc/Pendulum-v0"))
    infos = run(env, seed=0, steps=30, options={"init": "C"})
    assert len(infos) == 30
    for i in infos:
        assert KEYS <= i.keys() and {"in_c", "in_u", "cost"} <= i.keys()
        assert isinstance(i["reason"], str) and isinstance(i["overridden"], bool)
        assert isinstance(i["residual_alarm"], bool)
        assert i["b_now"] is None or np.isfinite(i["b_now"])
        assert i["action"].shape == (1,) and i["action"].dtype == np.float32
        assert env.action_space.contains(i["action"])
        assert i["cost"] == (1.0 if i["in_u"] else 0.0)
    # no prediction to compare with on the first step after a reset
    assert infos[0]["residual"] is None
    assert all(i["residual"] is not None for i in infos[1:] if i["b_now"] is not None)
    assert infos[0]["reason"] in ("nominal_ok", "nominal_unsafe", "backup_policy", "backup_candidate", "backup_lookahead")


def test_the_applied_action_is_the_monitors():
    """The wrapper's decisions are those of a hand-written loop on the same frames."""
    env = SafetyFilter(Pendulum(), epsilon=0.01)
    mon = lcbc.Monitor("pendulum", epsilon=0.01)
    rng = np.random.default_rng(3)
    env.reset(seed=5, options={"init": "C"})
    state = env.unwrapped.state.copy()
    for _ in range(15):
        nominal = rng.uniform(-6, 6, size=1).astype(np.float32)
        d = mon.step(lcbc.render("pendulum", state, 64), [lcbc.proprio("pendulum", state)], nominal)
        _, _, _, _, info = env.step(nominal)
        assert np.array_equal(info["action"], d["action"])
        assert info["reason"] == d["reason"] and info["overridden"] == d["overridden"]
        assert info["b_now"] == d["b_now"]
        state = lcbc.step("pendulum", state, d["action"].astype(np.float64))
        assert np.array_equal(env.unwrapped.state, state)


def test_reset_resets_the_monitor():
    env = SafetyFilter(Pendulum())
    first = run(env, seed=1, steps=10)
    assert env.monitor.observations > 0
    env.reset(seed=2)
    assert env.monitor.observations == 0 and env.last_decision is None
    # after a reset the decisions do not depend on what came before
    again = run(env, seed=1, steps=10)
    fresh = run(SafetyFilter(Pendulum()), seed=1, steps=10)
    assert same(first, again) and same(first, fresh)


@pytest.mark.parametrize("make", [lambda: Pendulum(), lambda: Dubins(), lambda: gym.make("lcbc/Dubins-v0")])
def test_deterministic_for_a_seed(make):
    a = run(SafetyFilter(make()), seed=7, steps=25)
    b = run(SafetyFilter(make()), seed=7, steps=25)
    assert same(a, b)
    c = run(SafetyFilter(make()), seed=8, steps=25)
    assert not same(a, c)


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize(
    "make",
    [lambda: Pendulum(), lambda: Pendulum(obs_mode="pixels", size=32), lambda: Dubins(render_mode="rgb_array")],
)
def test_check_env_passes_on_the_wrapped_env(make):
    check_env(SafetyFilter(make()), skip_render_check=False)


def test_monitor_options_and_bundles_by_name_or_folder():
    env = SafetyFilter(Pendulum(), bundle=lcbc.bundles()["pendulum"], epsilon=0.25, grid_points=5)
    assert env.monitor.epsilon == pytest.approx(0.25)
    assert env.monitor.candidates.shape == (5, 1)
    assert env.frame_size == env.monitor.manifest["frame_size"]


def test_wrong_bundle_env_or_params_are_errors():
    with pytest.raises(lcbc.BundleError, match="dubins env, not pendulum"):
        SafetyFilter(Pendulum(), bundle="dubins")
    with pytest.raises(lcbc.BundleError, match="dt"):
        SafetyFilter(Pendulum(params={"dt": 0.1}))
    with pytest.raises(lcbc.BundleError, match="no-such-bundle"):
        SafetyFilter(Pendulum(), bundle="no-such-bundle")
    with pytest.raises(TypeError, match="lcbc env"):
        SafetyFilter(gym.make("CartPole-v1"))
    with pytest.raises(lcbc.ConfigError):
        SafetyFilter(Pendulum(), grid_points=0)


def test_bad_actions():
    env = SafetyFilter(Pendulum())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, dtype=np.float32))
    # a non-finite nominal is the monitor's to handle: it falls back, the env steps
    _, _, _, _, info = env.step(np.array([np.nan], dtype=np.float32))
    assert info["overridden"] and np.all(np.isfinite(info["action"]))
