"""``lcbc-train``: one subcommand per stage.

    lcbc-train pretrain-encoder --env pendulum            # stage 1 (MAE, or load DINOv2)
    lcbc-train train-dynamics   --env pendulum            # stage 2 (+ held-out metrics)
    lcbc-train evaluate         --env pendulum            # held-out metrics again
    lcbc-train export           --env pendulum            # ONNX + parity
    lcbc-train world-model      --env pendulum            # all four in order
    lcbc-train config           --env dubins --config paper [--doc]

Common flags: ``--config cpu|paper`` (named configuration, default cpu),
``--run DIR`` (default ``runs/<env>-<config>``), ``--set section.field=value``
(repeatable; e.g. ``--set dynamics.steps=200``), ``--threads N``, ``--seed N``,
``--device cpu|cuda|auto``, ``--dinov2-weights FILE``. Every stage must get the
same configuration flags; each writes its config.json and metrics.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .config import ENVS, PRESETS, RunConfig, apply_overrides, describe, preset

STAGES = ("pretrain-encoder", "train-dynamics", "evaluate", "export")


def build_config(args: argparse.Namespace) -> RunConfig:
    cfg = preset(args.env, args.config)
    sets = list(args.set or [])
    if args.threads is not None:
        sets.append(f"threads={args.threads}")
    if args.seed is not None:
        sets.append(f"seed={args.seed}")
    if args.device is not None:
        sets.append(f"device={args.device}")
    if args.dinov2_weights is not None:
        sets.append(f"encoder.dinov2.weights={args.dinov2_weights}")
    return apply_overrides(cfg, sets)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lcbc-train", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    for name, help_ in [("pretrain-encoder", "stage 1: pretrain (small) or load (dinov2) the frozen encoder"),
                        ("train-dynamics", "stage 2: train the latent transition model"),
                        ("evaluate", "held-out metrics of the trained world model"),
                        ("export", "stage 3: ONNX export of encoder and dynamics with parity check"),
                        ("world-model", "all stages in order"),
                        ("config", "print the resolved configuration (JSON) or, with --doc, every field")]:
        p = sub.add_parser(name, help=help_)
        p.add_argument("--env", choices=ENVS, default="pendulum")
        p.add_argument("--config", choices=PRESETS, default="cpu", help="named configuration (default cpu)")
        p.add_argument("--run", type=Path, default=None, help="run directory (default runs/<env>-<config>)")
        p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a config field")
        p.add_argument("--threads", type=int, default=None, help="torch CPU threads (0 = torch default)")
        p.add_argument("--seed", type=int, default=None)
        p.add_argument("--device", choices=("cpu", "cuda", "auto"), default=None)
        p.add_argument("--dinov2-weights", default=None, help="local ViT-S/14 state dict (.safetensors/.pth)")
        if name == "config":
            p.add_argument("--doc", action="store_true", help="list every field with its docstring")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        cfg = build_config(args)
    except ValueError as e:
        print(f"lcbc-train: invalid configuration: {e}", file=sys.stderr)
        return 2
    if args.command == "config":
        print("\n".join(describe()) if args.doc else json.dumps(cfg.to_dict(), indent=2, sort_keys=True))
        return 0
    run = args.run or Path("runs") / f"{args.env}-{args.config}"
    stages = STAGES if args.command == "world-model" else (args.command,)
    t0 = time.perf_counter()
    from . import evaluate, export, pretrain_encoder, train_dynamics
    fns = {"pretrain-encoder": pretrain_encoder.pretrain_encoder, "train-dynamics": train_dynamics.train_dynamics,
           "evaluate": evaluate.evaluate_run, "export": export.export_run}

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        for stage in stages:
            fns[stage](cfg, run, log=log)
    except (ValueError, FileNotFoundError, export.ParityError) as e:
        print(f"lcbc-train {args.command}: error: {e}", file=sys.stderr)
        return 1
    log(f"lcbc-train {args.command}: done in {time.perf_counter() - t0:.1f}s, outputs in {run}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


# ---- barrier, policy, bundle, evaluation (stages 4-6; ARCHITECTURE.md) ------------------------------
#
#     lcbc-train barrier-policy  --env pendulum [--run DIR]   # B and pi on the run's frozen world model
#     lcbc-train certify         --env pendulum [--run DIR]   # B on true transitions, d for B, epsilon
#     lcbc-train bundle          --env pendulum [--run DIR]   # <run>/bundle: 4 ONNX, parity.json, manifest.json
#     lcbc-train evaluate-bundle --env pendulum [--run DIR] [--bundle DIR]   # true-simulator metrics -> manifest
#     lcbc-train safety          --env pendulum [--run DIR]   # the four in order
#     lcbc-train safety-config   --env dubins [--doc]
#
# ``--set field=value`` here overrides the SafetyConfig (lcbc_train/safety_config.py), e.g.
# ``--set train.max_steps=500 --set loss.w_syn=2``; ``--threads`` and ``--seed`` as above.

SAFETY_COMMANDS = ("barrier-policy", "certify", "bundle", "evaluate-bundle", "safety", "safety-config")


def safety_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lcbc-train", description="barrier, policy, bundle and its evaluation")
    sub = ap.add_subparsers(dest="command", required=True)
    for name, help_ in [("barrier-policy", "stage 4: train B(z, p) and pi(z, p) jointly on the frozen world model"),
                        ("certify", "stage 4b: B on true transitions, d fine-tuned for B, the margin epsilon"),
                        ("bundle", "stage 5: export B and pi, write <run>/bundle (manifest, parity, 4 ONNX)"),
                        ("evaluate-bundle", "stage 6: closed-loop and classification metrics into the manifest"),
                        ("safety", "stages 4, 4b, 5, 6 in order (4b when certify.enabled)"),
                        ("safety-config", "print the resolved SafetyConfig (JSON) or, with --doc, every field")]:
        p = sub.add_parser(name, help=help_)
        p.add_argument("--env", choices=ENVS, default="pendulum")
        p.add_argument("--run", type=Path, default=None,
                       help="run directory holding the world model (default runs/<env>-cpu)")
        p.add_argument("--bundle", type=Path, default=None, help="bundle to evaluate (default <run>/bundle)")
        p.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a SafetyConfig field")
        p.add_argument("--threads", type=int, default=None, help="torch CPU threads (0 = torch default)")
        p.add_argument("--seed", type=int, default=None)
        p.add_argument("--name", default=None, help="bundle name in the manifest")
        if name == "safety-config":
            p.add_argument("--doc", action="store_true", help="list every field with its docstring")
    return ap


def safety_main(argv: list[str]) -> int:
    from .safety_config import SafetyConfig, apply_safety_overrides, safety_preset

    args = safety_parser().parse_args(argv)
    sets = list(args.set or [])
    if args.threads is not None:
        sets.append(f"threads={args.threads}")
    if args.seed is not None:
        sets.append(f"seed={args.seed}")
    try:
        cfg = apply_safety_overrides(safety_preset(args.env), sets)
    except ValueError as e:
        print(f"lcbc-train: invalid configuration: {e}", file=sys.stderr)
        return 2
    if args.command == "safety-config":
        print("\n".join(describe(SafetyConfig)) if args.doc else json.dumps(cfg.to_dict(), indent=2, sort_keys=True))
        return 0
    run = args.run or Path("runs") / f"{args.env}-cpu"
    t0 = time.perf_counter()

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    from . import barrier_policy, bundle, certify, evaluate_bundle
    stages = (("barrier-policy", "certify", "bundle", "evaluate-bundle") if args.command == "safety"
              else (args.command,))
    try:
        for stage in stages:
            if stage == "barrier-policy":
                barrier_policy.train_barrier_policy(cfg, run, log=log)
            elif stage == "certify":
                if cfg.certify.enabled:
                    certify.certify_run(cfg, run, log=log)
                elif args.command == "certify":
                    raise ValueError("certify.enabled is false for this configuration")
                else:
                    log("certify: off (certify.enabled = false): the bundle gets the paper's B, pi and d, "
                        "and no robust margin")
            elif stage == "bundle":
                bundle.write_bundle(run, log=log, name=args.name)
            else:
                bdir = args.bundle or run / "bundle"
                evaluate_bundle.evaluate_bundle(bdir, cfg=cfg if args.set or args.command == "safety" else None,
                                                log=log, out=run / "evaluate-bundle")
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"lcbc-train {args.command}: error: {e}", file=sys.stderr)
        return 1
    log(f"lcbc-train {args.command}: done in {time.perf_counter() - t0:.1f}s, outputs in {run}")
    return 0


_world_model_main = main


def main(argv: list[str] | None = None) -> int:  # noqa: F811 - extends the world-model CLI
    """``lcbc-train``: the world-model stages above plus the safety stages."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SAFETY_COMMANDS:
        return safety_main(argv)
    return _world_model_main(argv)
