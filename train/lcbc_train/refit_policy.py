"""Stage ``refit-policy`` (stage 5c, our addition; ARCHITECTURE.md "The refitted policy"):
pi fitted anew to the true-state shielded reference, on the bundle's own ONNX encoder.

The barrier stage's pi learns L_pi's target (the shielded reference, ``safety.loss``'s
shield) beside L_syn, with a squared error, on its data pools. Where both turns round
the obstacle escape, that target flips between the two bounds from one state to the
next (the bound on the reference's side, and the reference heads at the goal through
the obstacle), and a squared-error fit outputs their mean: a straight line into U.
From crossing starts heading at the goal that pi entered U from 15 of 150 viable
starts. This stage fits a new, wider pi (:class:`PolicyRefitConfig`) to the same
target, by default as a classifier over action levels whose mode is one of the turns
(:class:`BinnedPolicy`), on many states near the edge (the better of the action box's
bounds, held, clears U by less than ``edge_band``) and of D, then on the states its
own closed loop visits (DAgger rounds; Dubins: crossing starts with uniform headings
and heading at the goal). The target is computed on the true state; pi still reads
frames (encoded by the bundle's encoder) and proprio.

What it leaves out: L_syn (pi is not trained against B here). ``lcbc verify`` judges
the new pi against the bundle's B under the true dynamics, as any pi. The bundle's
run-time margin ε was calibrated before, with a third of its candidate actions from the
earlier pi (ARCHITECTURE.md, "The refitted policy", says what that means).
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .barrier_policy import LatentMLP, Latents, Policy, _reference_targets, policy_rollout
from .bundle import POLICY_IO
from .config import MLPConfig, SafetyConfig
from .data import closed_loop_starts, dubins_heading_starts, dubins_starts, env_dims
from .losses import policy_loss
from .maneuver_values import _draw, _encode, maneuver_actions, require_default_params

FILE = "policy.onnx"


def _onnx_encoder(mon, env: str, size: int):
    def encode(states: np.ndarray) -> Latents:
        tok, pro = _encode(mon, env, np.asarray(states, dtype=np.float64), size)
        return Latents(torch.from_numpy(tok), torch.from_numpy(pro))
    return encode


def round_starts(env: str, n: int, seed: int, heading_tol: float) -> np.ndarray:
    """A round's starts: Dubins, half :func:`dubins_starts` and half
    :func:`dubins_heading_starts`; the pendulum, :func:`closed_loop_starts` (D)."""
    if env != "dubins":
        return closed_loop_starts(env, n, seed)
    half = n // 2
    return np.concatenate([dubins_starts(n - half, seed), dubins_heading_starts(half, seed + 1, heading_tol)])


class BinnedPolicy(LatentMLP):
    """pi(z, p) over a 1-D action box as a classifier: the barrier stage's tanh MLP gives one
    logit per level of ``bins`` evenly spaced levels from low to high, and the action is the
    level of the largest (the mode). Where the shield's target jumps between the two bounds
    from one state to the next (both turns round the obstacle escape, and the reference's
    side flips as the car heads at the goal through it), a squared-error fit outputs their
    mean, a straight line into U; the mode is one of the turns."""

    def __init__(self, cfg: MLPConfig, num_tokens: int, token_dim: int, proprio_dim: int, periodic: bool,
                 low: list[float], high: list[float], bins: int) -> None:
        if len(low) != 1:
            raise ValueError(f"refit-policy: a binned pi needs a 1-D action box, got {len(low)} dims")
        super().__init__(cfg, num_tokens, token_dim, proprio_dim, bins, periodic)
        self.register_buffer("action_low", torch.tensor(low, dtype=torch.float32))
        self.register_buffer("action_high", torch.tensor(high, dtype=torch.float32))
        self.register_buffer("levels", torch.linspace(float(low[0]), float(high[0]), bins))

    def logits(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.net(self.features(tokens, proprio))

    def level_of(self, action: torch.Tensor) -> torch.Tensor:
        """The index of the level nearest each action ``[N, 1]`` (clipped to the box)."""
        k = len(self.levels)
        u = (action[:, 0] - self.action_low[0]) / (self.action_high[0] - self.action_low[0])
        return torch.round(u.clamp(0.0, 1.0) * (k - 1)).long()

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.levels[self.logits(tokens, proprio).argmax(dim=-1)].unsqueeze(-1)


def _loss(policy: nn.Module, tok: torch.Tensor, pro: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    if isinstance(policy, BinnedPolicy):
        return nn.functional.cross_entropy(policy.logits(tok, pro), policy.level_of(target))
    return policy_loss(policy(tok, pro), target, policy.action_low, policy.action_high)


def _fit(policy: nn.Module, tok: torch.Tensor, pro: torch.Tensor, target: torch.Tensor, steps: int, lr: float,
         batch: int, gen: torch.Generator) -> float:
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    policy.train()
    loss = torch.zeros(())
    for _ in range(steps):
        i = torch.randint(0, len(tok), (batch,), generator=gen)
        loss = _loss(policy, tok[i], pro[i], target[i])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    policy.eval()
    return float(loss.detach())


def fit_policy(bundle: Path, manifest: dict, cfg: SafetyConfig, log=print) -> tuple[nn.Module, dict]:
    """The new pi on ``bundle``'s encoder and its metrics (``training.metrics.refit_policy``)."""
    import lcbc
    rc, env = cfg.refit_policy, manifest["env"]["id"]
    if env != cfg.env:
        raise ValueError(f"refit-policy: the bundle's env is {env!r}, the config's {cfg.env!r}")
    require_default_params(manifest, "refit-policy", "the shield's true trajectories")
    t0 = time.perf_counter()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(rc.seed)
    gen = torch.Generator().manual_seed(rc.seed)
    dims = env_dims(env)
    mon = lcbc.Monitor(bundle, maneuver_values=False)
    encode = _onnx_encoder(mon, env, manifest["frame_size"])
    bounds = maneuver_actions(dims["action_low"], dims["action_high"], 2)
    states, _ = _draw(env, rc.states, rc.edge_states, rc.edge_band, bounds, rc.edge_hold_steps, rc.seed + 9000)
    tok, pro = encode(states)
    target = _reference_targets(cfg, states)
    mlp, periodic = MLPConfig(rc.hidden, rc.layers), env == "dubins"
    policy: nn.Module = (
        BinnedPolicy(mlp, tok.shape[1], tok.shape[2], pro.shape[1], periodic, dims["action_low"],
                     dims["action_high"], rc.bins) if rc.output == "bins" else
        Policy(mlp, tok.shape[1], tok.shape[2], pro.shape[1], periodic, dims["action_low"], dims["action_high"],
               cfg.policy_overshoot))
    policy.set_stats(tok, pro)
    log(f"refit-policy: {len(states)} states ({rc.edge_states} near the edge) labelled by the shield and encoded "
        f"in {time.perf_counter() - t0:.0f}s")
    loss = _fit(policy, tok, pro, target, rc.steps, rc.lr, rc.batch, gen)
    log(f"refit-policy: fitted, {rc.steps} steps, loss {loss:.4f}  {time.perf_counter() - t0:.0f}s")
    rounds = []
    for r in range(rc.rounds):
        roll = policy_rollout(cfg, encode, policy, round_starts(env, rc.round_episodes, rc.seed + 5000 + 31 * r,
                                                                  rc.heading_tol), rc.round_steps)
        tok, pro = torch.cat([tok, roll["tokens"]]), torch.cat([pro, roll["proprio"]])
        target = torch.cat([target, _reference_targets(cfg, roll["states"])])
        loss = _fit(policy, tok, pro, target, rc.round_train_steps, rc.round_lr, rc.batch, gen)
        rec = {"round": r + 1, "episodes": rc.round_episodes, "entered_u": int(roll["entered_u"].sum()),
               "reached_goal": int(roll["reached_goal"].sum()), "visited": int(len(roll["states"])),
               "pool": int(len(tok)), "loss": loss, "seconds": time.perf_counter() - t0}
        rounds.append(rec)
        log(f"refit-policy: round {r + 1}/{rc.rounds}: before it, pi's {rc.round_episodes} episodes entered U "
            f"{rec['entered_u']}, reached the goal {rec['reached_goal']}; pool {rec['pool']}, loss {loss:.4f}  "
            f"{rec['seconds']:.0f}s")
    metrics = {"config": rc.to_dict(), "states": int(len(states)), "final_loss": loss, "rounds": rounds,
               "target": {"shield_steps": cfg.loss.shield_steps, "shield_escape_steps": cfg.loss.shield_escape_steps,
                          "shield_stay_in_c": cfg.loss.shield_stay_in_c},
               "seconds": time.perf_counter() - t0}
    return policy, metrics


def refit_policy(bundle: str | Path, out: str | Path, cfg: SafetyConfig, log=print) -> dict:
    """Stage ``refit-policy``: ``bundle`` with the new pi, in ``out`` (a new folder or ``bundle``
    itself; :func:`split.rewrite_bundle`, so a failed fit changes nothing). Returns the new manifest."""
    from .export import _tensor, export_onnx, parity_batch_and_row
    from .split import _export_config, rewrite_bundle

    def change(work: Path, manifest: dict, par: dict) -> tuple[dict, tuple[str, ...]]:
        policy, metrics = fit_policy(work, manifest, cfg, log=log)
        exporter, opset = _export_config(manifest)
        feeds = {k: np.asarray(par["policy"]["inputs"][k]["data"], dtype=np.float32).reshape(
            par["policy"]["inputs"][k]["shape"]) for k in POLICY_IO[0]}
        export_onnx(policy, tuple(torch.from_numpy(v) for v in feeds.values()), work / FILE, POLICY_IO, opset, exporter)
        atol = float(par.get("atol", 1e-5))
        worst, outs = parity_batch_and_row(policy, work / FILE, feeds, POLICY_IO[1], atol)
        par["policy"]["outputs"] = {k: _tensor(v) for k, v in outs.items()}
        metrics["parity_max_abs"] = worst
        man = copy.deepcopy(manifest)
        man.setdefault("training", {}).setdefault("metrics", {})["refit_policy"] = metrics
        return man, (FILE,)

    man = rewrite_bundle(bundle, out, "refit-policy", change)
    m = man["training"]["metrics"]["refit_policy"]
    log(f"refit-policy: {out}: pi {cfg.refit_policy.hidden}x{cfg.refit_policy.layers}, final loss "
        f"{m['final_loss']:.4f}, {m['seconds']:.0f}s")
    return man
