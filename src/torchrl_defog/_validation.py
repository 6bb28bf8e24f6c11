"""Argument checks shared by modules that must not import torch (configs, the command line)."""
from __future__ import annotations

import math

__all__ = ["check_rate"]


def check_rate(value: float, name: str = "drop_rate") -> float:
    """Validate a probability and return it as a float.

    Raises ``ValueError`` naming ``name`` and the value when it is not a finite number in
    ``[0, 1]``.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if math.isnan(v) or not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v
