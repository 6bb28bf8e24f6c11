"""Argument checks shared by modules that must not import torch (configs, the command line)."""
from __future__ import annotations

import math

__all__ = ["check_rate", "check_device_name", "check_precision", "PRECISIONS"]

PRECISIONS = ("auto", "fp32", "bf16")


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


def check_device_name(name: str) -> str:
    """Validate a device string (``auto``, ``cpu``, ``cuda``, ``cuda:N``, ``mps``); returns it."""
    name = str(name).strip()
    if name in ("auto", "cpu", "cuda", "mps") or (name.startswith("cuda:") and name[5:].isdigit()):
        return name
    raise ValueError(f"device must be one of auto, cpu, cuda, cuda:N (N an index) or mps, got {name!r}")


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision
