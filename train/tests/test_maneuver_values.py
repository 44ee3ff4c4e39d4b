"""The maneuver values (lcbc_train/maneuver_values.py): the true values, the grid, and the
stage that adds them to a bundle."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import lcbc
from lcbc_train import cli
from lcbc_train.config import ManeuverValuesConfig, safety_section
from lcbc_train.maneuver_values import clearance, hold_values, maneuver_actions
from lcbc_train.probe import turning_circle_clearances

ROOT = Path(__file__).resolve().parents[2]


def test_clearance_is_signed_distance_from_u():
    params = lcbc.env_info("dubins")["params"]
    s = np.array([[0.0, 0.0, 0.0], [0.6, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.1, 0.0], [-1.5, -1.5, 0.0]])
    c = clearance("dubins", s, params)
    assert np.allclose(c, [-0.7, -0.1, 0.3, 0.5, np.hypot(0.8, 0.8)])
    # its sign is U's membership, on random states of D
    r = np.asarray(lcbc.sample("dubins", "D", 2000, seed=3))
    assert np.array_equal(clearance("dubins", r, params) < 0, np.asarray(lcbc.contains("dubins", "U", r)))
    p = np.asarray(lcbc.sample("pendulum", "D", 2000, seed=3))
    cp = clearance("pendulum", p, lcbc.env_info("pendulum")["params"])
    assert np.array_equal(cp < 0, np.asarray(lcbc.contains("pendulum", "U", p)))
    with pytest.raises(ValueError, match="no clearance"):
        clearance("cartpole", s, {})


def test_the_maneuvers_are_the_monitors_grid():
    assert maneuver_actions([-2.0], [2.0], 2).tolist() == [[-2.0], [2.0]]
    assert maneuver_actions([-2.0], [2.0], 5).ravel().tolist() == [-2.0, -1.0, 0.0, 1.0, 2.0]
    assert maneuver_actions([-6.0], [6.0], 1).tolist() == [[0.0]]
    with pytest.raises(ValueError):
        maneuver_actions([-1.0], [1.0], 0)


def test_a_full_turns_value_is_its_turning_circles_clearance():
    """Held for a full circle, a hard turn's worst clearance is its circle's (to the few mm
    the discrete steps leave between the circle's points)."""
    params = lcbc.env_info("dubins")["params"]
    s = np.asarray(lcbc.sample("dubins", "D", 400, seed=9))
    v = hold_values("dubins", s, np.array([[-2.0], [2.0]], np.float32), 80)
    left, right = turning_circle_clearances(s, params)
    # where the circle passes outside U its points do too; where it cuts into U the
    # trajectory enters U (a circle that only nicks a corner of U by a cm may pass
    # between two steps 5 cm apart)
    for col, circle in ((0, right), (1, left)):
        clear = circle > 0.01
        assert (v[clear, col] > 0).all()
        hits = (circle < -0.03) & (clearance("dubins", s, params) > 0)
        assert (v[hits, col] < 0).all()
        both = clear & (circle < 0.3)
        assert np.abs(v[both, col] - circle[both]).max() < 0.01


def test_the_stage_adds_values_that_the_monitor_uses(tmp_path: Path):
    b = tmp_path / "pendulum"
    shutil.copytree(ROOT / "models" / "pendulum", b)
    sets = [f"safety.maneuver_values.{k}={v}" for k, v in
            (("states", 300), ("edge_states", 300), ("held_out", 100), ("steps", 50), ("calib_windows", 100),
             ("hold_steps", 10), ("edge_band", 0.3))]
    argv = ["maneuver-values", "--env", "pendulum", "--bundle", str(b)]
    for s in sets:
        argv += ["--set", s]
    assert cli.main(argv) == 0
    man = json.loads((b / "manifest.json").read_text())
    assert man["format_version"] == 3
    mv = man["maneuver_values"]
    assert mv["actions"] == [[-6.0], [6.0]] and mv["hold_steps"] == 10 and mv["margin"] >= 0
    metrics = man["training"]["metrics"]["maneuver_values"]
    assert metrics["calibration"]["windows"] == 100 and metrics["parity_max_abs"] <= 1e-4
    par = json.loads((b / "parity.json").read_text())
    assert par["maneuver_value"]["outputs"]["value"]["shape"][1] == 2
    mon = lcbc.Monitor(b)
    s = np.array([[0.1, 0.2]])
    for _ in range(3):
        mon.observe(lcbc.render("pendulum", s, mon.manifest["frame_size"])[0],
                    np.asarray(lcbc.proprio("pendulum", s), np.float32).reshape(-1))
    v = mon.check(np.zeros(1, np.float32))
    assert np.isfinite(v["recovery"])
    off = lcbc.Monitor(b, maneuver_values=False)
    off.observe(lcbc.render("pendulum", s, mon.manifest["frame_size"])[0],
                np.asarray(lcbc.proprio("pendulum", s), np.float32).reshape(-1))
    assert off.check(np.zeros(1, np.float32))["recovery"] is None
    # a second run replaces the values (the bundle stays whole)
    assert cli.main(argv) == 0
    lcbc.Monitor(b)


def test_a_failed_fit_leaves_the_bundle_as_it_was(tmp_path: Path, monkeypatch):
    b = tmp_path / "pendulum"
    shutil.copytree(ROOT / "models" / "pendulum", b)
    before = {f.name: f.read_bytes() for f in b.iterdir()}
    from lcbc_train import maneuver_values

    def fail(*args, **kwargs):
        raise ValueError("maneuver values: injected")
    monkeypatch.setattr(maneuver_values, "fit_maneuver_values", fail)
    assert cli.main(["maneuver-values", "--env", "pendulum", "--bundle", str(b)]) == 1
    assert {f.name: f.read_bytes() for f in b.iterdir()} == before


def test_the_config_is_checked_and_on_for_dubins_only():
    assert safety_section("dubins").maneuver_values.enabled
    assert not safety_section("pendulum").maneuver_values.enabled
    for bad in ({"points": 0}, {"delta": 1.0}, {"edge_band": 0.0}, {"hold_steps": 0}, {"enabled": 1}):
        with pytest.raises(ValueError):
            ManeuverValuesConfig(**bad).validate("safety.maneuver_values")
