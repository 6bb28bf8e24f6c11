"""Counter-based uniforms (splitmix64): draws that are a pure function of (seed, stream, counter)."""
from __future__ import annotations

import torch

_MASK64 = (1 << 64) - 1
# splitmix64 constants (unsigned); the tensor path uses their int64 two's-complement form
SPLITMIX_GOLDEN = 0x9E3779B97F4A7C15
SPLITMIX_M1 = 0xBF58476D1CE4E5B9
SPLITMIX_M2 = 0x94D049BB133111EB


def _to_signed(x: int) -> int:
    x &= _MASK64
    return x - (1 << 64) if x >= (1 << 63) else x


_GOLDEN = _to_signed(SPLITMIX_GOLDEN)
_M1 = _to_signed(SPLITMIX_M1)
_M2 = _to_signed(SPLITMIX_M2)


def splitmix64_int(x: int) -> int:
    """splitmix64 on a Python int (unsigned 64-bit): the same values as the tensor path of
    :func:`counter_uniform`, for per-step draws of a few sub-envs without tensor overhead."""
    z = (x + SPLITMIX_GOLDEN) & _MASK64
    z = ((z ^ (z >> 30)) * SPLITMIX_M1) & _MASK64
    z = ((z ^ (z >> 27)) * SPLITMIX_M2) & _MASK64
    return z ^ (z >> 31)


def _lsr(x: torch.Tensor, k: int) -> torch.Tensor:
    return (x >> k) & ((1 << (64 - k)) - 1)


def _splitmix64(x: torch.Tensor) -> torch.Tensor:
    z = x + _GOLDEN
    z = (z ^ _lsr(z, 30)) * _M1
    z = (z ^ _lsr(z, 27)) * _M2
    return z ^ _lsr(z, 31)


def counter_uniform(seed, stream, counter) -> torch.Tensor:
    """Uniform U[0, 1) floats that are a pure function of ``(seed, stream, counter)``.

    A counter-based generator (splitmix64 hashing): each sub-env / episode gets its own stream
    and each step its own counter, so draws do not depend on how many envs are batched together,
    on their order, or on the global torch RNG. All arguments broadcast; int64 tensors or ints.
    """
    seed = torch.as_tensor(seed, dtype=torch.int64)
    stream = torch.as_tensor(stream, dtype=torch.int64)
    counter = torch.as_tensor(counter, dtype=torch.int64)
    h = _splitmix64(_splitmix64(_splitmix64(seed) ^ stream) ^ counter)
    return _lsr(h, 40).to(torch.float32) * (1.0 / (1 << 24))
