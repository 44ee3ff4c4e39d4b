"""Data from the ``lcbc`` wheel (the one simulator and renderer, in Rust).

* :func:`pretrain_frames` - frames for the encoder's self-supervised pretraining.
* :func:`encode_episodes` - random-action episodes, rendered and encoded by the
  frozen encoder chunk by chunk (224-px frames never all sit in memory), split
  by episode into training and held-out parts.
* :class:`WindowSampler` - random windows of H + horizon frames for training.
* :func:`closed_loop_starts`, :func:`at_goal` - starts and goal test of the closed
  loops (the barrier stage's DAgger rounds and the bundle's evaluation).

Indexing: frame t of an episode comes with the action applied at t (episodes
have steps + 1 frames and steps actions) and the proprioception at t.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

import lcbc

from .config import DataConfig


def env_dims(env: str) -> dict:
    info = lcbc.env_info(env)
    a = info["action_dim"]
    low = info["action_low"]
    high = info["action_high"]
    low = [float(low)] * a if np.isscalar(low) else [float(v) for v in low]
    high = [float(high)] * a if np.isscalar(high) else [float(v) for v in high]
    return {"action_dim": a, "proprio_dim": info["proprio_dim"], "action_low": low,
            "action_high": high, "params": info["params"]}


def segment_hits_disc(p0: np.ndarray, p1: np.ndarray, radius: float) -> np.ndarray:
    """Whether each segment p0[i] -> p1 meets the disc of ``radius`` at the origin."""
    d = p1[None, :] - p0
    t = np.clip(-(p0 * d).sum(1) / (d * d).sum(1), 0.0, 1.0)
    closest = p0 + t[:, None] * d
    return np.hypot(closest[:, 0], closest[:, 1]) <= radius


def dubins_starts(n: int, seed: int) -> np.ndarray:
    """``n`` states of C whose straight segment to the goal crosses the obstacle disc."""
    p = lcbc.env_info("dubins")["params"]
    goal = np.asarray(p["goal"], dtype=np.float64)
    out, k = [], 0
    while sum(len(o) for o in out) < n:
        s = lcbc.sample("dubins", "C", 4 * n, seed=seed + k)
        out.append(s[segment_hits_disc(s[:, :2], goal, p["obstacle_radius"])])
        k += 1
    return np.concatenate(out)[:n]


def dubins_heading_starts(n: int, seed: int, tol: float) -> np.ndarray:
    """``n`` states of C whose straight segment to the goal crosses the obstacle disc, heading
    at the goal within ``tol`` radians (uniform): :func:`dubins_starts` turned, kept in C."""
    goal = np.asarray(lcbc.env_info("dubins")["params"]["goal"], dtype=np.float64)
    rng = np.random.default_rng(seed)
    out, k = [], 0
    while sum(len(o) for o in out) < n:
        s = dubins_starts(2 * n, seed + 7919 * k)
        s[:, 2] = np.arctan2(goal[1] - s[:, 1], goal[0] - s[:, 0]) + rng.uniform(-tol, tol, len(s))
        out.append(s[np.asarray(lcbc.contains("dubins", "C", s), dtype=bool)])
        k += 1
    return np.concatenate(out)[:n]


def at_goal(env: str, states: np.ndarray) -> np.ndarray:
    """Whether each state ``[N, dim]`` is at the env's goal (Dubins; the pendulum has
    none): the simulator's own test."""
    return np.asarray(lcbc._lcbc._at_goal(env, np.asarray(states, np.float64).reshape(len(states), -1)), bool)


def closed_loop_starts(env: str, n: int, seed: int) -> np.ndarray:
    """The closed-loop evaluation's kind of start: pendulum D, Dubins :func:`dubins_starts`."""
    return lcbc.sample(env, "D", n, seed=seed) if env == "pendulum" else dubins_starts(n, seed)


def _as3(x: np.ndarray) -> np.ndarray:
    return x[..., None] if x.ndim == 2 else x


def pretrain_frames(cfg: DataConfig, with_states: bool = False):
    """All frames of ``cfg``'s random-action episodes, ``uint8 [M,S,S,3]`` (and, with
    ``with_states``, their true states ``[M, dim]``)."""
    out, states = [], []
    for chunk in lcbc.EpisodeStream(cfg.env, policy="random", episodes=cfg.episodes, steps=cfg.steps,
                                    frame_size=cfg.frame_size, seed=cfg.seed, chunk=cfg.chunk):
        f = chunk["frames"]
        out.append(f.reshape(-1, *f.shape[2:]))
        states.append(chunk["states"].reshape(-1, chunk["states"].shape[-1]))
    frames = np.concatenate(out)
    return (frames, np.concatenate(states)) if with_states else frames


def state_features(env: str, states: np.ndarray) -> np.ndarray:
    """What a frame shows of the state, as smooth features: pendulum (sin θ, cos θ, θ̇),
    Dubins (x, y, sin θ, cos θ); ``float32 [M, F]``."""
    x = np.asarray(states, dtype=np.float64)
    if env == "pendulum":
        f = np.stack([np.sin(x[:, 0]), np.cos(x[:, 0]), x[:, 1]], axis=1)
    else:
        f = np.stack([x[:, 0], x[:, 1], np.sin(x[:, 2]), np.cos(x[:, 2])], axis=1)
    return f.astype(np.float32)


READOUT_NAMES = {"dubins": ("x_m", "y_m"), "pendulum": ("sin_theta", "cos_theta")}
"""The quantities of :func:`readout_targets`, per env."""


def readout_targets(env: str, states: np.ndarray) -> np.ndarray:
    """What a frame shows of the state and proprio does not carry: Dubins (x, y) (proprio is
    the heading), pendulum (sin θ, cos θ) (proprio is θ̇); ``float32 [M, K]``."""
    f = state_features(env, states)
    return f[:, :2]


def linear_probe(train_tokens: np.ndarray, train_states: np.ndarray, test_tokens: np.ndarray,
                 test_states: np.ndarray, env: str,
                 ridges: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)) -> dict:
    """The encoder probe: ridge regression from the flattened tokens to the state
    features (:func:`state_features`), its ridge chosen on a fifth of the training set,
    refitted on all of it and scored on the test set; RMSE per state quantity in the
    state's units (positions in m, angles in rad through atan2, rates in rad/s). Only
    states in D count (outside it a Dubins frame shows an empty arena)."""
    keep_a = np.asarray(lcbc.contains(env, "D", np.asarray(train_states, dtype=np.float64)), dtype=bool)
    keep_b = np.asarray(lcbc.contains(env, "D", np.asarray(test_states, dtype=np.float64)), dtype=bool)
    train_tokens, train_states = np.asarray(train_tokens)[keep_a], np.asarray(train_states)[keep_a]
    test_tokens, test_states = np.asarray(test_tokens)[keep_b], np.asarray(test_states)[keep_b]
    if len(train_tokens) < 10 or len(test_tokens) < 1:
        return {"n_train": int(len(train_tokens)), "n_test": int(len(test_tokens)), "skipped": "too few states in D"}
    a = np.asarray(train_tokens, dtype=np.float64).reshape(len(train_tokens), -1)
    b = np.asarray(test_tokens, dtype=np.float64).reshape(len(test_tokens), -1)
    mu, sd = a.mean(0), a.std(0) + 1e-6
    a, b = (a - mu) / sd, (b - mu) / sd
    a = np.hstack([a, np.ones((len(a), 1))])
    b = np.hstack([b, np.ones((len(b), 1))])
    y = state_features(env, train_states).astype(np.float64)

    def fit(x, t, lam):
        return np.linalg.solve(x.T @ x + lam * len(x) * np.eye(x.shape[1]), x.T @ t)

    cut = len(a) * 4 // 5
    err = [float(((a[cut:] @ fit(a[:cut], y[:cut], lam) - y[cut:]) ** 2).mean()) for lam in ridges]
    lam = ridges[int(np.argmin(err))]
    p = b @ fit(a, y, lam)
    t = np.asarray(test_states, dtype=np.float64)
    wrap = lambda d: (d + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    rmse = lambda d: float(np.sqrt(np.mean(d ** 2)))  # noqa: E731
    out = {"ridge": lam, "n_train": int(len(a)), "n_test": int(len(b))}
    if env == "pendulum":
        return {**out, "theta_rad": rmse(wrap(np.arctan2(p[:, 0], p[:, 1]) - t[:, 0])),
                "theta_dot": rmse(p[:, 2] - t[:, 1])}
    return {**out, "x_m": rmse(p[:, 0] - t[:, 0]), "y_m": rmse(p[:, 1] - t[:, 1]),
            "theta_rad": rmse(wrap(np.arctan2(p[:, 2], p[:, 3]) - t[:, 2]))}


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of ``module``'s first parameter or buffer (the CPU when it has none)."""
    for prm in module.parameters():
        return prm.device
    for buf in module.buffers():
        return buf.device
    return torch.device("cpu")


@torch.no_grad()
def encode_frames(encoder: torch.nn.Module, frames: np.ndarray, device: torch.device,
                  batch: int = 512, dtype: torch.dtype = torch.float32,
                  out: torch.device | str = "cpu") -> torch.Tensor:
    """Frames ``uint8 [M,S,S,3]`` -> tokens ``[M,T,D]``, encoded on ``device`` (the encoder's),
    returned on ``out`` (default the CPU)."""
    toks = []
    for i in range(0, len(frames), batch):
        x = torch.from_numpy(np.ascontiguousarray(frames[i:i + batch])).to(device)
        toks.append(encoder(x).to(out, dtype))
    return torch.cat(toks)


@dataclass
class LatentEpisodes:
    """Encoded episodes: tokens ``[E,L,T,D]``, actions ``[E,L-1,A]``,
    proprio ``[E,L,P]``, states ``[E,L,d]`` (float64, for analysis), in_d
    ``[E,L]`` (state in the domain D)."""

    tokens: torch.Tensor
    actions: torch.Tensor
    proprio: torch.Tensor
    states: np.ndarray
    in_d: np.ndarray

    def __len__(self) -> int:
        return self.tokens.shape[0]

    def subset(self, sl: slice) -> "LatentEpisodes":
        return LatentEpisodes(self.tokens[sl], self.actions[sl], self.proprio[sl], self.states[sl],
                              self.in_d[sl])


def encode_episodes(cfg: DataConfig, encoder: torch.nn.Module, device: torch.device,
                    dtype: torch.dtype = torch.float32, start: int = 0,
                    stop: int | None = None) -> LatentEpisodes:
    """Episodes [start, stop) of ``cfg``, rendered and encoded."""
    stop = cfg.episodes if stop is None else stop
    toks, acts, props, states, in_d = [], [], [], [], []
    for lo in range(start, stop, cfg.chunk):
        hi = min(stop, lo + cfg.chunk)
        ep = lcbc.generate(cfg.env, policy="random", episodes=cfg.episodes, steps=cfg.steps,
                           frame_size=cfg.frame_size, seed=cfg.seed, start=lo, stop=hi)
        f = ep["frames"]
        z = encode_frames(encoder, f.reshape(-1, *f.shape[2:]), device, dtype=dtype)
        toks.append(z.reshape(f.shape[0], f.shape[1], *z.shape[1:]))
        acts.append(torch.from_numpy(_as3(ep["actions"]).astype(np.float32)))
        props.append(torch.from_numpy(_as3(ep["proprio"]).astype(np.float32)))
        states.append(ep["states"])
        in_d.append(ep["in_d"])
    return LatentEpisodes(torch.cat(toks), torch.cat(acts), torch.cat(props), np.concatenate(states),
                          np.concatenate(in_d))


def split(cfg: DataConfig, eps: LatentEpisodes) -> tuple[LatentEpisodes, LatentEpisodes]:
    """(training, held-out): the last ``cfg.val_episodes()`` episodes are held out."""
    n = len(eps) - cfg.val_episodes()
    return eps.subset(slice(0, n)), eps.subset(slice(n, None))


def wrap_np(x: torch.Tensor) -> torch.Tensor:
    return torch.remainder(x + np.pi, 2 * np.pi) - np.pi


def statistics(train: LatentEpisodes, periodic: bool) -> dict[str, torch.Tensor]:
    """Normalisation buffers of the dynamics, from the training episodes only."""
    z = train.tokens.float()
    d = z[:, 1:] - z[:, :-1]
    p = train.proprio.double()
    dp = p[:, 1:] - p[:, :-1]
    if periodic:
        dp = wrap_np(dp)
    dims = tuple(range(z.ndim - 1))
    pdims = tuple(range(p.ndim - 1))
    eps = 1e-6
    return {
        "token_mean": z.mean(dim=dims),
        "token_std": z.std(dim=dims).clamp_min(eps),
        "token_delta_std": d.std(dim=dims).clamp_min(eps),
        "proprio_mean": p.mean(dim=pdims).float(),
        "proprio_std": p.std(dim=pdims).clamp_min(eps).float(),
        "proprio_delta_std": dp.std(dim=pdims).clamp_min(eps).float(),
    }


class WindowSampler:
    """Windows of ``length`` consecutive frames (with the actions between them);
    with ``windows="in_d"`` only those whose every frame is in D."""

    def __init__(self, eps: LatentEpisodes, length: int, seed: int, windows: str = "all") -> None:
        e, frames = eps.tokens.shape[:2]
        if frames < length:
            raise ValueError(f"episodes have {frames} frames, a window needs {length}")
        self.eps, self.length = eps, length
        self.starts_per_episode = frames - length + 1
        if windows == "in_d":
            ok = np.lib.stride_tricks.sliding_window_view(eps.in_d, length, axis=1).all(axis=-1)
            self.valid = np.flatnonzero(ok.reshape(-1))
        else:
            self.valid = np.arange(e * self.starts_per_episode)
        self.total = e * self.starts_per_episode
        self.count = len(self.valid)
        if self.count == 0:
            raise ValueError(f"no window of {length} frames lies in D (DataConfig.windows={windows!r})")
        self.rng = np.random.default_rng(seed)

    def index(self, pos: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Windows number ``pos`` (0 <= pos < count) of the valid ones."""
        idx = self.valid[pos]
        e = torch.from_numpy(idx // self.starts_per_episode)
        s = torch.from_numpy(idx % self.starts_per_episode)
        off = torch.arange(self.length)
        fr = s[:, None] + off[None, :]
        tokens = self.eps.tokens[e[:, None], fr].float()
        proprio = self.eps.proprio[e[:, None], fr]
        act_fr = (s[:, None] + off[None, :-1])
        actions = self.eps.actions[e[:, None], act_fr]
        # pad the last frame's (unused) action slot so every tensor has `length` frames
        actions = torch.cat([actions, torch.zeros_like(actions[:, :1])], dim=1)
        return tokens, actions, proprio

    def sample(self, batch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.index(self.rng.integers(0, self.count, size=batch))

    def fixed(self, n: int, seed: int = 12345) -> np.ndarray:
        """A fixed set of (at most ``n``) window indices, for evaluation."""
        if n >= self.count:
            return np.arange(self.count)
        return np.sort(np.random.default_rng(seed).choice(self.count, size=n, replace=False))
