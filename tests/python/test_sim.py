"""The batched numpy face of lcbc-sim: parity with Rust, dynamics, sets, frames."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from PIL import Image

import lcbc

ENVS = ["pendulum", "dubins"]


@pytest.mark.parametrize("env", ENVS)
def test_results_equal_rust_to_the_bit(env, sim_parity):
    fx = sim_parity[env]
    dim = 2 if env == "pendulum" else 3
    states = np.array(fx["states"]).reshape(-1, dim)
    actions = np.array(fx["actions"])
    assert np.array_equal(lcbc.step(env, states, actions), np.array(fx["next"]).reshape(-1, dim))
    for kind in "CUD":
        assert lcbc.contains(env, kind, states).tolist() == fx["sets"][kind]
    assert np.array_equal(lcbc.reference_action(env, states), np.array(fx["reference"]))
    assert np.array_equal(lcbc.proprio(env, states), np.array(fx["proprio"]))
    frames = lcbc.render(env, states, fx["frame_size"])
    assert [hashlib.sha256(f.tobytes()).hexdigest() for f in frames] == fx["frame_sha256"]
    assert np.array_equal(lcbc.sample(env, "U", 5, 7), np.array(fx["sample_u_seed7"]).reshape(-1, dim))


def test_pendulum_matches_eq14_in_numpy():
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(-math.pi, math.pi, 500), rng.uniform(-3.5, 3.5, 500)])
    u = rng.uniform(-10, 10, 500)
    uc = np.clip(u, -6, 6)
    th = s[:, 0] + s[:, 1] * 0.05
    th = (th + math.pi) % (2 * math.pi) - math.pi
    thd = s[:, 1] + (9.81 * np.sin(s[:, 0]) + uc) * 0.05
    got = lcbc.step("pendulum", s, u)
    assert np.allclose(got[:, 0], th, atol=1e-12, rtol=0)
    assert np.allclose(got[:, 1], thd, atol=1e-12, rtol=0)


def test_dubins_matches_update_in_numpy():
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.uniform(-1.5, 1.5, (500, 2)), rng.uniform(-math.pi, math.pi, 500)])
    u = rng.uniform(-5, 5, 500)
    th = s[:, 2] + np.clip(u, -2, 2) * 0.05
    th = (th + math.pi) % (2 * math.pi) - math.pi
    got = lcbc.step("dubins", s, u)
    assert np.allclose(got[:, 0], s[:, 0] + np.cos(s[:, 2]) * 0.05, atol=1e-12, rtol=0)
    assert np.allclose(got[:, 1], s[:, 1] + np.sin(s[:, 2]) * 0.05, atol=1e-12, rtol=0)
    assert np.allclose(got[:, 2], th, atol=1e-12, rtol=0)


def test_params_change_the_dynamics():
    s = np.array([[math.pi / 2, 0.0]])
    got = lcbc.step("pendulum", s, [5.0], params={"mass": 2.0, "length": 0.5, "gravity": 10.0, "dt": 0.1, "max_torque": 1.0})
    assert got[0, 1] == pytest.approx((20.0 + 2.0) * 0.1, abs=1e-12)
    info = lcbc.env_info("dubins", {"goal": (1.0, -1.0)})
    assert info["params"]["goal"] == (1.0, -1.0)


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("kind", ["C", "U", "D"])
def test_samplers_return_members(env, kind):
    s = lcbc.sample(env, kind, 2000, seed=3)
    assert s.shape == (2000, 2 if env == "pendulum" else 3)
    assert lcbc.contains(env, kind, s).all()
    assert np.array_equal(s, lcbc.sample(env, kind, 2000, seed=3))
    assert not np.array_equal(s, lcbc.sample(env, kind, 2000, seed=4))


def test_set_boundaries_pendulum():
    a, b = math.pi / 12, 0.25
    assert lcbc.contains("pendulum", "C", [a, b]) and lcbc.contains("pendulum", "C", [-a, -b])
    assert not lcbc.contains("pendulum", "C", [np.nextafter(a, 1), 0.0])
    assert not lcbc.contains("pendulum", "C", [0.0, np.nextafter(-b, -1)])
    assert not lcbc.contains("pendulum", "U", [math.pi / 2, 1.5])
    assert lcbc.contains("pendulum", "U", [np.nextafter(math.pi / 2, 2), 0.0])
    assert lcbc.contains("pendulum", "U", [0.0, np.nextafter(1.5, 2)])
    assert lcbc.contains("pendulum", "U", [0.0, 3.5])
    assert not lcbc.contains("pendulum", "D", [0.0, np.nextafter(3.5, 4)])


def test_set_boundaries_dubins():
    assert not lcbc.contains("dubins", "C", [0.9, 0.0, 0.0])
    assert lcbc.contains("dubins", "C", [np.nextafter(0.9, 1), 0.0, 0.0])
    assert lcbc.contains("dubins", "C", [1.5, -1.5, 1.0])
    assert not lcbc.contains("dubins", "D", [np.nextafter(1.5, 2), 0.0, 0.0])
    assert lcbc.contains("dubins", "U", [0.7, -0.7, 0.0])
    assert not lcbc.contains("dubins", "U", [np.nextafter(0.7, 1), 0.0, 0.0])


@pytest.mark.parametrize("env,state", [("pendulum", [0.7, -1.3]), ("dubins", [-0.9, 0.6, 0.8])])
@pytest.mark.parametrize("size", [64, 224])
def test_frames_equal_golden_pngs(root, env, state, size):
    golden = np.asarray(Image.open(root / "tests" / "golden" / f"{env}_{size}.png").convert("RGB"))
    frame = lcbc.render(env, np.array(state), size)
    assert frame.dtype == np.uint8 and frame.shape == (size, size, 3)
    assert np.array_equal(frame, golden)


@pytest.mark.parametrize("env", ENVS)
def test_batch_render_equals_single_render(env):
    s = lcbc.sample(env, "D", 33, seed=9)
    batch = lcbc.render(env, s, 40)
    assert batch.shape == (33, 40, 40, 3)
    for k in (0, 16, 32):
        assert np.array_equal(batch[k], lcbc.render(env, s[k], 40))


def test_integer_and_float32_inputs_are_accepted():
    a = lcbc.step("pendulum", np.array([[0, 1]], dtype=np.int32), np.array([1], dtype=np.int64))
    b = lcbc.step("pendulum", np.array([[0.0, 1.0]], dtype=np.float32), np.array([1.0], dtype=np.float32))
    assert np.array_equal(a, b)
    assert np.array_equal(lcbc.step("pendulum", [[0.0, 1.0]], [1.0]), a)
    # non-contiguous views work too
    big = np.arange(12, dtype=np.float64).reshape(3, 4) / 10
    assert np.array_equal(lcbc.step("pendulum", big[:, ::2], [0, 0, 0]), lcbc.step("pendulum", np.ascontiguousarray(big[:, ::2]), [0, 0, 0]))


def test_reference_controllers():
    assert lcbc.reference_action("pendulum", [1.0, 0.0]) == -6.0
    assert lcbc.reference_action("pendulum", [0.1, 0.0]) == pytest.approx(-2.0)
    assert lcbc.reference_action("dubins", [0.0, 0.0, -math.pi / 2]) == 2.0
    acts = lcbc.reference_action("dubins", lcbc.sample("dubins", "D", 100, seed=1))
    assert np.all(np.abs(acts) <= 2.0)


@pytest.mark.parametrize("env", ENVS)
def test_renderer_equals_render(env):
    r = lcbc.Renderer(env, 48)
    assert r.size == 48
    s = lcbc.sample(env, "D", 5, seed=2)
    assert np.array_equal(r.render(s), lcbc.render(env, s, 48))
    assert np.array_equal(r.render(s[0]), lcbc.render(env, s[0], 48))
    with pytest.raises(ValueError, match="not finite"):
        r.render(np.full(s.shape[1], np.nan))
    with pytest.raises(ValueError, match="frame size"):
        lcbc.Renderer(env, 8)
