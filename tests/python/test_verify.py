"""lcbc.verify and `lcbc verify`: an independent recomputation of every cell
through onnxruntime-Python, report/array consistency, errors, CLI parity."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

import lcbc
from _commands import console_script, rust_binary

ROOT = Path(__file__).resolve().parents[2]
FIX = ROOT / "crates" / "lcbc-core" / "tests" / "fixtures"

ort = pytest.importorskip("onnxruntime")


def sessions(bundle: Path) -> dict:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    return {k: ort.InferenceSession(str(bundle / f"{k}.onnx"), so, providers=["CPUExecutionProvider"])
            for k in ("encoder", "dynamics", "barrier", "policy")}


def pendulum_history(states: np.ndarray, h: int, u: float = 0.0) -> np.ndarray:
    """Backwards explicit Euler under a constant torque, by fixed-point iteration (numpy)."""
    g, m, l, dt = 9.81, 1.0, 1.0, 0.05
    out = [states.copy()]
    th, w = states[:, 0].copy(), states[:, 1].copy()
    for _ in range(h - 1):
        om = w.copy()
        for _ in range(200):
            om = w - (g / l * np.sin(th - om * dt) + u / (m * l * l)) * dt
        th = np.mod(th - om * dt + np.pi, 2 * np.pi) - np.pi
        w = om
        out.append(np.stack([th, w], axis=1))
    return np.stack(out[::-1], axis=1)


def status(b_now: np.ndarray, b_next: np.ndarray, alpha: np.float32) -> np.ndarray:
    finite = np.isfinite(b_now) & np.isfinite(b_next)
    with np.errstate(invalid="ignore"):
        ok = finite & (b_next <= alpha * b_now)
    return np.where(~finite, 2, np.where(ok, 0, 1)).astype(np.int8)


def counts(st: np.ndarray) -> dict:
    return {"pass": int((st == 0).sum()), "violation": int((st == 1).sum()), "error": int((st == 2).sum())}


@pytest.mark.parametrize("name,grid", [("analytic", [9, 7]), ("tiny", [8, 11])])
def test_independent_onnxruntime_recomputation_gives_the_same_counts(name, grid):
    bundle = FIX / name
    man = json.loads((bundle / "manifest.json").read_text())
    h, s = man["history"], man["frame_size"]
    alpha = np.float32(man["alpha"])
    r = lcbc.verify("pendulum", bundle=str(bundle), grid=grid, threads=1)
    c = r["cells"]
    n = grid[0] * grid[1]
    assert c["states"].shape == (n, 2) and c["history"].shape == (n, h, 2)
    # the grid: θ over [-π, π] × θ̇ over [-3.5, 3.5], first axis slowest
    th = np.linspace(-np.pi, np.pi, grid[0])
    thd = np.linspace(-3.5, 3.5, grid[1])
    np.testing.assert_allclose(c["states"], np.stack(np.meshgrid(th, thd, indexing="ij"), -1).reshape(-1, 2),
                               atol=1e-15)
    # histories consistent with the true dynamics (independent numpy solve)
    hist = pendulum_history(c["states"], h)
    dth = np.mod(hist[..., 0] - c["history"][..., 0] + np.pi, 2 * np.pi) - np.pi
    assert np.abs(dth).max() < 1e-12 and np.abs(hist[..., 1] - c["history"][..., 1]).max() < 1e-12
    for k in range(h - 1):  # stepping forward reproduces the next entry
        fwd = lcbc.step("pendulum", c["history"][:, k], np.zeros(n))
        d = np.mod(fwd[:, 0] - c["history"][:, k + 1, 0] + np.pi, 2 * np.pi) - np.pi
        assert np.abs(d).max() < 1e-9 and np.abs(fwd[:, 1] - c["history"][:, k + 1, 1]).max() < 1e-9
    assert np.array_equal(c["history"][:, -1], c["states"])

    ss = sessions(bundle)
    frames = lcbc.render("pendulum", c["history"].reshape(-1, 2), s)
    (tok,) = ss["encoder"].run(None, {"frames": frames})
    tok = tok.reshape(n, h, *tok.shape[1:])
    p = c["history"][..., 1:2].astype(np.float32)
    (b_now,) = ss["barrier"].run(None, {"tokens": tok[:, -1], "proprio": p[:, -1]})
    (a,) = ss["policy"].run(None, {"tokens": tok[:, -1], "proprio": p[:, -1]})
    acts = np.concatenate([np.zeros((n, h - 1, 1), np.float32), a[:, None, :]], axis=1)
    nt, npr = ss["dynamics"].run(None, {"tokens": tok, "actions": acts, "proprio": p})
    (b_model,) = ss["barrier"].run(None, {"tokens": nt, "proprio": npr})
    nxt = lcbc.step("pendulum", c["states"], a[:, 0].astype(np.float64))
    (zn,) = ss["encoder"].run(None, {"frames": lcbc.render("pendulum", nxt, s)})
    (b_true,) = ss["barrier"].run(None, {"tokens": zn, "proprio": nxt[:, 1:2].astype(np.float32)})
    b_now, b_model, b_true = b_now.reshape(-1), b_model.reshape(-1), b_true.reshape(-1)

    np.testing.assert_allclose(c["b_now"], b_now, atol=1e-5)
    np.testing.assert_allclose(c["action"], a, atol=1e-5)
    np.testing.assert_allclose(c["b_next_model"], b_model, atol=1e-5)
    np.testing.assert_allclose(c["b_next_true"], b_true, atol=1e-5)
    np.testing.assert_allclose(c["next_states"], nxt, atol=1e-5)
    sm, st = status(b_now, b_model, alpha), status(b_now, b_true, alpha)
    inside = np.isfinite(b_now) & (b_now <= 0)
    for key, stt in (("model", sm), ("true", st)):
        got = r[key]
        assert {k: got["all"][k] for k in ("pass", "violation", "error")} == counts(stt)
        assert {k: got["inside"][k] for k in ("pass", "violation", "error")} == counts(stt[inside])
        nxt_b = b_model if key == "model" else b_true
        assert got["leaving"]["cells"] == int((inside & (nxt_b > 0)).sum())
    assert np.array_equal(c["status_model"], sm) and np.array_equal(c["status_true"], st)
    in_c = lcbc.contains("pendulum", "C", c["states"])
    in_u = lcbc.contains("pendulum", "U", c["states"])
    assert r["classification"]["c"]["b_le_0"] == int((in_c & (b_now <= 0)).sum())
    assert r["classification"]["u"]["b_gt_0"] == int((in_u & (b_now > 0)).sum())
    err = np.abs(b_model - b_true)
    np.testing.assert_allclose(r["world_model_error"]["all"]["mean"], err.mean(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(r["world_model_error"]["all"]["max"], err.max(), rtol=1e-4, atol=1e-6)


def test_report_dict_is_report_json_and_bounds_are_clopper_pearson(tmp_path):
    r = lcbc.verify("pendulum", bundle=str(FIX / "tiny"), grid=[6, 5], out=str(tmp_path))
    on_disk = json.loads((tmp_path / "report.json").read_text())
    plain = {k: v for k, v in r.items() if k not in ("cells", "timing", "files")}
    assert plain == on_disk
    assert set(r["files"]) >= {"cells_csv", "b_png", "margin_model_png", "margin_true_png", "report_json"}
    for key in ("model", "true"):
        for scope in ("all", "inside"):
            c = r[key][scope]
            assert c["pass"] + c["violation"] + c["error"] == c["cells"]
            if c["violation"] == 0 and c["checked"] > 0:
                assert abs(c["violation_rate_upper_95"] - (1 - 0.05 ** (1 / c["checked"]))) < 1e-12
            assert c["violation_rate_upper_95"] >= (c["violation_rate"] or 0.0)
    assert r["verdict"]["exit_code"] in (0, 1)


def test_dubins_cells_and_errors():
    r = lcbc.verify("dubins", bundle=str(FIX / "dubins"), grid=[5, 4, 3])
    c = r["cells"]
    assert c["states"].shape == (60, 3) and c["index"].shape == (60, 3)
    assert c["status_true"].dtype == np.int8 and c["in_u"].dtype == np.bool_
    assert np.allclose(np.unique(c["states"][:, 2]), [-np.pi, -np.pi / 3, np.pi / 3])
    with pytest.raises(lcbc.BundleError):
        lcbc.verify("dubins", bundle="/nonexistent/bundle")
    with pytest.raises(ValueError, match="two counts"):
        lcbc.verify("pendulum", bundle=str(FIX / "tiny"), grid=[3, 3, 3])
    with pytest.raises(ValueError, match="is for the pendulum env"):
        lcbc.verify("dubins", bundle=str(FIX / "tiny"))
    with pytest.raises(ValueError, match="unknown environment"):
        lcbc.verify("cartpole")


def test_grid_as_text_prev_action_in_the_box():
    tiny = str(FIX / "tiny")
    a = lcbc.verify("pendulum", bundle=tiny, grid=[7, 5])
    b = lcbc.verify("pendulum", bundle=tiny, grid="7x5")
    assert a["grid"] == b["grid"] and a["true"] == b["true"]
    with pytest.raises(ValueError, match="is not a grid"):
        lcbc.verify("pendulum", bundle=tiny, grid="7by5")
    with pytest.raises(TypeError, match="sequence of counts"):
        lcbc.verify("pendulum", bundle=tiny, grid=3.5)
    # the histories and the model must see the same previous action: outside the box is an error
    with pytest.raises(ValueError, match="action box"):
        lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], prev_action=100.0)
    with pytest.raises(ValueError, match="finite"):
        lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], prev_action=float("nan"))
    lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], prev_action=6.0)


def test_cli_and_console_script_give_the_same_verify_json():
    args = ["verify", "--env", "pendulum", "--bundle", str(FIX / "analytic"), "--grid", "7x5", "--json"]
    a = subprocess.run([console_script(), *args], capture_output=True, text=True)
    b = subprocess.run([rust_binary(), *args], capture_output=True, text=True)
    assert a.returncode == b.returncode == 1, a.stderr + b.stderr
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    ja.pop("timing"), jb.pop("timing")
    assert ja == jb
    assert a.stdout.count("\n") == 1
    bad = subprocess.run([console_script(), "verify", "--env", "pendulum", "--bundle", "/nonexistent"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")
    assert "Traceback" not in bad.stderr and "panicked" not in bad.stderr


# --- --actions grid, --samples, coverage and the non-vacuous verdict ---

SHIPPED = ROOT / "models" / "pendulum"


def with_epsilon(src: Path, dst: Path, eps: float) -> Path:
    """A copy of a bundle with a `robust` section (the manifest is not among the hashed files)."""
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    man = json.loads((src / "manifest.json").read_text())
    man["robust"] = {"epsilon": eps, "delta": 0.05, "n": 100, "calibration": {"by": "test_verify.py"}}
    (dst / "manifest.json").write_text(json.dumps(man))
    return dst


def action_grid(low: float, high: float, k: int) -> np.ndarray:
    """filter::grid in one dim: low + (i / (k - 1)) (high - low) in float64, then float32."""
    return (low + (np.arange(k) / (k - 1)) * (high - low)).astype(np.float32)


@pytest.mark.parametrize("name", ["tiny", "analytic-eps", "shipped"])
def test_candidates_recomputed_independently_give_the_same_soundness_and_feasibility(name, tmp_path):
    if name == "shipped":
        if not (SHIPPED / "manifest.json").exists():
            pytest.skip("no shipped pendulum bundle")
        bundle = SHIPPED
    elif name == "analytic-eps":
        bundle = with_epsilon(FIX / "analytic", tmp_path / "b", 0.2)
    else:
        bundle = FIX / name
    man = json.loads((bundle / "manifest.json").read_text())
    h, s = man["history"], man["frame_size"]
    alpha = np.float32(man["alpha"])
    eps = np.float32(man.get("robust", {}).get("epsilon", 0.0))
    lo, hi = man["action_box"]["low"][0], man["action_box"]["high"][0]
    k = 21
    r = lcbc.verify("pendulum", bundle=str(bundle), grid=[7, 7], threads=1, actions="grid", grid_points=k)
    c = r["cells"]
    n = 49
    cands = action_grid(lo, hi, k)
    np.testing.assert_array_equal(c["candidates"][:, 0], cands)
    assert r["actions"]["epsilon"] == pytest.approx(float(eps))

    # independent: histories (numpy), frames (lcbc.render), models (onnxruntime), true step (lcbc.step)
    ss = sessions(bundle)
    hist = pendulum_history(c["states"], h)
    frames = lcbc.render("pendulum", hist.reshape(-1, 2), s)
    (tok,) = ss["encoder"].run(None, {"frames": frames})
    tok = tok.reshape(n, h, *tok.shape[1:])
    p = hist[..., 1:2].astype(np.float32)
    (b_now,) = ss["barrier"].run(None, {"tokens": tok[:, -1], "proprio": p[:, -1]})
    b_now = b_now.reshape(-1)
    rows_tok = np.repeat(tok, k, axis=0)
    rows_p = np.repeat(p, k, axis=0)
    rows_a = np.zeros((n * k, h, 1), np.float32)
    rows_a[:, -1, 0] = np.tile(cands, n)
    nt, npr = ss["dynamics"].run(None, {"tokens": rows_tok, "actions": rows_a, "proprio": rows_p})
    (b_model,) = ss["barrier"].run(None, {"tokens": nt, "proprio": npr})
    b_model = b_model.reshape(n, k)
    nxt = lcbc.step("pendulum", np.repeat(c["states"], k, axis=0), np.tile(cands, n).astype(np.float64))
    (zn,) = ss["encoder"].run(None, {"frames": lcbc.render("pendulum", nxt, s)})
    (b_true,) = ss["barrier"].run(None, {"tokens": zn, "proprio": nxt[:, 1:2].astype(np.float32)})
    b_true = b_true.reshape(n, k)
    np.testing.assert_allclose(c["b_now"], b_now, atol=1e-5)
    np.testing.assert_allclose(c["cand_b_model"], b_model, atol=1e-5)
    np.testing.assert_allclose(c["cand_b_true"], b_true, atol=1e-5)

    thr = (alpha * b_now)[:, None]
    robust = (b_model + eps) <= thr
    true = b_true <= thr
    # the flags agree wherever the recomputation is not within rounding of the threshold
    clear_r = np.abs(b_model + eps - thr) > 1e-4
    clear_t = np.abs(b_true - thr) > 1e-4
    assert np.array_equal(c["robust_ok"][clear_r], robust[clear_r])
    assert np.array_equal(c["true_ok"][clear_t], true[clear_t])
    robust = np.where(clear_r, robust, c["robust_ok"])
    true = np.where(clear_t, true, c["true_ok"])

    inside = c["b_now"] <= 0
    rob_in, true_in = robust[inside], true[inside]
    cb = r["candidates"]
    assert cb["cells_inside"] == int(inside.sum()) == r["b_now"]["certified_cells"]
    assert cb["pairs_inside"] == int(inside.sum()) * k
    assert cb["soundness"]["pairs"] == int(rob_in.sum())
    assert cb["soundness"]["violation"] == int((rob_in & ~true_in).sum())
    assert cb["soundness"]["error"] == 0
    assert cb["feasibility"]["infeasible"] == int((~rob_in.any(axis=1)).sum())
    assert cb["feasibility"]["cells_with_a_true_passing_candidate"] == int(true_in.any(axis=1).sum())
    d = (c["cand_b_model"].astype(np.float64) - c["cand_b_true"])[inside].reshape(-1)
    if d.size:
        we = cb["world_model_error"]
        assert we["pairs"] == d.size
        np.testing.assert_allclose(we["signed"]["mean"], d.mean(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(we["abs"]["max"], np.abs(d).max(), rtol=0, atol=0)
        assert we["signed"]["min"] == d.min() and we["signed"]["max"] == d.max()
    sound = cb["soundness"]["violation"] + cb["soundness"]["error"]
    assert r["verdict"]["sound_violations_or_errors_inside"] == sound
    assert r["verdict"]["criteria"]["sound_inside"] == (sound == 0)
    if sound:
        assert not r["verdict"]["holds"]
    # a bound as the report's other rates: one-sided 95 % Clopper-Pearson
    chk = cb["soundness"]["checked"]
    if chk and cb["soundness"]["violation"] == 0:
        assert abs(cb["soundness"]["violation_rate_upper_95"] - (1 - 0.05 ** (1 / chk))) < 1e-12


def test_samples_are_seeded_draws_from_d_and_do_not_depend_on_threads_or_batch():
    tiny = str(FIX / "tiny")
    kw = dict(grid=[5, 4], actions="grid", grid_points=7, samples=60, seed=4)
    a = lcbc.verify("pendulum", bundle=tiny, threads=1, batch=3, **kw)
    b = lcbc.verify("pendulum", bundle=tiny, threads=2, batch=16, **kw)
    sa, sb = a["sample_cells"], b["sample_cells"]
    np.testing.assert_array_equal(sa["states"], lcbc.sample("pendulum", "D", 60, seed=4))
    for key in sa:
        if isinstance(sa[key], np.ndarray):
            assert np.array_equal(sa[key], sb[key], equal_nan=sa[key].dtype.kind == "f"), key
    plain = lambda r: {k: v for k, v in r.items() if k not in ("cells", "sample_cells", "timing")}
    assert plain(a) == plain(b)
    smp = a["samples"]
    assert smp["n"] == 60 and smp["seed"] == 4
    assert smp["true"]["all"]["cells"] == 60
    assert smp["b_now"]["certified_cells"] == int((sa["b_now"] <= 0).sum())
    assert a["verdict"]["criteria"]["samples_hold"] == smp["verdict"]["holds"]
    assert smp["coverage"]["c_cells"] == int(sa["in_c"].sum())
    c = lcbc.verify("pendulum", bundle=tiny, **{**kw, "seed": 5})
    assert not np.array_equal(c["sample_cells"]["states"], sa["states"])
    assert c["candidates"] == a["candidates"]  # the grid part has no randomness
    # Dubins samples: the arena x headings
    d = lcbc.verify("dubins", bundle=str(FIX / "dubins"), grid=[3, 3, 2], samples=30, seed=1)
    st = d["sample_cells"]["states"]
    assert st.shape == (30, 3) and lcbc.contains("dubins", "D", st).all()
    assert d["candidates"] is None and d["samples"]["candidates"] is None
    assert "sample_cells" not in lcbc.verify("pendulum", bundle=tiny, grid=[3, 3])


def test_viability_coverage_and_no_vacuous_pass():
    r = lcbc.verify("pendulum", bundle=str(FIX / "positive"), grid=[9, 9])
    assert r["b_now"]["certified_cells"] == 0
    assert r["verdict"]["holds"] is False and r["verdict"]["exit_code"] == 1
    assert r["verdict"]["criteria"]["certified_set_nonempty"] is False
    assert r["coverage"]["share"] == 0.0
    # on the pendulum every grid cell of C is viable (the PD settles from all of C)
    c = r["cells"]
    assert c["viable"][c["in_c"]].all() and not c["viable"][c["in_u"]].any()
    assert r["coverage"]["non_viable_c_cells"] == 0


def test_new_arguments_are_checked():
    tiny = str(FIX / "tiny")
    with pytest.raises(ValueError, match="policy or grid"):
        lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], actions="all")
    with pytest.raises(ValueError, match="grid_points"):
        lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], actions="grid", grid_points=0)
    # a negative seed is named (not an OverflowError), in simulate too
    for fn in (lambda: lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], seed=-1),
               lambda: lcbc.simulate("pendulum", controller="reference", episodes=1, steps=1, seed=-1),
               lambda: lcbc.simulate("pendulum", controller="reference", episodes=1, steps=1, seed=2**64)):
        with pytest.raises(lcbc.InputError, match="seed must be in 0..=18446744073709551615"):
            fn()
    assert lcbc.simulate("pendulum", controller="reference", episodes=1, steps=1, seed=2**64 - 1)["seed"] == 2**64 - 1
    # without actions="grid" it would be ignored: refused
    with pytest.raises(lcbc.InputError, match='grid_points=5 sets the candidates of actions="grid"'):
        lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], grid_points=5)
    for bad in (-1, 2**21):
        with pytest.raises(ValueError, match="samples"):
            lcbc.verify("pendulum", bundle=tiny, grid=[3, 3], samples=bad)
