"""lcbc.Monitor's robust check (``epsilon``), the policy as backup, the residual
fields, and lcbc.simulate's ``nominal`` / ``init="crossing"`` options. The
answers are the analytic bundle's closed forms (p' = p + 0.1 a, B = p^2 - 1,
alpha = 0.5, pi(p) = 12 sigmoid(-p) - 6); the Rust side is tested in
crates/lcbc-core/tests/robust.rs."""

from __future__ import annotations

import json
import math
import pathlib
import shutil

import numpy as np
import pytest

import lcbc

FIX = pathlib.Path(__file__).resolve().parents[2] / "crates" / "lcbc-core" / "tests" / "fixtures"
SHIPPED = pathlib.Path(__file__).resolve().parents[2] / "models" / "pendulum"
FRAME = np.zeros((16, 16, 3), dtype=np.uint8)


def robust_bundle(tmp_path, eps):
    d = tmp_path / f"robust-{eps}"
    shutil.copytree(FIX / "analytic", d)
    m = json.loads((d / "manifest.json").read_text())
    m["robust"] = {"epsilon": eps, "delta": 0.05, "n": 400}
    (d / "manifest.json").write_text(json.dumps(m))
    return d


def at(mon, p):
    for _ in range(2):
        mon.observe(FRAME, [p])
        mon.commit([0.0])
    mon.observe(FRAME, [p])


def test_epsilon_keyword_and_manifest(tmp_path):
    assert lcbc.Monitor(FIX / "analytic").epsilon == 0.0
    bundle = robust_bundle(tmp_path, 0.3)
    mon = lcbc.Monitor(bundle)
    assert mon.epsilon == pytest.approx(0.3)
    assert lcbc.Monitor(bundle, epsilon=0.0).epsilon == 0.0
    # at p = 0.5 the nominal 1.0 passes the plain check, not the one with 0.3
    at(mon, 0.5)
    v = mon.check([1.0])
    assert not v["ok"] and v["epsilon"] == pytest.approx(0.3)
    assert mon.check_many(np.array([[1.0]]))["epsilon"] == pytest.approx(0.3)
    d = mon.filter([1.0])
    assert d["reason"] == "nominal_unsafe" and d["kind"] == "overridden"
    assert float(d["action"][0]) == pytest.approx(0.6, abs=1e-5)
    plain = lcbc.Monitor(FIX / "analytic", epsilon=0.0)
    at(plain, 0.5)
    assert plain.filter([1.0])["reason"] == "nominal_ok"


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), 1e300])
def test_invalid_epsilon_is_a_config_error(bad):
    with pytest.raises(lcbc.ConfigError, match="epsilon"):
        lcbc.Monitor(FIX / "analytic", epsilon=bad)


def test_residual_alarm_steps_must_be_positive():
    with pytest.raises(lcbc.ConfigError, match="residual_alarm_steps"):
        lcbc.Monitor(FIX / "analytic", residual_alarm_steps=0)


def test_backup_policy(tmp_path):
    mon = lcbc.Monitor(robust_bundle(tmp_path, 0.7), backup="policy")
    at(mon, 0.5)
    d = mon.filter([1.0])
    pi = 12.0 / (1.0 + math.exp(0.5)) - 6.0
    assert d["reason"] == "backup_policy" and d["kind"] == "backup" and not d["fallback"]
    assert float(d["action"][0]) == pytest.approx(pi, abs=1e-5)
    assert d["verdict"] is not None and not d["verdict"]["ok"]
    assert d["b_next"] == pytest.approx((0.5 + 0.1 * pi) ** 2 - 1.0, abs=1e-5)


def test_backup_lookahead_is_the_default(tmp_path):
    # no candidate passes at eps 0.7 from p = 0.5; held for 6 steps (p' = p + 0.1 a),
    # of the default 5 maneuvers {-6, -3, 0, 3, 6} holding 0 keeps |p| lowest (0.5);
    # of 21 (the candidates' grid), -1.2 (0.38): the lookahead's choices by hand
    def best(points):
        grid = [-6.0 + 12.0 / (points - 1) * i for i in range(points)]
        return min(grid, key=lambda c: max((0.5 + 0.1 * c * k) ** 2 - 1.0 for k in range(1, 7)))
    assert best(5) == pytest.approx(0.0) and best(21) == pytest.approx(-1.2)
    bundle = robust_bundle(tmp_path, 0.7)
    for kw, points in ((dict(), 5), (dict(lookahead_points=21), 21)):
        mon = lcbc.Monitor(bundle, **kw)
        at(mon, 0.5)
        d = mon.filter([1.0])
        assert d["reason"] == "backup_lookahead" and d["kind"] == "backup" and d["overridden"]
        assert float(d["action"][0]) == pytest.approx(best(points), abs=1e-5)
        assert d["b_next"] == mon.check([float(d["action"][0])])["b_next"]
        assert len(mon.candidates) == 21
    for bad in (dict(lookahead_horizon=0), dict(lookahead_hysteresis=-1.0), dict(lookahead_hysteresis=math.nan),
                dict(lookahead_points=0), dict(lookahead_points=1025), dict(lookahead_points=-1),
                dict(lookahead_horizon=-1)):
        with pytest.raises(lcbc.ConfigError, match="lookahead"):
            lcbc.Monitor(FIX / "analytic", **bad)
    # the lookahead's settings with another backup would be ignored: refused by name
    for backup in ("policy", "least_violating"):
        for kw in (dict(lookahead_horizon=3), dict(lookahead_hysteresis=0.1), dict(lookahead_points=3)):
            with pytest.raises(lcbc.ConfigError, match=f"{next(iter(kw))}.*{backup}"):
                lcbc.Monitor(FIX / "analytic", backup=backup, **kw)
    # other negative counts are named too (not an OverflowError)
    for name in ("grid_points", "intra_threads", "residual_alarm_steps"):
        with pytest.raises(lcbc.ConfigError, match=f"{name} must be >= 1, got -1"):
            lcbc.Monitor(FIX / "analytic", **{name: -1})


def test_backup_least_violating(tmp_path):
    # no candidate passes at eps 0.7; the candidate -4.8 (p' = 0.02) is predicted
    # below pi's action (p' = 0.353) and is applied
    mon = lcbc.Monitor(robust_bundle(tmp_path, 0.7), backup="least_violating")
    at(mon, 0.5)
    d = mon.filter([1.0])
    assert d["reason"] == "backup_candidate" and d["kind"] == "backup" and d["overridden"]
    assert float(d["action"][0]) == pytest.approx(-4.8, abs=1e-5)
    assert d["b_next"] == pytest.approx(0.02 ** 2 - 1.0, abs=1e-4) and not d["verdict"]["ok"]
    # outside the certified set (p = 5, B = 24) the candidate -6 (p' = 4.4) is predicted
    # below pi's action (p' = 4.408), but the backup there is pi
    mon = lcbc.Monitor(FIX / "analytic", backup="least_violating")
    at(mon, 5.0)
    d = mon.filter([3.0])
    pi = 12.0 / (1.0 + math.exp(5.0)) - 6.0
    assert d["reason"] == "backup_policy" and float(d["action"][0]) == pytest.approx(pi, abs=1e-5)
    assert d["b_now"] > 0 and mon.check([-6.0])["b_next"] < d["b_next"]
    with pytest.raises(lcbc.ConfigError, match="backup"):
        lcbc.Monitor(FIX / "analytic", backup="pi")


def test_residual_fields():
    mon = lcbc.Monitor(FIX / "analytic", epsilon=0.05, residual_alarm_steps=2)
    at(mon, 0.5)  # a full history: while it is padded the filter applies pi
    d = mon.filter([1.0])  # predicts B = 0.6^2 - 1
    assert math.isnan(d["residual"]) and d["residual_alarm"] is False
    mon.observe(FRAME, [0.7])  # B = -0.51: 0.13 above the prediction
    d = mon.filter([0.0])  # predicts B(0.7) = -0.51
    assert d["residual"] == pytest.approx(0.13, abs=1e-5) and not d["residual_alarm"]
    mon.observe(FRAME, [0.8])  # B = -0.36: 0.15 above, the second in a row
    d = mon.filter([0.0])
    assert d["residual"] == pytest.approx(0.15, abs=1e-5) and d["residual_alarm"]
    mon.reset()
    mon.observe(FRAME, [0.9])
    d = mon.filter([0.0])
    assert math.isnan(d["residual"]) and not d["residual_alarm"]


@pytest.mark.skipif(not (SHIPPED / "manifest.json").is_file(), reason="no shipped bundle")
@pytest.mark.parametrize("nominal", ["zero", "random", "adversarial", "reference", "policy"])
def test_simulate_nominal_counts(nominal):
    r = lcbc.simulate("pendulum", episodes=2, steps=20, seed=1, nominal=nominal)
    s = r["summary"]
    assert r["nominal"] == nominal
    assert s["kept"] + s["overridden"] + s["backup"] + s["fallbacks"] == s["decisions"] == 40
    alarms = sum(int(t["residual_alarm"].sum()) for t in r["trajectories"])
    assert s["residual_alarms"] == alarms
    for t in r["trajectories"]:
        assert t["residual"].shape == (20,) and t["residual_alarm"].dtype == np.bool_
        assert t["reasons"].count("backup_policy") + t["reasons"].count("backup_candidate") <= 20


def test_simulate_nominal_needs_the_filter():
    with pytest.raises(ValueError, match="--controller filtered"):
        lcbc.simulate("pendulum", controller="learned", nominal="zero", bundle=str(FIX / "analytic"))
    with pytest.raises(ValueError, match="nominal"):
        lcbc.simulate("pendulum", nominal="sideways", bundle=str(FIX / "analytic"))


def test_simulate_backup(tmp_path):
    # epsilon 0.9: steps without a passing candidate inside {B <= 0} too, where the
    # least-violating backup may take a candidate, and so does the default (lookahead)
    kw = dict(episodes=4, steps=30, seed=2, bundle=str(robust_bundle(tmp_path, 0.9)))
    ahead = lcbc.simulate("pendulum", **kw)
    least = lcbc.simulate("pendulum", backup="least_violating", **kw)
    policy = lcbc.simulate("pendulum", backup="policy", **kw)
    assert (ahead["backup"], least["backup"], policy["backup"]) == ("lookahead", "least_violating", "policy")
    assert 0 < ahead["summary"]["backup_candidate"] <= ahead["summary"]["backup"]
    assert 0 < least["summary"]["backup_candidate"] < least["summary"]["backup"]
    assert policy["summary"]["backup"] > 0 and policy["summary"]["backup_candidate"] == 0
    with pytest.raises(ValueError, match="--controller filtered"):
        lcbc.simulate("pendulum", controller="learned", backup="policy", bundle=str(FIX / "analytic"))
    with pytest.raises(ValueError, match="backup"):
        lcbc.simulate("pendulum", backup="pi", bundle=str(FIX / "analytic"))
    # the lookahead's settings: recorded, and they reach the monitor
    assert ahead["lookahead"] == {"horizon": 6, "hysteresis": pytest.approx(0.05), "points": 5}
    assert "lookahead" not in least and "lookahead" not in policy
    short = lcbc.simulate("pendulum", lookahead_horizon=1, **kw)
    assert short["lookahead"]["horizon"] == 1 and short["summary"] != ahead["summary"]
    same = lcbc.simulate("pendulum", lookahead_horizon=6, lookahead_hysteresis=0.05, lookahead_points=5, **kw)
    assert same["summary"] == ahead["summary"]
    assert lcbc.simulate("pendulum", lookahead_points=3, **kw)["lookahead"]["points"] == 3
    for bad, match in [(dict(lookahead_horizon=0), "lookahead-horizon"),
                       (dict(lookahead_horizon=-3), "lookahead_horizon must be >= 1, got -3"),
                       (dict(lookahead_hysteresis=float("nan")), "finite"),
                       (dict(lookahead_points=0), "lookahead-points"),
                       (dict(lookahead_points=-2), "lookahead_points must be >= 1, got -2"),
                       (dict(lookahead_hysteresis=0.1, backup="policy"), "--backup lookahead")]:
        with pytest.raises(ValueError, match=match):
            lcbc.simulate("pendulum", **{**kw, **bad})


def test_simulate_crossing_starts():
    r = lcbc.simulate("dubins", controller="reference", init="crossing", heading_to_goal=0.3, episodes=20, steps=1, seed=2)
    assert r["init"] == "crossing"
    params = lcbc.env_info("dubins")["params"]
    goal, radius = np.array(params["goal"]), params["obstacle_radius"]
    for ep in r["per_episode"]:
        x, y, th = ep["initial_state"]
        assert lcbc.contains("dubins", "C", np.array([[x, y, th]]))[0]
        # the segment to the goal passes within the obstacle radius of the origin
        p, g = np.array([x, y]), goal
        t = np.clip(-(p @ (g - p)) / ((g - p) @ (g - p)), 0.0, 1.0)
        assert np.linalg.norm(p + t * (g - p)) <= radius
        off = (th - math.atan2(g[1] - y, g[0] - x) + math.pi) % (2 * math.pi) - math.pi
        assert abs(off) <= 0.3 + 1e-9
    with pytest.raises(ValueError, match="Dubins"):
        lcbc.simulate("pendulum", controller="reference", init="crossing")
    with pytest.raises(ValueError, match="crossing"):
        lcbc.simulate("dubins", controller="reference", init="C", heading_to_goal=0.2)


def test_simulate_viable_crossing_starts():
    kw = dict(controller="reference", init="crossing", episodes=300, steps=1, seed=4)
    starts = lambda r: np.array([ep["initial_state"] for ep in r["per_episode"]])  # noqa: E731
    plain = lcbc.simulate("dubins", **kw)
    assert "viable_starts" not in plain and not lcbc.viable("dubins", starts(plain)).all()
    r = lcbc.simulate("dubins", viable=True, **kw)
    assert r["viable_starts"] is True and lcbc.viable("dubins", starts(r)).all()
    with pytest.raises(ValueError, match="crossing"):
        lcbc.simulate("dubins", controller="reference", init="C", viable=True)
