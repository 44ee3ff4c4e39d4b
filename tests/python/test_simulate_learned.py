"""lcbc.simulate with a bundle in the loop: the learned controller equals a
hand-written loop over lcbc.Monitor, the filtered one reports its decisions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import lcbc

FIX = Path(__file__).resolve().parents[2] / "crates" / "lcbc-core" / "tests" / "fixtures"


def test_learned_matches_a_python_monitor_loop():
    bundle = FIX / "analytic"
    r = lcbc.simulate("pendulum", controller="learned", init="D", episodes=2, steps=30, seed=4, bundle=str(bundle))
    assert r["controller"] == "learned" and len(r["trajectories"]) == 2
    mon = lcbc.Monitor(str(bundle))
    size = mon.manifest["frame_size"]
    for tr in r["trajectories"]:
        x = tr["states"][0]
        mon.reset()
        for t in range(30):
            mon.observe(lcbc.render("pendulum", x[None], size)[0], np.array([x[1]], np.float32))
            assert np.float32(mon.barrier()) == tr["b"][t]
            a = mon.policy_action()
            mon.commit(a)
            x = lcbc.step("pendulum", x[None], np.array([float(a[0])]))[0]
            np.testing.assert_array_equal(x, tr["states"][t + 1])
        assert tr["actions"].shape == (30,) and tr["b"].shape == (31,)


def test_filtered_reports_overrides_and_b_range():
    r = lcbc.simulate("pendulum", episodes=3, steps=25, seed=1, bundle=str(FIX / "analytic"))
    s = r["summary"]
    assert r["controller"] == "filtered"
    assert s["decisions"] == 75
    assert s["overrides"] == sum(int(t["overridden"].sum()) for t in r["trajectories"])
    for key, reasons in [("kept", ["nominal_ok"]), ("overridden", ["nominal_unsafe"]),
                         ("backup", ["backup_policy", "backup_candidate", "backup_lookahead"]),
                         ("backup_candidate", ["backup_candidate", "backup_lookahead"])]:
        assert s[key] == sum(t["reasons"].count(r_) for t in r["trajectories"] for r_ in reasons)
    assert s["kept"] + s["overridden"] + s["backup"] + s["fallbacks"] == s["decisions"]
    allb = np.concatenate([t["b"] for t in r["trajectories"]])
    assert np.isclose(s["b_min"], allb.min()) and np.isclose(s["b_max"], allb.max())
    again = lcbc.simulate("pendulum", episodes=3, steps=25, seed=1, bundle=str(FIX / "analytic"))
    assert {k: v for k, v in again.items() if k != "trajectories"} == {k: v for k, v in r.items() if k != "trajectories"}


def test_reference_needs_no_bundle():
    r = lcbc.simulate("dubins", controller="reference", episodes=2, steps=10)
    assert "bundle" not in r and np.isnan(r["trajectories"][0]["b"]).all()
