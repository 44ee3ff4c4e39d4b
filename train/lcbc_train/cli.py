"""``lcbc-train``: one subcommand per stage.

    lcbc-train pretrain-encoder --env pendulum            # stage 1 (MAE, or load DINOv2)
    lcbc-train train-dynamics   --env pendulum            # stage 2 (+ held-out metrics)
    lcbc-train evaluate         --env pendulum            # held-out metrics again
    lcbc-train export           --env pendulum            # ONNX + parity
    lcbc-train world-model      --env pendulum            # all four in order
    lcbc-train config           --env dubins --config paper [--doc]

    lcbc-train barrier-policy  --env pendulum [--run DIR]   # stage 4: B and pi on the run's frozen world model
    lcbc-train certify         --env pendulum [--run DIR]   # stage 4b: B on true transitions, d for B, epsilon
    lcbc-train bundle          --env pendulum [--run DIR]   # stage 5: <run>/bundle (6 ONNX, parity, manifest; CPU)
    lcbc-train maneuver-values --env dubins [--run DIR] [--bundle DIR]   # stage 5b: maneuver values into the bundle (CPU)
    lcbc-train refit-policy    --env dubins [--run DIR] [--bundle DIR]   # stage 5c: pi fitted anew to the shield (CPU)
    lcbc-train evaluate-bundle --env pendulum [--run DIR] [--bundle DIR]   # stage 6: metrics -> manifest (CPU)
    lcbc-train safety          --env pendulum [--run DIR]   # stages 4-6 in order (4b, 5b, 5c where enabled)
    lcbc-train split-bundle    BUNDLE --out DIR         # a bundle -> format 2 (the split dynamics, exported anew)
    lcbc-train encoder-graph   BUNDLE --out DIR         # the small encoder's graph written anew, node by node

Every stage command takes ``--env``, ``--config cpu|paper`` (the named configuration, default
cpu; the run defaults to ``runs/<env>-<config>``), ``--run DIR``, ``--set section.field=value``
(repeatable), ``--threads N``, ``--seed N``, ``--device cpu|cuda|auto`` (default auto: CUDA when
torch sees a device, else the CPU; ``cuda`` without one exits with code 2 and a one-line error)
and ``--dinov2-weights FILE``. They all configure one ``RunConfig`` (lcbc_train/config.py): the
world-model sections (``--set dynamics.steps=200``) and the ``safety`` section of the safety
stages (``--set safety.train.max_steps=500``), which run with ``RunConfig.safety_config()``: the
run's env, seed, threads and device with that section. Give every stage the same configuration
flags. ``export``, ``bundle`` and ``evaluate-bundle`` run on the CPU whatever ``--device`` says
(ONNX export, onnxruntime); ``barrier-policy`` and ``certify`` train on it. Each stage writes its
config.json and metrics.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .config import DEVICES, ENVS, PRESETS, RunConfig, SafetyConfig, apply_overrides, describe, preset

STAGES = ("pretrain-encoder", "train-dynamics", "evaluate", "export")
WORLD_MODEL_COMMANDS = {
    "pretrain-encoder": "stage 1: pretrain (small) or load (dinov2) the frozen encoder",
    "train-dynamics": "stage 2: train the latent transition model",
    "evaluate": "held-out metrics of the trained world model",
    "export": "stage 3: ONNX export of encoder and dynamics with parity check (on the CPU)",
    "world-model": "all stages in order",
    "config": "print the resolved configuration (JSON) or, with --doc, every field",
}
SAFETY_COMMANDS = {
    "barrier-policy": "stage 4: train B(z, p) and pi(z, p) jointly on the frozen world model",
    "certify": "stage 4b: B on true transitions, d fine-tuned for B, the margin epsilon",
    "bundle": "stage 5: export B and pi, write <run>/bundle (manifest, parity, 6 ONNX); on the CPU",
    "maneuver-values": "stage 5b: fit the maneuver values and their margin, add them to the bundle (format 3, in "
                       "place); on the CPU",
    "refit-policy": "stage 5c: fit pi anew to the true-state shield on states near the edge and on its closed "
                    "loop, replace the bundle's pi (in place); on the CPU",
    "evaluate-bundle": "stage 6: closed-loop and classification metrics into the manifest; on the CPU",
    "safety": "stages 4, 4b, 5, 5b, 5c, 6 in order (4b when safety.certify.enabled, 5b when "
              "safety.maneuver_values.enabled, 5c when safety.refit_policy.enabled)",
}
SAFETY_STAGES = ("barrier-policy", "certify", "bundle", "maneuver-values", "refit-policy", "evaluate-bundle")
DEVICE_HELP = {
    "export": "cpu|cuda|auto, default auto; checked like the other stages, but the export runs on the CPU",
    "bundle": "cpu|cuda|auto, default auto; checked like the other stages, but this stage runs on the CPU "
              "(ONNX export of B and pi, onnxruntime parity)",
    "maneuver-values": "cpu|cuda|auto, default auto; checked like the other stages, but this stage runs on the CPU",
    "refit-policy": "cpu|cuda|auto, default auto; checked like the other stages, but this stage runs on the CPU",
    "evaluate-bundle": "cpu|cuda|auto, default auto; checked like the other stages, but this stage runs on "
                       "the CPU (the bundle's ONNX models through lcbc.Monitor)",
    "safety": "cpu|cuda|auto, default auto (CUDA when present): barrier-policy and certify train on it; "
              "bundle and evaluate-bundle run on the CPU",
    "config": "cpu|cuda|auto, default auto: the configuration's device",
}


def build_config(args: argparse.Namespace) -> RunConfig:
    """The command's configuration: its preset, then the flags and ``--set`` overrides."""
    sets = list(args.set or [])
    flags = (("threads", "threads"), ("seed", "seed"), ("device", "device"),
             ("dinov2_weights", "encoder.dinov2.weights"))
    for flag, key in flags:
        if getattr(args, flag, None) is not None:
            sets.append(f"{key}={getattr(args, flag)}")
    return apply_overrides(preset(args.env, args.config), sets)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lcbc-train", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    sp = sub.add_parser("split-bundle", help="write the format-2 version of a bundle (the context/candidate "
                        "split of the dynamics, exported anew and proved equal to the full graph); on the CPU")
    sp.add_argument("bundle", type=Path, help="a format-1 or format-2 bundle written by lcbc-train")
    sp.add_argument("--out", type=Path, required=True, help="new folder for the format-2 bundle (the bundle "
                    "itself to upgrade it in place)")
    ep = sub.add_parser("encoder-graph", help="write a bundle's small-encoder graph anew, node by node (checked "
                        "against the parity set and proved equal to the previous graph); on the CPU")
    ep.add_argument("bundle", type=Path, help="a bundle written by lcbc-train with the small encoder")
    ep.add_argument("--out", type=Path, required=True, help="new folder for the bundle (the bundle itself to "
                    "rewrite it in place)")
    for name, help_ in {**WORLD_MODEL_COMMANDS, **SAFETY_COMMANDS}.items():
        safety = name in SAFETY_COMMANDS
        p = sub.add_parser(name, help=help_)
        p.add_argument("--env", choices=ENVS, default="pendulum")
        p.add_argument("--config", choices=PRESETS, default="cpu", help="named configuration (default cpu)")
        p.add_argument("--run", type=Path, default=None,
                       help="run directory (default runs/<env>-<config>)" + (", holding the world model" if safety
                                                                              else ""))
        if safety:
            p.add_argument("--bundle", type=Path, default=None,
                           help="the bundle the stage reads or changes (default <run>/bundle)")
        p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                       help="override a config field (the safety stages' own under safety.)")
        p.add_argument("--threads", type=int, default=None, help="torch CPU threads (0 = torch default)")
        p.add_argument("--seed", type=int, default=None)
        p.add_argument("--device", choices=DEVICES, default=None,
                       help=DEVICE_HELP.get(name, "cpu|cuda|auto, default auto: CUDA when torch sees a device, "
                                                  "else the CPU; cuda without one is an error (exit code 2)"))
        p.add_argument("--dinov2-weights", default=None, help="local ViT-S/14 state dict (.safetensors/.pth)")
        if safety:
            p.add_argument("--name", default=None, help="bundle name in the manifest")
        if name == "config":
            p.add_argument("--doc", action="store_true", help="list every field with its docstring")
    return ap


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _world_model_stage(stage: str, cfg: RunConfig, run: Path, args: argparse.Namespace) -> None:
    from . import evaluate, export, pretrain_encoder, train_dynamics
    fns = {"pretrain-encoder": pretrain_encoder.pretrain_encoder, "train-dynamics": train_dynamics.train_dynamics,
           "evaluate": evaluate.evaluate_run, "export": export.export_run}
    fns[stage](cfg, run, log=_log)


def _safety_stage(stage: str, cfg: SafetyConfig, run: Path, args: argparse.Namespace) -> None:
    from . import barrier_policy, bundle, certify, evaluate_bundle
    if stage == "barrier-policy":
        barrier_policy.train_barrier_policy(cfg, run, log=_log)
    elif stage == "certify":
        if cfg.certify.enabled:
            certify.certify_run(cfg, run, log=_log)
        elif args.command == "certify":
            raise ValueError("safety.certify.enabled is false for this configuration")
        else:
            _log("certify: off (safety.certify.enabled = false): the bundle gets the paper's B, pi and d, "
                 "and no robust margin")
    elif stage == "bundle":
        bundle.write_bundle(run, log=_log, name=args.name)
    elif stage == "maneuver-values":
        if cfg.maneuver_values.enabled or args.command == "maneuver-values":
            from .maneuver_values import add_maneuver_values
            bdir = args.bundle or run / "bundle"
            add_maneuver_values(bdir, bdir, cfg.maneuver_values, log=_log)
        else:
            _log("maneuver-values: off (safety.maneuver_values.enabled = false): the lookahead ranks by "
                 "world-model rollouts, and no recovery gate")
    elif stage == "refit-policy":
        if cfg.refit_policy.enabled or args.command == "refit-policy":
            from .refit_policy import refit_policy
            bdir = args.bundle or run / "bundle"
            refit_policy(bdir, bdir, cfg, log=_log)
        else:
            _log("refit-policy: off (safety.refit_policy.enabled = false): the bundle keeps the barrier stage's pi")
    else:
        bdir = args.bundle or run / "bundle"
        evaluate_bundle.evaluate_bundle(bdir, cfg=cfg if args.set or args.command == "safety" else None,
                                        log=_log, out=run / "evaluate-bundle")


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.command in ("split-bundle", "encoder-graph"):
        import lcbc

        from .export import ParityError
        from .split import encoder_bundle, split_bundle
        try:
            (split_bundle if args.command == "split-bundle" else encoder_bundle)(args.bundle, args.out, log=_log)
        except (ValueError, FileNotFoundError, ParityError, RuntimeError, lcbc.LcbcError) as e:  # a damaged bundle too
            print(f"lcbc-train {args.command}: error: {e}", file=sys.stderr)
            return 1
        return 0
    safety = args.command in SAFETY_COMMANDS
    try:
        cfg = build_config(args)
    except ValueError as e:
        print(f"lcbc-train: invalid configuration: {e}", file=sys.stderr)
        return 2
    if cfg.device == "cuda":  # before any stage starts (torch is imported only for this check)
        from .runs import cuda_missing
        why = cuda_missing()
        if why:
            print(f"lcbc-train {args.command}: error: {why}", file=sys.stderr)
            return 2
    if args.command == "config":
        print("\n".join(describe(type(cfg))) if args.doc else json.dumps(cfg.to_dict(), indent=2, sort_keys=True))
        return 0
    run = args.run or Path("runs") / f"{args.env}-{args.config}"
    if safety:
        stages = SAFETY_STAGES if args.command == "safety" else (args.command,)
        run_stage, errors = _safety_stage, (ValueError, FileNotFoundError, RuntimeError)
        cfg = cfg.safety_config()
    else:
        from .export import ParityError
        stages = STAGES if args.command == "world-model" else (args.command,)
        run_stage, errors = _world_model_stage, (ValueError, FileNotFoundError, ParityError)
    t0 = time.perf_counter()
    try:
        for stage in stages:
            run_stage(stage, cfg, run, args)
    except errors as e:
        print(f"lcbc-train {args.command}: error: {e}", file=sys.stderr)
        return 1
    _log(f"lcbc-train {args.command}: done in {time.perf_counter() - t0:.1f}s, outputs in {run}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
