"""Configuration of every training stage, as validated dataclasses.

Every field carries a docstring (the string literal under it; ``lcbc-train
config --doc`` prints them). Constructing a config validates it: a bad value
raises ``ValueError`` naming the dotted field. Two named configurations exist
per environment (``preset(env, name)``):

* ``cpu`` (the default, what the shipped models use): the ``small`` encoder at
  64 px, sized to train on a 2-core machine in well under 20 minutes;
* ``paper``: DINOv2 ViT-S/14 at 224 px and 50 000 random-action transitions
  (paper §III-E), meant for a GPU.

Configs round-trip through JSON (``to_dict`` / ``from_dict``) and take
command-line overrides ``section.field=value`` (``apply_overrides``).

One tree for every stage: ``RunConfig`` holds the world model's sections and the
``safety`` section (paper §III-B–E: data, B and π, losses, the certificate, the
bundle's evaluation). A safety stage runs with ``RunConfig.safety_config()``, a
``SafetyConfig``: the run's env, seed, threads and device with that section, the
form its ``config.json`` and a manifest's ``training.config.barrier_policy`` keep.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math
import textwrap
import typing
from dataclasses import dataclass, field
from typing import Any

ENVS = ("pendulum", "dubins")
PRESETS = ("cpu", "paper")
ENCODERS = ("small", "dinov2")
DEVICES = ("cpu", "cuda", "auto")  # --device / RunConfig.device (auto: CUDA when present)


def _fail(path: str, msg: str) -> None:
    raise ValueError(f"{path}: {msg}")


def _check_int(path: str, value: Any, lo: int | None = None, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, f"must be an integer, got {value!r}")
    if lo is not None and value < lo:
        _fail(path, f"must be >= {lo}, got {value}")
    if hi is not None and value > hi:
        _fail(path, f"must be <= {hi}, got {value}")


def _check_float(path: str, value: Any, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, hi_open: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, f"must be a finite number, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        _fail(path, f"must be {'>' if lo_open else '>='} {lo}, got {value}")
    if hi is not None and (value > hi or (hi_open and value == hi)):
        _fail(path, f"must be {'<' if hi_open else '<='} {hi}, got {value}")


def _check_choice(path: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        _fail(path, f"must be one of {', '.join(choices)}, got {value!r}")


class _Config:
    """Shared behaviour: validation on construction, JSON round trip."""

    _prefix = ""

    def __post_init__(self) -> None:
        self.validate(self._prefix or type(self).__name__)

    def validate(self, path: str) -> None:  # pragma: no cover - overridden
        pass

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any:
        return _from_dict(cls, data, cls.__name__)


def _from_dict(cls: type, data: Any, path: str) -> Any:
    if not isinstance(data, dict):
        _fail(path, f"must be an object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        _fail(f"{path}.{sorted(unknown)[0]}", "unknown field")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _from_dict(hint, value, f"{path}.{name}")
        else:
            kwargs[name] = value
    return cls(**kwargs)


@dataclass
class DataConfig(_Config):
    """Random-action transition data rendered by the ``lcbc`` wheel."""

    env: str = "pendulum"
    """Environment id: ``pendulum`` or ``dubins``."""
    episodes: int = 1000
    """Number of random-action episodes (training and held-out together)."""
    steps: int = 50
    """Transitions per episode (each episode has steps + 1 frames)."""
    frame_size: int = 64
    """Rendered frame side S in pixels; must equal the encoder's input size."""
    held_out: float = 0.1
    """Fraction of episodes held out (never trained on) for evaluation."""
    seed: int = 0
    """Seed of the data generator (initial states and random actions)."""
    chunk: int = 100
    """Episodes rendered and encoded at a time (bounds memory at 224 px)."""
    windows: str = "in_d"
    """Which windows train and score d: ``in_d`` (every frame's state in the
    domain D, where the certificate lives; for Dubins, outside D the car has
    left the picture, so the next frame is not a function of what was seen) or
    ``all``."""

    def validate(self, path: str) -> None:
        _check_choice(f"{path}.env", self.env, ENVS)
        _check_int(f"{path}.episodes", self.episodes, 2)
        _check_int(f"{path}.steps", self.steps, 1)
        _check_int(f"{path}.frame_size", self.frame_size, 16)
        _check_float(f"{path}.held_out", self.held_out, 0.0, 1.0, lo_open=True, hi_open=True)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_int(f"{path}.chunk", self.chunk, 1)
        _check_choice(f"{path}.windows", self.windows, ("in_d", "all"))
        if self.val_episodes() < 1 or self.episodes - self.val_episodes() < 1:
            _fail(f"{path}.held_out", f"leaves no training or no held-out episode of {self.episodes}")

    def val_episodes(self) -> int:
        """Number of held-out episodes (at least one)."""
        return max(1, int(round(self.episodes * self.held_out)))


@dataclass
class SmallEncoderConfig(_Config):
    """The in-project ViT: cheap enough to run inside every monitor step."""

    frame_size: int = 64
    """Input frame side S in pixels."""
    patch: int = 16
    """Patch side in pixels; tokens = (S / patch)^2 (64 px / 16 = 4x4 = 16 tokens)."""
    dim: int = 64
    """Token dimension D."""
    depth: int = 3
    """Number of transformer blocks."""
    heads: int = 4
    """Attention heads (must divide dim)."""
    mlp_ratio: float = 2.0
    """Hidden width of each block's MLP, as a multiple of dim."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.frame_size", self.frame_size, 16)
        _check_int(f"{path}.patch", self.patch, 2)
        if self.frame_size % self.patch:
            _fail(f"{path}.patch", f"must divide frame_size {self.frame_size}, got {self.patch}")
        _check_int(f"{path}.dim", self.dim, 4)
        _check_int(f"{path}.depth", self.depth, 1)
        _check_int(f"{path}.heads", self.heads, 1)
        if self.dim % self.heads:
            _fail(f"{path}.heads", f"must divide dim {self.dim}, got {self.heads}")
        _check_float(f"{path}.mlp_ratio", self.mlp_ratio, 0.0, lo_open=True)

    @property
    def num_tokens(self) -> int:
        return (self.frame_size // self.patch) ** 2


@dataclass
class Dinov2Config(_Config):
    """DINOv2 ViT-S/14 (the paper's encoder), weights from a local file."""

    weights: str = ""
    """Path of a local ViT-S/14 state dict (.safetensors or .pth, official key
    names). Never downloaded. Empty: random weights (tests and benchmarks only)."""
    frame_size: int = 224
    """Input frame side S in pixels (multiple of 14; 224 gives 16x16 tokens)."""
    interpolate_antialias: bool = False
    """Anti-alias when resampling the pretrained position embedding to the input
    grid (done once at load time in torch; the official hub models use False)."""
    interpolate_offset: float = 0.1
    """DINOv2's historical scale-factor offset for that resampling (official: 0.1; 0 = exact size)."""

    def validate(self, path: str) -> None:
        if not isinstance(self.weights, str):
            _fail(f"{path}.weights", f"must be a path string, got {self.weights!r}")
        _check_int(f"{path}.frame_size", self.frame_size, 14)
        if self.frame_size % 14:
            _fail(f"{path}.frame_size", f"must be a multiple of 14, got {self.frame_size}")
        if not isinstance(self.interpolate_antialias, bool):
            _fail(f"{path}.interpolate_antialias", "must be true or false")
        _check_float(f"{path}.interpolate_offset", self.interpolate_offset, 0.0, 1.0)

    @property
    def num_tokens(self) -> int:
        return (self.frame_size // 14) ** 2


@dataclass
class EncoderConfig(_Config):
    """Which frozen encoder produces the patch tokens."""

    kind: str = "small"
    """``small`` (in-project SSL ViT, the default) or ``dinov2`` (ViT-S/14)."""
    small: SmallEncoderConfig = field(default_factory=SmallEncoderConfig)
    """Architecture of the ``small`` encoder."""
    dinov2: Dinov2Config = field(default_factory=Dinov2Config)
    """Settings of the ``dinov2`` encoder."""

    def validate(self, path: str) -> None:
        _check_choice(f"{path}.kind", self.kind, ENCODERS)

    @property
    def frame_size(self) -> int:
        return self.small.frame_size if self.kind == "small" else self.dinov2.frame_size


@dataclass
class PretrainConfig(_Config):
    """Self-supervised (masked auto-encoding) pretraining of the small encoder."""

    data: DataConfig = field(default_factory=lambda: DataConfig(episodes=200, seed=1000))
    """Frames to pretrain on (random-action episodes; a different seed than the
    world-model data)."""
    mask_ratio: float = 0.75
    """Fraction of patches hidden from the encoder. 0 = a plain auto-encoder: every
    patch is seen and every patch is reconstructed (the loss covers all of them).
    With a small moving object (the Dubins car lies in one or two of 16 patches)
    masked auto-encoding gives the encoder no reason to encode where the object is
    (a hidden car patch cannot be predicted from the others, a seen one is not a
    target); reconstructing the seen car's anti-aliased edges does."""
    decoder_dim: int = 64
    """Width of the (discarded) MAE decoder."""
    decoder_depth: int = 1
    """Blocks of the MAE decoder."""
    steps: int = 600
    """Optimiser steps."""
    batch_size: int = 128
    """Frames per step."""
    lr: float = 1e-3
    """Peak AdamW learning rate (linear warm-up, cosine decay)."""
    weight_decay: float = 0.05
    """AdamW weight decay."""
    warmup_steps: int = 100
    """Linear warm-up steps."""
    foreground_weight: float = 10.0
    """Loss weight of pixels that differ from the background colour (the rod,
    the car): frames are mostly background, and these pixels carry the state."""
    log_every: int = 100
    """Steps between progress lines and logged losses."""
    probe_weight: float = 0.0
    """Weight of the state probe (our departure from a purely self-supervised encoder,
    0 = off): a linear head (discarded after pretraining) reads the normalised state
    features (pendulum sin θ, cos θ, θ̇; Dubins x, y, sin θ, cos θ) from the flattened
    tokens of the whole frame, so that the latent resolves the state at the scale of
    one step (ARCHITECTURE.md, "The certificate"). The true state labels pretraining
    frames only; the frozen encoder still reads frames."""

    probe_states: int = 20000
    """Uniform states of D the resolution probe reads after pretraining (a seventh held
    out; 0 = no probe): an MLP from the tokens and proprio to the state, and the move test
    (``lcbc_train.probe``; metrics only, the encoder is not changed)."""
    probe_steps: int = 3000
    """Adam steps of the resolution probe's MLP."""

    def validate(self, path: str) -> None:
        _check_float(f"{path}.probe_weight", self.probe_weight, 0.0)
        _check_int(f"{path}.probe_states", self.probe_states, 0)
        if 0 < self.probe_states < 14:
            _fail(f"{path}.probe_states", f"must be 0 or at least 14, got {self.probe_states}")
        _check_int(f"{path}.probe_steps", self.probe_steps, 1)
        _check_float(f"{path}.mask_ratio", self.mask_ratio, 0.0, 1.0, hi_open=True)
        _check_int(f"{path}.decoder_dim", self.decoder_dim, 4)
        _check_int(f"{path}.decoder_depth", self.decoder_depth, 1)
        _check_int(f"{path}.steps", self.steps, 1)
        _check_int(f"{path}.batch_size", self.batch_size, 1)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_float(f"{path}.weight_decay", self.weight_decay, 0.0)
        _check_int(f"{path}.warmup_steps", self.warmup_steps, 0)
        _check_float(f"{path}.foreground_weight", self.foreground_weight, 1.0)
        _check_int(f"{path}.log_every", self.log_every, 1)


@dataclass
class DynamicsConfig(_Config):
    """Architecture of the latent transition model d."""

    history: int = 3
    """Context length H (frames of tokens, actions and proprio in)."""
    width: int = 64
    """Transformer width (tokens are projected to it)."""
    depth: int = 3
    """Transformer blocks."""
    heads: int = 4
    """Attention heads (must divide width)."""
    mlp_ratio: float = 2.0
    """MLP hidden width as a multiple of width."""
    action_embed: int = 16
    """Size of the action embedding concatenated to every token."""
    proprio_embed: int = 16
    """Size of the proprioception embedding concatenated to every token."""
    token_velocity: bool = False
    """Also feed each token's change since the previous frame (normalised; zero
    for the first frame) as an input feature, so that extrapolating the latent
    motion is one linear map away."""
    proprio_periodic: bool = False
    """The proprioception is an angle (Dubins' heading): it is embedded as
    (sin, cos), predicted as a wrapped increment and compared on the circle."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.history", self.history, 1)
        _check_int(f"{path}.width", self.width, 4)
        _check_int(f"{path}.depth", self.depth, 1)
        _check_int(f"{path}.heads", self.heads, 1)
        if self.width % self.heads:
            _fail(f"{path}.heads", f"must divide width {self.width}, got {self.heads}")
        _check_float(f"{path}.mlp_ratio", self.mlp_ratio, 0.0, lo_open=True)
        _check_int(f"{path}.action_embed", self.action_embed, 1)
        _check_int(f"{path}.proprio_embed", self.proprio_embed, 1)
        if not isinstance(self.token_velocity, bool):
            _fail(f"{path}.token_velocity", "must be true or false")
        if not isinstance(self.proprio_periodic, bool):
            _fail(f"{path}.proprio_periodic", "must be true or false")


@dataclass
class TrainDynamicsConfig(_Config):
    """Training of d on the latent consistency loss (paper eq. 7)."""

    data: DataConfig = field(default_factory=DataConfig)
    """Random-action world-model data (paper: 1000 x 50 = 50 000 transitions)."""
    model: DynamicsConfig = field(default_factory=DynamicsConfig)
    """Architecture of d."""
    horizon: int = 3
    """Autoregressive prediction horizon (paper: 3)."""
    steps: int = 1500
    """Optimiser steps."""
    batch_size: int = 64
    """Windows (H + horizon frames) per step."""
    lr: float = 2e-3
    """Peak AdamW learning rate (linear warm-up, cosine decay)."""
    weight_decay: float = 0.01
    """AdamW weight decay."""
    warmup_steps: int = 100
    """Linear warm-up steps."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (0 = off)."""
    proprio_weight: float = 1.0
    """Weight of the next-proprioception loss relative to the latent loss."""
    eval_windows: int = 2048
    """Held-out windows used for the final metrics (all if fewer exist)."""
    log_every: int = 100
    """Steps between progress lines and logged losses."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.horizon", self.horizon, 1)
        if self.model.history + self.horizon > self.data.steps + 1:
            _fail(f"{path}.horizon", f"history + horizon must fit in {self.data.steps + 1} frames")
        _check_int(f"{path}.steps", self.steps, 1)
        _check_int(f"{path}.batch_size", self.batch_size, 1)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_float(f"{path}.weight_decay", self.weight_decay, 0.0)
        _check_int(f"{path}.warmup_steps", self.warmup_steps, 0)
        _check_float(f"{path}.grad_clip", self.grad_clip, 0.0)
        _check_float(f"{path}.proprio_weight", self.proprio_weight, 0.0)
        _check_int(f"{path}.eval_windows", self.eval_windows, 1)
        _check_int(f"{path}.log_every", self.log_every, 1)


@dataclass
class ExportConfig(_Config):
    """ONNX export of the encoder and the dynamics."""

    opset: int = 18
    """ONNX opset."""
    exporter: str = "torchscript"
    """``torchscript`` (``torch.onnx.export(..., dynamo=False)``: still in torch
    2.15, though deprecated; seconds per model) or ``dynamo`` (torch.export-based,
    ``external_data=False``; 10-60 s per model). Both write one file and pass parity. The
    exporter writes the dynamics' full graph and DINOv2's encoder; the small encoder's graph
    is written node by node (``graphs.encoder_graph``) whichever is chosen."""
    parity_batch: int = 4
    """Samples in the parity set checked (torch vs onnxruntime) and stored."""
    atol: float = 1e-4
    """Maximum absolute torch/onnxruntime difference accepted at export."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.opset", self.opset, 17, 23)
        _check_choice(f"{path}.exporter", self.exporter, ("dynamo", "torchscript"))
        _check_int(f"{path}.parity_batch", self.parity_batch, 2)
        _check_float(f"{path}.atol", self.atol, 0.0, lo_open=True)


@dataclass
class SafetyDataConfig(_Config):
    """The data sets C, U, D of the barrier/policy stage, encoded once by the frozen encoder."""

    reference_episodes: int = 250
    """Reference-policy trajectories from random initial states in D (paper: about 250)."""
    reference_steps: int = 100
    """Transitions per reference trajectory."""
    random_episodes: int = 250
    """Random-action trajectories from D, added to D for L_syn and L_pi (they cover
    headings and speeds the reference never shows; the reference action is known
    for every state, so L_pi applies to them too)."""
    random_steps: int = 30
    """Transitions per random-action trajectory."""
    predicted_episodes: int = 2000
    """Random-action histories rolled out open loop through the frozen d (no
    gradient) for ``predicted_steps`` steps under their recorded actions; every
    predicted latent whose true state is in C or U joins that set for L_barrier,
    labelled by the true state it predicts. B then reads the world model's own
    outputs as it reads encoded frames (0 = off, the paper's data)."""
    predicted_reference_episodes: int = 1000
    """The same with reference-policy histories (they drive into U: predicted
    approaches to U get their true label)."""
    predicted_steps: int = 3
    """Open-loop horizon of those rollouts (1 = one-step predictions only)."""
    held_out_predicted_episodes: int = 300
    """Reference-policy histories (another seed) whose open-loop predictions score B
    on d's outputs, by horizon (metrics only)."""
    samples_per_set: int = 4000
    """Uniform samples of each of C, U and D (rendered, encoded) for L_barrier."""
    held_out_per_set: int = 2000
    """Separate held-out samples of C and U (another seed) for the classification metrics."""
    seed: int = 100
    """Seed of all the data above (trajectories seed, seed+1; samples seed+2..; held out seed+10..;
    predicted rollouts seed+20, seed+21; held-out predictions seed+22)."""

    def validate(self, path: str) -> None:
        for name in ("reference_episodes", "reference_steps", "samples_per_set", "held_out_per_set"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.random_episodes", self.random_episodes, 0)
        _check_int(f"{path}.random_steps", self.random_steps, 1)
        _check_int(f"{path}.predicted_episodes", self.predicted_episodes, 0)
        _check_int(f"{path}.predicted_reference_episodes", self.predicted_reference_episodes, 0)
        _check_int(f"{path}.held_out_predicted_episodes", self.held_out_predicted_episodes, 0)
        _check_int(f"{path}.predicted_steps", self.predicted_steps, 1, 64)
        _check_int(f"{path}.seed", self.seed, 0)


@dataclass
class MLPConfig(_Config):
    """A tanh MLP over (flattened normalised tokens, proprio features)."""

    hidden: int = 128
    """Width of each hidden layer."""
    layers: int = 2
    """Number of hidden (tanh) layers."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.hidden", self.hidden, 1)
        _check_int(f"{path}.layers", self.layers, 1)


@dataclass
class SafetyLossConfig(_Config):
    """Weights and margins of the paper's four losses (all means over their sets)."""

    xi1: float = 1.0
    """xi_1: weight of max(0, B + margin_c) on C (L_barrier)."""
    xi2: float = 1.0
    """xi_2: weight of max(0, margin_u - B) on U (L_barrier)."""
    margin_c: float = 0.1
    """Hinge margin on C (paper: 0); > 0 keeps held-out safe samples strictly below 0."""
    margin_u: float = 0.1
    """Hinge margin on U (paper: 0); > 0 keeps held-out unsafe samples strictly above 0."""
    alpha: float = 0.9
    """alpha of L_lie and of the monitor's condition B(next) <= alpha * B(now) (in (0, 1])."""
    w_lie: float = 1.0
    """Weight of L_lie (consecutive trajectory frames, by the label of the later one)."""
    w_syn: float = 1.0
    """Weight of L_syn = max(0, B(d(z, pi(z), p)) - B(z) + margin_syn) on D, through the frozen d."""
    margin_syn: float = 0.0
    """Margin of L_syn (paper: 0)."""
    w_pi: float = 1.0
    """Weight of L_pi = ||pi - pi_user||^2, on the action box normalised to [-1, 1]."""
    w_approach: float = 0.0
    """Weight of L_approach, our addition to the paper's losses (0 = the paper's
    four losses): on every training trajectory that enters U, over its last
    ``approach_steps`` transitions before the first U frame,
    max(0, B(z_i) - B(z_{i+1}) + margin_approach), with z_{i+1} both the encoded
    next frame and d's one-step prediction of it (recorded action), plus the
    directional pairs of ``escape_steps``. B must rise along paths that run into U
    while they are still in C, so that L_syn (and the monitor's condition) warn a
    turning distance ahead; the one-step conditions alone only see the narrow band
    between C and U (Dubins: 0.2 wide, the car needs about 0.5 to turn)."""
    approach_steps: int = 20
    """Transitions before the first U frame that L_approach covers."""
    margin_approach: float = 0.02
    """Rise of B per transition that L_approach asks for."""
    escape_steps: int = 20
    """L_approach's directional pairs (0 = none): at the last frame of every L_syn
    window where, of the two bounds of the action box held this many steps in the
    true dynamics, one keeps out of U and the other does not, B after the escaping
    bound must be lower by margin_approach than after the other (on d's predictions
    and on the true next frames). A B that only rises with closeness gives the
    one-step condition no say over the action (Dubins: the turn rate moves the
    heading, not the position, in one step)."""

    shield_steps: int = 0
    """Our addition to L_pi (0 = off: the paper's target, the reference action). With n > 0,
    wherever the reference controller, run closed loop for n steps of the true dynamics
    from a training state, enters U (or leaves C, ``shield_stay_in_c``), L_pi's target
    there is the action-box bound that escapes U instead (``shield_escape_steps``). The one-step conditions cannot teach
    pi to turn a turning distance ahead when C itself holds states from which U cannot
    be avoided (Dubins: 0.5 turning radius, 0.2 band); the simulator can, at training
    time. The policy still sees only frames and proprio."""
    shield_escape_steps: int = 20
    """Steps the escaping bound is held when the shielded target is chosen."""
    shield_stay_in_c: bool = False
    """The shield takes over as soon as the reference's rollout leaves C (the band
    between C and U included), not only when it enters U: the escape starts a little
    earlier, which leaves the imitating policy room for small errors."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.shield_steps", self.shield_steps, 0)
        _check_int(f"{path}.shield_escape_steps", self.shield_escape_steps, 1)
        if not isinstance(self.shield_stay_in_c, bool):
            _fail(f"{path}.shield_stay_in_c", "must be true or false")
        for name in ("xi1", "xi2", "w_lie", "w_syn", "w_pi", "w_approach"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)
        _check_int(f"{path}.approach_steps", self.approach_steps, 1)
        _check_int(f"{path}.escape_steps", self.escape_steps, 0)
        for name in ("margin_c", "margin_u", "margin_syn", "margin_approach"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)
        _check_float(f"{path}.alpha", self.alpha, 0.0, 1.0, lo_open=True)
        if self.xi1 <= 0 or self.xi2 <= 0:
            _fail(f"{path}.xi1", "xi1 and xi2 must be > 0")


@dataclass
class SafetyTrainConfig(_Config):
    """Optimisation and the two stopping rules (paper §III-E)."""

    max_steps: int = 4000
    """Hard cap on optimiser steps (policy phase included)."""
    batch_size: int = 256
    """Samples per set (C, U, lie pairs, D windows) per step."""
    lr: float = 1e-3
    """Adam learning rate (barrier and policy)."""
    eval_every: int = 50
    """Steps between convergence checks (and progress lines)."""
    barrier_patience: int = 8
    """The barrier stops when its loss (L_barrier + L_lie + L_syn + L_approach) has not improved
    by barrier_tol (relative) over this many checks; then only the policy trains."""
    barrier_tol: float = 0.02
    """Relative improvement of the barrier's smoothed loss that counts as progress."""
    barrier_min_steps: int = 500
    """The barrier trains at least this many steps."""
    policy_patience: int = 10
    """The policy stops when its loss (L_syn + L_pi) has not improved by policy_tol over this many checks."""
    policy_tol: float = 0.02
    """Relative improvement of the policy's smoothed loss that counts as progress."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (0 = off)."""
    policy_lr_factor: float = 0.3
    """When the barrier stops, the policy's learning rate is multiplied by this (finer imitation)."""

    def validate(self, path: str) -> None:
        _check_float(f"{path}.policy_lr_factor", self.policy_lr_factor, 0.0, 1.0, lo_open=True)
        for name in ("max_steps", "batch_size", "eval_every", "barrier_patience", "policy_patience"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.barrier_min_steps", self.barrier_min_steps, 0)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_float(f"{path}.barrier_tol", self.barrier_tol, 0.0)
        _check_float(f"{path}.policy_tol", self.policy_tol, 0.0)
        _check_float(f"{path}.grad_clip", self.grad_clip, 0.0)


@dataclass
class SafetyDaggerConfig(_Config):
    """Our addition after the joint phase (0 rounds = off, the paper): the policy
    imitates its targets on the states its own closed loop visits (DAgger).

    Each round runs the current pi in the true simulator from ``episodes`` starts of
    the evaluation's kind (pendulum: D; Dubins: C with the straight line to the goal
    through the obstacle; other seeds than the evaluation's), frames rendered by
    lcbc and encoded, for ``steps`` steps; every state an episode visits in D
    before it enters U or reaches the goal joins L_pi's samples with its target
    (the shielded reference when ``loss.shield_steps`` > 0); then pi alone (B
    frozen) trains ``train_steps`` steps on L_syn + L_pi. Imitating on the reference's states alone
    leaves pi unseen states on its own paths, where small errors grow into U."""

    rounds: int = 0
    """Rounds (0 = off)."""
    episodes: int = 200
    """Closed-loop episodes per round."""
    steps: int = 120
    """Steps per episode."""
    train_steps: int = 400
    """Policy optimiser steps per round."""
    seed: int = 1000
    """Seed of the starts of round r: seed + r."""
    final_lr_factor: float = 1.0
    """The rounds' learning rate (train.lr x train.policy_lr_factor) falls geometrically
    to this fraction of itself by the last round (1 = constant): later rounds refine on
    a growing pool instead of chasing the newest states."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.rounds", self.rounds, 0)
        for name in ("episodes", "steps", "train_steps"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_float(f"{path}.final_lr_factor", self.final_lr_factor, 0.0, 1.0, lo_open=True)


@dataclass
class SafetyEvalConfig(_Config):
    """Closed-loop evaluation in the true simulator (frames rendered by lcbc, encoded by the bundle)."""

    episodes: int = 120
    """Closed-loop episodes (pendulum: starts drawn from D; Dubins: starts in C whose
    straight segment to the goal crosses the obstacle)."""
    steps: int = 200
    """Steps per episode (Dubins episodes end at the goal)."""
    settle_steps: int = 50
    """Pendulum: 'reached C and stayed' = in C for each of the last settle_steps states."""
    seed: int = 7
    """Seed of the initial states."""
    filtered: bool = True
    """Dubins: also run the same starts with lcbc.Monitor's filter in the loop (nominal = pi)."""
    nominal_episodes: int = 100
    """Pendulum: episodes from C per nominal (zero, random, adversarial, reference) run
    through the filter by ``lcbc.simulate`` (0 = skip)."""
    viable_episodes: int = 150
    """Dubins: episodes of pi alone from viable crossing starts, with uniform headings and
    heading at the goal within 0.2 rad, by ``lcbc.simulate`` (0 = skip)."""
    verify_grid: list[int] = field(default_factory=lambda: [21, 21])
    """Grid of the small lcbc.verify run recorded in the metrics (empty: skip)."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.episodes", self.episodes, 1)
        _check_int(f"{path}.steps", self.steps, 1)
        _check_int(f"{path}.settle_steps", self.settle_steps, 1)
        _check_int(f"{path}.nominal_episodes", self.nominal_episodes, 0)
        _check_int(f"{path}.viable_episodes", self.viable_episodes, 0)
        _check_int(f"{path}.seed", self.seed, 0)
        if not isinstance(self.filtered, bool):
            _fail(f"{path}.filtered", "must be true or false")
        if not isinstance(self.verify_grid, list) or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in self.verify_grid):
            _fail(f"{path}.verify_grid", f"must be a list of integers >= 2, got {self.verify_grid!r}")


@dataclass
class CertifyConfig(_Config):
    """Stage ``certify`` (our addition to the paper, ARCHITECTURE.md "The certificate"):
    after the paper's joint phase, B is fine-tuned on **true** transitions, then d is
    fine-tuned for B-consistency, then the run-time margin epsilon is calibrated.

    1. B (pi and d frozen), counterexample-guided rounds: each round draws ``pool`` fresh
       states uniformly in D, keeps those with B <= ``band`` plus the previous rounds'
       counterexamples, steps them through the simulator under pi's action (rendered,
       encoded) and trains ``steps_per_round`` steps on the hinge
       max(0, B(x') - alpha B(x) + margin) over the pairs with B(x) <= ``band``, with
       L_barrier on C and U and max(0, B_0 - B) outside C (a falling B is penalised there, so
       the certified set shrinks rather than grows into U).
    2. d (B frozen): H-frame windows near {B <= 0} under candidate actions, latent and
       proprio loss plus ``dyn_w_barrier`` (B(d(h, a)) - B(enc(o')))^2.
    3. epsilon: split-conformal (1 - ``delta``) quantile of the one-sided residual
       B_true(next) - B_model(next) over ``calib_windows`` further windows inside
       {B <= 0}, candidates from the monitor's action grid (seeds disjoint from 1 and 2)."""

    enabled: bool = True
    """Run the stage (false: the bundle is the paper's, with no robust margin)."""
    alpha: float = 0.5
    """The certificate's alpha (the manifest's): B(next) <= alpha B(now). Any alpha in (0, 1)
    makes {B <= 0} invariant; a smaller one leaves more room for epsilon inside."""
    margin: float = 0.03
    """Margin gamma of the true Lie hinge."""
    rounds: int = 24
    """Counterexample rounds of step 1 (the learning rate falls geometrically to
    ``final_lr_factor`` x ``lr`` by the last one). 0: B kept as the barrier stage left it
    (steps 2 and 3 only, e.g. to retune d's fine-tune on a B already certified)."""
    final_lr_factor: float = 0.1
    """Learning rate of the last round of step 1, as a fraction of ``lr``."""
    pool: int = 40000
    """Fresh uniform states of D per round."""
    band: float = 0.05
    """States with B <= band join the round's pairs (and the hinge's mask)."""
    keep: int = 4000
    """Worst counterexamples carried into later rounds."""
    jitter: int = 6
    """Jittered copies of each state with B <= band (and each counterexample) per round:
    Gaussian, ``jitter_scale`` x the spread of those states per state dim. The boundary of
    {B <= 0} is where the condition is hardest and a uniform pool puts few states there."""
    jitter_scale: float = 0.1
    """Standard deviation of the jitter, as a fraction of the near states' spread."""
    steps_per_round: int = 400
    """B optimiser steps per round."""
    batch_size: int = 512
    """Pairs (and C, U, outside-C samples) per step."""
    lr: float = 3e-4
    """Adam learning rate of steps 1 and 2."""
    w_shrink: float = 10.0
    """Weight of max(0, B_0 - B) outside C."""
    w_class: float = 1.0
    """Weight of L_barrier (C and U, the barrier stage's margins)."""
    dyn_windows: int = 24000
    """Training windows of step 2."""
    dyn_steps: int = 1500
    """d optimiser steps of step 2 (0: d unchanged)."""
    dyn_batch: int = 128
    """Windows per d step."""
    dyn_final_lr_factor: float = 1.0
    """d's learning rate falls from ``lr`` to this fraction of it by a cosine over
    ``dyn_steps`` (1: constant). A constant rate leaves d wherever its last noisy steps put
    it, and epsilon reads the tail of d's error."""
    dyn_w_barrier: float = 100.0
    """Weight of the B-consistency term."""
    dyn_band: float = 0.1
    """Windows whose current state has B <= dyn_band (near and inside the certified set)."""
    calib_windows: int = 20000
    """Calibration windows of step 3 (inside {B <= 0})."""
    delta: float = 0.001
    """Miscoverage of epsilon."""
    grid_points: int = 21
    """The monitor's candidate grid per action dim (calibration candidates)."""
    check_states: int = 100000
    """Held-out uniform states of D on which pi's true condition is counted before and
    after step 1 (metrics only; ``lcbc verify --samples`` is the judge)."""
    seed: int = 500
    """Seed of the stage's data: rounds seed + r, windows seed + 100, calibration seed + 200,
    held-out check seed + 300, the read-out's states seed + 400."""
    readout: int = 0
    """Width of B's state read-out; 0: none, step 1 fine-tunes the barrier stage's B. With a
    read-out, step 1 replaces B by B(z, p) = g(r(z), p) (:func:`lcbc_train.certify.fit_readout_barrier`):
    r, an MLP (``readout``, then ``readout`` / 2 wide) from the normalised tokens to the state
    quantities proprio does not carry (:func:`lcbc_train.data.readout_targets`), trained on them
    and frozen; g, a tanh MLP of the barrier stage's size over (r(z), proprio features), first
    regressed onto ``head_target``, then trained on true transitions. A B over a few read-out
    quantities cannot memorise its training states the way a B over every token dim does."""
    readout_states: int = 40000
    """Uniform states of D for the read-out (with their true successors under pi) and for g."""
    readout_steps: int = 6000
    """Adam steps of the read-out (batch ``batch_size``)."""
    head_target: str = "barrier"
    """What g is first regressed onto: ``barrier`` (the barrier stage's B) or, for Dubins only,
    ``turning_circles`` (the reference barrier of :func:`lcbc_train.probe.turning_circle_barrier`
    on the true state, plus ``head_margin``)."""
    head_margin: float = 0.02
    """Added to ``turning_circles`` (a margin that shrinks the set it describes)."""
    head_init_steps: int = 2000
    """Adam steps of g's regression onto ``head_target``."""
    head_steps: int = 3000
    """Adam steps of g on the true conditions (batch 1024 states)."""
    head_class_margin: float = 0.05
    """g's classification margin: B <= -m on viable C, B >= m on U and on non-viable states."""
    w_unsafe: float = 50.0
    """Weight of g's classification term on U and non-viable states (its C term has weight 1)."""
    w_lie_any: float = 20.0
    """Weight of g's hinge max(0, min over the grid of B(x') - alpha B(x) + margin) (some
    candidate meets the true condition)."""
    w_lie_pi: float = 20.0
    """Weight of g's hinge on pi's true transition (pi meets the true condition)."""
    policy_states: int = 0
    """Step 1b (0: pi unchanged): uniform states of D on which pi, B frozen, is regressed onto
    the true condition's targets (:func:`lcbc_train.certify.fit_policy`), seed + 500."""
    policy_steps: int = 3000
    """Adam steps of step 1b (batch ``batch_size``)."""

    def validate(self, path: str) -> None:
        if not isinstance(self.enabled, bool):
            _fail(f"{path}.enabled", "must be true or false")
        _check_float(f"{path}.alpha", self.alpha, 0.0, 1.0, lo_open=True)
        _check_float(f"{path}.delta", self.delta, 0.0, 1.0, lo_open=True, hi_open=True)
        _check_float(f"{path}.final_lr_factor", self.final_lr_factor, 0.0, 1.0, lo_open=True)
        _check_float(f"{path}.dyn_final_lr_factor", self.dyn_final_lr_factor, 0.0, 1.0)
        for name in ("margin", "band", "w_shrink", "w_class", "dyn_w_barrier", "dyn_band"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_int(f"{path}.jitter", self.jitter, 0)
        _check_float(f"{path}.jitter_scale", self.jitter_scale, 0.0)
        _check_int(f"{path}.rounds", self.rounds, 0)
        for name in ("pool", "keep", "steps_per_round", "batch_size", "dyn_windows", "dyn_batch",
                     "calib_windows", "grid_points", "check_states"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.dyn_steps", self.dyn_steps, 0)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_int(f"{path}.readout", self.readout, 0)
        if self.readout == 1:
            _fail(f"{path}.readout", "must be 0 (no read-out) or >= 2, got 1")
        _check_int(f"{path}.policy_states", self.policy_states, 0)
        for name in ("readout_states", "readout_steps", "head_steps", "policy_steps"):
            _check_int(f"{path}.{name}", getattr(self, name), 1)
        _check_int(f"{path}.head_init_steps", self.head_init_steps, 0)
        _check_choice(f"{path}.head_target", self.head_target, ("barrier", "turning_circles"))
        for name in ("head_margin", "head_class_margin", "w_unsafe", "w_lie_any", "w_lie_pi"):
            _check_float(f"{path}.{name}", getattr(self, name), 0.0)


@dataclass
class ManeuverValuesConfig(_Config):
    """Stage ``maneuver-values`` (our addition, ARCHITECTURE.md "Maneuver values"): a model of
    which constant maneuver, held, keeps the system clear of U, fitted on the bundle's encoder
    to the true system's trajectories, and the margin κ of the filter's recovery gate
    (:mod:`lcbc_train.maneuver_values`)."""

    enabled: bool = False
    """Run the stage in ``lcbc-train safety`` (the ``maneuver-values`` command runs it anyway)."""
    points: int = 2
    """Maneuvers per action dim over the action box (2: its bounds, Dubins' two full turns)."""
    hold_steps: int = 80
    """Steps each maneuver is held in the value's definition (Dubins: a full turn is 63)."""
    states: int = 40000
    """Training states drawn uniformly in D."""
    edge_states: int = 80000
    """Training states near the edge of viability (best value within ``edge_band`` of 0)."""
    edge_band: float = 0.1
    """What "near the edge" means, in the value's unit."""
    held_out: int = 4000
    """Held-out states of each kind (uniform, near the edge) for the metrics."""
    steps: int = 16000
    """Adam steps (cosine rate)."""
    batch: int = 256
    """Batch size."""
    lr: float = 1e-3
    """Initial learning rate."""
    hidden: int = 512
    """Hidden width of the MLP. On the shipped Dubins bundle 512 wide with 80 000 edge states
    and 16 000 steps gave a held-out RMSE of 0.009 m and κ 0.020 (256, 40 000 and 8000: 0.013 m,
    κ 0.027; train/README.md, "Maneuver values")."""
    layers: int = 2
    """Hidden layers of the MLP."""
    calib_windows: int = 4000
    """Windows near the edge on which κ is calibrated (fresh states, H-1 true steps of history
    under random actions, a uniform candidate action)."""
    delta: float = 0.05
    """Miscoverage of κ's conformal quantile."""
    seed: int = 0
    """Seed of the states, the weights and the batches."""

    def validate(self, path: str) -> None:
        if not isinstance(self.enabled, bool):
            _fail(f"{path}.enabled", "must be true or false")
        for name, lo in (("points", 1), ("hold_steps", 1), ("states", 0), ("edge_states", 0), ("held_out", 10),
                         ("steps", 1), ("batch", 1), ("hidden", 1), ("layers", 1), ("calib_windows", 10),
                         ("seed", 0)):
            _check_int(f"{path}.{name}", getattr(self, name), lo)
        if self.states + self.edge_states < 10:
            _fail(f"{path}.states", "states + edge_states must be >= 10")
        _check_float(f"{path}.edge_band", self.edge_band, 0.0, lo_open=True)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_float(f"{path}.delta", self.delta, 0.0, 1.0, lo_open=True, hi_open=True)


@dataclass
class PolicyRefitConfig(_Config):
    """Stage ``refit-policy`` (our addition, ARCHITECTURE.md "The refitted policy"): pi fitted
    anew, on the bundle's encoder, to the true-state shielded reference (``safety.loss``'s
    shield) on states near the edge of viability and on its own closed loop
    (:mod:`lcbc_train.refit_policy`)."""

    enabled: bool = False
    """Run the stage in ``lcbc-train safety`` (the ``refit-policy`` command runs it anyway)."""
    hidden: int = 512
    """Hidden width of the new pi (a tanh MLP, as the barrier stage's)."""
    layers: int = 2
    """Hidden layers of the new pi."""
    states: int = 40000
    """Training states drawn uniformly in D."""
    edge_states: int = 80000
    """Training states near the edge of viability: the better of the action box's two
    bounds, held ``edge_hold_steps`` steps, clears U by less than ``edge_band``."""
    edge_band: float = 0.1
    """What "near the edge" means (the maneuver values' unit)."""
    edge_hold_steps: int = 80
    """Steps the bounds are held in the edge's definition."""
    steps: int = 6000
    """Adam steps on the states (cosine rate from ``lr``)."""
    rounds: int = 3
    """DAgger rounds: pi's closed loop visits states, the shield labels them, pi trains again."""
    round_episodes: int = 400
    """Episodes of each round (Dubins: half crossing starts with uniform headings, half
    crossing starts heading at the goal within ``heading_tol``; the pendulum: starts in D)."""
    round_steps: int = 120
    """Steps of each round's episodes."""
    round_train_steps: int = 3000
    """Adam steps after each round (cosine rate from ``round_lr``), on all states so far."""
    heading_tol: float = 0.2
    """Dubins: the heading spread of half of each round's starts, radians."""
    output: str = "bins"
    """``bins``: pi classifies over ``bins`` action levels and acts on the most likely
    (:class:`lcbc_train.refit_policy.BinnedPolicy`, cross-entropy to the target's nearest level;
    1-D action boxes); ``regression``: the barrier stage's sigmoid head and L_pi's squared error."""
    bins: int = 21
    """Action levels of a binned pi, evenly spaced over the box, both bounds included."""
    batch: int = 512
    """Batch size."""
    lr: float = 1e-3
    """Initial learning rate of the first fit."""
    round_lr: float = 3e-4
    """Initial learning rate of each round's fit."""
    seed: int = 0
    """Seed of the states, the starts, the weights and the batches."""

    def validate(self, path: str) -> None:
        if not isinstance(self.enabled, bool):
            _fail(f"{path}.enabled", "must be true or false")
        for name, lo in (("hidden", 1), ("layers", 1), ("states", 0), ("edge_states", 0), ("edge_hold_steps", 1),
                         ("steps", 1), ("rounds", 0), ("round_episodes", 1), ("round_steps", 1),
                         ("round_train_steps", 1), ("batch", 1), ("seed", 0)):
            _check_int(f"{path}.{name}", getattr(self, name), lo)
        if self.states + self.edge_states < 10:
            _fail(f"{path}.states", "states + edge_states must be >= 10")
        _check_float(f"{path}.edge_band", self.edge_band, 0.0, lo_open=True)
        _check_float(f"{path}.heading_tol", self.heading_tol, 0.0, math.pi)
        _check_float(f"{path}.lr", self.lr, 0.0, lo_open=True)
        _check_float(f"{path}.round_lr", self.round_lr, 0.0, lo_open=True)
        _check_choice(f"{path}.output", self.output, ("bins", "regression"))
        _check_int(f"{path}.bins", self.bins, 2)


@dataclass
class SafetySection(_Config):
    """The safety stages (paper §III-B–E): the barrier/policy stage, the certificate, the
    bundle and its evaluation. ``RunConfig.safety``; a stage runs with it as a
    :class:`SafetyConfig` (``RunConfig.safety_config``)."""

    data: SafetyDataConfig = field(default_factory=SafetyDataConfig)
    """C, U, D data."""
    barrier: MLPConfig = field(default_factory=MLPConfig)
    """Barrier B(z, p): tanh MLP, unbounded linear output."""
    policy: MLPConfig = field(default_factory=MLPConfig)
    """Policy pi(z, p): tanh MLP, sigmoid output scaled to the action box (see policy_overshoot)."""
    policy_overshoot: float = 0.05
    """The policy's sigmoid spans the action box widened by this fraction of its
    half-width on each side, then is clipped to the box: a plain sigmoid only
    approaches the bounds (its gradient vanishes there), so saturated reference
    actions (the clipped PD's ±6 N·m) would be missed by a little, which decides
    recoveries at the edge of the torque limit. 0 = the plain sigmoid."""
    loss: SafetyLossConfig = field(default_factory=SafetyLossConfig)
    """Loss weights, margins and alpha."""
    train: SafetyTrainConfig = field(default_factory=SafetyTrainConfig)
    """Optimiser and stopping rules."""
    dagger: SafetyDaggerConfig = field(default_factory=SafetyDaggerConfig)
    """The policy's closed-loop imitation rounds after the joint phase (off by default)."""
    certify: CertifyConfig = field(default_factory=CertifyConfig)
    """The certificate on true transitions, d for B-consistency, the calibrated margin."""
    maneuver_values: ManeuverValuesConfig = field(default_factory=ManeuverValuesConfig)
    """The maneuver values and the recovery gate's margin (after the bundle is written)."""
    refit_policy: PolicyRefitConfig = field(default_factory=PolicyRefitConfig)
    """pi fitted anew to the true-state shield (after the bundle is written)."""
    eval: SafetyEvalConfig = field(default_factory=SafetyEvalConfig)
    """Closed-loop evaluation written into the manifest."""
    parity_batch: int = 4
    """Samples of each model's parity set in parity.json."""
    atol: float = 1e-4
    """Maximum torch/onnxruntime difference accepted at export (max abs)."""

    def validate(self, path: str) -> None:
        _check_int(f"{path}.parity_batch", self.parity_batch, 1)
        _check_float(f"{path}.policy_overshoot", self.policy_overshoot, 0.0, 1.0)
        _check_float(f"{path}.atol", self.atol, 0.0, lo_open=True)


@dataclass
class SafetyConfig(SafetySection):
    """What a safety stage runs with: the run's ``env``, ``seed``, ``threads`` and ``device``
    joined with its safety section (``RunConfig.safety_config``). It is the form a safety
    stage's ``config.json`` and the manifest's ``training.config.barrier_policy`` record."""

    env: str = "pendulum"
    """Environment id."""
    seed: int = 0
    """Seed of torch and numpy (weights, batches)."""
    threads: int = 1
    """torch intra-op CPU threads (0 = torch's default)."""
    device: str = "auto"
    """Where ``barrier-policy`` and ``certify`` train: ``cpu``, ``cuda`` or ``auto`` (CUDA when
    torch sees a device, else the CPU). ``bundle`` and ``evaluate-bundle`` always run on the CPU
    (ONNX export, onnxruntime); weights are saved from CPU copies. ``cuda`` without a CUDA device
    is an error (``lcbc-train``: exit code 2). Configs written before this field load as ``auto``."""

    def validate(self, path: str) -> None:
        super().validate(path)
        _check_choice(f"{path}.env", self.env, ENVS)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_int(f"{path}.threads", self.threads, 0, 1024)
        _check_choice(f"{path}.device", self.device, DEVICES)
        if self.certify.head_target == "turning_circles" and self.env != "dubins":
            _fail(f"{path}.certify.head_target", f"turning_circles is Dubins' reference barrier, env is {self.env!r}")


def safety_section(env: str) -> SafetySection:
    """The safety section of the shipped bundle of ``env`` (both named configurations)."""
    _check_choice("env", env, ENVS)
    if env == "pendulum":
        # d's fine-tune: 4000 steps with a falling rate. 1500 at a constant rate (the first
        # pendulum bundle's) left epsilon anywhere in 0.04-0.10 on rebuilds, and 4000 at a
        # constant rate an unsound margin; train/README.md, "The pendulum from nothing"
        return SafetySection(data=SafetyDataConfig(samples_per_set=8000),
                             certify=CertifyConfig(dyn_steps=4000, dyn_final_lr_factor=0.05))
    return SafetySection(data=SafetyDataConfig(reference_steps=60, random_episodes=400),
                         loss=SafetyLossConfig(w_syn=50.0, w_approach=50.0, shield_steps=20, shield_stay_in_c=True),
                         train=SafetyTrainConfig(max_steps=2000, policy_lr_factor=1.0),
                         dagger=SafetyDaggerConfig(rounds=10, final_lr_factor=0.3),
                         # Dubins' certified set is most of D (the pendulum's is a sliver), so a
                         # uniform pool already covers it: fewer, smaller rounds with one jittered
                         # copy (24 rounds of 40 000 with 6 copies took 169 s a round here). The
                         # read-out B and pi's fit (certify.readout, policy_states) stay off: on this
                         # world model they cut pi's true violations by a third but made d's error
                         # in B three times larger (ARCHITECTURE.md, "The certificate"). d's
                         # fine-tune as the pendulum's: on the same B, 1500 steps at a constant
                         # rate gave epsilon 0.128, these 0.113 (train/README.md)
                         certify=CertifyConfig(rounds=12, pool=20000, jitter=1,
                                               dyn_steps=4000, dyn_final_lr_factor=0.05),
                         # the lookahead ranks the two full turns by value, and an action must
                         # leave one of them saving (ARCHITECTURE.md, "Maneuver values")
                         maneuver_values=ManeuverValuesConfig(enabled=True),
                         # pi imitates the shield on the edge's states: the barrier stage's pi
                         # entered U from 15 of 150 viable crossing starts heading at the goal
                         # (ARCHITECTURE.md, "The refitted policy")
                         refit_policy=PolicyRefitConfig(enabled=True))


@dataclass
class RunConfig(_Config):
    """One training run: encoder, pretraining, dynamics, export, and the safety stages."""

    name: str = "pendulum-cpu"
    """Run name (recorded; the run directory is chosen on the command line)."""
    env: str = "pendulum"
    """Environment id; every data section must use it."""
    seed: int = 0
    """Seed of torch and numpy for every stage (weights, batches, masks)."""
    threads: int = 1
    """torch intra-op CPU threads (0 = torch's default)."""
    device: str = "auto"
    """``cpu``, ``cuda`` or ``auto`` (CUDA when torch sees a device, else the CPU). Export always
    runs on the CPU. ``cuda`` without a CUDA device is an error (``lcbc-train``: exit code 2)."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """The frozen encoder."""
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    """Its self-supervised pretraining (``small`` only)."""
    dynamics: TrainDynamicsConfig = field(default_factory=TrainDynamicsConfig)
    """The transition model and its training."""
    export: ExportConfig = field(default_factory=ExportConfig)
    """ONNX export and parity check."""
    safety: SafetySection = field(default_factory=SafetySection)
    """The safety stages on the run's world model: B and pi, the certificate, the bundle.
    Configs written before this section load with its defaults."""

    def safety_config(self) -> SafetyConfig:
        """The configuration a safety stage runs with: this run's env, seed, threads and
        device, and its safety section."""
        fields = {f.name: getattr(self.safety, f.name) for f in dataclasses.fields(SafetySection)}
        return SafetyConfig(env=self.env, seed=self.seed, threads=self.threads, device=self.device, **fields)

    def validate(self, path: str) -> None:
        if not isinstance(self.name, str) or not self.name:
            _fail(f"{path}.name", "must be a non-empty string")
        _check_choice(f"{path}.env", self.env, ENVS)
        _check_int(f"{path}.seed", self.seed, 0)
        _check_int(f"{path}.threads", self.threads, 0, 1024)
        _check_choice(f"{path}.device", self.device, DEVICES)
        s = self.encoder.frame_size
        for sect in ("pretrain", "dynamics"):
            d = getattr(self, sect).data
            if d.env != self.env:
                _fail(f"{path}.{sect}.data.env", f"must equal env {self.env!r}, got {d.env!r}")
            if d.frame_size != s:
                _fail(f"{path}.{sect}.data.frame_size", f"must equal the encoder's input size {s}, got {d.frame_size}")


def preset(env: str, name: str = "cpu") -> RunConfig:
    """The named configuration ``name`` (``cpu`` or ``paper``) of ``env``."""
    _check_choice("env", env, ENVS)
    _check_choice("config", name, PRESETS)
    periodic = env == "dubins"
    if name == "cpu":
        return RunConfig(
            name=f"{env}-cpu", env=env, safety=safety_section(env),
            encoder=EncoderConfig(kind="small"),
            pretrain=(PretrainConfig(data=DataConfig(env=env, episodes=200, seed=1000)) if env == "pendulum"
                      # Dubins: the car must be resolved at the scale of one step (ARCHITECTURE.md,
                      # "The certificate"): a plain auto-encoder with the state probe, longer
                      else PretrainConfig(data=DataConfig(env=env, episodes=600, seed=1000), mask_ratio=0.0,
                                          steps=2000, probe_weight=10.0)),
            dynamics=TrainDynamicsConfig(
                data=DataConfig(env=env, episodes=1000, steps=50, seed=0),
                model=DynamicsConfig(proprio_periodic=periodic),
                # Dubins' latent motion (a small car, 3-D state) needs more updates
                steps=1500 if env == "pendulum" else 3500,
            ),
        )
    size = 224
    return RunConfig(
        name=f"{env}-paper", env=env, threads=0, safety=safety_section(env),
        encoder=EncoderConfig(kind="dinov2", dinov2=Dinov2Config(frame_size=size)),
        pretrain=PretrainConfig(data=DataConfig(env=env, episodes=2, frame_size=size, seed=1000), steps=1),
        dynamics=TrainDynamicsConfig(
            data=DataConfig(env=env, episodes=1000, steps=50, frame_size=size, seed=0, chunk=50),
            model=DynamicsConfig(width=384, depth=6, heads=6, mlp_ratio=4.0, action_embed=10,
                                 proprio_embed=10, proprio_periodic=periodic),
            steps=20000, batch_size=32, lr=5e-4, warmup_steps=500, eval_windows=4096,
        ),
        export=ExportConfig(parity_batch=2),
    )


def safety_preset(env: str) -> SafetyConfig:
    """The safety stages' configuration of the shipped bundle of ``env`` (the ``cpu`` preset's)."""
    return preset(env).safety_config()


def _coerce(path: str, hint: Any, text: str) -> Any:
    if hint is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        _fail(path, f"must be true or false, got {text!r}")
    if hint is int:
        try:
            return int(text)
        except ValueError:
            _fail(path, f"must be an integer, got {text!r}")
    if hint is float:
        try:
            return float(text)
        except ValueError:
            _fail(path, f"must be a number, got {text!r}")
    return text


def apply_overrides(cfg: Any, overrides: list[str]) -> Any:
    """Apply ``a.b.c=value`` overrides (lists of integers as ``a.b=1,2``) to ``cfg`` (a
    ``RunConfig`` or a ``SafetyConfig``) and re-validate the whole config."""
    root = type(cfg)
    name = root.__name__
    data = cfg.to_dict()
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r}: expected field=value")
        key, text = item.split("=", 1)
        parts = key.strip().split(".")
        cls: Any = root
        node = data
        for i, part in enumerate(parts):
            hints = typing.get_type_hints(cls)
            if part not in hints:
                raise ValueError(f"{name}.{'.'.join(parts[:i + 1])}: unknown field")
            hint = hints[part]
            if i == len(parts) - 1:
                if dataclasses.is_dataclass(hint):
                    raise ValueError(f"{name}.{key}: is a section, name one of its fields")
                if typing.get_origin(hint) is list:
                    t = text.strip()
                    node[part] = [int(v) for v in t.split(",")] if t else []
                else:
                    node[part] = _coerce(f"{name}.{key}", hint, text.strip())
            else:
                if not dataclasses.is_dataclass(hint):
                    raise ValueError(f"{name}.{'.'.join(parts[:i + 1])}: is not a section")
                node = node[part]
                cls = hint
    return root.from_dict(data)


def field_docs(cls: type) -> dict[str, str]:
    """The docstring of each field of dataclass ``cls`` (from its source and its bases')."""
    docs: dict[str, str] = {}
    for c in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):
        body = ast.parse(textwrap.dedent(inspect.getsource(c))).body[0].body  # type: ignore[attr-defined]
        for prev, node in zip(body, body[1:]):
            if isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name) \
                    and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) \
                    and isinstance(node.value.value, str):
                docs[prev.target.id] = " ".join(node.value.value.split())
    return docs


def describe(cls: type = None, prefix: str = "") -> list[str]:  # type: ignore[assignment]
    """Lines ``dotted.field (type, default): doc`` for every field, recursively."""
    cls = cls or RunConfig
    lines = []
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    default = cls()
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            lines.append(f"{prefix}{f.name}: {docs.get(f.name, '')}")
            lines.extend(describe(hint, f"{prefix}{f.name}."))
        else:
            lines.append(f"{prefix}{f.name} ({hint.__name__}, default {getattr(default, f.name)!r}): "
                         f"{docs.get(f.name, '')}")
    return lines


def dumps(cfg: _Config) -> str:
    return json.dumps(cfg.to_dict(), indent=2, sort_keys=True)
