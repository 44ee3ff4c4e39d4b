"""lcbc: learned control barrier certificates in the latent space of a world model.

The simulation layer, from Rust: batched numpy functions over ``(N, state_dim)``
arrays for the ``"pendulum"`` and ``"dubins"`` environments, seeded data
generation, and Gymnasium environments in :mod:`lcbc.envs` (registered as
``lcbc/Pendulum-v0`` and ``lcbc/Dubins-v0`` when Gymnasium is installed).
Bad shapes, dtypes, sizes or names raise ``ValueError`` or ``TypeError``.

The run-time monitor is :class:`Monitor` (its errors are :class:`LcbcError`
and its subclasses); :func:`simulate` and :func:`verify` are the command
line's ``simulate`` and ``verify``. A bundle is a folder or the name of a
shipped bundle (:func:`bundles` lists them).
"""

from ._lcbc import (
    BundleError,
    ConfigError,
    EpisodeStream,
    InferenceError,
    InputError,
    LcbcError,
    Monitor,
    Renderer,
    RuntimeLoadError,
    SamplingError,
    __version__,
    bundles,
    contains,
    env_info,
    generate,
    onnx_runtime_log,
    proprio,
    reference_action,
    render,
    sample,
    simulate,
    step,
    verify,
    verify_merge,
    viable,
)

ENVS = ("pendulum", "dubins")
"""The environment names."""
SETS = ("C", "U", "D")
"""The set names: C (safe), U (unsafe), D (the state domain)."""

__all__ = [
    "ENVS",
    "SETS",
    "BundleError",
    "ConfigError",
    "EpisodeStream",
    "InferenceError",
    "InputError",
    "LcbcError",
    "Monitor",
    "Renderer",
    "RuntimeLoadError",
    "SamplingError",
    "__version__",
    "bundles",
    "contains",
    "env_info",
    "generate",
    "onnx_runtime_log",
    "proprio",
    "reference_action",
    "render",
    "sample",
    "simulate",
    "step",
    "verify",
    "verify_merge",
    "viable",
]

try:  # Gymnasium is optional: `pip install lcbc[gym]`.
    from . import envs

    envs.register()
    __all__ += ["envs"]
except ImportError:  # pragma: no cover - exercised only without gymnasium
    pass
