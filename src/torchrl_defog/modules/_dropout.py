"""A cheaper dropout for CPU: four 16-bit uniforms from one 64-bit random draw."""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["fast_dropout"]


def _keep_mask(shape: torch.Size, p: float, device) -> torch.Tensor:
    """Bernoulli(1 - p) mask from 16 random bits per element (one 64-bit draw per 4 elements)."""
    n = math.prod(shape)
    bits = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, device=device)
    threshold = round(float(p) * 65536) - 32768  # keep iff the int16 draw >= threshold
    return (bits.view(torch.int16)[:n] >= threshold).view(shape)


def fast_dropout(x: torch.Tensor, p: float, training: bool = True) -> torch.Tensor:
    """``F.dropout`` with a cheaper mask on CPU (``p`` resolved to 1/65536; same expectation).

    On CPU, ATen draws one Mersenne-Twister number per element, which made dropout ~20% of a
    small model's training step; here one 64-bit draw gives four 16-bit uniforms. Masks come
    from the global torch generator (``torch.manual_seed`` fixes them). Other devices use
    ``F.dropout``.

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
    keep = _keep_mask(x.shape, p, x.device)
    return torch.where(keep, x * (1.0 / (1.0 - p)), torch.zeros((), dtype=x.dtype, device=x.device))


def module_dropout(x: torch.Tensor, module: nn.Dropout) -> torch.Tensor:
    """:func:`fast_dropout` with ``module``'s own ``p`` and train / eval flag."""
    # follows the module's own p and train/eval flag (freeze_trunk may change either)
    return fast_dropout(x, module.p, module.training)
