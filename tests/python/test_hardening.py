"""The hardening catalogue of the Python face: each test fails on
the code before its fix. A deadline that does not fit a Duration (p1), the
console script's arguments and streams (p2, p3), sizes checked before
allocating (p4, p5, p6), the true system's parameters (p7) and empty batches
(p8)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import lcbc

from _commands import console_script

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "crates" / "lcbc-core" / "tests" / "fixtures"
TINY = str(FIXTURES / "tiny")


@pytest.mark.parametrize("ms", [1e23, 1e300, float("inf"), float("nan"), 0.0, -1.0, 86_400_001.0])
def test_p1_a_deadline_that_does_not_fit_raises_config_error(ms):
    # before: 1e23 ms overflowed Duration and raised a PanicException
    with pytest.raises(lcbc.ConfigError, match="deadline_ms"):
        lcbc.Monitor(TINY, deadline_ms=ms)
    assert lcbc.Monitor(TINY, deadline_ms=86_400_000.0) is not None


def _run(args, **kw):
    return subprocess.run(args, capture_output=True, timeout=300, **kw)


def test_p2_non_utf8_arguments_exit_2_without_a_traceback():
    # before: a TypeError traceback and exit 1 (which means "violated" for verify)
    script = console_script()
    for args in (
        [b"verify", b"--env", b"pend\xffulum"],
        [b"verify", b"--env", b"pendulum", b"--bundle", TINY.encode(), b"--grid", b"3x\xff"],
        [b"simulate", b"--env", b"\xfe"],
    ):
        r = _run([script.encode(), *args])
        err = r.stderr.decode(errors="replace")
        assert r.returncode == 2, err
        assert "Traceback" not in err and "panicked" not in err, err
        assert err.startswith("error"), err


def test_p3_a_closed_stdout_exits_2_without_a_traceback():
    # before: sys.stdout is None -> AttributeError traceback, exit 1
    script = console_script()
    for cmd in (
        f"'{script}' verify --env pendulum --bundle '{TINY}' --grid 3x3 >&-",
        f"'{script}' --version >&-",
    ):
        r = _run(["bash", "-c", cmd])
        err = r.stderr.decode(errors="replace")
        assert r.returncode == 2, err
        assert "Traceback" not in err, err
    # a pipe whose reader is gone
    r = _run(["bash", "-c", f"'{script}' verify --env pendulum --bundle '{TINY}' --grid 3x3 --json | true; exit ${{PIPESTATUS[0]}}"])
    err = r.stderr.decode(errors="replace")
    assert r.returncode == 2, err
    assert "Traceback" not in err, err


@pytest.mark.parametrize("grid", [(4294967297, 4294967297), (1_000_000_000, 1), "4294967297x4294967297"])
def test_p4_huge_grids_raise_before_allocating(grid):
    # before: (4294967297, 4294967297) aborted the interpreter (SIGABRT)
    with pytest.raises(ValueError, match="at most"):
        lcbc.verify("pendulum", bundle=TINY, grid=grid)


def test_p5_check_many_has_a_row_limit():
    mon = lcbc.Monitor(TINY)
    mon.observe(np.zeros((16, 16, 3), np.uint8), np.zeros(1, np.float32))
    with pytest.raises(lcbc.InputError, match="at most 100000"):
        mon.check_many(np.zeros((100_001, 1), np.float32))
    assert mon.check_many(np.zeros((10, 1), np.float32))["b_next"].shape == (10,)


def test_p6_sample_raises_memory_error_instead_of_aborting():
    # a child with its address space capped at 2 GiB: 2^28 Dubins states need 6 GiB
    code = textwrap.dedent(
        """
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
        import lcbc
        try:
            lcbc.sample("dubins", "D", 2**28)
        except MemoryError as e:
            print("MemoryError", e)
            sys.exit(0)
        print("no error")
        sys.exit(3)
        """
    )
    r = _run([sys.executable, "-c", code])
    out = r.stdout.decode() + r.stderr.decode(errors="replace")
    assert r.returncode == 0, out
    assert "MemoryError" in out
    # within the limit and the memory, the draw is the same as before
    a = lcbc.sample("dubins", "D", 1000, seed=3)
    assert a.shape == (1000, 3)


def test_p7_verify_uses_the_declared_params_and_refuses_a_mismatch(tmp_path):
    import json
    import shutil

    b = tmp_path / "b"
    shutil.copytree(TINY, b)
    m = json.loads((b / "manifest.json").read_text())
    m["env"]["params"]["dt"] = 0.06
    (b / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match="dt"):
        lcbc.verify("pendulum", bundle=str(b), grid=(5, 4))
    r = lcbc.verify("pendulum", bundle=str(b), grid=(5, 4), allow_params_mismatch=True)
    assert r["params"]["dt"] == 0.05
    assert r["params_check"]["matches"] is False
    r = lcbc.verify("pendulum", bundle=str(b), grid=(5, 4), params={"dt": 0.06})
    assert r["params"]["dt"] == 0.06 and r["params_check"]["matches"] is True
    with pytest.raises(TypeError, match="params"):
        lcbc.verify("pendulum", bundle=str(b), grid=(5, 4), params=[0.06])


def test_p8_empty_batches_give_empty_results():
    mon = lcbc.Monitor(TINY)
    mon.observe(np.zeros((16, 16, 3), np.uint8), np.zeros(1, np.float32))
    r = mon.check_many(np.zeros((0, 1), np.float32))
    assert r["b_next"].shape == (0,) and r["ok"].shape == (0,)
    assert r["b_now"] == pytest.approx(mon.barrier())
    assert mon.encode(np.zeros((0, 16, 16, 3), np.uint8)).shape == (0, 16, 8)
    assert mon.barrier_batch(np.zeros((0, 16, 8), np.float32), np.zeros((0, 1), np.float32)).shape == (0,)


def test_p9_one_monitor_from_several_threads_never_raises():
    # before: a concurrent call raised RuntimeError("Already borrowed")
    import threading

    mon = lcbc.Monitor(TINY)
    errors: list[BaseException] = []
    frame = np.zeros((16, 16, 3), np.uint8)

    def loop(k: int) -> None:
        try:
            for i in range(40):
                d = mon.step(frame, np.array([0.01 * i], np.float32), np.array([k - 1.0], np.float32))
                assert "action" in d
                mon.check_many(np.linspace(-6, 6, 9, dtype=np.float32).reshape(-1, 1))
                _ = mon.observations, mon.epsilon, mon.manifest
        except BaseException as e:  # noqa: BLE001 - collected for the assertion below
            errors.append(e)

    threads = [threading.Thread(target=loop, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors


def test_p10_onnx_runtime_log_lines_stay_off_stderr(tmp_path):
    # before: a policy failing inside an ONNX Runtime kernel printed ONNX
    # Runtime's coloured "[E:onnxruntime:...]" lines on the caller's stderr
    import hashlib
    import json
    import shutil

    bundle = tmp_path / "kernel-error"
    shutil.copytree(TINY, bundle)
    bad = (FIXTURES / "variants" / "policy_kernel_error.onnx").read_bytes()
    (bundle / "policy.onnx").write_bytes(bad)
    m = json.loads((bundle / "manifest.json").read_text())
    m["files"]["policy.onnx"] = hashlib.sha256(bad).hexdigest()
    (bundle / "manifest.json").write_text(json.dumps(m))
    script = textwrap.dedent(
        f"""
        import numpy as np, lcbc
        m = lcbc.Monitor({str(bundle)!r})
        for _ in range(4):
            d = m.step(np.zeros((16, 16, 3), np.uint8), [0.0])
        assert d["reason"] == "inference_error", d
        assert any("Gather" in l for l in lcbc.onnx_runtime_log()), lcbc.onnx_runtime_log()
        print("ok")
        """
    )
    for ort_log in (None, "verbose"):
        env = {k: v for k, v in os.environ.items() if k != "ORT_LOG"}
        if ort_log:
            env["ORT_LOG"] = ort_log
        r = _run([sys.executable, "-c", script], env=env)
        assert r.returncode == 0, r.stderr.decode()
        assert r.stdout.decode().strip() == "ok"
        assert r.stderr == b"", r.stderr.decode()


def test_p11_a_cuda_request_without_the_gpu_library_is_a_clear_error():
    # the provider is the caller's: never a silent fallback to the CPU
    ort = pytest.importorskip("onnxruntime")
    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this ONNX Runtime has the CUDA provider")
    with pytest.raises(lcbc.RuntimeLoadError, match="onnxruntime-gpu"):
        lcbc.Monitor(TINY, provider="cuda")
    with pytest.raises(lcbc.ConfigError, match="cpu or cuda"):
        lcbc.Monitor(TINY, provider="tpu")
    assert lcbc.Monitor(TINY, provider="cpu") is not None
    with pytest.raises(lcbc.RuntimeLoadError, match="onnxruntime-gpu"):
        lcbc.verify("pendulum", bundle=TINY, grid=(5, 5), provider="cuda")
    with pytest.raises(lcbc.RuntimeLoadError, match="onnxruntime-gpu"):
        lcbc.simulate("pendulum", bundle=TINY, episodes=1, steps=3, provider="cuda")
    assert lcbc.verify("pendulum", bundle=TINY, grid=(5, 5))["provider"] == "cpu"
