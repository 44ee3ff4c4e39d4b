"""How close the bundle's graphs run to this machine's arithmetic peak, and
what that bounds the speed-ups of the monitor and of verify at.

    python benches/roofline.py [--bundle models/pendulum] [--reps 200]
        [--candidate-fraction F] [--torch-step-ms T] [--plain-cells-per-s P]

For each model at the batch sizes lcbc-core actually runs (every session run has
``CHUNK_ROWS`` = 4 rows, the encoder one frame, the split's context model one history),
it counts the floating-point
work of the graph (2·M·N·K per MatMul/Gemm, 2·out·K per Conv, with the shapes of an
actual run), times one onnxruntime call on one thread (median of --reps) and reports
the rate. The reference peak is a large single-threaded float32 GEMM in numpy's BLAS
on the same core, with ``OPENBLAS_CORETYPE``/``OPENBLAS_L2_SIZE`` removed from the
environment (they pick a slower kernel) and the BLAS that ran it named by threadpoolctl
(``requirements-bench.txt``).

A rejected monitor step is counted both ways: through the full graph and, for a
format-2 bundle, through the split (one context run, then the step runs). After a
refusal (``rejected_*``, most steps of a refused stream) the nominal, the 21 candidates
and π's action fill 6 chunks; the first refusal after a kept step (``first_rejected_*``)
is the nominal's own chunk and 6 more. "split step" is the split's own work (context and
steps) of a rejected step, with its own rate.

From the counts it gives the arithmetic of one monitor step (an encode, B of
the new latent, the nominal's dynamics + B, and, for the fraction of steps
whose nominal fails, the candidate batch) and of one verify cell (the frames
a cell adds, one dynamics row, B now / model next / true next, π), and the
time each would take if every flop ran at the peak with no overhead at all.
Divided into a measured baseline (``--torch-step-ms``: torch eager's mean
step from ``crates/lcbc-core/benches/run_bench.sh``; ``--plain-cells-per-s``:
the plain loop of ``benches/verify_vs_python.py``) that is an upper bound on
the speed-up any implementation of these graphs can reach here, with two
limits: the peak is numpy's GEMM rate, not the cores' FMA peak, and the
flops are these graphs' (one that shares work between candidates, or a
smaller model, counts fewer).

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

# the BLAS reference must use one core, like the sessions; set before numpy
# loads its BLAS, so only when run as a script (imported, e.g. by the tests,
# the caller's thread settings stand)
BLAS_TUNING = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
REMOVED = {}
if __name__ == "__main__":
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS"):
        os.environ[var] = "1"
    for var in BLAS_TUNING:  # these force a kernel; the reference is the library's own choice
        if var in os.environ:
            REMOVED[var] = os.environ.pop(var)

import numpy as np  # noqa: E402
import onnx  # noqa: E402
import onnxruntime as ort  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def graph_flops(model: onnx.ModelProto, feed: dict, matmuls: list | None = None) -> float:
    """Floating-point operations of one run of `model` on `feed`: 2·M·N·K for
    each MatMul and Gemm, 2·out·K for each Conv, with the shapes taken from
    a run of onnxruntime on a copy of the graph that also outputs each such
    node's first input and its output. Element-wise work is not counted (a
    lower bound). With `matmuls`, each MatMul's and Gemm's (A shape, B shape) is
    appended to it (a Gemm's as the product it computes: transposes applied, its bias
    not counted)."""
    m = onnx.ModelProto()
    m.CopyFrom(model)
    nodes = [n for n in m.graph.node if n.op_type in ("MatMul", "Gemm", "Conv")]
    known = {i.name for i in m.graph.input} | {o.name for o in m.graph.output}
    inits = {i.name: list(i.dims) for i in m.graph.initializer}
    extra = []
    for n in nodes:
        # a Conv's weight may be computed (a Constant, a cast) rather than stored; a MatMul's
        # second operand's shape is kept for numpy_matmuls_ms
        wanted = (n.input[0], n.output[0]) + ((n.input[1],) if n.op_type in ("Conv", "MatMul", "Gemm") else ())
        for name in wanted:
            if name not in known and name not in inits and name not in extra:
                extra.append(name)
    for name in extra:
        m.graph.output.append(onnx.helper.make_empty_tensor_value_info(name))
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    shapes = {k: list(v.shape) for k, v in feed.items()}
    shapes.update(inits)
    shapes.update({k: list(v.shape) for k, v in zip(names, sess.run(names, feed))})
    total = 0.0
    for node in nodes:
        a, out = shapes[node.input[0]], shapes[node.output[0]]
        if node.op_type == "MatMul":
            k = a[-1]
            if matmuls is not None:
                matmuls.append((list(a), list(shapes[node.input[1]])))
        elif node.op_type == "Gemm":
            trans_a = next((at.i for at in node.attribute if at.name == "transA"), 0)
            trans_b = next((at.i for at in node.attribute if at.name == "transB"), 0)
            k = a[0] if trans_a else a[-1]
            if matmuls is not None:
                b = shapes[node.input[1]]
                matmuls.append((a[::-1] if trans_a else list(a), b[::-1] if trans_b else list(b)))
        else:
            k = int(np.prod(shapes[node.input[1]][1:]))
        total += 2.0 * float(np.prod(out)) * k
    return total


def _median_s(fn, reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def blas_info() -> list[dict] | str:
    """The BLAS libraries numpy loaded (library, version, kernel, threads), by threadpoolctl."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "unknown (threadpoolctl not installed: pip install -r requirements-bench.txt)"
    keys = ("internal_api", "version", "architecture", "num_threads", "filepath")
    return [{k: i.get(k) for k in keys} for i in threadpool_info() if i.get("user_api") == "blas"]


def gemm_peak(reps: int, n: int = 768) -> float:
    """GFLOP/s of a single-threaded n×n×n float32 GEMM (numpy's BLAS)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    s = _median_s(lambda: a @ b, max(5, reps // 20))
    return 2.0 * n**3 / s / 1e9


def numpy_matmuls_ms(matmuls: list, reps: int) -> float:
    """Milliseconds numpy's BLAS takes for the same MatMuls one after the other, on one
    thread (median of `reps`): the time the graph's matrix products need at their own,
    small, shapes, as against the large-GEMM peak."""
    rng = np.random.default_rng(1)
    pairs = [(rng.standard_normal(a).astype(np.float32), rng.standard_normal(b).astype(np.float32))
             for a, b in matmuls]
    return _median_s(lambda: [x @ y for x, y in pairs], reps) * 1e3


def _feed(sess: ort.InferenceSession, batch: int, rng: np.random.Generator) -> dict:
    feed = {}
    for i in sess.get_inputs():
        shape = [batch] + [int(d) for d in i.shape[1:]]
        if i.type == "tensor(uint8)":
            feed[i.name] = rng.integers(0, 256, shape, dtype=np.uint8)
        else:
            feed[i.name] = rng.standard_normal(shape).astype(np.float32)
    return feed


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bundle", type=Path, default=ROOT / "models" / "pendulum")
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument(
        "--candidate-fraction",
        type=float,
        default=None,
        help="share of monitor steps that evaluate the candidate batch "
        "(`not_kept_fraction` of the latency example); default: every step",
    )
    ap.add_argument("--torch-step-ms", type=float, default=None)
    ap.add_argument("--plain-cells-per-s", type=float, default=None)
    ap.add_argument("--verify-batch", type=int, default=8, help="cells per verify call (lcbc's default)")
    ap.add_argument(
        "--candidates", type=int, default=21, help="the filter's candidate count (MonitorConfig's default)"
    )
    args = ap.parse_args(argv)
    if args.reps < 1 or args.verify_batch < 1 or args.candidates < 1:
        ap.error("--reps, --verify-batch and --candidates must be >= 1")
    if args.candidate_fraction is not None and not 0.0 <= args.candidate_fraction <= 1.0:
        ap.error("--candidate-fraction must lie in [0, 1]")

    manifest = json.loads((args.bundle / "manifest.json").read_text())
    h = int(manifest["history"])
    k = args.candidates
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    rng = np.random.default_rng(0)
    c = 4  # CHUNK_ROWS: the rows of every session run (lcbc-core's batch invariance)
    e = 1  # ENCODER_CHUNK_ROWS: the encoder runs one frame at a time
    split = "dynamics_context" in manifest["models"]
    batches = {"encoder": [e], "dynamics": [c], "barrier": [c], "policy": [c]}
    if split:
        batches.update({"dynamics_context": [1], "dynamics_step": [c]})
    rows = {}
    for role, sizes in batches.items():
        model = onnx.load(str(args.bundle / manifest["models"][role]["file"]))
        sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
        for n in sizes:
            feed = _feed(sess, n, rng)
            mm: list = []
            flops = graph_flops(model, feed, mm)
            s = _median_s(lambda: sess.run(None, feed), args.reps)
            rows[f"{role}@{n}"] = {
                "mflop_per_call": flops / 1e6,
                "ms_per_call": s * 1e3,
                "gflop_per_s": flops / s / 1e9,
                "nodes": len(model.graph.node),
                "numpy_same_matmuls_ms": numpy_matmuls_ms(mm, args.reps),
            }
    peak = gemm_peak(args.reps)
    for r in rows.values():
        r["fraction_of_peak"] = r["gflop_per_s"] / peak

    def total(calls: dict) -> dict:
        mflop = sum(n * rows[k]["mflop_per_call"] for k, n in calls.items())
        ms = sum(n * rows[k]["ms_per_call"] for k, n in calls.items())
        np_ms = sum(n * rows[k]["numpy_same_matmuls_ms"] for k, n in calls.items())
        return {"calls": calls, "mflop": mflop, "ms_sum_of_calls": ms, "gflop_per_s": mflop / ms,
                "fraction_of_peak": mflop / ms / peak, "ms_at_peak_1_thread": mflop / peak,
                # the same MatMuls at their own shapes in numpy: what the small shapes allow
                "numpy_same_matmuls_ms": np_ms, "numpy_same_matmuls_gflop_per_s": mflop / np_ms}

    def batch_runs(first: int) -> int:
        # the candidate batch: the nominal's row when it rides along (`first`), the k
        # candidates and, when the last chunk has room, pi's action (Monitor::candidate_batch)
        rows_ = first + k + (1 if (first + k) % c else 0)
        return -(-rows_ // c)

    after_refusal = batch_runs(1)  # the nominal checked inside the batch
    first_refusal = 1 + batch_runs(0)  # the nominal's own chunk, then the batch
    base = {f"encoder@{e}": 1, f"barrier@{c}": 1}
    refused = {f"policy@{c}": 1}  # pi's action, which rides along in the batch
    rejected_full = total({**base, **refused, f"dynamics@{c}": after_refusal, f"barrier@{c}": 1 + after_refusal})
    frac = 1.0 if args.candidate_fraction is None else args.candidate_fraction
    steps = {"rejected_full_graph": rejected_full,
             "first_rejected_full_graph": total({**base, **refused, f"dynamics@{c}": first_refusal,
                                                 f"barrier@{c}": 1 + first_refusal}),
             "kept_full_graph": total({**base, f"dynamics@{c}": 1, f"barrier@{c}": 2})}
    if split:
        steps["rejected_split"] = total({**base, **refused, "dynamics_context@1": 1,
                                         f"dynamics_step@{c}": after_refusal, f"barrier@{c}": 1 + after_refusal})
        steps["first_rejected_split"] = total({**base, **refused, "dynamics_context@1": 1,
                                               f"dynamics_step@{c}": first_refusal,
                                               f"barrier@{c}": 1 + first_refusal})
        steps["kept_split"] = total({**base, "dynamics_context@1": 1, f"dynamics_step@{c}": 1, f"barrier@{c}": 2})
        steps["split_step"] = total({"dynamics_context@1": 1, f"dynamics_step@{c}": after_refusal})
        steps["rejected_speedup_split_over_full"] = (rejected_full["ms_sum_of_calls"]
                                                      / steps["rejected_split"]["ms_sum_of_calls"])
    key = "split" if split else "full_graph"
    step_mflop = (1 - frac) * steps[f"kept_{key}"]["mflop"] + frac * steps[f"rejected_{key}"]["mflop"]
    # a verify cell: its H frames and one true next frame per checked action (π's here),
    # B now, model next and true next, π, one dynamics row (per-row shares of the chunked runs)
    per = lambda key_: rows[key_]["mflop_per_call"] / (1 if key_.endswith("@1") else c)  # noqa: E731
    dyn_row = (per("dynamics_context@1") + per(f"dynamics_step@{c}")) if split else per(f"dynamics@{c}")
    cell_mflop = (h + 1) * per(f"encoder@{e}") + 3 * per(f"barrier@{c}") + per(f"policy@{c}") + dyn_row
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    step_ms_at_peak = step_mflop / peak  # MFLOP / (GFLOP/s) = ms
    cell_rate_at_peak = peak * 1e3 / cell_mflop * cores
    out = {
        "bundle": str(args.bundle),
        "gemm_peak_gflop_per_s_1_thread": peak,
        "blas": blas_info(),
        "blas_variables_removed": REMOVED,
        "models": rows,
        "steps": steps,
        "monitor_step": {
            "candidate_fraction": frac,
            "path": key,
            "mflop": step_mflop,
            "ms_at_peak_1_thread": step_ms_at_peak,
        },
        "verify_cell": {
            "mflop": cell_mflop,
            "cores": cores,
            "cells_per_s_at_peak_all_cores": cell_rate_at_peak,
        },
    }
    if args.torch_step_ms is not None:
        out["monitor_step"]["max_speedup_over_torch_eager"] = args.torch_step_ms / step_ms_at_peak
    if args.plain_cells_per_s is not None:
        out["verify_cell"]["max_speedup_over_plain_loop"] = cell_rate_at_peak / args.plain_cells_per_s
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
