"""lcbc: learned control barrier certificates in the latent space of a world model.

The simulation layer, from Rust: batched numpy functions over ``(N, state_dim)``
arrays for the ``"pendulum"`` and ``"dubins"`` environments, seeded data
generation, and Gymnasium environments in :mod:`lcbc.envs` (registered as
``lcbc/Pendulum-v0`` and ``lcbc/Dubins-v0`` when Gymnasium is installed).
Bad shapes, dtypes, sizes or names raise ``ValueError`` or ``TypeError``.
"""

from __future__ import annotations

from ._lcbc import (
    EpisodeStream,
    Renderer,
    __version__,
    contains,
    env_info,
    generate,
    proprio,
    reference_action,
    render,
    sample,
    step,
)

from ._lcbc import BundleError, ConfigError, InferenceError, InputError, LcbcError, Monitor, RuntimeLoadError  # noqa: F401
from ._lcbc import simulate, verify  # noqa: F401

ENVS = ("pendulum", "dubins")
SETS = ("C", "U", "D")

__all__ = [
    "ENVS",
    "SETS",
    "EpisodeStream",
    "Renderer",
    "__version__",
    "contains",
    "env_info",
    "generate",
    "proprio",
    "reference_action",
    "render",
    "sample",
    "simulate",
    "step",
    "verify",
]

try:  # Gymnasium is optional: `pip install lcbc[gym]`.
    from . import envs  # noqa: F401

    envs.register()
    __all__.append("envs")
except ImportError:  # pragma: no cover - exercised only without gymnasium
    pass
