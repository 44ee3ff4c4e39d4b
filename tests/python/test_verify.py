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
