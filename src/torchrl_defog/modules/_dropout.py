"""A cheaper dropout for CPU: four 16-bit uniforms from one 64-bit random draw."""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["fast_dropout"]


_INT64_MIN = -(2**63)


def _keep_mask(shape: torch.Size, p: float, device) -> torch.Tensor:
    """Bernoulli(1 - p) mask from 16 random bits per element (one 64-bit draw per 4 elements).

    The bits are those of ``torch.randint(-2**63, 2**63 - 1, ...)`` (the masks of the first
    releases, so seeded runs keep their results), drawn without its per-element 64-bit modulo:
    that ``randint`` returns ``-2**63 + (r % (2**64 - 1))`` for each raw draw ``r``, the
    full-range ``random_(-2**63, None)`` returns ``r`` itself, and the two agree after flipping
    the top bit (except for the one draw ``r = 2**64 - 1``, probability ``2**-64``). ~1.7x
    faster on the AVX2 EPYC (benchmarks/BENCHMARKS.md).
    """
    n = math.prod(shape)
    if torch.compiler.is_compiling():  # dynamo has no full-range random_: the same bits, traced
        bits = torch.randint(_INT64_MIN, 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, device=device)
    else:
        bits = torch.empty(((n + 3) // 4,), dtype=torch.int64, device=device).random_(_INT64_MIN, None)
        bits.bitwise_xor_(_INT64_MIN)
    threshold = round(float(p) * 65536) - 32768  # keep iff the int16 draw >= threshold
    return (bits.view(torch.int16)[:n] >= threshold).view(shape)


def fast_dropout(x: torch.Tensor, p: float, training: bool = True, rows=None) -> torch.Tensor:
    """``F.dropout`` with a cheaper mask on CPU (``p`` resolved to 1/65536; same expectation).

    On CPU, ATen draws one Mersenne-Twister number per element, which made dropout ~20% of a
    small model's training step; here one 64-bit draw gives four 16-bit uniforms. Masks come
    from the global torch generator (``torch.manual_seed`` fixes them). Other devices use
    ``F.dropout``.

    ``rows=(T, index)``: ``x`` holds the rows ``index`` (a slice or index tensor of dimension
    -2) of a ``T``-row tensor; the mask is drawn for all ``T`` rows and read at ``index``, so
    the generator moves on exactly as for the whole tensor and the kept rows get the masks they
    would have had there (on CPU; other devices draw for ``x`` alone).

    Examples:
        >>> import torch
        >>> from torchrl_defog.modules.transformer import fast_dropout
        >>> _ = torch.manual_seed(0)
        >>> y = fast_dropout(torch.ones(100_000), 0.1)
        >>> round(float((y == 0).float().mean()), 2), round(float(y.mean()), 2)
        (0.1, 1.0)
    """
    if not training or p == 0.0:
        return x
    if p >= 1.0:
        return x * 0.0
    if x.device.type != "cpu":
        return F.dropout(x, p, True)
    if rows is None:
        keep = _keep_mask(x.shape, p, x.device)
    else:
        full_rows, index = rows
        keep = _keep_mask(torch.Size((*x.shape[:-2], int(full_rows), x.shape[-1])), p, x.device)[..., index, :]
    scale = 1.0 / (1.0 - p)
    if x.dtype in (torch.float32, torch.float64):
        # one multiply by a 0 / scale mask: its backward is one multiply too (``where`` and the
        # scaling were two passes each way). Same values (``x * scale`` rounds the scale to
        # x's dtype as the mask does); a dropped negative element is -0.0 instead of 0.0
        return x * torch.mul(keep, torch.tensor(scale, dtype=x.dtype))
    # bf16 / fp16: ``x * scale`` computes in fp32 before rounding, a mask in x's dtype would not
    return torch.where(keep, x * scale, torch.zeros((), dtype=x.dtype, device=x.device))


def module_dropout(x: torch.Tensor, module: nn.Dropout, rows=None) -> torch.Tensor:
    """:func:`fast_dropout` with ``module``'s own ``p`` and train / eval flag (``rows`` as there)."""
    # follows the module's own p and train/eval flag (freeze_trunk may change either)
    return fast_dropout(x, module.p, module.training, rows)
