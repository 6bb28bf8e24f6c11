"""Device and precision settings of a run, resolved in one place.

``device``: ``"auto"`` (CUDA if available, else CPU), ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or
``"mps"``. ``precision``: ``"fp32"``, ``"bf16"`` (autocast to bfloat16 with fp32 master weights,
optimiser state and loss reductions) or ``"auto"`` (the fastest one that passes the parity tests
on that device: bf16 on CUDA with bf16 support and on CPUs with AMX-BF16, where it measured
faster at every model size from the small presets' 64-wide model to the paper's, fp32
otherwise; see BENCHMARKS.md for the measurements behind the rule).

An explicit ``"bf16"`` on a CPU without fast bf16 matmuls (no ``amx_bf16`` / ``avx512_bf16``
flag) is refused: there a bf16 matmul runs in ATen's reference kernel, and a training step
measured 13x slower than fp32 (:data:`SLOW_BF16_NOTE`). ``allow_slow=True`` (CLI
``--allow-slow-precision``) runs it anyway.
"""
from __future__ import annotations

import contextlib

import torch

from ._validation import PRECISIONS, check_device_name, check_precision

__all__ = ["DEVICES", "PRECISIONS", "resolve_device", "resolve_precision", "autocast", "cpu_has_amx_bf16",
           "cpu_has_fast_bf16", "cpu_flags", "cpu_model", "check_precision_speed", "SlowPrecisionError",
           "check_compile", "SlowCompileError", "set_num_threads"]

#: What a bf16 step costs on a CPU without fast bf16 matmuls (measured, BENCHMARKS.md).
SLOW_BF16_NOTE = ("a DeFog training step at 128/3/1, batch 64 measured 3446 ms in bf16 against 260 ms in fp32 "
                  "(13x slower) on an AMD EPYC with AVX2 only")


class SlowPrecisionError(ValueError):
    """A precision the device has no fast kernels for, requested explicitly."""


#: What compiling the DeFog training step measured on CPUs (benchmarks/bench_compile.py, BENCHMARKS.md).
CPU_COMPILE_NOTE = ("on the project's CPUs every way of compiling the DeFog training step measured slower than "
                    "eager (AMD EPYC AVX2, benchmarks/bench_compile.py: the actor, the loss forward+backward, "
                    "plus a compiled optimiser, the whole step with compiled autograd: 0.74-0.82x at 128/3/1 "
                    "and 64/2/1, batch 64, after 18-51 s of compilation; Intel AMX: actor-only 0.90-0.98x)")


class SlowCompileError(ValueError):
    """``compile=True`` where it measured slower than eager (CPUs)."""


def check_compile(compile: bool, device, *, allow: bool = False) -> None:
    """Refuse ``compile=True`` on a CPU (one line with the measured ratio) unless ``allow``;
    CUDA keeps it."""
    if compile and not allow and torch.device(device).type == "cpu":
        raise SlowCompileError(
            f"compile=True on the CPU: {CPU_COMPILE_NOTE}; compile stays for CUDA. Train eagerly, or pass "
            "allow_cpu_compile=True (CLI: --allow-cpu-compile) to compile anyway"
        )

DEVICES = ("auto", "cpu", "cuda", "cuda:N", "mps")


def set_num_threads(n: int) -> None:
    """torch's intra-op threads: ``n`` >= 1, or 0 to leave torch's default (one per core) alone.
    ``RunConfig.num_threads``'s default, 1, is the benchmark's choice (BENCHMARKS.md, "Threads")."""
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"num_threads must be an integer >= 0 (0: torch's default), got {n!r}")
    if n:
        torch.set_num_threads(int(n))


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
    return "amx_bf16" in cpu_flags()


def cpu_flags() -> set:
    """The CPU's feature flags from ``/proc/cpuinfo`` (empty where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def cpu_model() -> str:
    """The CPU model name from ``/proc/cpuinfo`` (``platform.processor()`` otherwise)."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "this CPU"


def cpu_has_fast_bf16() -> bool:
    """Whether oneDNN has fast bf16 matmul kernels on this CPU (AMX-BF16 or AVX512-BF16)."""
    flags = cpu_flags()
    return bool({"amx_bf16", "avx512_bf16"} & flags)


def check_precision_speed(precision: str, device: torch.device, *, allow_slow: bool = False) -> None:
    """Refuse ``precision="bf16"`` on a CPU without fast bf16 matmuls (one line naming the CPU
    feature and the measured slowdown) unless ``allow_slow``."""
    if precision == "bf16" and torch.device(device).type == "cpu" and not allow_slow and not cpu_has_fast_bf16():
        raise SlowPrecisionError(
            f"precision 'bf16' on {cpu_model()}: no amx_bf16 or avx512_bf16 CPU flag, so bf16 matmuls run in "
            f"ATen's reference kernel ({SLOW_BF16_NOTE}); use precision fp32 or auto, or pass "
            "allow_slow_precision=True (CLI: --allow-slow-precision) to run it anyway"
        )


def resolve_precision(precision: str, device: torch.device, *, allow_slow: bool = False) -> str:
    """``"fp32"`` or ``"bf16"`` for ``precision`` on ``device`` (``"auto"``: see the module doc).
    An explicit ``"bf16"`` the device has no fast kernels for raises :class:`SlowPrecisionError`
    unless ``allow_slow``."""
    check_precision(precision)
    if precision != "auto":
        if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
            raise ValueError(f"precision 'bf16' requested but {device} does not support bfloat16")
        check_precision_speed(precision, device, allow_slow=allow_slow)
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
