"""Every training loss of the world model, in one place.

* :func:`mae_loss` - masked auto-encoding loss of the ``small`` encoder's
  self-supervised pretraining.
* :func:`latent_consistency_loss` - paper eq. (7), L_pred = ||d(enc(o_{t-H:t}),
  a, p) - enc(o_{t+1})||, as a mean squared error over tokens and dims.
* :func:`proprio_loss` - the next-proprioception error (our documented addition:
  the pendulum's sets depend on theta-dot, which one frame cannot show).
* :func:`world_model_loss` - both, with teacher forcing over the H blocks and a
  ``horizon``-step autoregressive rollout (paper §III-E: context 3, horizon 3).
"""

from __future__ import annotations

import torch

from .dynamics import LatentDynamics, wrap_angle


def mae_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
             foreground: torch.Tensor | None = None, foreground_weight: float = 1.0) -> torch.Tensor:
    """Weighted MSE on the patches in the loss (the hidden ones; every patch for a
    plain auto-encoder).

    pred, target ``[N,T,K]`` (K pixels per patch), mask ``[N,T]`` (1 = in the loss),
    foreground ``[N,T,K]`` bool: pixels that are not background get
    ``foreground_weight`` (frames are mostly background).
    """
    err = (pred - target) ** 2
    w = mask[..., None].expand_as(err)
    if foreground is not None and foreground_weight != 1.0:
        w = w * (1.0 + (foreground_weight - 1.0) * foreground.float())
    return (err * w).sum() / w.sum().clamp_min(1.0)


def latent_consistency_loss(pred: torch.Tensor, target: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Paper eq. (7) as an MSE over every token and dim, divided by ``scale``
    (the mean squared one-step latent change, so that 1.0 is roughly the
    copy-the-last-latent baseline and the optimum does not change)."""
    return ((pred - target) ** 2).mean() / scale


def proprio_loss(pred: torch.Tensor, target: torch.Tensor, scale: torch.Tensor,
                 periodic: bool) -> torch.Tensor:
    """MSE of the next proprioception per dim over ``scale`` (its one-step
    change's spread); angles are compared on the circle."""
    err = pred - target
    if periodic:
        err = wrap_angle(err)
    return ((err / scale) ** 2).mean()


def world_model_loss(model: LatentDynamics, tokens: torch.Tensor, actions: torch.Tensor,
                     proprio: torch.Tensor, horizon: int,
                     proprio_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """Teacher-forced + autoregressive latent consistency on one window batch.

    tokens ``[N,H+K,T,D]``, actions ``[N,H+K,A]`` (slot i: applied at frame i),
    proprio ``[N,H+K,P]`` with K = ``horizon``. Pass 1 reads the true first H
    frames; block i predicts frame i + 1 (teacher forcing, H targets). Passes
    2..K feed back the model's own latest latents and proprio (autoregressive,
    gradients flow through the rollout) and are scored on their last block.
    """
    h = model.history
    scale = (model.token_delta_std ** 2).mean()
    pscale = model.proprio_delta_std
    periodic = model.cfg.proprio_periodic
    nt, npp = model.forward_all(tokens[:, :h], actions[:, :h], proprio[:, :h])
    lat = [latent_consistency_loss(nt, tokens[:, 1:h + 1], scale)]
    prop = [proprio_loss(npp, proprio[:, 1:h + 1], pscale, periodic)]
    hist_z = torch.cat([tokens[:, 1:h], nt[:, -1:]], dim=1)
    hist_p = torch.cat([proprio[:, 1:h], npp[:, -1:]], dim=1)
    for k in range(1, horizon):
        z1, p1 = model(hist_z, actions[:, k:k + h], hist_p)
        lat.append(latent_consistency_loss(z1, tokens[:, h + k], scale))
        prop.append(proprio_loss(p1, proprio[:, h + k], pscale, periodic))
        hist_z = torch.cat([hist_z[:, 1:], z1[:, None]], dim=1)
        hist_p = torch.cat([hist_p[:, 1:], p1[:, None]], dim=1)
    l_lat = torch.stack(lat).mean()
    l_prop = torch.stack(prop).mean()
    total = l_lat + proprio_weight * l_prop
    parts = {"loss": total, "latent": l_lat, "proprio": l_prop, "latent_teacher": lat[0], "latent_last": lat[-1]}
    return total, {k: float(v.detach()) for k, v in parts.items()}


# ---- barrier and policy (paper §III-B/§III-C) ------------------------------------------
#
# * :func:`barrier_loss` - L_barrier: xi1 * max(0, B) on C + xi2 * max(0, -B) on U (with optional margins).
# * :func:`lie_loss` - L_lie with alpha on consecutive trajectory frames, by the later frame's label.
# * :func:`synthesis_loss` - L_syn = max(0, B(d(z, pi(z), p)) - B(z)) on D, through the frozen world model.
# * :func:`policy_loss` - L_pi = ||pi - pi_user||^2 (on the action box scaled to [-1, 1]).
# * :func:`approach_loss` - L_approach (our addition, off by default): B rises along the
#   last steps of trajectories that run into U, and is lower after the action that escapes.
#
# Sums in the paper are means here (the weights absorb the set sizes).


def barrier_loss(b_c: torch.Tensor, b_u: torch.Tensor, xi1: float, xi2: float,
                 margin_c: float = 0.0, margin_u: float = 0.0) -> torch.Tensor:
    """L_barrier: B <= 0 on C and B >= 0 on U as hinges (margins 0 = the paper's form)."""
    return xi1 * torch.relu(b_c + margin_c).mean() + xi2 * torch.relu(margin_u - b_u).mean()


def lie_loss(b_now: torch.Tensor, b_next: torch.Tensor, next_in_c: torch.Tensor, next_in_u: torch.Tensor,
             alpha: float) -> torch.Tensor:
    """L_lie on pairs (z_i, z_{i+1}): max(0, B(z_{i+1}) - alpha B(z_i)) where z_{i+1} is in C,
    max(0, B(z_i) - alpha B(z_{i+1})) where z_{i+1} is in U; mean over all pairs."""
    c = torch.relu(b_next - alpha * b_now) * next_in_c.float()
    u = torch.relu(b_now - alpha * b_next) * next_in_u.float()
    return (c + u).mean()


def synthesis_loss(barrier: torch.nn.Module, policy: torch.nn.Module, dynamics: LatentDynamics,
                   tokens: torch.Tensor, actions: torch.Tensor, proprio: torch.Tensor,
                   margin: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """L_syn on D windows: history tokens ``[N,H,T,D]``, actions ``[N,H,A]`` (slot t: applied at
    frame t; the last slot is replaced by the candidate pi(z_t, p_t)), proprio ``[N,H,P]``.
    Returns (loss, pi(z_t, p_t)); gradients reach B and pi, never d (its parameters are frozen)."""
    z, p = tokens[:, -1], proprio[:, -1]
    a = policy(z, p)
    acts = torch.cat([actions[:, :-1], a[:, None]], dim=1)
    z1, p1 = dynamics(tokens, acts, proprio)
    loss = torch.relu(barrier(z1, p1) - barrier(z, p) + margin).mean()
    return loss, a


def policy_loss(action: torch.Tensor, reference: torch.Tensor, low: torch.Tensor,
                high: torch.Tensor) -> torch.Tensor:
    """L_pi: mean squared distance to the reference action, on the box scaled to [-1, 1]."""
    half = (high - low) / 2
    return (((action - reference) / half) ** 2).mean()


def approach_loss(b_now: torch.Tensor, b_next: torch.Tensor, margin: float) -> torch.Tensor:
    """L_approach on ordered pairs (lower, higher): max(0, B(lower) - B(higher) + margin), mean over
    the pairs. The pairs are (z_i, z_{i+1}) from the last steps before a trajectory's first U frame
    (B rises by ``margin`` per step) and (after the escaping bound action, after the other one)."""
    return torch.relu(b_now - b_next + margin).mean()
