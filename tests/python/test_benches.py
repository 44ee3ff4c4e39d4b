"""The cross-language benchmark scripts still measure what they claim: on a small
grid, both Python sides of `benches/verify_vs_python.py` (the plain loop and the
batched one that splits the ratio) reproduce `lcbc verify`'s counts, and
`benches/roofline.py` counts a hand-built graph's flops exactly, and
`benches/residuals.py` keeps and pairs the residuals it says it does."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from _commands import console_script

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


@pytest.mark.parametrize("batch", [1, 4])
def test_verify_benchmark_sides_agree_with_lcbc_verify(tmp_path, batch):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, str(ROOT / "benches" / "verify_vs_python.py"), "--grid", "7x5", "--batch", str(batch),
           "--lcbc", console_script(), "--json-out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["cells"] == 35
    assert res["python_loop"]["cells"] == res["batched_python"]["cells"] == 35
    assert res["batched_python"]["batch"] == batch
    assert res["same_counts"] is True
    assert res["batched_same_counts"] is True


def _module(name):
    """``benches/<name>.py`` as a module."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benches" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_roofline_counts_matmul_gemm_and_conv_flops():
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    arr = lambda name, *shape: numpy_helper.from_array(rng.standard_normal(shape).astype(np.float32), name)  # noqa: E731
    nodes = [
        helper.make_node("MatMul", ["x", "w_mm"], ["y"]),  # [N,3,4] @ [4,5]
        helper.make_node("Reshape", ["y", "shape"], ["y2"]),  # the shape comes from a run
        helper.make_node("Gemm", ["y2", "w_gemm"], ["g"]),  # [N,15] @ [15,2]
        helper.make_node("Transpose", ["g"], ["gt"], perm=[1, 0]),
        helper.make_node("Gemm", ["gt", "w_gemm_t"], ["out"], transA=1),  # [2,N]^T @ [2,3]
        helper.make_node("Conv", ["img", "w_conv"], ["c"]),  # [N,3,5,5] * [6,3,2,2] -> [N,6,4,4]
        # a grouped Conv whose weight is computed, not stored: [N,6,4,4] * [4,3,3,3], 2 groups -> [N,4,2,2]
        helper.make_node("Identity", ["w_grouped_init"], ["w_grouped"]),
        helper.make_node("Conv", ["c", "w_grouped"], ["c2"], group=2),
    ]
    shape = numpy_helper.from_array(np.array([-1, 15], dtype=np.int64), "shape")
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 3, 4]),
         helper.make_tensor_value_info("img", TensorProto.FLOAT, ["N", 3, 5, 5])],
        [helper.make_tensor_value_info("out", TensorProto.FLOAT, None),
         helper.make_tensor_value_info("c2", TensorProto.FLOAT, None)],
        [arr("w_mm", 4, 5), arr("w_gemm", 15, 2), arr("w_gemm_t", 2, 3), arr("w_conv", 6, 3, 2, 2),
         arr("w_grouped_init", 4, 3, 3, 3), shape],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], ir_version=9)
    n = 7
    feed = {"x": rng.standard_normal((n, 3, 4)).astype(np.float32),
            "img": rng.standard_normal((n, 3, 5, 5)).astype(np.float32)}
    expected = (2 * n * 3 * 5 * 4  # MatMul
                + 2 * n * 2 * 15  # Gemm
                + 2 * n * 3 * 2  # Gemm with transA: K is the batch
                + 2 * (n * 6 * 4 * 4) * (3 * 2 * 2)  # Conv
                + 2 * (n * 4 * 2 * 2) * (3 * 3 * 3))  # grouped Conv: K = C_in / groups · kh · kw
    assert _module("roofline").graph_flops(model, feed) == expected


def test_roofline_runs_on_the_shipped_bundle():
    out = _module("roofline").main(["--reps", "3", "--candidate-fraction", "0.5", "--torch-step-ms", "10",
                                    "--plain-cells-per-s", "100"])
    step, cell, steps = out["monitor_step"], out["verify_cell"], out["steps"]
    m = {k: v["mflop_per_call"] for k, v in out["models"].items()}
    # the runs lcbc-core makes: 4-row chunks, the encoder one frame, the split's context one history
    assert set(m) == {"encoder@1", "dynamics@4", "barrier@4", "policy@4", "dynamics_context@1", "dynamics_step@4"}
    # a step refused after a refusal: an encode, B now (1 barrier run), pi, and the nominal, the 21 candidates
    # and pi's action in 6 chunks (dynamics and B each); the first refusal: the nominal's own chunk and 6 more
    assert steps["rejected_full_graph"]["mflop"] == pytest.approx(
        m["encoder@1"] + 7 * m["barrier@4"] + m["policy@4"] + 6 * m["dynamics@4"])
    assert steps["first_rejected_full_graph"]["mflop"] == pytest.approx(
        m["encoder@1"] + 8 * m["barrier@4"] + m["policy@4"] + 7 * m["dynamics@4"])
    assert steps["rejected_split"]["mflop"] == pytest.approx(
        m["encoder@1"] + 7 * m["barrier@4"] + m["policy@4"] + m["dynamics_context@1"] + 6 * m["dynamics_step@4"])
    assert steps["split_step"]["mflop"] == pytest.approx(m["dynamics_context@1"] + 6 * m["dynamics_step@4"])
    # the split does less work: the last frame per candidate
    assert steps["rejected_split"]["mflop"] < 0.7 * steps["rejected_full_graph"]["mflop"]
    assert step["mflop"] == pytest.approx(0.5 * steps["kept_split"]["mflop"] + 0.5 * steps["rejected_split"]["mflop"])
    assert step["ms_at_peak_1_thread"] == pytest.approx(step["mflop"] / out["gemm_peak_gflop_per_s_1_thread"])
    assert step["max_speedup_over_torch_eager"] == pytest.approx(10 / step["ms_at_peak_1_thread"])
    assert cell["max_speedup_over_plain_loop"] == pytest.approx(cell["cells_per_s_at_peak_all_cores"] / 100)


def test_residuals_keep_steps_inside_and_pair_consecutive_ones():
    import numpy as np

    nan = float("nan")
    # residual t is recorded at observation t; B(now) is b[t]; b has T + 1 entries
    trajs = [{"residual": [nan, 0.1, 0.2, 0.3, -0.4], "b": [-1.0, -1.0, 1.0, -0.5, -0.2, 0.0]},
             {"residual": [nan, 0.05], "b": [0.0, 0.0, 0.0]}]
    r, pairs = _module("residuals").collect(trajs)
    # step 2 has B(now) > 0; the rest with a residual are inside
    np.testing.assert_array_equal(r, [0.1, 0.3, -0.4, 0.05])
    # consecutive: 4 after 3 and 3 after 2 (2 itself is outside but has a residual)
    np.testing.assert_array_equal(pairs, [[0.3, 0.2], [-0.4, 0.3]])
