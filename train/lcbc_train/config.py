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
DEVICES = ("cpu", "cuda", "auto")  # --device / RunConfig.device / SafetyConfig.device (auto: CUDA when present)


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
    """Fraction of patches hidden from the encoder."""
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

    def validate(self, path: str) -> None:
        _check_float(f"{path}.probe_weight", self.probe_weight, 0.0)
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
    ``external_data=False``; 10-60 s per model). Both write one file and pass parity."""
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
class RunConfig(_Config):
    """One world-model run: encoder, pretraining, dynamics, export."""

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
            name=f"{env}-cpu", env=env,
            encoder=EncoderConfig(kind="small"),
            pretrain=PretrainConfig(data=DataConfig(env=env, episodes=200, seed=1000)),
            dynamics=TrainDynamicsConfig(
                data=DataConfig(env=env, episodes=1000, steps=50, seed=0),
                model=DynamicsConfig(proprio_periodic=periodic),
                # Dubins' latent motion (a small car, 3-D state) needs more updates
                steps=1500 if env == "pendulum" else 3500,
            ),
        )
    size = 224
    return RunConfig(
        name=f"{env}-paper", env=env, threads=0,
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
    """The docstring of each field of dataclass ``cls`` (from its source)."""
    src = textwrap.dedent(inspect.getsource(cls))
    body = ast.parse(src).body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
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
