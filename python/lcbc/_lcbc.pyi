"""Type stubs of the ``lcbc._lcbc`` extension module (Rust, PyO3)."""

from collections.abc import Iterator, Mapping
from typing import Any, Literal, TypedDict

import numpy as np
import numpy.typing as npt

__version__: str

EnvName = Literal["pendulum", "dubins"]
SetName = Literal["C", "U", "D", "c", "u", "d"]
PolicyName = Literal["random", "reference"]
Params = Mapping[str, float | tuple[float, float]]
ArrayLike = npt.ArrayLike

class Episodes(TypedDict):
    first_episode: int
    states: npt.NDArray[np.float64]
    actions: npt.NDArray[np.float64]
    proprio: npt.NDArray[np.float64]
    frames: npt.NDArray[np.uint8] | None
    in_c: npt.NDArray[np.bool_]
    in_u: npt.NDArray[np.bool_]
    in_d: npt.NDArray[np.bool_]

def step(env: EnvName, states: ArrayLike, actions: ArrayLike, params: Params | None = None) -> npt.NDArray[np.float64]:
    """Step states (N, d) or (d,) under actions (N,): explicit Euler, clipped, wrapped."""

def render(env: EnvName, states: ArrayLike, size: int = 64, params: Params | None = None) -> npt.NDArray[np.uint8]:
    """Frames (N, size, size, 3) uint8 of states (N, d), or (size, size, 3) of one state."""

class Renderer:
    """A renderer for one env and frame size (the scene is built once)."""

    def __init__(self, env: EnvName, size: int = 64, params: Params | None = None) -> None: ...
    @property
    def size(self) -> int: ...
    def render(self, states: ArrayLike) -> npt.NDArray[np.uint8]:
        """Frames (N, S, S, 3) uint8 of states (N, d), or (S, S, 3) of one state."""

def contains(env: EnvName, set: SetName, states: ArrayLike, params: Params | None = None) -> npt.NDArray[np.bool_] | bool:
    """Membership (N,) of states in a set, or one bool for one state."""

def _at_goal(env: EnvName, states: ArrayLike, params: Params | None = None) -> npt.NDArray[np.bool_] | bool:
    """Whether each state is at the env's goal (the pendulum has none)."""

def viable(env: EnvName, states: ArrayLike, params: Params | None = None) -> npt.NDArray[np.bool_] | bool:
    """Whether some control keeps each state out of U for all time (a conservative test:
    a state called viable is viable), (N,) or one bool."""

def sample(env: EnvName, set: SetName, n: int, seed: int = 0, params: Params | None = None) -> npt.NDArray[np.float64]:
    """n states (n, d) drawn uniformly from a set, seeded."""

def reference_action(env: EnvName, states: ArrayLike, params: Params | None = None) -> npt.NDArray[np.float64] | float:
    """Reference-controller actions (N,), or one float for one state."""

def proprio(env: EnvName, states: ArrayLike, params: Params | None = None) -> npt.NDArray[np.float64] | float:
    """Proprioception (N,): θ̇ for the pendulum, θ for Dubins."""

def env_info(env: EnvName, params: Params | None = None) -> dict[str, Any]:
    """Dimensions, action box, state names and parameters of an env."""

def generate(
    env: EnvName,
    policy: PolicyName = "random",
    episodes: int = 1000,
    steps: int = 50,
    frame_size: int | None = 64,
    seed: int = 0,
    init: SetName = "D",
    params: Params | None = None,
    start: int = 0,
    stop: int | None = None,
) -> Episodes:
    """Episodes [start, stop) of a seeded data set, as arrays."""

class EpisodeStream(Iterator[Episodes]):
    """A seeded data set in chunks of ``chunk`` episodes."""

    def __init__(
        self,
        env: EnvName,
        policy: PolicyName = "random",
        episodes: int = 1000,
        steps: int = 50,
        frame_size: int | None = 64,
        seed: int = 0,
        init: SetName = "D",
        params: Params | None = None,
        chunk: int = 100,
    ) -> None: ...
    def __iter__(self) -> EpisodeStream: ...
    def __next__(self) -> Episodes: ...
    def __len__(self) -> int: ...

def run_cli(argv: list[str]) -> int:
    """Run the ``lcbc`` command line; returns its exit code (non-UTF-8 bytes may be passed as surrogates, as ``sys.argv`` holds them)."""

def onnx_runtime_log() -> list[str]:
    """The latest lines ONNX Runtime logged in this process (warnings and above,
    oldest first, at most 64); lcbc never prints them to stderr."""

def bundles() -> dict[str, str]:
    """The shipped bundles, name -> folder; a name is accepted wherever a bundle is
    (``Monitor("pendulum")``, ``verify(env, bundle="pendulum")``, ``--bundle pendulum``).
    ``LCBC_MODELS`` set to something that is not a folder is a ``BundleError``."""

def _wrap_states(env: EnvName, states: ArrayLike, params: Params | None = None) -> npt.NDArray[np.float64]:
    """States (N, d) or (d,) with the angle wrapped to [-pi, pi), as a step wraps it."""

# --- monitor ---
import os as _os
from typing import Any as _Any, TypedDict as _TypedDict

import numpy as _np
import numpy.typing as _npt

class LcbcError(Exception):
    """Base class of every lcbc error."""

class BundleError(LcbcError):
    """A wrong or damaged bundle; the message names the file and the field."""

class RuntimeLoadError(LcbcError):
    """ONNX Runtime could not be found or loaded; the message says how to fix it."""

class InputError(LcbcError, ValueError):
    """An input has the wrong shape, dtype or value (e.g. NaN): a frame, proprio,
    action, batch, state, parameter or option."""

class InferenceError(LcbcError):
    """ONNX Runtime failed while running a model."""

class ConfigError(LcbcError):
    """An invalid Monitor option."""

class SamplingError(LcbcError, RuntimeError):
    """A set sampler found too few members of the set."""

class Verdict(_TypedDict):
    b_now: float
    b_next: float
    delta: float
    ok: bool
    epsilon: float
    recovery: float | None

class Decision(_TypedDict):
    step: int
    action: _npt.NDArray[_np.float32]
    overridden: bool
    reason: str
    kind: str
    fallback: bool
    verdict: Verdict | None
    b_now: float
    b_next: float
    delta: float
    nominal_clipped: bool
    warming_up: bool
    residual: float
    residual_alarm: bool
    detail: str

class Monitor:
    """The run-time safety monitor of one bundle.

    ``observe`` encodes a frame and keeps the last H latents and applied actions;
    ``check`` evaluates the robust condition ``B(next) + epsilon <= alpha * B(now)``
    (NaN is not ok; ``epsilon`` is the keyword's, else the bundle's calibrated
    margin, 0 without one: the one in force is ``Monitor.epsilon``); ``filter``
    keeps a passing nominal action (``nominal_ok``), else takes the nearest passing
    candidate of the action grid (``nominal_unsafe``), else applies the backup
    (kind ``backup``; its verdict is recorded and it is applied even if its own
    check fails): with ``backup="lookahead"`` (the default), of a grid of
    ``lookahead_points`` maneuvers per action dim over the action box (default 5,
    at most 1024 maneuvers in all; ``candidates`` stays the ``grid_points`` grid),
    the one whose rollout held
    constant for ``lookahead_horizon`` world-model steps (default 6) has the lowest
    highest B, the previous decision's maneuver kept unless another is lower by more
    than ``lookahead_hysteresis`` (default 0.05; the three ``lookahead_*`` settings
    are a ``ConfigError`` with any other backup) (``backup_lookahead``; where B(now) <= 0, during
    warm-up too; where B(now) > 0 only to finish a manoeuvre begun inside, for at
    most ``lookahead_horizon`` steps, else the policy's action, as when no rollout is
    finite), with
    ``backup="least_violating"``, where B(now) <= 0,
    the action with the lowest predicted B(next) among the policy's and the
    candidates (``backup_policy`` when it is the policy's, ``backup_candidate``
    otherwise), where B(now) > 0 the policy's,
    with ``backup="policy"`` the bundle's policy (``backup_policy``); bad inputs, non-finite values (the
    policy's action included), inference errors and missed deadlines give the
    fallback action with a reason. ``filter`` and ``step`` never raise for bad values.

    A bundle with maneuver values (format 3; ``maneuver_values=True``, the default)
    changes two things: every check also needs the verdict's ``recovery`` (the best
    maneuver value at the world model's prediction) to be at least the bundle's
    ``maneuver_values.margin``, and the lookahead ranks the bundle's maneuvers by
    their values at the latest observation (the ``lookahead_*`` settings then do
    nothing), a maneuver begun inside the certified set running on outside it while
    it ranks best. ``maneuver_values=False``, or a bundle without them: ``recovery``
    is None and the lookahead rolls out its grid.

    A decision's ``residual`` is B at this observation minus the B(next) predicted
    for the action the previous decision applied (positive: the world model was
    optimistic; NaN when there is none); ``residual_alarm`` is raised while it has
    exceeded ``epsilon`` on ``residual_alarm_steps`` consecutive observations. Both
    are recorded only, never used to correct predictions. ``reset`` clears them
    and the history; the step counter (``Decision["step"]``) keeps running.

    ``bundle`` is a bundle folder or the name of a shipped bundle (``bundles()``;
    a path that exists wins); anything else is a ``BundleError`` that lists the
    shipped bundles.
    """

    def __init__(
        self,
        bundle: str | _os.PathLike[str],
        *,
        grid_points: int = 21,
        fallback_action: _npt.ArrayLike | None = None,
        warm_up: str = "pad",
        deadline_ms: float | None = None,
        intra_threads: int = 1,
        library: str | _os.PathLike[str] | None = None,
        epsilon: float | None = None,
        residual_alarm_steps: int = 3,
        provider: str = "cpu",
        backup: str = "lookahead",
        lookahead_horizon: int | None = None,
        lookahead_hysteresis: float | None = None,
        lookahead_points: int | None = None,
        maneuver_values: bool = True,
    ) -> None: ...
    @property
    def manifest(self) -> dict[str, _Any]: ...
    @property
    def epsilon(self) -> float: ...
    @property
    def fallback_action(self) -> _npt.NDArray[_np.float32]: ...
    @property
    def candidates(self) -> _npt.NDArray[_np.float32]: ...
    @property
    def observations(self) -> int: ...
    def reset(self) -> None: ...
    def observe(self, frame: _npt.ArrayLike, proprio: _npt.ArrayLike) -> None: ...
    def barrier(self) -> float: ...
    def policy_action(self) -> _npt.NDArray[_np.float32]: ...
    def predict(self, action: _npt.ArrayLike) -> tuple[_npt.NDArray[_np.float32], _npt.NDArray[_np.float32]]: ...
    def check(self, action: _npt.ArrayLike) -> Verdict: ...
    def check_many(self, actions: _npt.ArrayLike) -> dict[str, _Any]: ...
    def commit(self, action: _npt.ArrayLike) -> None: ...
    def filter(self, nominal: _npt.ArrayLike) -> Decision: ...
    def step(self, frame: _npt.ArrayLike, proprio: _npt.ArrayLike, nominal: _npt.ArrayLike | None = None) -> Decision: ...
    def encode(self, frames: _npt.NDArray[_np.uint8]) -> _npt.NDArray[_np.float32]: ...
    def dynamics(
        self, tokens: _npt.ArrayLike, actions: _npt.ArrayLike, proprio: _npt.ArrayLike
    ) -> tuple[_npt.NDArray[_np.float32], _npt.NDArray[_np.float32]]: ...
    def barrier_batch(self, tokens: _npt.ArrayLike, proprio: _npt.ArrayLike) -> _npt.NDArray[_np.float32]: ...
    def policy_batch(self, tokens: _npt.ArrayLike, proprio: _npt.ArrayLike) -> _npt.NDArray[_np.float32]: ...

# --- verify / simulate ---

from collections.abc import Sequence as _Sequence

def verify_merge(dirs: _Sequence[str | _os.PathLike[str]], out: str | _os.PathLike[str] | None = None) -> dict[str, _Any]:
    """Merge every shard's partial report (``verify(..., shard=(k, n), out=dir)``)
    into what one ``verify`` run returns (and writes into ``out``), bit for bit.
    A missing, repeated or foreign shard raises ``ValueError``."""

def verify(
    env: str,
    bundle: str | _os.PathLike[str] | None = None,
    grid: _Sequence[int] | str | None = None,
    seed: int = 0,
    prev_action: float = 0.0,
    batch: int = 8,
    threads: int | None = None,
    out: str | _os.PathLike[str] | None = None,
    progress: bool = False,
    actions: str = "policy",
    grid_points: int | None = None,
    samples: int = 0,
    params: dict[str, _Any] | None = None,
    allow_params_mismatch: bool = False,
    shard: tuple[int, int] | None = None,
    provider: str = "cpu",
) -> dict[str, _Any]:
    """Check a bundle's barrier certificate over a state grid, as ``lcbc verify``.

    ``shard=(k, n)`` (``--shard K/N``): only shard ``k`` of ``n`` of the points,
    written as ``out``/partial.json (``out`` required); returns ``shard``,
    ``points`` (its range), ``of_points``, ``partial_json``, ``sweep_seconds``.
    :func:`verify_merge` merges every shard into this function's result.

    ``params``: the true system's parameters (default: lcbc-sim's); a parameter
    the bundle's ``env.params`` records differently raises ``ValueError`` unless
    ``allow_params_mismatch`` (``params_check`` in the report says what differs).

    ``bundle``: a folder or the name of a shipped bundle (``bundles()``); default:
    the env's shipped bundle.

    Returns the report (the content of ``report.json``) plus ``timing``,
    ``files`` (with ``out``) and ``cells``: per-cell numpy arrays ``index``
    ``(n, ndim)``, ``states`` ``(n, dim)``, ``history`` ``(n, H, dim)``,
    ``history_ok``, ``in_c``, ``in_u`` (bool), ``b_now``, ``b_next_model``,
    ``b_next_true`` (float32), ``action`` ``(n, 1)``, ``next_states``,
    ``margin_model``, ``margin_true`` (float64, ``b_next - alpha * b_now``),
    ``status_model``, ``status_true`` (int8: 0 pass, 1 violation, 2 error),
    and ``shape``, the grid's counts (a list). ``report["verdict"]["holds"]``
    is the certificate's verdict at the grid points only.

    ``grid``: counts such as ``(101, 101)`` or a string such as ``"101x101"``
    (default: the env's default grid). ``prev_action`` must lie in the
    bundle's action box.

    ``actions="grid"`` (``--actions grid``) also checks, at every cell, each
    of the monitor's ``grid_points`` candidate actions (per action dim; default
    21; an ``InputError`` with ``actions="policy"``, which checks none) with
    the robust model check and the true condition (``report["candidates"]``:
    soundness, feasibility, the world model's error); ``cells`` then also holds
    ``candidates`` ``(K, A)``, ``cand_b_model``, ``cand_b_true`` ``(n, K)``
    (float32), ``robust_ok`` and ``true_ok`` ``(n, K)`` (bool). ``cells`` always
    holds ``viable`` (bool). ``samples=N`` (``--samples``, at most 2**20)
    evaluates N states drawn uniformly from D with ``seed``
    (``lcbc.sample(env, "D", N, seed)``) like cells: ``report["samples"]`` has
    their blocks and verdict and ``sample_cells`` (only with samples) their
    arrays.
    """

def simulate(
    env: str,
    controller: str = "filtered",
    init: str = "D",
    episodes: int = 10,
    steps: int = 200,
    seed: int = 0,
    bundle: str | _os.PathLike[str] | None = None,
    out: str | _os.PathLike[str] | None = None,
    gif_size: int = 128,
    progress: bool = False,
    nominal: str | None = None,
    heading_to_goal: float | None = None,
    viable: bool = False,
    params: Params | None = None,
    allow_params_mismatch: bool = False,
    provider: str = "cpu",
    backup: str | None = None,
    lookahead_horizon: int | None = None,
    lookahead_hysteresis: float | None = None,
    lookahead_points: int | None = None,
    maneuver_values: bool = True,
) -> dict[str, _Any]:
    """Closed-loop episodes, as ``lcbc simulate``: the summary (``summary.json``)
    plus ``trajectories``, per episode ``states`` ``(T+1, dim)``, ``actions``
    ``(T,)``, ``b`` ``(T+1,)`` (NaN without a bundle), ``overridden`` ``(T,)``,
    ``reasons`` (list of str), ``residual`` ``(T,)`` (NaN where none) and
    ``residual_alarm`` ``(T,)``. ``bundle``: a folder or the name of a shipped
    bundle (``bundles()``); default: the env's shipped bundle.

    ``nominal`` (``--nominal``; only with ``controller="filtered"``, else a
    ``ValueError``): ``"zero"``, ``"random"``, ``"adversarial"``, ``"reference"``
    or ``"policy"`` (the default). ``backup`` (``--backup``; filtered only): what the
    filter applies when no candidate passes, ``"lookahead"`` (the default),
    ``"least_violating"`` or ``"policy"`` (``Monitor``'s ``backup``);
    ``lookahead_horizon``, ``lookahead_hysteresis`` and ``lookahead_points``
    (``--lookahead-horizon``, ``--lookahead-hysteresis``, ``--lookahead-points``;
    with the lookahead backup only, else a ``ValueError``) its rollouts'
    settings, as ``Monitor``'s (default 6, 0.05 and 5;
    the report's ``lookahead`` records them). ``maneuver_values=False``
    (``--no-maneuver-values``; filtered only) leaves a bundle's maneuver values unused
    (``Monitor``'s keyword); the report's ``maneuver_values`` records them when used. ``init="crossing"`` (Dubins): starts in C whose
    straight segment to the goal crosses the obstacle; ``heading_to_goal`` (radians)
    keeps their headings within that much of the direction to the goal, and
    ``viable`` keeps only starts from which some control stays out of U (the
    simulator's conservative viability test; ``--viable``). The true
    system is lcbc-sim's, or ``params``; a bundle trained with other parameters
    raises ``ValueError`` unless ``allow_params_mismatch`` (as ``verify``)."""
