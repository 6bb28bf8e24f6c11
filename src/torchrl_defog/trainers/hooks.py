"""Hooks for :class:`~torchrl_defog.trainers.OfflineTrainer`: the pieces of Algorithm 1.

Each hook is an object with ``register(trainer)`` (it registers its ops on trainer stages) and,
where it has state, ``state_dict`` / ``load_state_dict``; ``on_load(trainer)`` re-establishes
stage-dependent structure when a run resumes (the freeze-trunk hook re-freezes and rebuilds the
optimiser before the optimiser state is loaded).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch

from ..drop import DropProcess, as_drop_process
from ..errors import CheckpointWriteError
from .checkpoint import save_checkpoint

__all__ = [
    "DropMaskRefreshHook",
    "FreezeTrunkHook",
    "EvalHook",
    "CheckpointHook",
    "LogHook",
]


class DropMaskRefreshHook:
    """Re-draws the dataset drop mask every ``every`` optimisation steps.

    :class:`~torchrl_defog.data.FrameDropSampler` already re-draws on its own every
    ``update_interval`` sampled batches; use this hook instead when the sampler's own cadence is
    off (``update_interval=None``) and the schedule should follow optimiser steps (for instance
    when several batches are sampled per step).
    """

    def __init__(self, sampler, every: int):
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every!r}")
        self.sampler = sampler
        self.every = int(every)

    def register(self, trainer) -> None:
        trainer.register_op("post_optim", self._maybe_refresh)

    def _maybe_refresh(self, trainer) -> None:
        if trainer.step % self.every == 0:
            self.sampler.request_redraw()


class FreezeTrunkHook:
    """Switches to the freeze-trunk stage (paper, section 3.2.4) at step ``at_step``.

    At the switch it freezes everything but ``train`` (see
    :func:`~torchrl_defog.modules.freeze_trunk`), sets the sampler's drop process to the
    finetune one and its mask interval to ``update_interval``, and rebuilds the optimiser (and
    scheduler) over the parameters that stay trainable.

    Args:
        actor: the DeFog actor (or its ``ProbabilisticActor`` wrapper).
        sampler: the :class:`~torchrl_defog.data.FrameDropSampler` of the buffer.
        at_step: first step of the finetune stage (the main stage's length).
        drop_rate / process: finetune drop process.
        update_interval: finetune mask interval (paper: main interval / 5).
        make_optimizer: ``callable(params) -> optimizer``.
        make_scheduler: optional ``callable(optimizer) -> scheduler``.
        train: what stays trainable (``("drop_span", "action_head")`` in the paper).
        extra_params: further parameters kept trainable (e.g. the loss's entropy temperature).
    """

    def __init__(
        self,
        actor,
        sampler,
        *,
        at_step: int,
        make_optimizer: Callable,
        drop_rate: Optional[float] = None,
        process: Optional[DropProcess] = None,
        update_interval: Optional[int] = None,
        make_scheduler: Optional[Callable] = None,
        train: Sequence[str] = ("drop_span", "action_head"),
        extra_params: Sequence[torch.nn.Parameter] = (),
    ):
        self.actor = actor
        self.sampler = sampler
        self.at_step = int(at_step)
        self.process = as_drop_process(drop_rate, process) if (drop_rate is not None or process is not None) else None
        self.update_interval = update_interval
        self.make_optimizer = make_optimizer
        self.make_scheduler = make_scheduler
        self.train = tuple(train)
        self.extra_params = list(extra_params)
        self.switched = False

    def register(self, trainer) -> None:
        trainer.register_op("pre_step", self._maybe_switch)

    def _maybe_switch(self, trainer) -> None:
        if not self.switched and trainer.step >= self.at_step:
            self._switch(trainer, set_sampler=True)

    def _switch(self, trainer, *, set_sampler: bool) -> None:
        from ..modules import freeze_trunk

        params = list(freeze_trunk(self.actor, train=self.train)) + self.extra_params
        if set_sampler and self.sampler is not None:
            if self.process is not None:
                self.sampler.set_process(self.process)  # also forces a re-draw
            if self.update_interval is not None:
                self.sampler.set_update_interval(self.update_interval)
        trainer.optimizer = self.make_optimizer(params)
        trainer.scheduler = self.make_scheduler(trainer.optimizer) if self.make_scheduler else None
        trainer.stage = "finetune"
        self.switched = True

    def on_load(self, trainer) -> None:
        # the sampler's own state (rate, interval, mask) is restored from the checkpoint
        if trainer.step >= self.at_step and trainer.stage == "finetune":
            self._switch(trainer, set_sampler=False)

    def state_dict(self):
        return {"switched": self.switched}

    def load_state_dict(self, state):
        self.switched = False  # on_load re-applies the switch when needed


class EvalHook:
    """Calls ``eval_fn(trainer) -> dict`` every ``every`` steps with the actor in eval mode
    (dropout off), then puts it back in train mode (the authors' code never switches back)."""

    def __init__(self, eval_fn: Callable, every: int, actor: torch.nn.Module, logger=None):
        self.eval_fn = eval_fn
        self.every = int(every)
        self.actor = actor
        self.logger = logger
        self.history = []

    def register(self, trainer) -> None:
        if self.every > 0:
            trainer.register_op("post_step", self._maybe_eval)

    def _maybe_eval(self, trainer, logs) -> None:
        if trainer.step % self.every:
            return
        was_training = self.actor.training
        self.actor.eval()
        try:
            with torch.no_grad():
                result = self.eval_fn(trainer)
        finally:
            self.actor.train(was_training)
        self.history.append({"step": trainer.step, **result})
        if self.logger is not None:
            for k, v in result.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.logger.log_scalar(f"eval/{k}", v, step=trainer.step)

    def state_dict(self):
        return {"history": self.history}

    def load_state_dict(self, state):
        self.history = list(state.get("history", []))


class CheckpointHook:
    """Writes ``path`` atomically every ``every`` steps and when training ends (also on Ctrl-C).

    ``extra()`` returns what else goes in the checkpoint (config, dataset statistics, model
    constructor arguments); the trainer's own state (model, optimiser, sampler, RNG) is always
    there.
    """

    def __init__(self, path, every: int, extra: Optional[Callable[[], dict]] = None, enabled: bool = True):
        self.path = Path(path)
        self.every = int(every)
        self.extra = extra or (lambda: {})
        self.enabled = enabled
        self.failed = None  # the CheckpointWriteError of a failed write

    def register(self, trainer) -> None:
        if self.every > 0:
            trainer.register_op("post_step", lambda tr, logs: tr.step % self.every == 0 and self.save(tr))
        trainer.register_op("end", self.save)

    def save(self, trainer):
        if not self.enabled or self.failed is not None:
            return None  # after a failed write (disk full) the end of training does not try again
        if getattr(trainer, "corrupted_at", None) is not None:
            return None  # a deferred non-finite check fired: the weights took bad updates
        try:
            return save_checkpoint(self.path, {"trainer": trainer.state_dict(), **self.extra()})
        except CheckpointWriteError as err:  # the previous checkpoint is intact
            self.failed = err
            raise


class LogHook:
    """Sends the step's scalars to a TorchRL logger every ``every`` steps."""

    def __init__(self, logger, every: int, prefix: str = "train/"):
        self.logger = logger
        self.every = int(every)
        self.prefix = prefix

    def register(self, trainer) -> None:
        if self.logger is not None and self.every > 0:
            trainer.register_op("post_step", self._log)

    def _log(self, trainer, logs) -> None:
        if trainer.step % self.every == 0:
            for k, v in logs.items():
                if math.isfinite(v):
                    self.logger.log_scalar(self.prefix + k, v, step=trainer.step)
