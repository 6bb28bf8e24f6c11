"""The configuration of the dynamics stage (:func:`~torchrl_defog.trainers.dynamics.train_dynamics`,
``defog dynamics``). Torch-free: the command line builds its options from it."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = ["DynamicsConfig"]


@dataclass
class DynamicsConfig:
    """How :func:`~torchrl_defog.trainers.dynamics.train_dynamics` builds and trains the model.

    Examples:
        >>> from torchrl_defog.configs.dynamics import DynamicsConfig
        >>> DynamicsConfig(steps=500).ensemble_size
        5
        >>> DynamicsConfig(holdout=1.5)
        Traceback (most recent call last):
        ...
        ValueError: DynamicsConfig.holdout must be in (0, 1), got 1.5
    """

    hidden: int = 256
    """Units per hidden layer."""
    depth: int = 3
    """Hidden layers."""
    ensemble_size: int = 5
    """Networks in the ensemble (their mean is the prediction, their spread an output); five
    measured better than one (``benchmarks/predicted_ensemble.py``)."""
    predict_reward: bool = False
    """Also learn the reward (for a predicted return-to-go)."""
    steps: int = 20000
    """Adam steps."""
    batch_size: int = 256
    """Transitions per step."""
    lr: float = 1e-3
    """Adam learning rate."""
    holdout: float = 0.1
    """Share of the episodes held out for the open-loop error."""
    horizon: int = 20
    """The open-loop error is reported for k from 1 to horizon steps."""
    seed: int = 0
    """Fixes the split, the initialisation and the batches."""

    def __post_init__(self):
        for name in ("hidden", "depth", "ensemble_size", "steps", "batch_size", "horizon"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"DynamicsConfig.{name} must be an integer >= 1, got {value!r}")
        if not (0.0 < float(self.holdout) < 1.0):
            raise ValueError(f"DynamicsConfig.holdout must be in (0, 1), got {self.holdout!r}")
        if not (math.isfinite(float(self.lr)) and self.lr > 0):
            raise ValueError(f"DynamicsConfig.lr must be a positive number, got {self.lr!r}")

    @classmethod
    def field_names(cls) -> list:
        return [f.name for f in fields(cls)]
