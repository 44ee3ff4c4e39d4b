"""Seeded data generation: determinism, chunking, shapes and labels."""

from __future__ import annotations

import numpy as np
import pytest

import lcbc


@pytest.mark.parametrize("env", ["pendulum", "dubins"])
@pytest.mark.parametrize("policy", ["random", "reference"])
def test_same_seed_identical_data_and_frames(env, policy):
    kw = dict(policy=policy, episodes=6, steps=8, frame_size=32, seed=5)
    a = lcbc.generate(env, **kw)
    b = lcbc.generate(env, **kw)
    for key in ("states", "actions", "proprio", "frames", "in_c", "in_u", "in_d"):
        assert np.array_equal(a[key], b[key]), key
    c = lcbc.generate(env, **{**kw, "seed": 6})
    assert not np.array_equal(a["states"], c["states"])


@pytest.mark.parametrize("env", ["pendulum", "dubins"])
def test_stream_equals_one_call(env):
    whole = lcbc.generate(env, episodes=7, steps=4, frame_size=24, seed=1)
    stream = lcbc.EpisodeStream(env, episodes=7, steps=4, frame_size=24, seed=1, chunk=3)
    assert len(stream) == 3
    chunks = list(stream)
    assert [c["first_episode"] for c in chunks] == [0, 3, 6]
    for key in ("states", "actions", "frames", "in_u"):
        assert np.array_equal(np.concatenate([c[key] for c in chunks]), whole[key]), key
    part = lcbc.generate(env, episodes=7, steps=4, frame_size=24, seed=1, start=3, stop=6)
    assert np.array_equal(part["frames"], whole["frames"][3:6])


def test_shapes_labels_and_consistency():
    d = lcbc.generate("dubins", policy="reference", episodes=5, steps=10, frame_size=16, seed=2, init="C")
    assert d["states"].shape == (5, 11, 3)
    assert d["actions"].shape == (5, 10)
    assert d["proprio"].shape == (5, 11)
    assert d["frames"].shape == (5, 11, 16, 16, 3) and d["frames"].dtype == np.uint8
    flat = d["states"].reshape(-1, 3)
    assert np.array_equal(d["in_c"].reshape(-1), lcbc.contains("dubins", "C", flat))
    assert np.array_equal(d["in_u"].reshape(-1), lcbc.contains("dubins", "U", flat))
    assert d["in_c"][:, 0].all()
    # transitions follow the dynamics under the recorded actions
    nxt = lcbc.step("dubins", d["states"][:, :-1].reshape(-1, 3), d["actions"].reshape(-1))
    assert np.array_equal(nxt, d["states"][:, 1:].reshape(-1, 3))
    assert np.array_equal(d["actions"].reshape(-1), lcbc.reference_action("dubins", d["states"][:, :-1].reshape(-1, 3)))
    # frames are the renderer's frames of the recorded states
    assert np.array_equal(d["frames"].reshape(-1, 16, 16, 3), lcbc.render("dubins", flat, 16))


def test_no_frames_and_paper_defaults():
    d = lcbc.generate("pendulum", episodes=3, steps=2, frame_size=None)
    assert d["frames"] is None
    s = lcbc.EpisodeStream("pendulum", frame_size=None, chunk=250)
    assert len(s) == 4  # the paper's 50 000 transitions: 1000 episodes × 50 steps
    first = next(iter(s))
    assert first["actions"].shape == (250, 50)
    assert np.all(np.abs(first["actions"]) <= 6.0)
