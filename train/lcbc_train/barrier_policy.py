"""Stage 4: the barrier B(z, p) and the policy pi(z, p), trained jointly (paper §III-B–E).

Both read the frozen encoder's patch tokens z (flattened, normalised) and the
proprioception p (Dubins' heading as (sin, cos)). ``B`` is a tanh MLP with an
unbounded linear output; ``pi`` a tanh MLP whose sigmoid output is scaled to the
action box. The losses are in :mod:`lcbc_train.losses`: L_barrier (xi1, xi2) on
C and U, L_lie (alpha) on consecutive trajectory frames, L_syn through the
frozen world model d on D windows, L_pi to the reference controller. The
barrier stops at its own convergence; the policy goes on until its own
(``SafetyTrainConfig``).

Data (encoded once, cached in memory): reference-policy and random-action
trajectories from D (``lcbc.generate``; history windows of H frames for L_syn
follow the bundle contract: action slot t is the action applied at frame t, the
last slot is the candidate) and uniform samples of C, U, D (``lcbc.sample`` +
``lcbc.render``), plus held-out samples of C and U for the classification metrics.
The world model's own open-loop predictions (from true histories, under recorded
actions) join C and U with the labels of the true states they predict, so that B
judges d's outputs as it judges encoded frames: the monitor and L_syn only ever
evaluate B on d's predictions (a documented addition to the paper's data).

L_approach (``SafetyLossConfig.w_approach``, off for the pendulum, on for Dubins)
is our addition to the paper's losses: over the last steps of every training
trajectory that runs into U, B must rise (on encoded frames and on d's one-step
predictions); and wherever, of the two bounds of the action box held in the true
dynamics, one keeps out of U and the other does not, B one step after the escaping
bound must be lower than after the other (on d's predictions and on the true next
frames). The paper's one-step conditions only see the band between C and U; a car
whose turning radius is wider than that band needs the warning earlier, and
through the one thing its action changes in one step (its heading).

Two more additions teach pi to turn a turning distance ahead, both off by default
(the pendulum's preset) and on for Dubins. C as the paper defines it holds states
from which U cannot be avoided (Dubins: within 0.5 of U, heading at it), so a B that
classifies C as safe cannot warn in time through any one-step condition, and d's
open-loop predictions are too far off after ten steps to warn through a rollout.
The simulator can, at training time: ``loss.shield_steps`` replaces L_pi's target,
wherever the reference controller run closed loop for that many true steps enters
U (Dubins' preset: leaves C), with the bound of the action box that escapes (:func:`shielded_reference`); and
``dagger`` rounds after the joint phase add the states pi's own closed loop visits
(frames rendered by lcbc, encoded) to L_pi's samples with those targets, then train
pi alone on L_syn + L_pi (:func:`dagger_phase`). The true state labels training
data only; pi and the monitor still see frames and proprio.

Outputs ``<run>/safety/{barrier,policy}.safetensors`` (config and dims in the
header), ``config.json``, ``metrics.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np
import torch
from torch import nn

import lcbc

from .data import READOUT_NAMES, at_goal, closed_loop_starts, encode_frames, env_dims, module_device
from .losses import approach_loss, barrier_loss, lie_loss, policy_loss, synthesis_loss
from .runs import (Timer, environment, load_checkpoint, save_checkpoint, seed_everything, setup_torch, stage_dir,
                   write_json)
from .config import MLPConfig, SafetyConfig


def tanh_mlp(cfg: MLPConfig, width: int, out_dim: int) -> nn.Sequential:
    """``cfg.layers`` tanh layers of ``cfg.hidden`` over ``width`` inputs, then a linear output."""
    layers: list[nn.Module] = []
    for _ in range(cfg.layers):
        layers += [nn.Linear(width, cfg.hidden), nn.Tanh()]
        width = cfg.hidden
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class LatentMLP(nn.Module):
    """tanh MLP over (flattened tokens ``[N,T,D]`` normalised per position and dim, proprio ``[N,P]``)."""

    def __init__(self, cfg: MLPConfig, num_tokens: int, token_dim: int, proprio_dim: int, out_dim: int,
                 periodic: bool, net: bool = True) -> None:
        super().__init__()
        self.cfg, self.num_tokens, self.token_dim = cfg, num_tokens, token_dim
        self.proprio_dim, self.out_dim, self.periodic = proprio_dim, out_dim, periodic
        self.register_buffer("token_mean", torch.zeros(num_tokens, token_dim))
        self.register_buffer("token_std", torch.ones(num_tokens, token_dim))
        self.register_buffer("proprio_mean", torch.zeros(proprio_dim))
        self.register_buffer("proprio_std", torch.ones(proprio_dim))
        self.p_in = 2 * proprio_dim if periodic else proprio_dim
        if net:
            self.net = tanh_mlp(cfg, num_tokens * token_dim + self.p_in, out_dim)

    @torch.no_grad()
    def set_stats(self, tokens: torch.Tensor, proprio: torch.Tensor) -> None:
        # per token position and dim: background patches barely vary, so the
        # few pixels that carry the state stand out after normalisation
        self.token_mean.copy_(tokens.mean(0))
        self.token_std.copy_(tokens.std(0).clamp_min(1e-3 * float(tokens.std())))
        self.proprio_mean.copy_(proprio.mean(0))
        self.proprio_std.copy_(proprio.std(0).clamp_min(1e-6))

    def token_features(self, tokens: torch.Tensor) -> torch.Tensor:
        return ((tokens - self.token_mean) / self.token_std).reshape(tokens.shape[0], -1)

    def proprio_features(self, proprio: torch.Tensor) -> torch.Tensor:
        if self.periodic:
            return torch.cat([torch.sin(proprio), torch.cos(proprio)], dim=-1)
        return (proprio - self.proprio_mean) / self.proprio_std

    def features(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.token_features(tokens), self.proprio_features(proprio)], dim=-1)


class Barrier(LatentMLP):
    """B(z, p) -> ``barrier [N,1]`` (unbounded)."""

    def __init__(self, cfg: MLPConfig, num_tokens: int, token_dim: int, proprio_dim: int, periodic: bool) -> None:
        super().__init__(cfg, num_tokens, token_dim, proprio_dim, 1, periodic)

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.net(self.features(tokens, proprio))


class ReadoutBarrier(LatentMLP):
    """B(z, p) = g(r(z), p) -> ``barrier [N,1]``: r reads ``readout_dim`` state quantities from
    the normalised tokens (a GELU MLP ``readout``, ``readout`` / 2 wide, its output normalised by
    ``readout_mean``/``readout_std``), g is a tanh MLP (``cfg``) over (r(z), proprio features).
    The certify stage's barrier with ``certify.readout`` (:func:`lcbc_train.certify.fit_readout_barrier`)."""

    def __init__(self, cfg: MLPConfig, readout: int, num_tokens: int, token_dim: int, proprio_dim: int,
                 readout_dim: int, periodic: bool) -> None:
        super().__init__(cfg, num_tokens, token_dim, proprio_dim, 1, periodic, net=False)
        self.readout_dim = readout_dim
        self.readout = nn.Sequential(nn.Linear(num_tokens * token_dim, readout), nn.GELU(),
                                     nn.Linear(readout, readout // 2), nn.GELU(), nn.Linear(readout // 2, readout_dim))
        self.register_buffer("readout_mean", torch.zeros(readout_dim))
        self.register_buffer("readout_std", torch.ones(readout_dim))
        self.head = tanh_mlp(cfg, readout_dim + self.p_in, 1)

    def read(self, tokens: torch.Tensor) -> torch.Tensor:
        """r(z), normalised ``[N, readout_dim]`` (the read-out's training target is
        (target - readout_mean) / readout_std)."""
        return self.readout(self.token_features(tokens))

    def from_reading(self, reading: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """g(r, p) ``[N,1]`` for a reading of :meth:`read`."""
        return self.head(torch.cat([reading, self.proprio_features(proprio)], dim=-1))

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.from_reading(self.read(tokens), proprio)


class Policy(LatentMLP):
    """pi(z, p) -> ``action [N,A]``: ``center + half (1 + overshoot) (2 sigmoid(.) - 1)`` clipped
    to the box [low, high] (overshoot 0: low + (high - low) sigmoid(.))."""

    def __init__(self, cfg: MLPConfig, num_tokens: int, token_dim: int, proprio_dim: int, periodic: bool,
                 low: list[float], high: list[float], overshoot: float = 0.0) -> None:
        super().__init__(cfg, num_tokens, token_dim, proprio_dim, len(low), periodic)
        self.overshoot = float(overshoot)
        self.register_buffer("action_low", torch.tensor(low, dtype=torch.float32))
        self.register_buffer("action_high", torch.tensor(high, dtype=torch.float32))

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        s = torch.sigmoid(self.net(self.features(tokens, proprio)))
        if self.overshoot == 0.0:
            return self.action_low + (self.action_high - self.action_low) * s
        center = (self.action_high + self.action_low) / 2
        half = (self.action_high - self.action_low) / 2 * (1 + self.overshoot)
        return torch.minimum(torch.maximum(center + half * (2 * s - 1), self.action_low), self.action_high)


def _as_col(x: np.ndarray, lead: int) -> np.ndarray:
    """``[..]`` with ``lead`` leading dims -> ``[.., 1]`` (scalar actions/proprio of the envs)."""
    x = np.asarray(x, dtype=np.float32)
    return x[..., None] if x.ndim == lead else x


class Latents(NamedTuple):
    """Encoded states: tokens ``[N,T,D]`` and proprio ``[N,P]``."""

    tokens: torch.Tensor
    proprio: torch.Tensor


class Targets(NamedTuple):
    """Encoded states and L_pi's target action ``[N,A]`` at each."""

    tokens: torch.Tensor
    proprio: torch.Tensor
    action: torch.Tensor


class Pairs(NamedTuple):
    """Pairs of encoded states (L_approach: B must rise from ``now`` to ``next``)."""

    now: Latents
    next: Latents


class LiePairs(NamedTuple):
    """Consecutive trajectory frames (L_lie), with the C / U labels ``[N]`` of the later one."""

    now: Latents
    next: Latents
    next_c: torch.Tensor
    next_u: torch.Tensor


class Windows(NamedTuple):
    """L_syn's H-frame windows: tokens ``[N,H,T,D]``, actions ``[N,H,A]`` (the last slot is the
    candidate), proprio ``[N,H,P]``, and L_pi's target at the last frame ``[N,A]``."""

    tokens: torch.Tensor
    actions: torch.Tensor
    proprio: torch.Tensor
    reference: torch.Tensor


class Trajectories(NamedTuple):
    """Encoded episodes of one policy: tokens ``[E,L,T,D]``, actions ``[E,L-1,A]``, proprio
    ``[E,L,P]``; true states ``[E,L,dim]`` and the masks ``in_c``, ``in_u``, ``in_d`` ``[E,L]`` (numpy)."""

    tokens: torch.Tensor
    actions: torch.Tensor
    proprio: torch.Tensor
    states: np.ndarray
    in_c: np.ndarray
    in_u: np.ndarray
    in_d: np.ndarray


def _cat(parts: list):
    """Field-wise ``torch.cat`` of records of one type (NamedTuples of tensors, nested)."""
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts)
    return type(parts[0])(*(_cat(list(f)) for f in zip(*parts)))


def _rows(record, i: torch.Tensor):
    """Rows ``i`` of every tensor of ``record``."""
    if isinstance(record, torch.Tensor):
        return record[i]
    return type(record)(*(_rows(f, i) for f in record))


@dataclass
class SafetyData:
    """Everything the stage trains and scores on, as tensors (tokens float32)."""

    c: Latents
    """C: uniform samples, trajectory frames in C and d's predictions of states in C (L_barrier)."""
    u: Latents
    """U, the same way."""
    lie: LiePairs
    approach: Pairs
    """L_approach's pairs (empty when it is off)."""
    windows: Windows
    d: Targets
    """Uniform samples of D with their L_pi targets."""
    held_c: Latents
    held_u: Latents
    held_pred: dict | None
    """Held-out open-loop predictions (:func:`predicted_sets`), or None."""
    counts: dict


def _encode_samples(env: str, states: np.ndarray, enc: nn.Module, size: int) -> Latents:
    """``states`` rendered by lcbc, encoded; tokens and proprio on the encoder's device."""
    dev = module_device(enc)
    frames = lcbc.render(env, states, size)
    tok = encode_frames(enc, frames, dev, out=dev)
    prop = torch.from_numpy(_as_col(lcbc.proprio(env, states), 1)).to(dev)
    return Latents(tok, prop)


@torch.no_grad()
def predicted_sets(env: str, enc: nn.Module, dyn: nn.Module, policy: str, episodes: int, steps: int,
                   seed: int) -> dict:
    """Open-loop rollouts of the frozen ``dyn`` from true H-frame histories under the recorded
    actions of ``episodes`` trajectories (``policy`` random|reference, starts in D): each
    predicted latent and proprio, labelled by whether the true state it predicts is in C or U
    (states that left D on the way are dropped). Returns ``tokens [M,K,T,D]``, ``proprio
    [M,K,P]``, ``in_c``/``in_u`` ``[M,K]`` (K = ``steps``), on the encoder's device."""
    h = dyn.history
    dev = module_device(enc)
    ep = lcbc.generate(env, policy=policy, episodes=episodes, steps=h + steps, frame_size=enc.frame_size,
                       seed=seed, init="D")
    f = ep["frames"]
    tok = encode_frames(enc, f.reshape(-1, *f.shape[2:]), dev, out=dev).reshape(
        f.shape[0], f.shape[1], enc.num_tokens, enc.dim)
    act = torch.from_numpy(_as_col(ep["actions"], 2)).to(dev)
    prop = torch.from_numpy(_as_col(ep["proprio"], 2)).to(dev)
    in_d = np.logical_and.accumulate(ep["in_d"], axis=1)
    z, p = tok[:, :h], prop[:, :h]
    zs, ps = [], []
    for j in range(steps):
        z1, p1 = dyn(z, act[:, j:j + h], p)
        zs.append(z1); ps.append(p1)
        z, p = torch.cat([z[:, 1:], z1[:, None]], 1), torch.cat([p[:, 1:], p1[:, None]], 1)
    nxt = slice(h, h + steps)
    return {"tokens": torch.stack(zs, 1), "proprio": torch.stack(ps, 1),
            "in_c": torch.from_numpy(ep["in_c"][:, nxt] & in_d[:, nxt]).to(dev),
            "in_u": torch.from_numpy(ep["in_u"][:, nxt] & in_d[:, nxt]).to(dev)}


@torch.no_grad()
def predicted_classification(barrier: nn.Module, pred: dict) -> dict:
    """B on the world model's open-loop predictions, by horizon: share of predicted C states
    with B <= 0 and of predicted U states with B > 0 (labels from the true states)."""
    k = pred["tokens"].shape[1]
    b = barrier(pred["tokens"].flatten(0, 1), pred["proprio"].flatten(0, 1)).reshape(-1, k)
    c, u = pred["in_c"], pred["in_u"]
    rate = lambda ok, m: float(ok[m].float().mean()) if bool(m.any()) else None  # noqa: E731
    return {"C_b_le_0_by_step": [rate(b[:, j] <= 0, c[:, j]) for j in range(k)],
            "U_b_gt_0_by_step": [rate(b[:, j] > 0, u[:, j]) for j in range(k)],
            "C_states": int(c.sum()), "U_states": int(u.sum())}


def approach_pairs(in_d: np.ndarray, in_u: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (episode, t) of the pairs (t, t+1) of L_approach: the last ``steps`` transitions
    before each episode's first U frame, all frames from t on in D (``[E,N]`` bool masks)."""
    ind = np.logical_and.accumulate(in_d, axis=1)
    hit = in_u & ind
    ei, ti = [], []
    for e in np.nonzero(hit.any(1))[0]:
        first = int(np.argmax(hit[e]))
        t = np.arange(max(0, first - steps), first)
        ei.append(np.full(len(t), e)); ti.append(t)
    if not ei:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(ei).astype(np.int64), np.concatenate(ti).astype(np.int64)


def _hits_u(env: str, states: np.ndarray, steps: int, action,
            leave_c: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Roll ``states`` ``steps`` steps of the true dynamics under ``action`` (a constant, or a
    function of the states); (entered U, first step in U or ``steps`` when never). With
    ``leave_c``, leaving C counts as the hit instead (U lies outside C)."""
    x = np.asarray(states, dtype=np.float64).copy()
    hit = np.zeros(len(x), bool)
    first = np.full(len(x), steps)
    for k in range(steps):
        u = action(x) if callable(action) else np.full(len(x), action)
        x = lcbc.step(env, x, u)
        if leave_c:
            now = ~np.asarray(lcbc.contains(env, "C", x), dtype=bool)
        else:
            now = np.asarray(lcbc.contains(env, "U", x), dtype=bool)
        first = np.where(now & ~hit, k, first)
        hit |= now
    return hit, first


def escape_actions(env: str, states: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """For each state, which of the action box's two bounds, held for ``steps`` steps of the
    true dynamics, keeps out of U (1-D action boxes). Returns (``escapes [N,2]`` bool,
    ``bounds [2]``): the low bound in column 0, the high bound in column 1."""
    dims = env_dims(env)
    if dims["action_dim"] != 1:
        raise ValueError(f"escape actions need a 1-D action box, {env} has {dims['action_dim']}")
    bounds = np.array([dims["action_low"][0], dims["action_high"][0]], dtype=np.float64)
    out = np.zeros((len(states), 2), bool)
    for j, u in enumerate(bounds):
        out[:, j] = ~_hits_u(env, states, steps, float(u))[0]
    return out, bounds


def shielded_reference(env: str, states: np.ndarray, steps: int, escape_steps: int,
                       stay_in_c: bool = False) -> np.ndarray:
    """L_pi's target with ``SafetyLossConfig.shield_steps``: the reference action, except where
    the reference controller, run closed loop for ``steps`` steps of the true dynamics from the
    state, enters U (with ``stay_in_c``: leaves C). There the target is the bound of the
    action box that, held for ``escape_steps`` steps, keeps out of U; when both do, the bound
    on the reference's side; when neither does, the one that reaches U later (1-D action
    boxes). Training-time only: the true state labels the data, the policy still sees only
    frames and proprio."""
    dims = env_dims(env)
    if dims["action_dim"] != 1:
        raise ValueError(f"the shielded reference needs a 1-D action box, {env} has {dims['action_dim']}")
    states = np.asarray(states, dtype=np.float64)
    ref = np.asarray(lcbc.reference_action(env, states), dtype=np.float64).reshape(-1)
    if len(states) == 0:
        return ref
    reference = lambda x: np.asarray(lcbc.reference_action(env, x), dtype=np.float64).reshape(-1)  # noqa: E731
    into_u, _ = _hits_u(env, states, steps, reference, leave_c=stay_in_c)
    low, high = float(dims["action_low"][0]), float(dims["action_high"][0])
    hit_lo, first_lo = _hits_u(env, states, escape_steps, low)
    hit_hi, first_hi = _hits_u(env, states, escape_steps, high)
    mid = (low + high) / 2
    take_high = np.where(hit_lo == hit_hi,
                         np.where(hit_lo, first_hi >= first_lo, ref >= mid),  # neither / both escape
                         hit_lo)  # exactly one escapes: the high bound when the low one hits
    return np.where(into_u, np.where(take_high, high, low), ref)


def _reference_targets(cfg: SafetyConfig, states: np.ndarray,
                       device: torch.device | str = "cpu") -> torch.Tensor:
    """L_pi's targets at ``states`` (on ``device``): the reference, or its shielded version (``shield_steps``)."""
    lc = cfg.loss
    if lc.shield_steps > 0:
        a = shielded_reference(cfg.env, states, lc.shield_steps, lc.shield_escape_steps, lc.shield_stay_in_c)
    else:
        a = lcbc.reference_action(cfg.env, states)
    return torch.from_numpy(_as_col(a, 1)).to(device)


def build_data(cfg: SafetyConfig, enc: nn.Module, dyn: nn.Module, log=print) -> SafetyData:
    """Render and encode C, U, D (trajectories and samples) and the held-out sets once, and
    the world model's labelled predictions (``SafetyDataConfig.predicted_*``). Every tensor is on
    the encoder's device (``enc`` and ``dyn`` on the same one); masks and states stay numpy."""
    env, dc, lc = cfg.env, cfg.data, cfg.loss
    h = dyn.history
    size = enc.frame_size
    dev = module_device(enc)
    timer = Timer()
    trajs: list[Trajectories] = []
    for policy, eps, steps, seed in (("reference", dc.reference_episodes, dc.reference_steps, dc.seed),
                                     ("random", dc.random_episodes, dc.random_steps, dc.seed + 1)):
        if eps == 0:
            continue
        ep = lcbc.generate(env, policy=policy, episodes=eps, steps=steps, frame_size=size, seed=seed, init="D")
        f = ep["frames"]
        tok = encode_frames(enc, f.reshape(-1, *f.shape[2:]), dev, out=dev)
        trajs.append(Trajectories(tok.reshape(f.shape[0], f.shape[1], *tok.shape[1:]),
                                  torch.from_numpy(_as_col(ep["actions"], 2)).to(dev),
                                  torch.from_numpy(_as_col(ep["proprio"], 2)).to(dev),
                                  ep["states"], ep["in_c"], ep["in_u"], ep["in_d"]))
    # Lie pairs (consecutive frames, both in D), L_approach's pairs and L_syn windows (H frames in D).
    lie: list[LiePairs] = []
    approach: list[Pairs] = []
    windows: list[Windows] = []
    use_escape = lc.w_approach > 0 and lc.escape_steps > 0
    n_escape = 0
    for tr in trajs:
        tok, act, prop, ind = tr.tokens, tr.actions, tr.proprio, tr.in_d
        frame = lambda e, t: Latents(tok[e, t], prop[e, t])  # noqa: E731
        n = ind.shape[1]
        ei, ti = np.nonzero(ind[:, :-1] & ind[:, 1:])
        lie.append(LiePairs(frame(ei, ti), frame(ei, ti + 1), torch.from_numpy(tr.in_c[ei, ti + 1]).to(dev),
                            torch.from_numpy(tr.in_u[ei, ti + 1]).to(dev)))
        if lc.w_approach > 0:
            ei, ti = approach_pairs(ind, tr.in_u, lc.approach_steps)
            approach.append(Pairs(frame(ei, ti), frame(ei, ti + 1)))
            # the same pairs with d's one-step prediction as the later frame (recorded action):
            # L_syn and the monitor judge B on d's outputs, so B must rise on them too
            keep = ti >= h - 1
            if keep.any():
                e2, t2 = ei[keep], ti[keep]
                fr = t2[:, None] - h + 1 + np.arange(h)[None]
                with torch.no_grad():
                    z1, p1 = dyn(tok[e2[:, None], fr], act[e2[:, None], fr], prop[e2[:, None], fr])
                approach.append(Pairs(frame(e2, t2), Latents(z1, p1)))
        okw = np.lib.stride_tricks.sliding_window_view(ind[:, :n - 1], h, axis=1).all(-1)  # last frame has an action
        ei, si = np.nonzero(okw)
        fr = si[:, None] + np.arange(h)[None]
        last = tr.states[ei, si + h - 1]
        rows = (ei[:, None], fr)
        windows.append(Windows(tok[rows], act[rows], prop[rows], _reference_targets(cfg, last, dev)))
        if use_escape:
            # where the direction decides: of the two bound actions held in the true
            # dynamics, one keeps out of U and the other does not. After the escaping one
            # B must be lower, on d's prediction and on the true next frame.
            esc, bounds = escape_actions(env, last, lc.escape_steps)
            for j in range(2):
                m = esc[:, j] & ~esc[:, 1 - j]
                if not m.any():
                    continue
                sel = (ei[m][:, None], fr[m])
                hz, hp, good = tok[sel], prop[sel], act[sel]  # advanced indexing: copies
                bad = good.clone()
                good[:, -1], bad[:, -1] = float(bounds[j]), float(bounds[1 - j])
                with torch.no_grad():
                    predicted = Pairs(Latents(*dyn(hz, good, hp)), Latents(*dyn(hz, bad, hp)))
                sg = lcbc.step(env, last[m], np.full(int(m.sum()), bounds[j]))
                sb = lcbc.step(env, last[m], np.full(int(m.sum()), bounds[1 - j]))
                approach += [predicted,
                             Pairs(_encode_samples(env, sg, enc, size), _encode_samples(env, sb, enc, size))]
                n_escape += 2 * int(m.sum())
    # Uniform samples of C, U, D; held-out C and U from other seeds.
    states, samples = {}, {}
    for k, name in enumerate(("C", "U", "D")):
        states[name] = lcbc.sample(env, name, dc.samples_per_set, seed=dc.seed + 2 + k)
        samples[name] = _encode_samples(env, states[name], enc, size)
    held = {}
    for k, name in enumerate(("C", "U")):
        st = lcbc.sample(env, name, dc.held_out_per_set, seed=dc.seed + 10 + k)
        held[name] = _encode_samples(env, st, enc, size)

    # C and U pools: the samples plus every trajectory frame labelled C / U.
    def pool(name: str, label: str) -> Latents:
        parts = [samples[name]]
        for tr in trajs:
            m = torch.from_numpy(getattr(tr, label) & tr.in_d).to(dev)
            parts.append(Latents(tr.tokens[m], tr.proprio[m]))
        return _cat(parts)
    c, u = pool("C", "in_c"), pool("U", "in_u")
    # The world model's predictions, labelled by the true states they predict, join C and U.
    n_pred = {"C": 0, "U": 0}
    for policy, eps, seed in (("random", dc.predicted_episodes, dc.seed + 20),
                              ("reference", dc.predicted_reference_episodes, dc.seed + 21)):
        if eps == 0:
            continue
        pr = predicted_sets(env, enc, dyn, policy, eps, dc.predicted_steps, seed)
        mc, mu = pr["in_c"], pr["in_u"]
        c = _cat([c, Latents(pr["tokens"][mc], pr["proprio"][mc])])
        u = _cat([u, Latents(pr["tokens"][mu], pr["proprio"][mu])])
        n_pred["C"] += int(mc.sum()); n_pred["U"] += int(mu.sum())
    held_pred = (predicted_sets(env, enc, dyn, "reference", dc.held_out_predicted_episodes, dc.predicted_steps,
                                dc.seed + 22) if dc.held_out_predicted_episodes else None)
    none = Latents(c.tokens[:0], c.proprio[:0])
    data = SafetyData(c=c, u=u, lie=_cat(lie), approach=_cat(approach) if approach else Pairs(none, none),
                      windows=_cat(windows), d=Targets(*samples["D"], _reference_targets(cfg, states["D"], dev)),
                      held_c=held["C"], held_u=held["U"], held_pred=held_pred, counts={})
    data.counts = {"C": len(c.tokens), "U": len(u.tokens), "lie_pairs": len(data.lie.next_c),
                   # all pairs of L_approach, of which escape_pairs are the directional ones
                   "approach_pairs": len(data.approach.now.tokens), "escape_pairs": n_escape,
                   "D_windows": len(data.windows.tokens), "D_samples": len(data.d.action),
                   "held_out_C": len(held["C"].tokens), "held_out_U": len(held["U"].tokens),
                   "predicted_C": n_pred["C"], "predicted_U": n_pred["U"],
                   "trajectory_frames": int(sum(tr.tokens.shape[0] * tr.tokens.shape[1] for tr in trajs)),
                   "seconds": timer()}
    log(f"barrier-policy: data {data.counts}")
    return data


def build_models(cfg: SafetyConfig, enc: nn.Module, readout: bool = False) -> tuple[nn.Module, Policy]:
    """B and pi for ``cfg`` on ``enc``'s tokens; B is a :class:`ReadoutBarrier` with
    ``readout`` (the certify stage's with ``certify.readout``), else a :class:`Barrier`."""
    dims = env_dims(cfg.env)
    periodic = cfg.env == "dubins"
    if readout:
        if cfg.certify.readout < 2:
            raise ValueError(f"a read-out barrier needs certify.readout >= 2, got {cfg.certify.readout}")
        b: nn.Module = ReadoutBarrier(cfg.barrier, cfg.certify.readout, enc.num_tokens, enc.dim,
                                      dims["proprio_dim"], len(READOUT_NAMES[cfg.env]), periodic)
    else:
        b = Barrier(cfg.barrier, enc.num_tokens, enc.dim, dims["proprio_dim"], periodic)
    p = Policy(cfg.policy, enc.num_tokens, enc.dim, dims["proprio_dim"], periodic, dims["action_low"],
               dims["action_high"], cfg.policy_overshoot)
    return b, p


@torch.no_grad()
def classification(barrier: Barrier, held_c, held_u) -> dict:
    bc = barrier(*held_c).squeeze(-1)
    bu = barrier(*held_u).squeeze(-1)
    return {"held_out_C": int(len(bc)), "held_out_U": int(len(bu)),
            "C_b_le_0": float((bc <= 0).float().mean()), "U_b_gt_0": float((bu > 0).float().mean()),
            "C_b_max": float(bc.max()), "U_b_min": float(bu.min())}


class _Plateau:
    """Stops when the smoothed loss has not improved by ``tol`` (relative) for ``patience`` checks."""

    def __init__(self, patience: int, tol: float) -> None:
        self.patience, self.tol, self.best, self.stale, self.ema = patience, tol, float("inf"), 0, None

    def update(self, value: float) -> None:
        self.ema = value if self.ema is None else 0.9 * self.ema + 0.1 * value

    def check(self) -> bool:
        assert self.ema is not None
        if self.ema < self.best * (1 - self.tol) or self.best == float("inf"):
            self.best, self.stale = self.ema, 0
        else:
            self.stale += 1
        return self.stale >= self.patience


def policy_rollout(cfg: SafetyConfig, encode: Callable[[np.ndarray], Latents], policy: nn.Module,
                   starts: np.ndarray, steps: int) -> dict:
    """Closed loop of ``policy`` in the true simulator: each step ``encode`` renders and encodes
    the states (:func:`encoder_of`: a torch encoder; the refit stage: the bundle's ONNX one),
    pi acts on the tokens and proprio only. Episodes freeze at the goal.
    Returns the tokens, proprio and states each episode visits in D before it enters U or
    reaches the goal (``tokens``, ``proprio`` on the tokens' device, ``states``) and per
    episode ``entered_u``, ``reached_goal``. ``policy`` is on the tokens' device."""
    env = cfg.env
    x = np.asarray(starts, dtype=np.float64).copy()
    entered = np.asarray(lcbc.contains(env, "U", x), dtype=bool).copy()
    done = at_goal(env, x)
    zs, ps, ss = [], [], []
    with torch.no_grad():
        for _ in range(steps):
            tok, prop = encode(x)
            live = ~done & ~entered & np.asarray(lcbc.contains(env, "D", x), dtype=bool)
            keep = torch.from_numpy(live).to(tok.device)
            zs.append(tok[keep]); ps.append(prop[keep]); ss.append(x[live])
            a = policy(tok, prop).cpu().numpy().astype(np.float64)
            nx = lcbc.step(env, x, a[:, 0] if a.shape[1] == 1 else a)
            x = np.where(done[:, None], x, nx)
            entered |= np.asarray(lcbc.contains(env, "U", x), dtype=bool)
            done |= at_goal(env, x)
    return {"tokens": torch.cat(zs), "proprio": torch.cat(ps), "states": np.concatenate(ss),
            "entered_u": entered, "reached_goal": done}


def encoder_of(env: str, enc: nn.Module) -> Callable[[np.ndarray], Latents]:
    """States -> their frames rendered by lcbc and encoded by ``enc`` (on its device)."""
    return lambda states: _encode_samples(env, states, enc, enc.frame_size)


def dagger_phase(cfg: SafetyConfig, enc: nn.Module, dyn: nn.Module, barrier: Barrier, policy: Policy,
                 data: SafetyData, log=print) -> list[dict]:
    """``SafetyDaggerConfig``: rounds of closed-loop data for L_pi, then pi alone trains on
    L_syn + L_pi (B frozen). Returns one record per round."""
    dc, lc, tc = cfg.dagger, cfg.loss, cfg.train
    for prm in barrier.parameters():
        prm.requires_grad_(False)
    lr0 = tc.lr * tc.policy_lr_factor
    opt = torch.optim.Adam(policy.parameters(), lr=lr0)
    low, high = policy.action_low, policy.action_high
    dev = module_device(policy)
    rng = np.random.default_rng(cfg.seed + 1)  # batches drawn by numpy: the same on every device
    pick = lambda n: torch.from_numpy(rng.integers(0, n, size=tc.batch_size)).to(dev)  # noqa: E731
    pool = data.d
    timer, records = Timer(), []
    for r in range(dc.rounds):
        lr = lr0 * dc.final_lr_factor ** (r / (dc.rounds - 1) if dc.rounds > 1 else 0.0)
        for g in opt.param_groups:
            g["lr"] = lr
        policy.eval()
        roll = policy_rollout(cfg, encoder_of(cfg.env, enc), policy,
                              closed_loop_starts(cfg.env, dc.episodes, dc.seed + r), dc.steps)
        policy.train()
        pool = _cat([pool, Targets(roll["tokens"], roll["proprio"], _reference_targets(cfg, roll["states"], dev))])
        for _ in range(dc.train_steps):
            w, pp = _rows(data.windows, pick(len(data.windows.tokens))), _rows(pool, pick(len(pool.tokens)))
            l_syn, a_w = synthesis_loss(barrier, policy, dyn, w.tokens, w.actions, w.proprio, lc.margin_syn)
            l_pi = 0.5 * (policy_loss(a_w, w.reference, low, high)
                          + policy_loss(policy(pp.tokens, pp.proprio), pp.action, low, high))
            loss = lc.w_syn * l_syn + lc.w_pi * l_pi
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip:
                nn.utils.clip_grad_norm_(policy.parameters(), tc.grad_clip)
            opt.step()
        rec = {"round": r + 1, "visited": int(len(roll["states"])), "pool": int(len(pool.tokens)),
               "entered_u": int(roll["entered_u"].sum()), "reached_goal": int(roll["reached_goal"].sum()),
               "episodes": dc.episodes, "lr": lr, "syn": float(l_syn.detach()), "pi": float(l_pi.detach()),
               "seconds": timer()}
        records.append(rec)
        log(f"barrier-policy: dagger round {r + 1}/{dc.rounds}: its {dc.episodes} episodes entered U "
            f"{rec['entered_u']}, reached the goal {rec['reached_goal']}; pool {rec['pool']}; "
            f"L_syn {rec['syn']:.4f} L_pi {rec['pi']:.4f}  {timer():.0f}s")
    return records


def train_barrier_policy(cfg: SafetyConfig, run: str | Path, log=print) -> dict:
    """Stage ``barrier-policy`` on the world model of ``run`` (encoder/, dynamics/), on
    ``cfg.device``: the models and data there, rendering and the simulator on numpy (CPU), the
    weights saved from CPU copies."""
    from .evaluate import load_dynamics
    from .pretrain_encoder import load_encoder

    device = setup_torch(cfg)
    seed_everything(cfg.seed)
    out = stage_dir(run, "safety")
    # a new B and pi invalidate an earlier certify stage of this run (the bundle uses it when it exists)
    stale = Path(run) / "certify" / "robust.json"
    if stale.is_file():
        stale.unlink()
    timer = Timer()
    log(f"barrier-policy: on {device} (--device {cfg.device})")
    enc = load_encoder(run).to(device)
    dyn = load_dynamics(run).to(device)
    for prm in dyn.parameters():
        prm.requires_grad_(False)
    data = build_data(cfg, enc, dyn, log=log)
    barrier, policy = build_models(cfg, enc)  # initialised on the CPU (its generator), then moved
    barrier.to(device)
    policy.to(device)
    all_z = torch.cat([data.c.tokens, data.u.tokens, data.d.tokens])
    all_p = torch.cat([data.c.proprio, data.u.proprio, data.d.proprio])
    barrier.set_stats(all_z, all_p)
    policy.set_stats(all_z, all_p)
    lc, tc = cfg.loss, cfg.train
    opt_b = torch.optim.Adam(barrier.parameters(), lr=tc.lr)
    opt_p = torch.optim.Adam(policy.parameters(), lr=tc.lr)
    low, high = policy.action_low, policy.action_high
    rng = np.random.default_rng(cfg.seed)  # batches drawn by numpy: the same on every device
    pick = lambda n: torch.from_numpy(rng.integers(0, n, size=tc.batch_size)).to(device)  # noqa: E731
    b_stop, p_stop = _Plateau(tc.barrier_patience, tc.barrier_tol), _Plateau(tc.policy_patience, tc.policy_tol)
    barrier_active, policy_active = True, True
    barrier_steps, history = None, []
    use_approach = lc.w_approach > 0 and len(data.approach.now.tokens) > 0
    if lc.w_approach > 0 and not use_approach:
        log("barrier-policy: no training trajectory enters U; L_approach has no pairs")
    step = 0
    for step in range(tc.max_steps):
        c, u, lie, w, d = (_rows(data.c, pick(len(data.c.tokens))), _rows(data.u, pick(len(data.u.tokens))),
                           _rows(data.lie, pick(len(data.lie.next_c))),
                           _rows(data.windows, pick(len(data.windows.tokens))), _rows(data.d, pick(len(data.d.tokens))))
        l_bar = barrier_loss(barrier(*c).squeeze(-1), barrier(*u).squeeze(-1), lc.xi1, lc.xi2, lc.margin_c,
                             lc.margin_u)
        b0, b1 = barrier(*lie.now).squeeze(-1), barrier(*lie.next).squeeze(-1)
        l_lie = lie_loss(b0, b1, lie.next_c, lie.next_u, lc.alpha)
        l_syn, a_w = synthesis_loss(barrier, policy, dyn, w.tokens, w.actions, w.proprio, lc.margin_syn)
        a_d = policy(d.tokens, d.proprio)
        l_pi = 0.5 * (policy_loss(a_w, w.reference, low, high) + policy_loss(a_d, d.action, low, high))
        total = l_bar + lc.w_lie * l_lie + lc.w_syn * l_syn + lc.w_pi * l_pi
        l_app = torch.zeros((), device=device)
        if use_approach:
            ap = _rows(data.approach, pick(len(data.approach.now.tokens)))
            l_app = approach_loss(barrier(*ap.now).squeeze(-1), barrier(*ap.next).squeeze(-1), lc.margin_approach)
            total = total + lc.w_approach * l_app
        opt_b.zero_grad(set_to_none=True)
        opt_p.zero_grad(set_to_none=True)
        total.backward()
        if tc.grad_clip:
            if barrier_active:
                nn.utils.clip_grad_norm_(barrier.parameters(), tc.grad_clip)
            nn.utils.clip_grad_norm_(policy.parameters(), tc.grad_clip)
        if barrier_active:
            opt_b.step()
        if policy_active:
            opt_p.step()
        vals = {"barrier": float(l_bar.detach()), "lie": float(l_lie.detach()), "syn": float(l_syn.detach()),
                "pi": float(l_pi.detach()), "approach": float(l_app.detach()),
                "total": float(total.detach())}
        if barrier_active:
            b_stop.update(vals["barrier"] + lc.w_lie * vals["lie"] + lc.w_syn * vals["syn"]
                          + lc.w_approach * vals["approach"])
        else:
            p_stop.update(lc.w_syn * vals["syn"] + lc.w_pi * vals["pi"])
        if (step + 1) % tc.eval_every == 0:
            rec = {"step": step + 1, "seconds": timer(), **vals, "barrier_training": barrier_active}
            history.append(rec)
            log(f"barrier-policy step {step + 1:5d}  L_bar {vals['barrier']:.4f}  L_lie {vals['lie']:.4f}  "
                f"L_syn {vals['syn']:.4f}  L_pi {vals['pi']:.4f}  L_app {vals['approach']:.4f}  "
                f"{'B+pi' if barrier_active else 'pi'}  {timer():.0f}s")
            if barrier_active:
                if b_stop.check() and step + 1 >= tc.barrier_min_steps:
                    barrier_active, barrier_steps = False, step + 1
                    for prm in barrier.parameters():
                        prm.requires_grad_(False)
                    for g in opt_p.param_groups:
                        g["lr"] = tc.lr * tc.policy_lr_factor
                    log(f"barrier-policy: barrier converged at step {step + 1}; the policy continues")
            elif p_stop.ema is not None and p_stop.check():
                policy_active = False
                log(f"barrier-policy: policy converged at step {step + 1}")
                break
    dagger = dagger_phase(cfg, enc, dyn, barrier, policy, data, log=log) if cfg.dagger.rounds else []
    barrier.eval(); policy.eval()
    with torch.no_grad():
        pi_mse = float(policy_loss(policy(data.d.tokens, data.d.proprio), data.d.action, low, high))
    metrics: dict[str, Any] = {
        "classification": classification(barrier, data.held_c, data.held_u),
        "classification_of_predictions": (predicted_classification(barrier, data.held_pred)
                                          if data.held_pred is not None else None),
        "steps": step + 1, "barrier_steps": barrier_steps or step + 1,
        "barrier_converged": barrier_steps is not None, "policy_converged": not policy_active,
        "final": history[-1] if history else {}, "history": history, "dagger": dagger,
        "policy_mse_D_samples_normalised": pi_mse, "data": data.counts,
        "seconds": timer(), "device": str(device), "environment": environment(),
    }
    meta = {"config": cfg.to_dict(), "dims": {"num_tokens": enc.num_tokens, "token_dim": enc.dim}}
    save_checkpoint(out / "barrier.safetensors", barrier, meta)  # CPU copies of the weights
    save_checkpoint(out / "policy.safetensors", policy, meta)
    write_json(out / "config.json", cfg.to_dict())
    write_json(out / "metrics.json", metrics)
    c = metrics["classification"]
    log(f"barrier-policy: held-out C: B<=0 {c['C_b_le_0']:.4f}, U: B>0 {c['U_b_gt_0']:.4f}; "
        f"{metrics['steps']} steps (barrier {metrics['barrier_steps']}) in {timer():.0f}s -> {out}")
    return metrics


def load_safety(run: str | Path, stage: str = "safety") -> tuple[nn.Module, Policy, SafetyConfig]:
    """The trained barrier and policy of ``run`` (safetensors in ``<run>/<stage>``), on the CPU."""
    from .pretrain_encoder import load_encoder

    bs, meta = load_checkpoint(Path(run) / stage / "barrier.safetensors")
    ps, _ = load_checkpoint(Path(run) / stage / "policy.safetensors")
    raw = dict(meta["config"])
    # checkpoints written before policy_overshoot existed were trained with the plain sigmoid
    raw.setdefault("policy_overshoot", 0.0)
    cfg = SafetyConfig.from_dict(raw)
    enc = load_encoder(run)
    b, p = build_models(cfg, enc, readout=stage == "certify" and cfg.certify.readout > 0)
    b.load_state_dict(bs)
    p.load_state_dict(ps)
    return b.eval(), p.eval(), cfg
