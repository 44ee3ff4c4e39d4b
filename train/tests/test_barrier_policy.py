"""Barrier/policy stage, bundle writer and evaluation: the real CLI on tiny budgets."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

import lcbc
from lcbc_train import cli
from lcbc_train.evaluate_bundle import dubins_starts, pendulum_comparison, segment_hits_disc
from lcbc_train.barrier_policy import approach_pairs, escape_actions
from lcbc_train.losses import approach_loss, barrier_loss, lie_loss, policy_loss
from lcbc_train.config import (RunConfig, SafetyConfig, SafetyDaggerConfig, SafetyLossConfig, SafetySection,
                               apply_overrides, preset, safety_preset)

WM_TINY = ["--set", "pretrain.steps=4", "--set", "pretrain.batch_size=16", "--set", "pretrain.data.episodes=4",
           "--set", "pretrain.data.steps=10", "--set", "pretrain.warmup_steps=1",
           "--set", "pretrain.probe_states=140", "--set", "pretrain.probe_steps=5",
           "--set", "dynamics.data.episodes=6", "--set", "dynamics.data.steps=12", "--set", "dynamics.steps=4",
           "--set", "dynamics.batch_size=8", "--set", "dynamics.warmup_steps=1", "--set", "dynamics.eval_windows=16",
           "--set", "dynamics.model.depth=1", "--set", "export.parity_batch=2"]
SAFE_TINY = ["--set", "safety.data.reference_episodes=6", "--set", "safety.data.reference_steps=12",
             "--set", "safety.data.random_episodes=4", "--set", "safety.data.random_steps=8",
             "--set", "safety.data.samples_per_set=64",
             "--set", "safety.data.predicted_episodes=4", "--set", "safety.data.predicted_reference_episodes=4",
             "--set", "safety.data.held_out_predicted_episodes=4", "--set", "safety.data.held_out_per_set=64",
             "--set", "safety.barrier.hidden=16", "--set", "safety.policy.hidden=16",
             "--set", "safety.train.max_steps=30", "--set", "safety.train.batch_size=16", "--set", "safety.train.eval_every=5",
             "--set", "safety.train.barrier_min_steps=5", "--set", "safety.train.barrier_patience=1",
             "--set", "safety.eval.episodes=6", "--set", "safety.eval.steps=10", "--set", "safety.eval.settle_steps=3",
             "--set", "safety.eval.verify_grid=3,3", "--set", "safety.parity_batch=2", "--set", "safety.eval.nominal_episodes=2",
             "--set", "safety.eval.viable_episodes=3",
             "--set", "safety.dagger.episodes=3", "--set", "safety.dagger.steps=5", "--set", "safety.dagger.train_steps=3",
             "--set", "safety.certify.rounds=2", "--set", "safety.certify.pool=512", "--set", "safety.certify.keep=16",
             "--set", "safety.certify.steps_per_round=3", "--set", "safety.certify.batch_size=16", "--set", "safety.certify.jitter=1",
             "--set", "safety.certify.dyn_windows=64", "--set", "safety.certify.dyn_steps=3", "--set", "safety.certify.dyn_batch=8",
             "--set", "safety.certify.dyn_final_lr_factor=0.2",
             "--set", "safety.certify.calib_windows=64", "--set", "safety.certify.delta=0.1", "--set", "safety.certify.band=1.0",
             "--set", "safety.certify.dyn_band=1.0", "--set", "safety.certify.check_states=256",
             "--set", "safety.certify.readout_states=64", "--set", "safety.certify.readout_steps=3",
             "--set", "safety.certify.head_init_steps=3", "--set", "safety.certify.head_steps=3",
             "--set", "safety.certify.policy_states=32", "--set", "safety.certify.policy_steps=3",
             "--set", "safety.maneuver_values.states=200", "--set", "safety.maneuver_values.edge_states=200",
             "--set", "safety.maneuver_values.held_out=50", "--set", "safety.maneuver_values.steps=20",
             "--set", "safety.maneuver_values.hidden=16", "--set", "safety.maneuver_values.calib_windows=50",
             "--set", "safety.maneuver_values.hold_steps=20", "--set", "safety.maneuver_values.edge_band=0.5",
             "--set", "safety.refit_policy.states=200", "--set", "safety.refit_policy.edge_states=100",
             "--set", "safety.refit_policy.edge_band=0.5", "--set", "safety.refit_policy.edge_hold_steps=20",
             "--set", "safety.refit_policy.steps=20", "--set", "safety.refit_policy.rounds=1",
             "--set", "safety.refit_policy.round_episodes=4", "--set", "safety.refit_policy.round_steps=5",
             "--set", "safety.refit_policy.round_train_steps=5", "--set", "safety.refit_policy.hidden=16"]


@pytest.fixture(scope="module", params=["pendulum", "dubins"])
def bundle(request, tmp_path_factory) -> tuple[str, Path]:
    env = request.param
    run = tmp_path_factory.mktemp(f"safety-{env}")
    assert cli.main(["world-model", "--env", env, "--run", str(run), *WM_TINY]) == 0
    # each of step 1's two forms on one env, whatever the presets choose: the pendulum's B with
    # a state read-out, Dubins' fine-tuned
    form = ["--set", f"safety.certify.readout={16 if env == 'pendulum' else 0}"]
    assert cli.main(["safety", "--env", env, "--run", str(run), *SAFE_TINY, *form]) == 0
    return env, run


def test_stage_outputs(bundle):
    env, run = bundle
    for stage in ("safety", "evaluate-bundle"):
        assert (run / stage / "config.json").is_file() and (run / stage / "metrics.json").is_file()
    m = json.loads((run / "safety" / "metrics.json").read_text())
    assert m["steps"] <= 30 and m["barrier_steps"] <= m["steps"]
    assert {"C_b_le_0", "U_b_gt_0"} <= set(m["classification"])
    if env == "dubins":  # the preset trains with L_approach: its pairs were built and used
        assert m["data"]["approach_pairs"] > 0 and m["data"]["escape_pairs"] > 0
        assert any(h["approach"] > 0 for h in m["history"])
        # ... and runs its DAgger rounds: each adds the states its closed loop visited
        assert [r["round"] for r in m["dagger"]] == list(range(1, safety_preset("dubins").dagger.rounds + 1))
        pools = [r["pool"] for r in m["dagger"]]
        assert all(r["visited"] > 0 for r in m["dagger"]) and pools == sorted(pools)
        assert pools[0] == m["data"]["D_samples"] + m["dagger"][0]["visited"]
        dc, tc = safety_preset("dubins").dagger, safety_preset("dubins").train
        lrs = [r["lr"] for r in m["dagger"]]  # geometric from the policy's rate to final_lr_factor of it
        assert lrs[0] == pytest.approx(tc.lr * tc.policy_lr_factor)
        assert lrs[-1] == pytest.approx(tc.lr * tc.policy_lr_factor * dc.final_lr_factor)
        assert all(a > b for a, b in zip(lrs, lrs[1:]))
    else:
        assert m["data"]["approach_pairs"] == 0 and all(h["approach"] == 0 for h in m["history"])
        assert m["dagger"] == []
    assert not list(run.rglob("*.pt")) and not list(run.rglob("*.pkl"))


def test_certify_stage_and_robust_manifest(bundle):
    env, run = bundle
    man = json.loads((run / "bundle" / "manifest.json").read_text())
    m = json.loads((run / "certify" / "metrics.json").read_text())
    cc = SafetyConfig.from_dict(json.loads((run / "certify" / "config.json").read_text())).certify
    assert cc.readout == (16 if env == "pendulum" else 0)
    if cc.readout:  # B = g(r(z), p), trained on the true conditions
        rec = m["barrier"]
        assert rec["readout"]["quantities"] == ["sin_theta", "cos_theta"] and rec["readout"]["steps"] == 3
        assert rec["readout"]["frames"] + rec["readout"]["held_out"] == 2 * 64
        assert all(np.isfinite(v) for v in rec["readout"]["rmse"].values())
        assert rec["head"]["target"] == cc.head_target and rec["training_states"]["states"] == 64
    else:
        assert [r["round"] for r in m["barrier"]["rounds"]] == [1, 2]
    # step 1b ran (the tiny budgets turn it on for both envs) and counted its targets
    assert m["policy"]["steps"] == 3 and m["policy"]["before"]["states"] == 32
    assert m["dynamics"]["windows"] > 0 and m["dynamics"]["after"]["n"] > 0
    # d's rate falls by a cosine to dyn_final_lr_factor x lr: at the last of 3 steps,
    # 0.2 + 0.8 * (1 + cos(2 pi / 3)) / 2 = 0.4 of it
    assert m["dynamics"]["lr_last"] == pytest.approx(0.4 * cc.lr)
    robust = json.loads((run / "certify" / "robust.json").read_text())
    assert man["robust"] == robust and man["alpha"] == safety_preset(env).certify.alpha
    assert robust["epsilon"] >= 0 and robust["delta"] == 0.1 and 0 < robust["n"] <= 64
    # the bundle's B and d are the certify stage's: its B differs from the barrier stage's
    from lcbc_train.barrier_policy import load_safety
    b0, _, _ = load_safety(run, "safety")
    b1, _, _ = load_safety(run, "certify")
    assert type(b1).__name__ == ("ReadoutBarrier" if cc.readout else "Barrier")
    assert any(not torch.equal(x, y) for x, y in zip(b0.state_dict().values(), b1.state_dict().values()))
    sess = ort.InferenceSession(str(run / "bundle" / "barrier.onnx"))
    par = json.loads((run / "bundle" / "parity.json").read_text())["barrier"]["inputs"]
    feeds = {k: np.asarray(par[k]["data"], np.float32).reshape(par[k]["shape"]) for k in ("tokens", "proprio")}
    with torch.no_grad():
        want = b1(torch.from_numpy(feeds["tokens"]), torch.from_numpy(feeds["proprio"])).numpy()
    np.testing.assert_allclose(sess.run(None, feeds)[0], want, atol=1e-5)
    # and the monitor reads the margin
    assert lcbc.Monitor(run / "bundle").epsilon == pytest.approx(robust["epsilon"], rel=1e-6)


def test_conformal_quantile_and_true_condition():
    from lcbc_train.certify import action_grid, conformal_quantile, true_condition
    r = np.arange(1, 100, dtype=np.float64)  # 99 residuals 1..99
    assert conformal_quantile(r, 0.1) == 90.0  # ceil(100 * 0.9) = 90th smallest
    assert conformal_quantile(r, 0.01) == 99.0
    assert conformal_quantile(r, 0.001) == float("inf")  # too few for that delta
    b0 = torch.tensor([-1.0, -1.0, 0.0, float("nan")])
    b1 = torch.tensor([-0.5, -0.4, 0.0, -1.0])
    assert true_condition(b0, b1, 0.5).tolist() == [True, False, True, False]
    g = action_grid("pendulum", 21)
    assert g.shape == (21, 1) and g[0, 0] == -6 and g[10, 0] == 0 and g[20, 0] == 6


def test_true_targets_follow_the_filter_rule_under_the_true_dynamics():
    """pi keeps its action where it meets the true condition with the margin (or B > band), else
    the grid candidate nearest it that does, else the candidate with the lowest true B(next):
    checked against a numpy recomputation with an analytic B on the pendulum's state."""
    from lcbc_train.certify import action_grid, true_targets

    class B(torch.nn.Module):
        def forward(self, tok, prop):
            return (tok[:, 0, :1] ** 2 + 0.05 * tok[:, 0, 1:] ** 2 - 0.3)

    class Pi(torch.nn.Module):
        def forward(self, tok, prop):
            return 0.5 * torch.ones(len(tok), 1)

    def encode(states):
        x = torch.from_numpy(np.asarray(states, dtype=np.float32))
        return x[:, None, :], x[:, 1:]

    def b(x):
        return x[:, 0] ** 2 + 0.05 * x[:, 1] ** 2 - 0.3

    states = np.asarray(lcbc.sample("pendulum", "D", 400, seed=3))
    grid, alpha, margin, band = action_grid("pendulum", 5), 0.5, 0.01, 0.2
    got, counts = true_targets("pendulum", encode, B(), Pi(), states, grid, alpha, margin, band)
    b0 = b(states.astype(np.float32))
    bpi = b(np.asarray(lcbc.step("pendulum", states, np.full(400, 0.5))).astype(np.float32))
    bk = np.stack([b(np.asarray(lcbc.step("pendulum", states, np.full(400, a))).astype(np.float32)) for a in grid[:, 0]])
    want = []
    for j in range(400):
        bound = alpha * b0[j] - margin
        if bpi[j] <= bound or b0[j] > band:
            want.append(0.5)
        elif (bk[:, j] <= bound).any():
            ok = np.flatnonzero(bk[:, j] <= bound)
            want.append(grid[ok[np.argmin(np.abs(grid[ok, 0] - 0.5))], 0])
        else:
            want.append(grid[np.argmin(bk[:, j]), 0])
    np.testing.assert_allclose(got[:, 0].numpy(), want, atol=1e-6)
    near = b0 <= band
    assert counts["near"] == near.sum() and counts["pi_meets"] + counts["candidate"] + counts["none_meets"] == near.sum()
    assert counts["candidate"] > 0 and counts["none_meets"] > 0 and counts["pi_meets"] > 0


def test_readout_barrier_and_its_config():
    from lcbc_train.barrier_policy import ReadoutBarrier, build_models
    from lcbc_train.config import MLPConfig
    from lcbc_train.data import READOUT_NAMES, readout_targets
    torch.manual_seed(0)
    b = ReadoutBarrier(MLPConfig(hidden=8, layers=2), 6, num_tokens=4, token_dim=3, proprio_dim=1, readout_dim=2,
                       periodic=True)
    tok, prop = torch.randn(5, 4, 3), torch.randn(5, 1)
    r = b.read(tok)
    assert r.shape == (5, 2) and b(tok, prop).shape == (5, 1)
    torch.testing.assert_close(b(tok, prop), b.from_reading(r, prop))
    # the heading enters g as (sin, cos): a full turn of proprio changes nothing
    torch.testing.assert_close(b(tok, prop), b(tok, prop + 2 * np.pi), atol=1e-5, rtol=0)
    assert {"readout_mean", "readout_std", "token_mean", "token_std"} <= set(b.state_dict())
    # what the read-out is trained to: the quantities proprio does not carry
    s = np.array([[0.3, -0.2, 1.0]])
    np.testing.assert_allclose(readout_targets("dubins", s), [[0.3, -0.2]], rtol=1e-6)
    np.testing.assert_allclose(readout_targets("pendulum", s[:, :2]), [[np.sin(0.3), np.cos(0.3)]], rtol=1e-6)
    assert set(READOUT_NAMES) == {"pendulum", "dubins"}
    # the certify stage's B is a read-out barrier only where the config asks for one
    cfg = apply_overrides(safety_preset("dubins"), ["certify.readout=8"])
    enc = type("Enc", (), {"num_tokens": 4, "dim": 3})()
    assert type(build_models(cfg, enc, readout=True)[0]).__name__ == "ReadoutBarrier"
    assert type(build_models(cfg, enc)[0]).__name__ == "Barrier"
    with pytest.raises(ValueError, match="certify.readout"):
        build_models(safety_preset("dubins"), enc, readout=True)
    with pytest.raises(ValueError, match="readout"):
        apply_overrides(safety_preset("pendulum"), ["certify.readout=1"])
    with pytest.raises(ValueError, match="turning_circles"):
        apply_overrides(safety_preset("pendulum"), ["certify.head_target=turning_circles"])
    with pytest.raises(ValueError, match="head_target"):
        apply_overrides(safety_preset("dubins"), ["certify.head_target=nearest"])
    with pytest.raises(ValueError, match="dyn_final_lr_factor"):
        apply_overrides(safety_preset("pendulum"), ["certify.dyn_final_lr_factor=1.5"])


def test_manifest_hashes_and_contract(bundle):
    env, run = bundle
    b = run / "bundle"
    man = json.loads((b / "manifest.json").read_text())
    # the Dubins preset adds the maneuver values (stage 5b, format 3); the pendulum's does not
    values = env == "dubins"
    assert man["format_version"] == (3 if values else 2) and man["env"]["id"] == env
    assert man["env"]["params"] == {k: (list(v) if isinstance(v, tuple) else v)
                                    for k, v in lcbc.env_info(env)["params"].items()}
    assert set(man["files"]) == {"encoder.onnx", "dynamics.onnx", "barrier.onnx", "policy.onnx", "parity.json",
                                 "dynamics_context.onnx", "dynamics_step.onnx",
                                 *(["maneuver_value.onnx"] if values else [])}
    assert ("maneuver_values" in man) == values
    if values:
        assert man["maneuver_values"]["actions"] == [[-2.0], [2.0]] and man["maneuver_values"]["hold_steps"] == 20
        assert man["training"]["metrics"]["maneuver_values"]["calibration"]["windows"] == 50
    # ... and refits pi to the shield (stage 5c), a classifier over 21 levels
    assert ("refit_policy" in man["training"]["metrics"]) == values
    if values:
        rp = man["training"]["metrics"]["refit_policy"]
        assert rp["states"] == 300 and [r["round"] for r in rp["rounds"]] == [1] and rp["config"]["output"] == "bins"
    proof = man["training"]["metrics"]["split"]
    assert proof["rows"] > 256 and max(proof[k] for k in proof if k.startswith("max_abs_")) <= 1e-5
    for name, digest in man["files"].items():
        assert hashlib.sha256((b / name).read_bytes()).hexdigest() == digest, name
    assert man["models"]["barrier"]["outputs"][0] == {"name": "barrier", "dtype": "float32", "shape": ["N", 1]}
    assert man["models"]["policy"]["outputs"][0]["name"] == "action"
    assert 0 < man["alpha"] <= 1 and man["history"] == 3
    ev = man["training"]["metrics"]["evaluation"]
    assert {"classification", "closed_loop", "verify"} <= set(ev)
    if env == "dubins":  # pi alone from the paper's safe starts, both heading draws
        cv = ev["closed_loop_viable"]
        assert cv["episodes"] == 3 and cv["heading_to_goal"]["heading_to_goal"] == 0.2
        assert cv["uniform_headings"]["heading_to_goal"] is None
        assert all(0 <= cv[k][n] <= 3 for k in ("uniform_headings", "heading_to_goal")
                   for n in ("entered_u", "reached_goal"))
    else:
        assert "closed_loop_viable" not in ev
    if env == "pendulum":  # the filter from C, with the monitor's default backup, settings recorded
        fn = ev["filtered_nominals"]
        assert fn["backup"] == "lookahead" and fn["lookahead"] == {"horizon": 6, "hysteresis": 0.05, "points": 5}
        assert all(fn[n]["decisions"] == fn["episodes"] * fn["steps"]
                   for n in ("zero", "random", "adversarial", "reference"))
    assert "barrier_policy" in man["training"]["config"]
    lcbc.Monitor(b)  # hashes, signatures, parity in Rust


def test_parity_through_onnxruntime(bundle):
    _, run = bundle
    b = run / "bundle"
    par = json.loads((b / "parity.json").read_text())
    for role in ("encoder", "dynamics", "barrier", "policy", "dynamics_context", "dynamics_step"):
        sess = ort.InferenceSession(str(b / f"{role}.onnx"), providers=["CPUExecutionProvider"])
        feeds = {k: np.asarray(v["data"], dtype=v["dtype"]).reshape(v["shape"]) for k, v in par[role]["inputs"].items()}
        names = list(par[role]["outputs"])
        got = sess.run(names, feeds)
        for name, g in zip(names, got):
            ref = par[role]["outputs"][name]
            r = np.asarray(ref["data"], dtype=np.float32).reshape(ref["shape"])
            assert g.shape == r.shape
            assert np.all(np.abs(g - r) <= 1e-4 + 1e-4 * np.abs(r)), (role, name)
    # batch is dynamic and actions stay in the box
    pol = ort.InferenceSession(str(b / "policy.onnx"), providers=["CPUExecutionProvider"])
    t = np.asarray(par["policy"]["inputs"]["tokens"]["data"], np.float32).reshape(par["policy"]["inputs"]["tokens"]["shape"])
    p = np.asarray(par["policy"]["inputs"]["proprio"]["data"], np.float32).reshape(par["policy"]["inputs"]["proprio"]["shape"])
    a = pol.run(["action"], {"tokens": np.repeat(t, 3, 0) * 50, "proprio": np.repeat(p, 3, 0)})[0]
    man = json.loads((b / "manifest.json").read_text())
    assert a.shape == (3 * len(t), 1)
    assert np.all(a >= man["action_box"]["low"][0]) and np.all(a <= man["action_box"]["high"][0])


def test_cli_seeded(bundle, tmp_path):
    """Same seed, same barrier weights (the stage is deterministic)."""
    env, run = bundle
    from safetensors.torch import load_file
    import shutil
    other = tmp_path / "again"
    for stage in ("encoder", "dynamics", "export"):
        shutil.copytree(run / stage, other / stage)
    assert cli.main(["barrier-policy", "--env", env, "--run", str(other), *SAFE_TINY]) == 0
    a = load_file(str(run / "safety" / "barrier.safetensors"))
    b = load_file(str(other / "safety" / "barrier.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_certify_without_rounds_keeps_b_and_tunes_d(bundle, tmp_path):
    """certify.rounds = 0: B is the barrier stage's, bit for bit; d is still fine-tuned and
    epsilon calibrated (steps 2 and 3 on a B already certified)."""
    env, run = bundle
    if env != "dubins":  # the fine-tuned form (no read-out) is Dubins' here
        pytest.skip("one env is enough")
    import shutil
    from safetensors.torch import load_file
    other = tmp_path / "again"
    for stage in ("encoder", "dynamics", "export", "safety"):
        shutil.copytree(run / stage, other / stage)
    args = [*SAFE_TINY, "--set", "safety.certify.rounds=0", "--set", "safety.certify.policy_states=0",
            "--set", "safety.certify.readout=0"]
    assert cli.main(["certify", "--env", env, "--run", str(other), *args]) == 0
    m = json.loads((other / "certify" / "metrics.json").read_text())
    assert m["barrier"]["rounds"] == [] and m["policy"] is None
    b0 = load_file(str(other / "safety" / "barrier.safetensors"))
    b1 = load_file(str(other / "certify" / "barrier.safetensors"))
    assert b0.keys() == b1.keys() and all(torch.equal(b0[k], b1[k]) for k in b0)
    d0 = load_file(str(other / "dynamics" / "dynamics.safetensors"))
    d1 = load_file(str(other / "certify" / "dynamics.safetensors"))
    assert any(not torch.equal(d0[k], d1[k]) for k in d0 if k in d1)
    assert m["dynamics"]["after"]["n"] > 0 and json.loads((other / "certify" / "robust.json").read_text())["n"] > 0
    assert cli.main(["certify", "--env", env, "--run", str(other), *SAFE_TINY, "--set", "safety.certify.rounds=-1"]) == 2


def test_losses_are_the_papers():
    b_c = torch.tensor([-1.0, 0.5])
    b_u = torch.tensor([2.0, -0.25])
    assert float(barrier_loss(b_c, b_u, 2.0, 4.0)) == pytest.approx(2.0 * 0.25 + 4.0 * 0.125)
    now, nxt = torch.tensor([-1.0, 1.0]), torch.tensor([-0.5, 0.5])
    # C pair: max(0, -0.5 - 0.9 * -1) = 0.4; U pair: max(0, 1 - 0.9 * 0.5) = 0.55
    v = lie_loss(now, nxt, torch.tensor([True, False]), torch.tensor([False, True]), 0.9)
    assert float(v) == pytest.approx((0.4 + 0.55) / 2)
    lo, hi = torch.tensor([-6.0]), torch.tensor([6.0])
    assert float(policy_loss(torch.tensor([[3.0]]), torch.tensor([[0.0]]), lo, hi)) == pytest.approx(0.25)


def test_approach_loss_and_its_pairs():
    # B must rise by the margin per step: 0.5 -> 0.6 rises by exactly 0.1, -1 -> -1.5 falls by 0.5
    v = approach_loss(torch.tensor([0.5, -1.0]), torch.tensor([0.6, -1.5]), 0.1)
    assert float(v) == pytest.approx((0.0 + 0.6) / 2)
    in_d = np.ones((4, 8), bool)
    in_u = np.zeros((4, 8), bool)
    in_u[0, 5:] = True          # enters U at t=5: pairs (2,3), (3,4), (4,5) with 3 steps
    in_u[1, 1] = True           # at t=1: only (0,1)
    in_u[2, 0] = True           # starts in U: nothing before it
    in_d[3, 2] = False          # leaves D before it enters U: no pairs
    in_u[3, 6] = True
    ei, ti = approach_pairs(in_d, in_u, 3)
    assert list(zip(ei.tolist(), ti.tolist())) == [(0, 2), (0, 3), (0, 4), (1, 0)]
    assert approach_pairs(in_d, np.zeros_like(in_u), 3)[0].size == 0
    with pytest.raises(ValueError, match="SafetyLossConfig.approach_steps"):
        SafetyLossConfig(approach_steps=0)
    with pytest.raises(ValueError, match="SafetyLossConfig.w_approach"):
        SafetyLossConfig(w_approach=-1.0)
    assert SafetyLossConfig().w_approach == 0.0  # off by default: the paper's four losses


def test_escape_actions_hold_each_bound_in_the_true_dynamics():
    # turning radius 0.5 (v = 1, |u| <= 2); U = [-0.7, 0.7]^2
    s = np.array([[-1.2, 0.0, np.pi / 4],    # heading up-right: only the left turn (u = +2) keeps out
                  [-1.0, 0.0, 0.0],          # 0.3 from U, straight at it: neither turn keeps out
                  [-1.3, 0.0, np.pi]])       # heading away: both do
    esc, bounds = escape_actions("dubins", s, 20)
    assert bounds.tolist() == [-2.0, 2.0]
    assert esc.tolist() == [[False, True], [False, False], [True, True]]
    with pytest.raises(ValueError, match="SafetyLossConfig.escape_steps"):
        SafetyLossConfig(escape_steps=-1)


def test_shielded_reference_replaces_the_reference_where_it_runs_into_u():
    from lcbc_train.barrier_policy import shielded_reference
    s = np.array([[-1.2, 0.0, np.pi / 4],     # the reference heads past the goal line through U: turn left
                  [1.3, -1.3, np.pi / 2],     # heading up the right side to the goal: the reference is safe
                  [-1.0, 0.0, 0.0],           # straight at U, 0.3 away: neither bound escapes, the later one
                  [-1.3, 0.0, np.pi]])        # heading away: the reference
    ref = np.asarray(lcbc.reference_action("dubins", s), dtype=np.float64)
    out = shielded_reference("dubins", s, 20, 20)
    assert out[0] == 2.0 and ref[0] < 0
    assert out[1] == ref[1] and out[3] == ref[3]
    assert out[2] == 2.0  # both bounds reach U at the same step by symmetry; the tie goes to the high bound
    assert len(shielded_reference("dubins", s[:0], 20, 20)) == 0
    # heading up at x = 0.85: the reference keeps out of U but crosses the band between C and U
    band = np.array([[0.85, -1.3, np.pi / 2]])
    r = float(np.asarray(lcbc.reference_action("dubins", band))[0])
    assert shielded_reference("dubins", band, 20, 20)[0] == r != -2.0
    assert shielded_reference("dubins", band, 20, 20, stay_in_c=True)[0] == -2.0  # turn away (right)
    with pytest.raises(ValueError, match="SafetyLossConfig.shield_steps"):
        SafetyLossConfig(shield_steps=-1)
    assert SafetyLossConfig().shield_steps == 0  # off by default: L_pi's target is the reference
    with pytest.raises(ValueError, match="SafetyDaggerConfig.train_steps"):
        SafetyDaggerConfig(train_steps=0)
    assert SafetyDaggerConfig().rounds == 0 and safety_preset("pendulum").dagger.rounds == 0


def test_policy_rollout_keeps_only_states_it_acts_in(bundle):
    from lcbc_train.barrier_policy import encoder_of, load_safety, policy_rollout
    from lcbc_train.pretrain_encoder import load_encoder
    env, run = bundle
    b, p, cfg = load_safety(run)
    enc = load_encoder(run)
    starts = lcbc.sample(env, "D", 4, seed=5)
    u = lcbc.sample(env, "U", 1, seed=5)
    roll = policy_rollout(cfg, encoder_of(env, enc), p, np.concatenate([starts, u]), 6)
    assert roll["entered_u"][-1]  # started in U: entered at once, nothing collected from it
    n = len(roll["states"])
    assert roll["tokens"].shape == (n, enc.num_tokens, enc.dim) and roll["proprio"].shape[0] == n
    assert n <= 4 * 6 and not np.asarray(lcbc.contains(env, "U", roll["states"])).any()
    # the tokens are the encoded frames of those states
    from lcbc_train.barrier_policy import _encode_samples
    tok, _ = _encode_samples(env, roll["states"][:3], enc, enc.frame_size)
    assert torch.allclose(tok, roll["tokens"][:3])


def test_config_validation_and_docs():
    for env in ("pendulum", "dubins"):
        cfg = safety_preset(env)
        assert SafetyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="SafetyLossConfig.alpha"):
        SafetyLossConfig(alpha=0.0)
    with pytest.raises(ValueError, match="SafetyConfig.train.nope"):
        apply_overrides(safety_preset("pendulum"), ["train.nope=1"])
    assert apply_overrides(safety_preset("dubins"), ["eval.verify_grid=5,5,2"]).eval.verify_grid == [5, 5, 2]
    assert cli.main(["config", "--env", "dubins", "--doc"]) == 0
    assert cli.main(["safety", "--env", "pendulum", "--set", "safety.loss.xi1=-1"]) == 2
    # one tree: the safety stages' fields live under safety.
    assert cli.main(["safety", "--env", "pendulum", "--set", "loss.xi1=1"]) == 2


def test_one_config_tree_with_a_safety_section(capsys):
    # the run's env, seed, threads and device are the safety stages' too, stated once
    cfg = apply_overrides(preset("dubins", "paper"), ["seed=7", "threads=2", "safety.train.max_steps=9"])
    sc = cfg.safety_config()
    assert (sc.env, sc.seed, sc.threads, sc.device, sc.train.max_steps) == ("dubins", 7, 2, "auto", 9)
    assert sc.dagger == safety_preset("dubins").dagger and sc.loss == cfg.safety.loss
    # the resolved form a safety stage records round-trips and still reads an earlier config.json
    assert SafetyConfig.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc
    assert "safety" not in SafetyConfig().to_dict() and "env" not in cfg.to_dict()["safety"]
    # a world-model config written before the section existed loads with its defaults
    old = preset("pendulum").to_dict()
    del old["safety"]
    assert RunConfig.from_dict(old).safety == SafetySection()
    with pytest.raises(ValueError, match="RunConfig.safety.env: unknown field"):
        apply_overrides(preset("pendulum"), ["safety.env=dubins"])
    assert cli.main(["config", "--env", "pendulum", "--set", "safety.eval.episodes=3"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["safety"]["eval"]["episodes"] == 3 and printed["dynamics"]["steps"] == 1500
    assert cli.main(["config", "--doc"]) == 0
    doc = capsys.readouterr().out
    assert "safety.certify.alpha (float" in doc and "dynamics.steps (int" in doc


def test_dubins_start_set_crosses_obstacle():
    s = dubins_starts(120, seed=3)
    assert len(s) == 120 and np.all(lcbc.contains("dubins", "C", s))
    assert np.all(segment_hits_disc(s[:, :2], np.array([1.2, 1.2]), 0.5))
    # the reference drives into U from these starts (that is what makes the set hard)
    x = s.copy()
    hit = np.zeros(len(x), bool)
    for _ in range(100):
        x = lcbc.step("dubins", x, lcbc.reference_action("dubins", x))
        hit |= lcbc.contains("dubins", "U", x)
    assert hit.mean() > 0.9


def test_pendulum_comparison_counts():
    ref_u = np.array([True, False, False])
    lrn_u = np.array([True, True, False])
    c = np.zeros((3, 5), bool)
    c[:, -2:] = True
    r = pendulum_comparison(ref_u, c, lrn_u, c, settle=2)
    assert r["learned_enters_u_where_reference_does_not"] == 1 and r["stays_at_least_as_often"]


def test_policy_reaches_the_box_bounds_exactly():
    from lcbc_train.barrier_policy import Policy
    from lcbc_train.config import MLPConfig
    torch.manual_seed(0)
    for overshoot in (0.0, 0.05):
        pol = Policy(MLPConfig(hidden=4, layers=1), 2, 3, 1, False, [-6.0], [6.0], overshoot)
        last = pol.net[-1]
        with torch.no_grad():
            for sign, bound in ((1.0, 6.0), (-1.0, -6.0)):
                last.weight.zero_()
                last.bias.fill_(sign * 30.0)  # a saturated logit
                a = pol(torch.randn(5, 2, 3), torch.randn(5, 1))
                assert torch.all(a == bound) if overshoot else torch.all((a - bound).abs() < 1e-5)
            last.bias.zero_()
            assert torch.all(pol(torch.randn(5, 2, 3), torch.randn(5, 1)) == 0.0)  # the box's centre
            last.weight.normal_(0, 10.0)
            a = pol(torch.randn(64, 2, 3), torch.randn(64, 1))
            assert torch.all(a >= -6.0) and torch.all(a <= 6.0)
    # a plain sigmoid stays inside the open box at a moderate logit: the overshoot is what
    # lets the clipped PD's saturated torque be matched
    plain = Policy(MLPConfig(hidden=4, layers=1), 2, 3, 1, False, [-6.0], [6.0], 0.0)
    with torch.no_grad():
        plain.net[-1].weight.zero_()
        plain.net[-1].bias.fill_(4.0)
        assert float(plain(torch.randn(1, 2, 3), torch.randn(1, 1))) < 5.9


def test_predicted_sets_are_labelled_by_the_true_states(tmp_path):
    from lcbc_train.barrier_policy import predicted_sets
    from lcbc_train.evaluate import load_dynamics
    from lcbc_train.pretrain_encoder import load_encoder
    run = tmp_path / "wm"
    assert cli.main(["world-model", "--env", "pendulum", "--run", str(run), *WM_TINY]) == 0
    enc, dyn = load_encoder(run), load_dynamics(run)
    pr = predicted_sets("pendulum", enc, dyn, "random", 5, 4, seed=11)
    assert pr["tokens"].shape == (5, 4, enc.num_tokens, enc.dim) and pr["proprio"].shape == (5, 4, 1)
    # labels: the true states the predictions stand for, i.e. frames H..H+K-1 of the same episodes
    ep = lcbc.generate("pendulum", policy="random", episodes=5, steps=dyn.history + 4, frame_size=enc.frame_size,
                       seed=11, init="D")
    h = dyn.history
    assert np.array_equal(pr["in_c"].numpy(), ep["in_c"][:, h:h + 4])
    assert np.array_equal(pr["in_u"].numpy(), ep["in_u"][:, h:h + 4])
    # the first prediction is d on the true history under the recorded actions
    from lcbc_train.data import encode_frames
    f = ep["frames"][:, :h]
    tok = encode_frames(enc, f.reshape(-1, *f.shape[2:]), torch.device("cpu")).reshape(5, h, enc.num_tokens, enc.dim)
    act = torch.from_numpy(np.asarray(ep["actions"][:, :h], np.float32)[..., None])
    prop = torch.from_numpy(np.asarray(ep["proprio"][:, :h], np.float32)[..., None])
    with torch.no_grad():
        z1, _ = dyn(tok, act, prop)
    assert torch.allclose(pr["tokens"][:, 0], z1, atol=1e-6)
