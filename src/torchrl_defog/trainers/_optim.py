"""The pieces of one optimisation step that stand on their own: the optimiser and its schedule
(:func:`make_optimizer`, :func:`warmup_schedule`), the sum of a TorchRL loss's terms
(:func:`sum_losses`) and the step's scalars (:class:`StepLogs`, read from the device only when a
hook reads them). :class:`~torchrl_defog.trainers.OfflineTrainer` and the methods use them; they
are importable from :mod:`torchrl_defog.trainers.trainer` as before.
"""
from __future__ import annotations

from typing import Dict, List, Optional

import torch
from tensordict import TensorDictBase

__all__ = ["StepLogs", "make_optimizer", "warmup_schedule", "sum_losses"]


def sum_losses(loss_td: TensorDictBase) -> torch.Tensor:
    """Sum of every ``loss`` / ``loss_*`` entry of a TorchRL loss output (``DTLoss`` returns
    ``"loss"``, ``OnlineDTLoss`` ``"loss_log_likelihood"``, ``"loss_entropy"``, ...)."""
    keys = [k for k in loss_td.keys() if isinstance(k, str) and (k == "loss" or k.startswith("loss_"))]
    if not keys:
        raise KeyError(f"loss output has no 'loss' / 'loss_*' entry; keys: {list(loss_td.keys())}")
    return sum(loss_td.get(k) for k in keys)


class StepLogs(dict):
    """The scalars of one training step, kept as (device) tensors until they are read.

    Reading a value (``logs["loss"]``, ``items()``, ``values()``, ``get``) converts it to a
    Python float, which is the only point where a device value is copied to the host: the
    training loop itself never waits for the device, hooks that log every ``n`` steps pay for
    the copy every ``n`` steps.
    """

    def __getitem__(self, key):
        value = super().__getitem__(key)
        return float(value) if isinstance(value, torch.Tensor) else value

    def get(self, key, default=None):
        return self[key] if key in self else default

    def items(self):
        return [(k, self[k]) for k in self]

    def values(self):
        return [self[k] for k in self]

    def to_dict(self) -> Dict[str, float]:
        return dict(self.items())


def make_optimizer(
    loss_module: torch.nn.Module,
    *,
    lr: float,
    weight_decay: float,
    params: Optional[List[torch.nn.Parameter]] = None,
    fused: Optional[bool] = None,
) -> torch.optim.Optimizer:
    """AdamW over ``params`` (default: every trainable parameter of ``loss_module``).

    A learned entropy temperature (``log_alpha`` of ``OnlineDTLoss``) gets no weight decay.
    ``fused`` (default: where the parameters' device supports it: CPU and CUDA) uses torch's
    fused AdamW kernel (one kernel for all parameters instead of a dozen ops per tensor).
    """
    if params is None:
        params = [p for p in loss_module.parameters() if p.requires_grad]
    params = list(params)
    if not params:
        raise ValueError("no trainable parameters to optimise")
    no_decay_ids = {id(p) for n, p in loss_module.named_parameters() if n.endswith("log_alpha")}
    decay = [p for p in params if id(p) not in no_decay_ids]
    no_decay = [p for p in params if id(p) in no_decay_ids]
    groups = [{"params": decay, "weight_decay": weight_decay}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    if fused is None:
        fused = all(p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in params)
    return torch.optim.AdamW(groups, lr=lr, fused=bool(fused))


def warmup_schedule(optimizer: torch.optim.Optimizer, warmup_steps: int):
    """Linear warm-up over ``warmup_steps`` then constant (the paper's schedule)."""
    warmup = max(int(warmup_steps), 0)
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: 1.0 if warmup == 0 else min((s + 1) / warmup, 1.0)
    )
