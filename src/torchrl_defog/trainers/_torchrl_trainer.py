"""What the package's hooks need to know of TorchRL's :class:`torchrl.trainers.Trainer`.

The hooks of :mod:`torchrl_defog.trainers.hooks` register on either trainer: the package's
:class:`~torchrl_defog.trainers.OfflineTrainer` (its stages, ``op(trainer, ...)``) or TorchRL's
``Trainer`` (TorchRL's stages and call signatures: ``post_optim`` ops take no argument,
``process_optim_batch`` ops take and return the batch). This module is where the hooks read
TorchRL's trainer beyond its public ``register_op`` / ``register_module`` (the package's own loop,
which runs in TorchRL's, reads it in ``_loop._TorchRLLoop``).
"""
from __future__ import annotations

from typing import Callable

__all__ = ["is_torchrl_trainer", "steps_done", "hand_off_optimizer", "run_first_in_stage", "before_load"]


def is_torchrl_trainer(trainer) -> bool:
    """Whether ``trainer`` is TorchRL's ``Trainer`` (or a subclass)."""
    from torchrl.trainers import Trainer

    return isinstance(trainer, Trainer)


def steps_done(trainer, *, in_step: bool = False) -> int:
    """Optimisation steps completed. TorchRL counts a step as it starts (``_optim_count`` is
    incremented before ``process_optim_batch``): inside a step (``in_step``) one less is done."""
    if not is_torchrl_trainer(trainer):
        return int(trainer.step)
    return int(trainer._optim_count) - (1 if in_step else 0)


def hand_off_optimizer(trainer, old, new, scheduler=None) -> None:
    """Make ``new`` the optimiser that steps in ``trainer``: the trainer's own attribute, and
    every registered component that held ``old`` (TorchRL's ``OptimizerHook``, an
    ``OptimizationStepper`` owning one, ``LRSchedulerHook``'s scheduler when ``scheduler`` is
    given)."""
    trainer.optimizer = new
    if not is_torchrl_trainer(trainer):
        return
    holders = list(trainer._modules.values()) + [getattr(trainer, "optimization_stepper", None)]
    for holder in holders:
        if holder is None:
            continue
        if getattr(holder, "optimizer", None) is old:
            holder.optimizer = new
        sched = getattr(holder, "scheduler", None)
        if sched is not None and getattr(sched, "optimizer", None) is old:
            if scheduler is None:
                raise RuntimeError(
                    f"{type(holder).__name__} steps a scheduler of the optimiser the freeze-trunk switch "
                    "replaces: give FreezeTrunkHook(make_scheduler=...) so that it steps the new one"
                )
            holder.scheduler = scheduler


def run_first_in_stage(trainer, stage: str, op: Callable) -> None:
    """Register ``op`` at TorchRL stage ``stage``, ahead of the ops registered before it.

    TORCHRL WORKAROUND: TorchRL's ``register_op`` only appends; a stage switch must happen
    before the ``process_optim_batch`` op that draws the step's batch from the frame-drop buffer
    (the new drop process has to apply to it), whatever the order the user registered them in.
    """
    trainer.register_op(stage, op)
    ops = {"process_optim_batch": "_process_optim_batch_ops"}[stage]
    lst = getattr(trainer, ops)
    lst.insert(0, lst.pop())


def before_load(trainer, fn: Callable[[dict], None]) -> None:
    """Call ``fn(state_dict)`` at the start of ``trainer.load_state_dict``.

    TORCHRL WORKAROUND: TorchRL's ``Trainer.load_state_dict`` loads the optimiser's state before
    the registered components' (hooks'), so a checkpoint written after the freeze-trunk switch
    (an optimiser over the trainable parameters only) cannot load into the trainer's original
    optimiser. The hook re-applies the switch first.
    """
    original = trainer.load_state_dict

    def load_state_dict(state_dict):
        fn(state_dict)
        return original(state_dict)

    trainer.load_state_dict = load_state_dict
