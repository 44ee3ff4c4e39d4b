"""lcbc.Monitor: parity with onnxruntime-Python, the exception hierarchy,
fallback decisions and determinism (the Rust side is tested in crates/lcbc-core)."""

from __future__ import annotations

import json
import pathlib
import shutil

import numpy as np
import pytest

import lcbc

FIX = pathlib.Path(__file__).resolve().parents[2] / "crates" / "lcbc-core" / "tests" / "fixtures"
ort = pytest.importorskip("onnxruntime")


def sessions(name):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    return {k: ort.InferenceSession(str(FIX / name / f"{k}.onnx"), so) for k in ["encoder", "dynamics", "barrier", "policy"]}


@pytest.fixture(scope="module")
def tiny():
    return lcbc.Monitor(FIX / "tiny")


@pytest.mark.parametrize("name", ["tiny", "default"])
def test_parity_with_onnxruntime_python(name):
    mon = lcbc.Monitor(FIX / name)
    s = sessions(name)
    m = mon.manifest
    S, T, D, H = m["frame_size"], m["token_count"], m["token_dim"], m["history"]
    rng = np.random.default_rng(7)
    n = 5
    frames = rng.integers(0, 256, (n, S, S, 3), dtype=np.uint8)
    z = mon.encode(frames)
    (z_ref,) = s["encoder"].run(None, {"frames": frames})
    np.testing.assert_allclose(z, z_ref, atol=1e-5, rtol=1e-5)
    p = rng.uniform(-3, 3, (n, 1)).astype(np.float32)
    for batch in [1, n]:
        b = mon.barrier_batch(z[:batch], p[:batch])
        (b_ref,) = s["barrier"].run(None, {"tokens": z_ref[:batch], "proprio": p[:batch]})
        np.testing.assert_allclose(b, b_ref.reshape(-1), atol=1e-5, rtol=1e-5)
        a = mon.policy_batch(z[:batch], p[:batch])
        (a_ref,) = s["policy"].run(None, {"tokens": z_ref[:batch], "proprio": p[:batch]})
        np.testing.assert_allclose(a, a_ref, atol=1e-5, rtol=1e-5)
    hist = np.stack([z[:H]] * n)
    acts = rng.uniform(-6, 6, (n, H, 1)).astype(np.float32)
    ph = rng.uniform(-3, 3, (n, H, 1)).astype(np.float32)
    zn, pn = mon.dynamics(hist, acts, ph)
    zn_ref, pn_ref = s["dynamics"].run(None, {"tokens": hist, "actions": acts, "proprio": ph})
    np.testing.assert_allclose(zn, zn_ref, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(pn, pn_ref, atol=1e-5, rtol=1e-5)


def test_monitor_step_matches_onnxruntime(tiny):
    s = sessions("tiny")
    tiny.reset()
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)
    ps = np.array([0.1, -0.2, 0.3], dtype=np.float32)
    for i in range(3):
        tiny.observe(frames[i], ps[i : i + 1])
        if i < 2:
            tiny.commit(np.array([float(i)], dtype=np.float32))
    v = tiny.check(np.array([0.5], dtype=np.float32))
    (z,) = s["encoder"].run(None, {"frames": frames})
    (b_now,) = s["barrier"].run(None, {"tokens": z[2:3], "proprio": ps[2:3].reshape(1, 1)})
    zn, pn = s["dynamics"].run(
        None,
        {
            "tokens": z[None],
            "actions": np.array([[[0.0], [1.0], [0.5]]], dtype=np.float32),
            "proprio": ps.reshape(1, 3, 1),
        },
    )
    (b_next,) = s["barrier"].run(None, {"tokens": zn, "proprio": pn})
    assert abs(v["b_now"] - float(b_now.reshape(-1)[0])) <= 1e-5
    assert abs(v["b_next"] - float(b_next.reshape(-1)[0])) <= 1e-5
    assert v["ok"] == (v["b_next"] <= tiny.manifest["alpha"] * v["b_now"])


def test_filter_analytic_override():
    mon = lcbc.Monitor(FIX / "analytic")
    f = np.zeros((16, 16, 3), dtype=np.uint8)
    for _ in range(3):
        mon.observe(f, [0.5])
        mon.commit([0.0])
    mon.observe(f, [0.5])
    d = mon.filter([6.0])
    assert d["reason"] == "nominal_unsafe" and d["overridden"] and d["kind"] == "overridden"
    assert abs(float(d["action"][0]) - 2.4) < 1e-5
    assert d["verdict"]["ok"]
    d = mon.step(f, [0.5], [100.0])
    assert d["nominal_clipped"]


def test_exception_hierarchy(tmp_path):
    for cls in [lcbc.BundleError, lcbc.RuntimeLoadError, lcbc.InputError, lcbc.InferenceError, lcbc.ConfigError]:
        assert issubclass(cls, lcbc.LcbcError)
    with pytest.raises(lcbc.BundleError, match="does not exist"):
        lcbc.Monitor(tmp_path / "nope")
    bad = tmp_path / "b"
    shutil.copytree(FIX / "tiny", bad)
    m = json.loads((bad / "manifest.json").read_text())
    del m["alpha"]
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(lcbc.BundleError, match="alpha"):
        lcbc.Monitor(bad)
    with pytest.raises(lcbc.ConfigError):
        lcbc.Monitor(FIX / "tiny", fallback_action=[99.0])
    with pytest.raises(lcbc.ConfigError):
        lcbc.Monitor(FIX / "tiny", warm_up="maybe")
    with pytest.raises(lcbc.RuntimeLoadError):
        lcbc.Monitor(FIX / "tiny", library=tmp_path / "missing.so")


def test_bad_inputs_raise_or_fall_back(tiny):
    tiny.reset()
    with pytest.raises(lcbc.InputError):
        tiny.barrier()
    d = tiny.filter([1.0])
    assert d["reason"] == "not_observed" and d["fallback"]
    with pytest.raises(lcbc.InputError):
        tiny.observe(np.zeros((16, 16, 4), dtype=np.uint8), [0.0])
    assert tiny.filter([1.0])["reason"] == "invalid_input"
    # the fallback's detail names the refused shape
    d = tiny.step(np.zeros((3, 3, 3), dtype=np.uint8), [0.0], [1.0])
    assert d["reason"] == "invalid_input" and "[3, 3, 3]" in d["detail"], d["detail"]
    # floats carry uint8 values: a frame scaled to [0, 1] is refused, not read as black
    scaled = np.full((16, 16, 3), 0.5, dtype=np.float32)
    with pytest.raises(lcbc.InputError, match="whole numbers"):
        tiny.observe(scaled, [0.0])
    assert tiny.filter([1.0])["reason"] == "invalid_input"
    # a boolean mask is not a frame (read as 0/1 it would be a confident, meaningless B)
    with pytest.raises(lcbc.InputError, match="dtype bool"):
        tiny.observe(np.ones((16, 16, 3), dtype=bool), [0.0])
    assert tiny.filter([1.0])["reason"] == "invalid_input"
    # after a failed observe, a wrong action is still reported as such
    with pytest.raises(lcbc.InputError, match="has 2 values, expected 1"):
        tiny.check([1.0, 2.0])
    tiny.observe(np.full((16, 16, 3), 7.0, dtype=np.float32), [0.0])
    v_float = tiny.barrier()
    tiny.reset()
    tiny.observe(np.full((16, 16, 3), 7, dtype=np.uint8), [0.0])
    assert tiny.barrier() == v_float
    tiny.reset()
    nan_frame = np.full((16, 16, 3), 10.0, dtype=np.float32)
    nan_frame[0, 0, 0] = np.nan
    with pytest.raises(lcbc.InputError):
        tiny.observe(nan_frame, [0.0])
    assert tiny.filter([1.0])["reason"] == "non_finite_input"
    good = np.zeros((16, 16, 3), dtype=np.uint8)
    d = tiny.step(good, [np.inf], [1.0])
    assert d["reason"] == "non_finite_input"
    tiny.observe(good, [0.0])
    d = tiny.filter([np.nan])
    assert d["reason"] == "non_finite_input"
    np.testing.assert_array_equal(d["action"], tiny.fallback_action)
    tiny.observe(good, [0.0])
    d = tiny.filter("not a number")
    # the detail says why the nominal could not be read (its dtype), not a size of 0
    assert d["reason"] == "invalid_input" and "dtype" in d["detail"], d["detail"]
    with pytest.raises(lcbc.InputError):
        tiny.check([np.nan])
    with pytest.raises(lcbc.InputError):
        tiny.encode(np.zeros((2, 8, 8, 3), dtype=np.uint8))
    with pytest.raises(lcbc.InputError):
        tiny.barrier_batch(np.zeros((2, 3)), np.zeros((2, 1)))


def test_nan_model_falls_back(tmp_path):
    import hashlib

    bad = tmp_path / "nan"
    shutil.copytree(FIX / "tiny", bad)
    shutil.copy(FIX / "variants" / "barrier_nan.onnx", bad / "barrier.onnx")
    m = json.loads((bad / "manifest.json").read_text())
    m["files"]["barrier.onnx"] = hashlib.sha256((bad / "barrier.onnx").read_bytes()).hexdigest()
    (bad / "manifest.json").write_text(json.dumps(m))
    mon = lcbc.Monitor(bad, fallback_action=[0.25])
    d = mon.step(np.zeros((16, 16, 3), dtype=np.uint8), [0.0], [1.0])
    assert d["reason"] == "non_finite_output"
    assert float(d["action"][0]) == 0.25


def test_deterministic_runs_and_batches():
    def run(threads):
        mon = lcbc.Monitor(FIX / "tiny", intra_threads=threads)
        rng = np.random.default_rng(11)
        out = []
        for i in range(30):
            f = rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)
            d = mon.step(f, [np.cos(i * 0.3)], [np.sin(i * 0.77) * 8])
            out.append((d["action"].tobytes(), d["reason"], np.float32(d["b_now"]).tobytes()))
        return out, mon

    a, mon = run(1)
    b, _ = run(1)
    c, _ = run(2)
    assert a == b == c
    cands = mon.candidates
    many = mon.check_many(cands)
    for i in range(len(cands)):
        one = mon.check(cands[i])
        assert np.float32(one["b_next"]).tobytes() == many["b_next"][i].tobytes()
