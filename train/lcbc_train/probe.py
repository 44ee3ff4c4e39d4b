"""The encoder's resolution probe (ARCHITECTURE.md, "The certificate"): can a barrier
read the state from the encoder at the scale of one step?

A small MLP reads what B reads (the flattened tokens, normalised, and the
proprioception) and is trained to the state features (:func:`data.state_features`)
and, for Dubins, to a reference barrier that is known to certify the car (the two
turning circles, :func:`turning_circle_barrier`). Scored on held-out states:

* RMSE per state quantity, in the state's units;
* the **move test**: each held-out state moved by a fifth of a step along its first
  coordinate (pendulum θ by 0.01 rad, Dubins x by 0.01 m), the probed change against
  the true one (p50 and p90 of the absolute difference);
* Dubins: the reference barrier's probed change under the same move against its true
  change. This is the jitter a barrier read from this encoder has at least, to set
  against the per-step slack (1 - α)·|B|.

The true state labels the probe's data only; the encoder is not changed.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

import lcbc

from .data import encode_frames, module_device, state_features

MOVE = {"pendulum": 0.01, "dubins": 0.01}
"""The move test's step along the first state coordinate (rad, m): a fifth of one
simulation step at the typical speed (pendulum θ̇ ≈ 1 rad/s, Dubins v = 1 m/s; Δt = 0.05 s)."""

DUBINS_U_HALF = 0.7
"""Half the side of Dubins' U square (lcbc-sim's ``sets::dubins::U_HALF``; a test checks
that the two agree through ``lcbc.contains``)."""


def turning_circle_barrier(states: np.ndarray, params: dict) -> np.ndarray:
    """A state-space barrier of the Dubins car: R minus the larger of the distances from
    its two turning circles' centres to U. B <= 0 where one constant full turn keeps the
    car off U forever (lcbc-sim's viability test accepts those states).

    The circles are the simulated ones (:func:`turning_circle_clearances`)."""
    left, right = turning_circle_clearances(states, params)
    return -np.maximum(left, right)


def turning_circle_clearances(states: np.ndarray, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """How far the Dubins car's left (``+max_turn_rate``) and right turning circles pass
    outside U, m: the distance from each centre to U minus the radius (negative where
    holding that turn enters U, or would were U not inside the circle).

    Under explicit Euler a constant turn ``±w`` puts every future position on a circle of
    radius ``R = v·Δt / (2 sin(w·Δt/2))`` (0.5002 m at the defaults) whose centre lies at
    R from the car, square to the heading turned back by half a turn step, ``θ ∓ w·Δt/2``."""
    s = np.asarray(states, dtype=np.float64)
    v, dt, w = params["speed"], params["dt"], params["max_turn_rate"]
    radius = v * dt / (2.0 * np.sin(w * dt / 2.0))
    x, y, th = s[:, 0], s[:, 1], s[:, 2]
    half = w * dt / 2.0

    def to_u(px: np.ndarray, py: np.ndarray) -> np.ndarray:
        return np.hypot(np.maximum(np.abs(px) - DUBINS_U_HALF, 0.0), np.maximum(np.abs(py) - DUBINS_U_HALF, 0.0))

    left = to_u(x - radius * np.sin(th - half), y + radius * np.cos(th - half))
    right = to_u(x + radius * np.sin(th + half), y - radius * np.cos(th + half))
    return left - radius, right - radius


def _targets(env: str, states: np.ndarray) -> np.ndarray:
    f = state_features(env, states).astype(np.float64)
    if env == "dubins":
        f = np.c_[f, turning_circle_barrier(states, lcbc.env_info(env)["params"])]
    return f


def resolution_probe(encoder: nn.Module, env: str, seed: int = 0, states: int = 20000, held_out: int = 3000,
                     steps: int = 3000, moves: int = 1000, log=None) -> dict:
    """The probe's metrics for ``encoder`` on ``env`` (see the module's doc). ``states``
    uniform states of D, of which ``held_out`` score; ``moves`` held-out states for the move
    test; ``steps`` Adam steps of the MLP (batch 256), seeded by ``seed``."""
    if held_out < 1 or states - held_out < 10 or moves < 1:
        raise ValueError(f"probe: need states - held_out >= 10, held_out >= 1 and moves >= 1; got "
                         f"states={states}, held_out={held_out}, moves={moves}")
    gen = torch.Generator().manual_seed(seed)
    s = np.asarray(lcbc.sample(env, "D", states, seed=seed), dtype=np.float64)
    periodic = env == "dubins"
    size = encoder.frame_size
    dev = module_device(encoder)

    def inputs(st: np.ndarray) -> torch.Tensor:
        tok = encode_frames(encoder, lcbc.render(env, st, size), dev).reshape(len(st), -1)
        p = np.asarray(lcbc.proprio(env, st), dtype=np.float32).reshape(len(st), -1)
        p = np.c_[np.sin(p), np.cos(p)] if periodic else p
        return torch.cat([tok, torch.from_numpy(p.astype(np.float32))], dim=1)

    x = inputs(s)
    y = torch.from_numpy(_targets(env, s).astype(np.float32))
    n_tr = states - held_out
    mu, sd = x[:n_tr].mean(0), x[:n_tr].std(0) + 1e-6
    ymu, ysd = y[:n_tr].mean(0), y[:n_tr].std(0) + 1e-6
    xn, yn = (x - mu) / sd, (y - ymu) / ysd
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(x.shape[1], 256), nn.GELU(), nn.Linear(256, 256), nn.GELU(),
                        nn.Linear(256, y.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for step in range(steps):
        if step == (2 * steps) // 3:
            for g in opt.param_groups:
                g["lr"] = 3e-4
        idx = torch.randint(0, n_tr, (256,), generator=gen)
        loss = ((net(xn[idx]) - yn[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        def predict(z: torch.Tensor) -> np.ndarray:
            return (net((z - mu) / sd) * ysd + ymu).numpy().astype(np.float64)

        p, t = predict(x[n_tr:]), s[n_tr:]
        base = t[:moves]
        moved = base.copy()
        moved[:, 0] += MOVE[env]
        d_pred = predict(inputs(moved)) - p[:moves]
    wrap = lambda d: (d + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    rmse = lambda d: float(np.sqrt(np.mean(d ** 2)))  # noqa: E731
    q = lambda d, k: float(np.quantile(np.abs(d), k))  # noqa: E731
    out = {"states": n_tr, "held_out": held_out, "steps": steps, "seed": seed, "inputs": "tokens + proprio",
           "move": {"along": lcbc.env_info(env)["state_names"][0], "by": MOVE[env], "states": moves}}
    if env == "pendulum":
        out["rmse"] = {"theta_rad": rmse(wrap(np.arctan2(p[:, 0], p[:, 1]) - t[:, 0])),
                       "theta_dot": rmse(p[:, 2] - t[:, 1])}
        d_theta = wrap(np.arctan2(p[:moves, 0] + d_pred[:, 0], p[:moves, 1] + d_pred[:, 1])
                       - np.arctan2(p[:moves, 0], p[:moves, 1]))
        err = d_theta - MOVE[env]
    else:
        out["rmse"] = {"x_m": rmse(p[:, 0] - t[:, 0]), "y_m": rmse(p[:, 1] - t[:, 1]),
                       "theta_rad": rmse(wrap(np.arctan2(p[:, 2], p[:, 3]) - t[:, 2])),
                       "turning_circle_barrier": rmse(p[:, 4] - _targets(env, t)[:, 4])}
        err = d_pred[:, 0] - MOVE[env]
        params = lcbc.env_info(env)["params"]
        d_true = turning_circle_barrier(moved, params) - turning_circle_barrier(base, params)
        jit = d_pred[:, 4] - d_true
        out["turning_circle_barrier_move"] = {"true_change_p50": q(d_true, 0.5), "error_p50": q(jit, 0.5),
                                              "error_p90": q(jit, 0.9)}
    out["move"].update({"error_p50": q(err, 0.5), "error_p90": q(err, 0.9)})
    if log is not None:
        log(f"encoder probe (MLP on tokens + proprio, held-out): {out['rmse']}; move test {out['move']}")
    return out
