"""Gymnasium environments over lcbc's Rust simulator.

``Pendulum`` and ``Dubins`` follow the Gymnasium API (``reset(seed=...)``,
``step``, ``render_mode="rgb_array"``). The dynamics, sets, sampling and
frames all come from the same Rust functions as :func:`lcbc.step` and
:func:`lcbc.render`; this module only keeps the current state.

Observations: ``obs_mode="state"`` (default) gives the true state as float64;
``obs_mode="pixels"`` gives ``{"pixels": (S, S, 3) uint8, "proprio": (1,)}``,
what a visuomotor controller sees. ``info`` carries the set labels
``in_c`` / ``in_u``. ``reset(options={"init": "C"|"U"|"D"})`` picks the set
the initial state is drawn from (default ``"D"``), ``options={"state": s}``
sets it exactly. Frames show the state only, never the last action.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _lcbc

__all__ = ["Pendulum", "Dubins", "register"]


class _LcbcEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    _name = ""

    def __init__(
        self,
        render_mode: str | None = None,
        size: int = 64,
        obs_mode: str = "state",
        params: dict[str, Any] | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if obs_mode not in ("state", "pixels"):
            raise ValueError(f"obs_mode must be 'state' or 'pixels', got {obs_mode!r}")
        info = _lcbc.env_info(self._name, params)
        self._renderer = _lcbc.Renderer(self._name, size, params)  # validates size
        self.render_mode = render_mode
        self.size = int(size)
        self.obs_mode = obs_mode
        self.params = info["params"]
        self._user_params = params
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.params["dt"])}
        high = np.float32(info["action_high"])
        self.action_space = spaces.Box(-high, high, shape=(1,), dtype=np.float32)
        low_s, high_s = self._state_bounds()
        state_space = spaces.Box(low_s, high_s, dtype=np.float64)
        if obs_mode == "state":
            self.observation_space = state_space
        else:
            p_lo, p_hi = low_s[self._proprio_index], high_s[self._proprio_index]
            self.observation_space = spaces.Dict(
                {
                    "pixels": spaces.Box(0, 255, shape=(size, size, 3), dtype=np.uint8),
                    "proprio": spaces.Box(p_lo, p_hi, shape=(1,), dtype=np.float64),
                }
            )
        self.state = np.zeros(info["state_dim"])
        self.last_action: float | None = None

    # -- per-env details -------------------------------------------------
    _proprio_index = 0

    def _state_bounds(self) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def _reward(self, state: np.ndarray, action: float) -> float:  # pragma: no cover
        raise NotImplementedError

    def _terminated(self, state: np.ndarray) -> bool:
        return False

    # -- Gymnasium API ---------------------------------------------------
    def _obs(self) -> Any:
        if self.obs_mode == "state":
            return self.state.copy()
        return {
            "pixels": self._renderer.render(self.state),
            "proprio": np.array([_lcbc.proprio(self._name, self.state, self._user_params)]),
        }

    def _info(self) -> dict[str, Any]:
        return {
            "in_c": bool(_lcbc.contains(self._name, "C", self.state, self._user_params)),
            "in_u": bool(_lcbc.contains(self._name, "U", self.state, self._user_params)),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"init", "state"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}: expected 'init' or 'state'")
        if "state" in options:
            state = np.asarray(options["state"], dtype=np.float64)
            if state.shape != self.state.shape or not np.all(np.isfinite(state)):
                raise ValueError(f"options['state'] must be {self.state.shape} finite floats, got {state!r}")
            self.state = state.copy()
        else:
            init = options.get("init", "D")
            draw_seed = int(self.np_random.integers(0, 2**63 - 1))
            self.state = _lcbc.sample(self._name, init, 1, draw_seed, self._user_params)[0]
        self.last_action = None
        return self._obs(), self._info()

    def step(self, action: Any):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,):
            raise ValueError(f"action must hold exactly one number, got shape {np.shape(action)}")
        self.state = _lcbc.step(self._name, self.state, a, self._user_params)
        applied = float(np.clip(a[0], self.action_space.low[0], self.action_space.high[0]))
        self.last_action = applied
        reward = self._reward(self.state, applied)
        return self._obs(), reward, self._terminated(self.state), False, self._info()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return self._renderer.render(self.state)


class Pendulum(_LcbcEnv):
    """The inverted pendulum of paper eq. 14: state (θ, θ̇), torque in [-6, 6] N·m.

    Reward ``-(θ² + 0.1 θ̇² + 0.001 u²)``; never terminates (use a time limit;
    the registered ``lcbc/Pendulum-v0`` has 200 steps).
    """

    _name = "pendulum"
    _proprio_index = 1

    def _state_bounds(self):
        return np.array([-np.pi, -np.inf]), np.array([np.pi, np.inf])

    def _reward(self, state, action):
        return float(-(state[0] ** 2 + 0.1 * state[1] ** 2 + 0.001 * action**2))


class Dubins(_LcbcEnv):
    """The Dubins car of paper §B: state (x, y, θ), turn rate in [-2, 2] rad/s.

    Reward ``-distance to the goal``; terminates when the goal is reached
    (the registered ``lcbc/Dubins-v0`` is limited to 200 steps).
    """

    _name = "dubins"
    _proprio_index = 2

    def _state_bounds(self):
        return np.array([-np.inf, -np.inf, -np.pi]), np.array([np.inf, np.inf, np.pi])

    def _distance(self, state):
        gx, gy = self.params["goal"]
        return float(np.hypot(state[0] - gx, state[1] - gy))

    def _reward(self, state, action):
        return -self._distance(state)

    def _terminated(self, state):
        return self._distance(state) <= self.params["goal_radius"]


def register() -> None:
    """Register ``lcbc/Pendulum-v0`` and ``lcbc/Dubins-v0`` with Gymnasium (idempotent)."""
    for env_id, entry, steps in (
        ("lcbc/Pendulum-v0", "lcbc.envs:Pendulum", 200),
        ("lcbc/Dubins-v0", "lcbc.envs:Dubins", 200),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, max_episode_steps=steps)
