"""Device and precision settings of a run, resolved in one place.

``device``: ``"auto"`` (CUDA if available, else CPU), ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or
``"mps"``. ``precision``: ``"fp32"``, ``"bf16"`` (autocast to bfloat16 with fp32 master weights,
optimiser state and loss reductions) or ``"auto"`` (the fastest one that passes the parity tests
on that device: bf16 on CUDA with bf16 support and on CPUs with AMX-BF16, where it measured
faster at every model size from the small presets' 64-wide model to the paper's, fp32
otherwise; see BENCHMARKS.md for the measurements behind the rule).
"""
from __future__ import annotations

import contextlib

import torch

from ._validation import PRECISIONS, check_device_name, check_precision

__all__ = ["DEVICES", "PRECISIONS", "resolve_device", "resolve_precision", "autocast", "cpu_has_amx_bf16"]

DEVICES = ("auto", "cpu", "cuda", "cuda:N", "mps")


def resolve_device(name: str = "auto") -> torch.device:
    """The torch device for ``name``; a requested accelerator that is missing raises."""
    name = check_device_name(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r} requested but CUDA is not available (use --device cpu or auto)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(
                f"device {name!r} requested but only {torch.cuda.device_count()} CUDA device(s) exist"
            )
    if device.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ValueError(f"device {name!r} requested but MPS is not available (use --device cpu or auto)")
    return device


def cpu_has_amx_bf16() -> bool:
    """Whether this CPU has AMX-BF16 (oneDNN then runs bf16 matmuls several times faster)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return "amx_bf16" in line.split()
    except OSError:
        pass
    return False


def resolve_precision(precision: str, device: torch.device) -> str:
    """``"fp32"`` or ``"bf16"`` for ``precision`` on ``device`` (``"auto"``: see the module doc)."""
    check_precision(precision)
    if precision != "auto":
        if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
            raise ValueError(f"precision 'bf16' requested but {device} does not support bfloat16")
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    if device.type == "cpu" and cpu_has_amx_bf16():
        return "bf16"
    return "fp32"


def autocast(device: torch.device, precision: str):
    """The autocast context of ``precision`` on ``device`` (a no-op context for fp32)."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
