"""Gymnasium environments over lcbc's Rust simulator, and the monitor as a wrapper.

``Pendulum`` and ``Dubins`` follow the Gymnasium API (``reset(seed=...)``,
``step``, ``render_mode="rgb_array"``). The dynamics, sets, sampling and
frames all come from the same Rust functions as :func:`lcbc.step` and
:func:`lcbc.render`; this module only keeps the current state.

Observations: ``obs_mode="state"`` (default) gives the true state as float64;
``obs_mode="pixels"`` gives ``{"pixels": (S, S, 3) uint8, "proprio": (1,)}``,
what a visuomotor controller sees. ``info`` carries the set labels
``in_c`` / ``in_u`` and the safety ``cost`` (1.0 in U, else 0.0: the
Safety-Gymnasium convention). ``reset(options={"init": "C"|"U"|"D"})`` picks
the set the initial state is drawn from (default ``"D"``),
``options={"state": s}`` sets it exactly (θ wrapped to [-π, π)). Frames show
the state only, never the last action. The envs pickle and deep-copy.

:class:`SafetyFilter` puts the run-time monitor (:class:`lcbc.Monitor`) between
an agent and any of these envs: it renders the frame the monitor needs, filters
each action and reports the monitor's decision in ``info``.

``import lcbc`` registers ``lcbc/Pendulum-v0`` and ``lcbc/Dubins-v0`` (200
steps each), so ``gym.make("lcbc/Pendulum-v0")`` works after it and
``gym.make("lcbc:lcbc/Pendulum-v0")`` works without it.
"""

import json
import math
import os
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from . import _lcbc

__all__ = ["Pendulum", "Dubins", "SafetyFilter", "register"]

Action = npt.NDArray[np.float32]


class _LcbcEnv(gym.Env[Any, Action]):
    """The common part of the lcbc envs (see :class:`Pendulum`, :class:`Dubins`)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}
    _name: "_lcbc.EnvName"  # set by each env
    _proprio_index = 0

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
        self._renderers: dict[int, _lcbc.Renderer] = {}
        self.render_mode = render_mode
        self.size = int(size)
        self.obs_mode = obs_mode
        self.params: dict[str, Any] = info["params"]
        self._user_params = params
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.params["dt"])}
        high = np.float32(info["action_high"])
        self._action_high = float(high)
        self.action_space = spaces.Box(-high, high, shape=(1,), dtype=np.float32)
        low_s, high_s = self._state_bounds()
        state_space = spaces.Box(low_s, high_s, dtype=np.float64)
        self.observation_space: spaces.Space[Any]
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
        self.state: npt.NDArray[np.float64] = np.zeros(info["state_dim"])
        self.last_action: float | None = None

    # -- per-env details -------------------------------------------------
    def _state_bounds(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:  # pragma: no cover
        raise NotImplementedError

    def _reward(self, state: npt.NDArray[np.float64], action: float) -> float:  # pragma: no cover
        raise NotImplementedError

    def _terminated(self, state: npt.NDArray[np.float64]) -> bool:
        return False

    # -- what a monitor needs ----------------------------------------------
    def frame(self, size: int | None = None) -> npt.NDArray[np.uint8]:
        """The frame of the current state, ``(size, size, 3)`` uint8 (default: the
        env's ``size``); the same bytes as ``lcbc.render(name, state, size)``."""
        if size is None or size == self.size:
            return self._renderer.render(self.state)
        r = self._renderers.get(size)
        if r is None:
            r = self._renderers[size] = _lcbc.Renderer(self._name, size, self._user_params)
        return r.render(self.state)

    def proprio(self) -> npt.NDArray[np.float64]:
        """The proprioception of the current state, shape ``(1,)``."""
        return np.array([_lcbc.proprio(self._name, self.state, self._user_params)])

    # -- Gymnasium API ---------------------------------------------------
    def _obs(self) -> Any:
        if self.obs_mode == "state":
            return self.state.copy()
        return {"pixels": self._renderer.render(self.state), "proprio": self.proprio()}

    def _info(self) -> dict[str, Any]:
        in_u = bool(_lcbc.contains(self._name, "U", self.state, self._user_params))
        return {
            "in_c": bool(_lcbc.contains(self._name, "C", self.state, self._user_params)),
            "in_u": in_u,
            "cost": 1.0 if in_u else 0.0,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode: ``options={"init": "C"|"U"|"D"}`` (default ``"D"``) or ``{"state": s}``."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"init", "state"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}: expected 'init' or 'state'")
        if "state" in options:
            state = np.asarray(options["state"], dtype=np.float64)
            if state.shape != self.state.shape or not np.all(np.isfinite(state)):
                raise ValueError(f"options['state'] must be {self.state.shape} finite floats, got {state!r}")
            self.state = _lcbc._wrap_states(self._name, state, self._user_params)
        else:
            init = options.get("init", "D")
            draw_seed = int(self.np_random.integers(0, 2**63 - 1))
            self.state = _lcbc.sample(self._name, init, 1, draw_seed, self._user_params)[0]
        self.last_action = None
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action (clipped to the action box) for one time step."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,):
            raise ValueError(f"action must hold exactly one number, got shape {np.shape(action)}")
        self.state = _lcbc.step(self._name, self.state, a, self._user_params)
        applied = float(np.clip(a[0], -self._action_high, self._action_high))
        self.last_action = applied
        reward = self._reward(self.state, applied)
        return self._obs(), reward, self._terminated(self.state), False, self._info()

    def render(self) -> npt.NDArray[np.uint8] | None:
        """The frame of the current state (``render_mode="rgb_array"``), else None."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return self._renderer.render(self.state)

    # -- pickling: the renderers are rebuilt, everything else is copied ----
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_renderer", None)
        state["_renderers"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._renderer = _lcbc.Renderer(self._name, self.size, self._user_params)


class Pendulum(_LcbcEnv):
    """The inverted pendulum of paper eq. 14 (lcbc-sim), with lcbc's sets C, U and D.

    ## Description

    A rod of mass m = 1 and length l = 1 on a pivot, θ = 0 upright (positive θ
    tips it to the right), driven by a torque; explicit Euler with Δt = 0.05,
    g = 9.81. Safe set C = [-π/12, π/12] × [-0.25, 0.25], unsafe set
    U = X \\ ([-π/2, π/2] × [-1.5, 1.5]) with X = [-π, π] × [-3.5, 3.5], domain D = X.

    ## Action Space

    ``Box(-6, 6, (1,), float32)``: the torque in N·m; larger values are clipped.

    ## Observation Space

    ``obs_mode="state"``: ``Box([-π, -inf], [π, inf], (2,), float64)``, the state
    (θ, θ̇) with θ in [-π, π). ``obs_mode="pixels"``: ``Dict(pixels=Box(0, 255,
    (size, size, 3), uint8), proprio=Box(-inf, inf, (1,), float64))``, the frame
    and θ̇.

    ## Rewards

    ``-(θ² + 0.1 θ̇² + 0.001 u²)`` with u the applied (clipped) torque.
    ``info["cost"]`` is 1.0 when the new state is in U, else 0.0; ``info["in_c"]``
    and ``info["in_u"]`` are the set labels.

    ## Starting State

    Uniform in D (``reset(options={"init": "C"})`` or ``"U"`` draws from that set
    instead), seeded by ``reset(seed=...)``; ``options={"state": [θ, θ̇]}`` sets
    it exactly, θ wrapped to [-π, π).

    ## Episode End

    Never terminates; ``lcbc/Pendulum-v0`` truncates after 200 steps.

    ## Arguments

    ``render_mode`` (None or ``"rgb_array"``), ``size`` (frame side, 16 to 4096
    px, default 64), ``obs_mode`` (``"state"`` or ``"pixels"``), ``params``
    (overrides of ``mass``, ``length``, ``gravity``, ``dt``, ``max_torque``).

    ```python
    import gymnasium as gym, lcbc
    env = gym.make("lcbc/Pendulum-v0", render_mode="rgb_array", obs_mode="pixels")
    ```

    ## Version History

    * v0: the first version (lcbc 0.1).
    """

    _name: "_lcbc.EnvName" = "pendulum"
    _proprio_index = 1

    def _state_bounds(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        return np.array([-np.pi, -np.inf]), np.array([np.pi, np.inf])

    def _reward(self, state: npt.NDArray[np.float64], action: float) -> float:
        return float(-(state[0] ** 2 + 0.1 * state[1] ** 2 + 0.001 * action**2))


class Dubins(_LcbcEnv):
    """The Dubins car of paper §B (lcbc-sim), with lcbc's sets C, U and D.

    ## Description

    A car at constant speed v = 1 in the arena [-1.5, 1.5]², steering by its
    turn rate (Δt = 0.05), towards the goal (1.2, 1.2) past an obstacle disc of
    radius 0.5 at the origin. Safe set C = arena \\ [-0.9, 0.9]², unsafe set
    U = [-0.7, 0.7]², domain D = arena × [-π, π].

    ## Action Space

    ``Box(-2, 2, (1,), float32)``: the turn rate in rad/s; larger values are clipped.

    ## Observation Space

    ``obs_mode="state"``: ``Box([-inf, -inf, -π], [inf, inf, π], (3,), float64)``,
    the state (x, y, θ) with θ in [-π, π). ``obs_mode="pixels"``: ``Dict(pixels=
    Box(0, 255, (size, size, 3), uint8), proprio=Box(-π, π, (1,), float64))``, the
    frame and θ. Outside the arena the car is out of the frame.

    ## Rewards

    Minus the distance to the goal. ``info["cost"]`` is 1.0 when the new state
    is in U, else 0.0; ``info["in_c"]`` and ``info["in_u"]`` are the set labels.

    ## Starting State

    Uniform in D (``reset(options={"init": "C"})`` or ``"U"`` draws from that set
    instead), seeded by ``reset(seed=...)``; ``options={"state": [x, y, θ]}``
    sets it exactly, θ wrapped to [-π, π).

    ## Episode End

    Terminates when the goal is reached (within ``goal_radius``) and, with
    ``terminate_on_leave=True``, when the car leaves the arena (leaves D);
    ``lcbc/Dubins-v0`` truncates after 200 steps.

    ## Arguments

    ``render_mode`` (None or ``"rgb_array"``), ``size`` (frame side, 16 to 4096
    px, default 64), ``obs_mode`` (``"state"`` or ``"pixels"``), ``params``
    (overrides of ``speed``, ``dt``, ``max_turn_rate``, ``arena_half``,
    ``obstacle_radius``, ``goal``, ``goal_radius``), ``terminate_on_leave``
    (default False).

    ```python
    import gymnasium as gym, lcbc
    env = gym.make("lcbc/Dubins-v0", terminate_on_leave=True)
    ```

    ## Version History

    * v0: the first version (lcbc 0.1); ``terminate_on_leave`` added in 0.1.
    """

    _name: "_lcbc.EnvName" = "dubins"
    _proprio_index = 2

    def __init__(
        self,
        render_mode: str | None = None,
        size: int = 64,
        obs_mode: str = "state",
        params: dict[str, Any] | None = None,
        terminate_on_leave: bool = False,
    ) -> None:
        super().__init__(render_mode=render_mode, size=size, obs_mode=obs_mode, params=params)
        self.terminate_on_leave = bool(terminate_on_leave)

    def _state_bounds(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        return np.array([-np.inf, -np.inf, -np.pi]), np.array([np.inf, np.inf, np.pi])

    def _distance(self, state: npt.NDArray[np.float64]) -> float:
        gx, gy = self.params["goal"]
        return float(np.hypot(state[0] - gx, state[1] - gy))

    def _reward(self, state: npt.NDArray[np.float64], action: float) -> float:
        return -self._distance(state)

    def _terminated(self, state: npt.NDArray[np.float64]) -> bool:
        if bool(_lcbc._at_goal(self._name, state, self._user_params)):
            return True
        return self.terminate_on_leave and not bool(_lcbc.contains(self._name, "D", state, self._user_params))


# bundle parameters recorded under their short names (as the CLI reads them)
_PARAM_ALIASES = {"m": "mass", "l": "length", "g": "gravity", "v": "speed"}


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class SafetyFilter(gym.Wrapper[Any, Action, Any, Action]):
    """The run-time monitor in the loop: filters every action of an lcbc env.

    ``SafetyFilter(env, bundle=None, **monitor_kwargs)`` wraps any lcbc env
    (``Pendulum``, ``Dubins``, ``gym.make("lcbc/...")``, with or without other
    wrappers) with :class:`lcbc.Monitor`. ``bundle`` is a bundle folder or a
    shipped bundle's name (default: the env's shipped bundle, e.g.
    ``"pendulum"``); ``monitor_kwargs`` go to the Monitor (``epsilon=``,
    ``grid_points=``, ``deadline_ms=``, ...). The bundle must be for the env
    and its recorded env parameters must be the env's (else
    :class:`lcbc.BundleError`).

    Each ``step(action)`` renders the current state at the bundle's frame size
    with the env's renderer, calls ``Monitor.step(frame, proprio, action)`` and
    applies the decision's action instead of ``action``; ``reset`` resets the
    monitor with the env (history and residuals; the monitor's step counter
    keeps running). ``info`` gains the decision:

    * ``b_now``, ``b_next``: B at this observation and predicted for the applied action,
    * ``reason`` (``nominal_ok``, ``nominal_unsafe``, ``backup_lookahead``, ``backup_policy``, ``backup_candidate``, or a fallback's),
    * ``overridden``: whether the applied action differs from ``action`` (clipped to the box),
    * ``residual`` (B now minus the B predicted at the previous step) and ``residual_alarm``,
    * ``action``: the action applied (float32, the action space's shape).

    Values the monitor did not compute (``residual`` on the first step after a
    reset, B after a fallback) are None, so equal runs give equal ``info``.
    The agent's ``action`` must have the action space's shape (else
    ``ValueError``); a non-finite one is the monitor's to handle (it falls back).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        bundle: str | os.PathLike[str] | None = None,
        **monitor_kwargs: Any,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, _LcbcEnv):
            raise TypeError(f"SafetyFilter wraps an lcbc env (lcbc.envs.Pendulum or Dubins), got {base!r}")
        self._base: _LcbcEnv = base
        self.monitor = _lcbc.Monitor(base._name if bundle is None else bundle, **monitor_kwargs)
        m = self.monitor.manifest
        if m["env"] != base._name:
            raise _lcbc.BundleError(f"the bundle is for the {m['env']} env, not {base._name}")
        recorded = json.loads(m["env_params"])
        for key, value in (recorded.items() if isinstance(recorded, dict) else ()):
            name = _PARAM_ALIASES.get(key, key)
            if name in base.params and not np.allclose(base.params[name], value, rtol=0.0, atol=1e-12):
                raise _lcbc.BundleError(
                    f"the bundle was trained with {name}={value}, the env has {name}={base.params[name]}; "
                    "make the env with the bundle's parameters"
                )
        self.frame_size: int = int(m["frame_size"])
        self.last_decision: "_lcbc.Decision | None" = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the monitor."""
        obs, info = self.env.reset(seed=seed, options=options)
        self.monitor.reset()
        self.last_decision = None
        return obs, info

    def step(self, action: Action) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Filter ``action`` through the monitor, apply the result; ``info`` gets the decision."""
        nominal = np.asarray(action, dtype=np.float32).reshape(-1)
        shape = self.action_space.shape
        if shape is not None and nominal.shape != (int(np.prod(shape)),):
            raise ValueError(f"action must have shape {shape}, got {np.shape(action)}")
        d = self.monitor.step(self._base.frame(self.frame_size), self._base.proprio(), nominal)
        self.last_decision = d
        applied = np.asarray(d["action"], dtype=np.float32).reshape(shape if shape is not None else -1)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        info = {
            **info,
            "b_now": _finite_or_none(d["b_now"]),
            "b_next": _finite_or_none(d["b_next"]),
            "reason": d["reason"],
            "overridden": bool(d["overridden"]),
            "residual": _finite_or_none(d["residual"]),
            "residual_alarm": bool(d["residual_alarm"]),
            "action": applied,
        }
        return obs, reward, terminated, truncated, info


def register() -> None:
    """Register ``lcbc/Pendulum-v0`` and ``lcbc/Dubins-v0`` with Gymnasium (idempotent)."""
    for env_id, entry, steps in (
        ("lcbc/Pendulum-v0", "lcbc.envs:Pendulum", 200),
        ("lcbc/Dubins-v0", "lcbc.envs:Dubins", 200),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, max_episode_steps=steps)
