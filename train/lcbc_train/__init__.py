"""lcbc_train: the frozen encoder and the latent world model of lcbc, exported to ONNX.

Where things are: ``config`` (dataclass configs, presets ``cpu``/``paper``),
``data`` (episodes from the ``lcbc`` wheel, encoding, windows), ``encoder/``
(``small`` MAE ViT, ``dinov2`` ViT-S/14), ``dynamics`` (the transition model),
``losses`` (every loss), ``pretrain_encoder`` / ``train_dynamics`` /
``evaluate`` / ``export`` (one module per stage), ``cli`` (``lcbc-train``).
"""

__version__ = "0.1.0"
