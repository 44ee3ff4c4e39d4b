"""Encoder cost per frame through onnxruntime (CPU), batch 1 and batch 256.

    python train/benches/encoder_cost.py [--run runs/pendulum-cpu] [--threads 1] [--out FILE]

Exports the ``small`` encoder (the trained one from ``--run``, else randomly
initialised: the cost does not depend on the weights) and DINOv2 ViT-S/14 at
224 px with random weights of the official layout, then times
``InferenceSession.run`` on uint8 frames. Reports medians over repeats, in
milliseconds per frame, as JSON.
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
import onnxruntime as ort
import torch

from lcbc_train.config import Dinov2Config, SmallEncoderConfig, preset
from lcbc_train.encoder.dinov2 import DinoV2ViTS14, official_random_state
from lcbc_train.encoder.small import SmallViT
from lcbc_train.export import ENCODER_IO, export_onnx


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
    ap.add_argument("--threads", type=int, default=1, help="onnxruntime intra-op threads")
    ap.add_argument("--repeats-1", type=int, default=200)
    ap.add_argument("--repeats-256-small", type=int, default=20)
    ap.add_argument("--repeats-256-dinov2", type=int, default=3)
    ap.add_argument("--skip-dinov2", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = preset("pendulum", "cpu")
    results = {"threads": args.threads, "cpus": os.cpu_count(), "load_average_before": list(os.getloadavg()),
               "onnxruntime": ort.__version__, "unit": "ms per frame (median)"}
    with tempfile.TemporaryDirectory() as tmp:
        if args.run:
            from lcbc_train.pretrain_encoder import load_encoder
            small = load_encoder(args.run)
        else:
            small = SmallViT(SmallEncoderConfig()).eval()
        p = Path(tmp) / "small.onnx"
        s = small.frame_size
        export_onnx(small, (torch.zeros(2, s, s, 3, dtype=torch.uint8),), p, ENCODER_IO, 18, "torchscript")
        results["small"] = {"frame_size": s, "tokens": [small.num_tokens, small.dim],
                            "batch_1": time_session(p, s, 1, args.repeats_1, args.threads),
                            "batch_256": time_session(p, s, 256, args.repeats_256_small, args.threads)}
        print(json.dumps({"small": results["small"]}), flush=True)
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
