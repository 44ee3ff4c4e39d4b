"""Encoder cost per frame through onnxruntime (CPU), batch 1 and batch 256.

    python train/benches/encoder_cost.py [--run runs/pendulum-cpu] [--bundle models/pendulum]
                                         [--threads 1] [--rounds 5] [--out FILE]

The ``small`` encoder (the trained one from ``--run``, else lifted out of ``--bundle``, else
randomly initialised: the cost does not depend on the weights) in both of its graphs, the
one ``export`` writes node by node (``graphs.encoder_graph``) and torch's export of the
same module, timed in alternation (``--rounds`` rounds, the order reversed every other one;
each ratio the median of the rounds' ratios); then DINOv2 ViT-S/14 at 224 px with random
weights of the official layout (torch's export). Times ``InferenceSession.run`` on uint8
frames and reports medians in milliseconds per frame, as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from lcbc_train.config import Dinov2Config, SmallEncoderConfig, preset
from lcbc_train.encoder.dinov2 import DinoV2ViTS14, official_random_state
from lcbc_train.encoder.small import SmallViT
from lcbc_train.export import ENCODER_IO, export_onnx
from lcbc_train.graphs import encoder_graph


def time_session(path: Path, size: int, batch: int, repeats: int, threads: int) -> float:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).integers(0, 256, size=(batch, size, size, 3), dtype=np.uint8)
    s.run(None, {"frames": x})  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        s.run(None, {"frames": x})
        times.append(time.perf_counter() - t)
    return statistics.median(times) / batch * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, default=None, help="run directory with a trained small encoder")
    ap.add_argument("--bundle", type=Path, default=None, help="a bundle to lift the small encoder out of")
    ap.add_argument("--rounds", type=int, default=5, help="alternations of the small encoder's two graphs")
    ap.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    ap.add_argument("--repeats-1", type=int, default=200)
    ap.add_argument("--repeats-256-small", type=int, default=20)
    ap.add_argument("--repeats-256-dinov2", type=int, default=3)
    ap.add_argument("--skip-dinov2", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    torch.set_num_threads(1)
    cfg = preset("pendulum", "cpu")
    results = {"threads": args.threads, "cpus": os.cpu_count(), "load_average_before": list(os.getloadavg()),
               "onnxruntime": ort.__version__, "unit": "ms per frame (median)"}
    with tempfile.TemporaryDirectory() as tmp:
        if args.run:
            from lcbc_train.pretrain_encoder import load_encoder
            small, source = load_encoder(args.run), str(args.run)
        elif args.bundle:
            from lcbc_train.split import lift_encoder
            small = lift_encoder(args.bundle, json.loads((args.bundle / "manifest.json").read_text()))
            source = str(args.bundle)
        else:
            small, source = SmallViT(SmallEncoderConfig()).eval(), "random weights"
        if getattr(small, "kind", None) != "small":
            raise SystemExit(f"encoder_cost.py: {source} holds a {small.kind} encoder; the written graph is the "
                             "small encoder's")
        s = small.frame_size
        paths = {"written": Path(tmp) / "small_written.onnx", "torch_export": Path(tmp) / "small_torch.onnx"}
        onnx.save(encoder_graph(small, 18), str(paths["written"]))
        export_onnx(small, (torch.zeros(2, s, s, 3, dtype=torch.uint8),), paths["torch_export"], ENCODER_IO, 18,
                    "torchscript")
        rounds: dict = {k: {"batch_1": [], "batch_256": []} for k in paths}
        for r in range(args.rounds):
            for k in (list(paths) if r % 2 == 0 else list(paths)[::-1]):
                rounds[k]["batch_1"].append(time_session(paths[k], s, 1, args.repeats_1, args.threads))
                rounds[k]["batch_256"].append(time_session(paths[k], s, 256, args.repeats_256_small, args.threads))
        results["small"] = {"frame_size": s, "tokens": [small.num_tokens, small.dim], "weights": source,
                            "nodes": {k: len(onnx.load(str(p)).graph.node) for k, p in paths.items()},
                            **{k: {b: statistics.median(v) for b, v in rounds[k].items()} for k in paths},
                            "speed_up_written": {b: statistics.median(t / w for t, w in zip(rounds["torch_export"][b],
                                                                                          rounds["written"][b]))
                                                 for b in ("batch_1", "batch_256")},
                            "rounds": rounds}
        print(json.dumps({"small": {k: v for k, v in results["small"].items() if k != "rounds"}}), flush=True)
        if not args.skip_dinov2:
            dino = DinoV2ViTS14(Dinov2Config())
            dino.load_official(official_random_state(0))
            dino.eval()
            p = Path(tmp) / "dinov2.onnx"
            export_onnx(dino, (torch.zeros(2, 224, 224, 3, dtype=torch.uint8),), p, ENCODER_IO, 18, "torchscript")
            results["dinov2"] = {"frame_size": 224, "tokens": [256, 384],
                                 "batch_1": time_session(p, 224, 1, max(5, args.repeats_1 // 20), args.threads),
                                 "batch_256": time_session(p, 224, 256, args.repeats_256_dinov2, args.threads)}
    results["load_average_after"] = list(os.getloadavg())
    text = json.dumps(results, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
