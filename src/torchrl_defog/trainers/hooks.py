"""Hooks of Algorithm 1's training: the freeze-trunk switch, mask refreshes, periodic
evaluation, checkpoints and logging.

Each hook is a TorchRL :class:`~torchrl.trainers.TrainerHookBase` (``register(trainer, name)``,
``state_dict`` / ``load_state_dict``) and registers on either trainer:

- the package's :class:`~torchrl_defog.trainers.OfflineTrainer`: its stages (``pre_step``,
  ``post_optim``, ``post_step``, ``end``), ``op(trainer, ...)``; ``on_load(trainer)``
  re-establishes stage-dependent structure when a run resumes (the freeze-trunk hook re-freezes
  and rebuilds the optimiser before the optimiser state is loaded);
- TorchRL's :class:`~torchrl.trainers.Trainer`: TorchRL's stages and call signatures
  (``process_optim_batch``, ``post_optim`` with no argument, ``post_optim_complete_log``,
  ``shutdown``), registered as a trainer component under ``name`` so TorchRL's checkpoints keep
  their state; the freeze-trunk switch hands the optimiser it builds to whatever steps it there
  (``OptimizerHook``, an ``OptimizationStepper``). See :mod:`._torchrl_trainer`.

Examples:
    >>> import torch
    >>> from torchrl.trainers import TrainerHookBase
    >>> from torchrl_defog.trainers import DropMaskRefreshHook, FreezeTrunkHook
    >>> issubclass(FreezeTrunkHook, TrainerHookBase) and issubclass(DropMaskRefreshHook,
    ...                                                             TrainerHookBase)
    True
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch
from torchrl.trainers import TrainerHookBase

from ..drop import DropProcess, as_drop_process
from ..errors import CheckpointWriteError
from ._torchrl_trainer import before_load, hand_off_optimizer, is_torchrl_trainer, run_first_in_stage, steps_done
from .checkpoint import save_checkpoint

__all__ = [
    "DropMaskRefreshHook",
    "FreezeTrunkHook",
    "EvalHook",
    "CheckpointHook",
    "LogHook",
]


class _DualHook(TrainerHookBase):
    """A hook that registers on :class:`~torchrl_defog.trainers.OfflineTrainer` or on TorchRL's
    ``Trainer`` (subclasses give ``_register_offline`` and ``_register_torchrl``)."""

    #: the component name on TorchRL's trainer when ``register`` is given none
    default_name = "defog_hook"

    def register(self, trainer, name: Optional[str] = None) -> None:
        """Register the hook's ops on ``trainer`` (either kind); on TorchRL's ``Trainer`` also
        as the component ``name`` (checkpointed with the trainer)."""
        self._trainer = trainer
        if is_torchrl_trainer(trainer):
            self._name = name or self.default_name
            trainer.register_module(self._name, self)
            self._register_torchrl(trainer)
        else:
            self._register_offline(trainer)

    def _register_offline(self, trainer) -> None:
        raise NotImplementedError

    def _register_torchrl(self, trainer) -> None:
        raise NotImplementedError

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state) -> None:
        return None

    # the frame-drop sampler's state (mask, generator, counters) travels with the hooks that hold
    # it on TorchRL's Trainer, whose checkpoints have no buffer state (the package's trainer saves
    # it itself); several hooks over one sampler save the same state
    def _sampler_state(self) -> dict:
        sampler = getattr(self, "sampler", None)
        if is_torchrl_trainer(getattr(self, "_trainer", None)) and hasattr(sampler, "state_dict"):
            return {"sampler": sampler.state_dict()}
        return {}

    def _load_sampler_state(self, state) -> None:
        if state.get("sampler") is not None and getattr(self, "sampler", None) is not None:
            self.sampler.load_state_dict(state["sampler"])


class DropMaskRefreshHook(_DualHook):
    """Re-draws the dataset drop mask every ``every`` optimisation steps.

    :class:`~torchrl_defog.data.FrameDropSampler` already re-draws on its own every
    ``update_interval`` sampled batches; use this hook instead when the sampler's own cadence is
    off (``update_interval=None``) and the schedule should follow optimiser steps (for instance
    when several batches are sampled per step).
    """

    default_name = "drop_mask_refresh"

    def __init__(self, sampler, every: int):
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every!r}")
        self.sampler = sampler
        self.every = int(every)

    def _register_offline(self, trainer) -> None:
        trainer.register_op("post_optim", self._maybe_refresh)

    def _register_torchrl(self, trainer) -> None:
        trainer.register_op("post_optim", self._maybe_refresh_torchrl)

    def _maybe_refresh(self, trainer) -> None:
        if steps_done(trainer) % self.every == 0:
            self.sampler.request_redraw()

    def _maybe_refresh_torchrl(self) -> None:
        self._maybe_refresh(self._trainer)

    def state_dict(self) -> dict:
        return self._sampler_state()

    def load_state_dict(self, state) -> None:
        self._load_sampler_state(state)


class FreezeTrunkHook(_DualHook):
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

    default_name = "freeze_trunk"

    def _register_offline(self, trainer) -> None:
        trainer.register_op("pre_step", self._maybe_switch)

    def _register_torchrl(self, trainer) -> None:
        run_first_in_stage(trainer, "process_optim_batch", self._switch_before_batch)
        before_load(trainer, self._name, self._before_torchrl_load)

    def _switch_before_batch(self, batch):
        if not self.switched and steps_done(self._trainer, in_step=True) >= self.at_step:
            self._switch(self._trainer, set_sampler=True)
        return batch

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
        old = trainer.optimizer
        optimizer = self.make_optimizer(params)
        scheduler = self.make_scheduler(optimizer) if self.make_scheduler else None
        hand_off_optimizer(trainer, old, optimizer, scheduler)
        trainer.scheduler = scheduler
        trainer.stage = "finetune"
        self.switched = True

    def on_load(self, trainer) -> None:
        # the sampler's own state (rate, interval, mask) is restored from the checkpoint
        if trainer.step >= self.at_step and trainer.stage == "finetune":
            self._switch(trainer, set_sampler=False)

    def _before_torchrl_load(self, state: dict) -> None:
        # called by every TorchRL load path before the optimiser's state is restored
        switched = bool(state.get("switched", False))
        if switched and not self.switched:
            self._switch(self._trainer, set_sampler=False)
        self._check_stage(switched)

    def _check_stage(self, switched: bool) -> None:
        if switched != self.switched:  # the switch is re-applied before TorchRL's load, never after
            raise RuntimeError(
                "FreezeTrunkHook: the state was saved " + ("after" if switched else "before")
                + f" the freeze-trunk switch (at_step={self.at_step}) and this trainer is "
                + ("not switched" if switched else "already switched")
                + ": resume into a fresh trainer through trainer.load_from_file(path), "
                "trainer.checkpoint.load(path) or trainer.load_state_dict(state), which re-apply "
                "the switch before the optimiser state loads"
            )

    def state_dict(self):
        return {"switched": self.switched, **self._sampler_state()}

    def load_state_dict(self, state):
        if is_torchrl_trainer(getattr(self, "_trainer", None)):
            self._check_stage(bool(state.get("switched", False)))
            self._load_sampler_state(state)
            return
        self.switched = False  # on_load re-applies the switch when needed


class EvalHook(_DualHook):
    """Calls ``eval_fn(trainer) -> dict`` every ``every`` steps with the actor in eval mode
    (dropout off), then puts it back in train mode (the authors' code never switches back).
    Scalars go to ``logger`` (``eval/<name>``); on TorchRL's ``Trainer`` without a logger, to
    the trainer's own."""

    default_name = "defog_eval"

    def __init__(self, eval_fn: Callable, every: int, actor: torch.nn.Module, logger=None):
        self.eval_fn = eval_fn
        self.every = int(every)
        self.actor = actor
        self.logger = logger
        self.history = []

    def _register_offline(self, trainer) -> None:
        if self.every > 0:
            trainer.register_op("post_step", self._maybe_eval)

    def _register_torchrl(self, trainer) -> None:
        if self.every > 0:
            trainer.register_op("post_optim", self._maybe_eval_torchrl)

    def _maybe_eval_torchrl(self) -> None:
        self._maybe_eval(self._trainer, None)

    def _maybe_eval(self, trainer, logs) -> None:
        step = steps_done(trainer)
        if step % self.every:
            return
        was_training = self.actor.training
        self.actor.eval()
        try:
            with torch.no_grad():
                result = self.eval_fn(trainer)
        finally:
            self.actor.train(was_training)
        self.history.append({"step": step, **result})
        scalars = {f"eval/{k}": v for k, v in result.items() if isinstance(v, (int, float)) and math.isfinite(v)}
        if self.logger is not None:
            for k, v in scalars.items():
                self.logger.log_scalar(k, v, step=step)
        elif is_torchrl_trainer(trainer) and scalars:
            trainer._log(**scalars)

    def state_dict(self):
        return {"history": self.history}

    def load_state_dict(self, state):
        self.history = list(state.get("history", []))


class CheckpointHook(_DualHook):
    """Writes ``path`` atomically every ``every`` steps and when training ends (also on Ctrl-C).

    ``extra()`` returns what else goes in the checkpoint (config, dataset statistics, model
    constructor arguments); the trainer's own state (model, optimiser, sampler, RNG; on TorchRL's
    ``Trainer`` its ``state_dict()``, components included) is always there. The file holds
    plain data and tensors only (loaded with ``weights_only=True``).
    """

    default_name = "defog_checkpoint"

    def __init__(self, path, every: int, extra: Optional[Callable[[], dict]] = None, enabled: bool = True):
        self.path = Path(path)
        self.every = int(every)
        self.extra = extra or (lambda: {})
        self.enabled = enabled
        self.failed = None  # the CheckpointWriteError of a failed write

    def _register_offline(self, trainer) -> None:
        if self.every > 0:
            trainer.register_op("post_step", lambda tr, logs: tr.step % self.every == 0 and self.save(tr))
        trainer.register_op("end", self.save)

    def _register_torchrl(self, trainer) -> None:
        if self.every > 0:
            trainer.register_op("post_optim", self._maybe_save_torchrl)
        trainer.register_op("shutdown", self._save_torchrl)

    def _maybe_save_torchrl(self) -> None:
        if steps_done(self._trainer) % self.every == 0:
            self.save(self._trainer)

    def _save_torchrl(self) -> None:
        self.save(self._trainer)

    def save(self, trainer):
        if not self.enabled or self.failed is not None:
            return None  # after a failed write (disk full) the end of training does not try again
        if getattr(trainer, "corrupted_at", None) is not None:
            return None  # a deferred non-finite check fired: the weights took bad updates
        content = {"trainer": trainer.state_dict(), **self.extra()}
        if is_torchrl_trainer(trainer):  # TorchRL's state_dict holds no global RNG (dropout): kept beside it
            content["rng"] = {"torch": torch.get_rng_state()}
        try:
            return save_checkpoint(self.path, content)
        except CheckpointWriteError as err:  # the previous checkpoint is intact
            self.failed = err
            raise

    def resume(self, trainer=None) -> dict:
        """Load the file at ``self.path`` into ``trainer`` (default: the one the hook is registered on) and
        return the checkpoint: ``trainer.load_state_dict(ckpt["trainer"])`` (the freeze-trunk
        switch is re-applied first), and on TorchRL's ``Trainer`` the global torch RNG saved
        beside it, so a resumed run with dropout is exact."""
        from .checkpoint import load_checkpoint

        trainer = trainer if trainer is not None else self._trainer
        ckpt = load_checkpoint(self.path)
        trainer.load_state_dict(ckpt["trainer"])
        if "rng" in ckpt:
            torch.set_rng_state(ckpt["rng"]["torch"])
        return ckpt


class LogHook(_DualHook):
    """Sends the step's scalars to a TorchRL logger every ``every`` steps (on TorchRL's
    ``Trainer``: the average losses of each collected batch's optimisation steps)."""

    default_name = "defog_log"

    def __init__(self, logger, every: int, prefix: str = "train/"):
        self.logger = logger
        self.every = int(every)
        self.prefix = prefix
        self._logged_block = 0

    def _register_offline(self, trainer) -> None:
        if self.logger is not None and self.every > 0:
            trainer.register_op("post_step", self._log)

    def _register_torchrl(self, trainer) -> None:
        if self.logger is not None and self.every > 0:
            trainer.register_op("post_optim_complete_log", self._log_torchrl)

    def _log(self, trainer, logs) -> None:
        if trainer.step % self.every == 0:
            for k, v in logs.items():
                if math.isfinite(v):
                    self.logger.log_scalar(self.prefix + k, v, step=trainer.step)

    def _log_torchrl(self, optim_steps: int, average_losses):
        block = int(optim_steps) // self.every  # several steps per batch: log once per `every`
        if average_losses is None or block == self._logged_block:
            return None
        self._logged_block = block
        for k, v in average_losses.items():
            v = float(v)
            if math.isfinite(v):
                self.logger.log_scalar(self.prefix + str(k), v, step=int(optim_steps))
        return None
