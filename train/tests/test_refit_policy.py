"""The refit-policy stage (lcbc_train/refit_policy.py): its starts, and the stage that replaces
a bundle's pi with one fitted to the shield."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import lcbc
from lcbc_train import cli
from lcbc_train.config import PolicyRefitConfig, safety_section
from lcbc_train.data import dubins_heading_starts, segment_hits_disc
from lcbc_train.refit_policy import round_starts

ROOT = Path(__file__).resolve().parents[2]


def test_heading_starts_cross_the_obstacle_and_head_at_the_goal():
    p = lcbc.env_info("dubins")["params"]
    goal = np.asarray(p["goal"])
    s = dubins_heading_starts(300, seed=4, tol=0.2)
    assert s.shape == (300, 3)
    assert np.asarray(lcbc.contains("dubins", "C", s)).all()
    assert segment_hits_disc(s[:, :2], goal, p["obstacle_radius"]).all()
    to_goal = np.arctan2(goal[1] - s[:, 1], goal[0] - s[:, 0])
    off = np.angle(np.exp(1j * (s[:, 2] - to_goal)))
    assert np.abs(off).max() <= 0.2 + 1e-12 and np.abs(off).max() > 0.15  # spread over the whole tolerance
    assert np.array_equal(s, dubins_heading_starts(300, seed=4, tol=0.2))
    assert not np.array_equal(s, dubins_heading_starts(300, seed=5, tol=0.2))
    # a round: half with uniform headings, half heading at the goal
    r = round_starts("dubins", 10, 7, 0.2)
    off = np.abs(np.angle(np.exp(1j * (r[:, 2] - np.arctan2(goal[1] - r[:, 1], goal[0] - r[:, 0])))))
    assert r.shape == (10, 3) and (off[5:] <= 0.2 + 1e-12).all()
    assert round_starts("pendulum", 6, 7, 0.2).shape == (6, 2)


def _pendulum_copy(tmp_path: Path) -> Path:
    b = tmp_path / "pendulum"
    shutil.copytree(ROOT / "models" / "pendulum", b)
    return b


@pytest.mark.parametrize("output", ["bins", "regression"])
def test_the_stage_replaces_pi_with_one_fitted_to_the_shield(tmp_path: Path, output: str):
    """On the pendulum the shield is off (its preset), so the target is the PD reference: the
    new pi, run through the bundle's ONNX models, is much closer to it than the centre of the box."""
    b = _pendulum_copy(tmp_path)
    before = (b / "policy.onnx").read_bytes()
    sets = {"states": 1500, "edge_states": 500, "edge_band": 0.3, "edge_hold_steps": 10, "steps": 1500,
            "rounds": 1, "round_episodes": 8, "round_steps": 10, "round_train_steps": 200, "hidden": 64,
            "output": output}
    argv = ["refit-policy", "--env", "pendulum", "--bundle", str(b)]
    for k, v in sets.items():
        argv += ["--set", f"safety.refit_policy.{k}={v}"]
    assert cli.main(argv) == 0
    assert (b / "policy.onnx").read_bytes() != before
    man = json.loads((b / "manifest.json").read_text())
    m = man["training"]["metrics"]["refit_policy"]
    assert m["states"] == 2000 and len(m["rounds"]) == 1 and m["rounds"][0]["episodes"] == 8
    assert m["parity_max_abs"] <= 1e-4 and m["target"]["shield_steps"] == 0 and m["config"]["output"] == output
    mon = lcbc.Monitor(b)  # hashes and parity case rewritten
    s = np.asarray(lcbc.sample("pendulum", "D", 500, seed=77))
    tok = mon.encode(lcbc.render("pendulum", s, man["frame_size"]))
    a = np.asarray(mon.policy_batch(tok, np.asarray(lcbc.proprio("pendulum", s), np.float32).reshape(-1, 1)))[:, 0]
    ref = np.asarray(lcbc.reference_action("pendulum", s)).reshape(-1)
    assert np.mean((a - ref) ** 2) < 0.25 * np.mean(ref ** 2)
    if output == "bins":  # a classifier: every action is one of its 21 levels
        levels = np.linspace(-6.0, 6.0, 21)
        assert np.abs(a[:, None] - levels[None, :]).min(axis=1).max() < 1e-5


def test_a_binned_policy_acts_on_its_most_likely_level():
    import torch
    from lcbc_train.config import MLPConfig
    from lcbc_train.refit_policy import BinnedPolicy
    p = BinnedPolicy(MLPConfig(8, 1), 4, 3, 1, True, [-2.0], [2.0], 21)
    assert p.level_of(torch.tensor([[-2.0], [2.0], [0.09], [0.11], [5.0], [-9.0]])).tolist() == [0, 20, 10, 11, 20, 0]
    t, q = torch.randn(6, 4, 3), torch.randn(6, 1)
    with torch.no_grad():
        a = p(t, q)
        want = p.levels[p.logits(t, q).argmax(-1)]
    assert a.shape == (6, 1) and torch.equal(a[:, 0], want)
    with pytest.raises(ValueError, match="1-D action box"):
        BinnedPolicy(MLPConfig(8, 1), 4, 3, 1, True, [-1.0, -1.0], [1.0, 1.0], 21)


def test_a_failed_fit_leaves_the_bundle_as_it_was(tmp_path: Path, monkeypatch):
    b = _pendulum_copy(tmp_path)
    before = {f.name: f.read_bytes() for f in b.iterdir()}
    from lcbc_train import refit_policy

    def fail(*args, **kwargs):
        raise ValueError("refit-policy: injected")
    monkeypatch.setattr(refit_policy, "fit_policy", fail)
    assert cli.main(["refit-policy", "--env", "pendulum", "--bundle", str(b)]) == 1
    assert {f.name: f.read_bytes() for f in b.iterdir()} == before


def test_the_bundle_must_be_the_configs_env(tmp_path: Path):
    b = _pendulum_copy(tmp_path)
    before = (b / "policy.onnx").read_bytes()
    assert cli.main(["refit-policy", "--env", "dubins", "--bundle", str(b)]) == 1
    assert (b / "policy.onnx").read_bytes() == before


def test_the_config_is_checked_and_on_for_dubins_only():
    assert safety_section("dubins").refit_policy.enabled
    assert not safety_section("pendulum").refit_policy.enabled
    for bad in ({"hidden": 0}, {"edge_band": 0.0}, {"heading_tol": 4.0}, {"round_lr": 0.0}, {"enabled": 1},
                {"states": 4, "edge_states": 5}, {"output": "median"}, {"bins": 1}):
        with pytest.raises(ValueError):
            PolicyRefitConfig(**bad).validate("safety.refit_policy")
