"""TorchRL's loop around the package's offline steps: what :class:`~torchrl_defog.trainers.OfflineTrainer`
puts into a :class:`torchrl.trainers.Trainer` so that the loop is TorchRL's own.

- :class:`_OfflineBatches`, the data source, in the pattern of TorchRL's
  ``OfflinePretrainingCollector``: one batch per step until the run has its steps;
- :class:`_UpdateStepper`, TorchRL's ``OptimizationStepper`` slot filled with the package's update;
- :class:`_TorchRLLoop`, TorchRL's ``Trainer`` with its frame count fixed for offline batches.

This module and :mod:`._torchrl_trainer` (for the hooks) are the places that read TorchRL's
trainer beyond its public methods; each such read is marked ``TORCHRL WORKAROUND``.
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.trainers import OptimizationStepper, Trainer

from ..interrupt import raise_pending

__all__ = ["TORCHRL_STAGES"]

#: TorchRL ``Trainer`` stages an offline step fires, with TorchRL's signatures (``post_optim``: ops
#: that take no argument); TorchRL's ``post_loss`` / ``process_loss`` / ``optimizer`` stages belong
#: to its default step, which the package's optimisation stepper replaces
TORCHRL_STAGES = ("setup", "pre_optim_steps", "process_optim_batch", "post_optim", "post_optim_log",
                  "post_steps", "pre_steps_log", "post_steps_log", "post_optim_complete_log", "pre_epoch",
                  "post_epoch", "pre_epoch_log", "post_epoch_log", "shutdown")


def _takes_no_argument(op: Callable) -> bool:
    """Whether ``op`` can be called with no argument (TorchRL's ``post_optim`` signature)."""
    import inspect

    try:
        params = inspect.signature(op).parameters.values()
    except (TypeError, ValueError):
        return False
    return all(p.default is not p.empty or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params)


_MASK_KEY = ("collector", "mask")


class _OfflineBatches:
    """The loop's data source, in the pattern of TorchRL's ``OfflinePretrainingCollector``: one
    batch per step (:meth:`OfflineTrainer.next_batch`) until the trainer has run its steps or a
    stop was requested."""

    init_random_frames = 0

    def __init__(self, trainer: "OfflineTrainer"):
        self.trainer = trainer
        self.count = 0  # batches yielded: TorchRL's collected frames, offline

    def __iter__(self):
        tr = self.trainer
        while tr.step < tr.total_steps and not tr._stop_training:
            raise_pending()  # a Ctrl-C / SIGTERM of the last step stops the run here, between two steps
            batch = tr._optim_batch = tr.next_batch()
            self.count += 1
            # TORCHRL WORKAROUND: Trainer.train counts a collected batch's frames as
            # ``batch["collector", "mask"].sum().item()``, a device sync per step when the buffer
            # samples on an accelerator; the per-batch stages get the batch without its padding
            # mask, the optimisation step the whole batch (the first process_optim_batch op)
            yield batch.exclude(_MASK_KEY) if _MASK_KEY in batch.keys(True) else batch

    def shutdown(self) -> None:
        pass


class _UpdateStepper(OptimizationStepper):
    """TorchRL's optimisation step filled with :meth:`OfflineTrainer.update`; returns the step's
    scalars as TorchRL's steppers do (a TensorDict, for the ``post_optim_complete_log`` ops)."""

    def __init__(self, trainer: "OfflineTrainer"):
        self.owner = trainer

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        logs = self.owner._step_logs = self.owner.update(sub_batch)
        return TensorDict({k: v for k, v in dict.items(logs) if isinstance(v, torch.Tensor)}, [])


class _TorchRLLoop(Trainer):
    """TorchRL's ``Trainer``, running the steps of an :class:`OfflineTrainer`."""

    def _pre_steps_log_hook(self, batch: TensorDictBase) -> None:
        # TORCHRL WORKAROUND: Trainer.train adds the collected batch's numel to collected_frames;
        # offline a collected batch is one step, so the count is the batches drawn (fixed here,
        # the first point after the count where an op can read it)
        self.collected_frames = self.collector.count
        super()._pre_steps_log_hook(batch)
