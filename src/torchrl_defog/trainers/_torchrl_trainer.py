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
    given, the ``optimizer`` component of the trainer's ``torchrl.checkpoint.Checkpoint``)."""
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
    _replace_checkpoint_component(getattr(trainer, "checkpoint", None), old, new)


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


# TORCHRL WORKAROUND -- the one place where TorchRL 0.15's checkpointing is in the way of a hook
# that changes the trainer's structure (the freeze-trunk switch: a frozen trunk, a new optimiser):
#
# 1. torchrl/trainers/trainers.py, ``Trainer._sync_checkpoint_components``: ``register("optimizer",
#    self._checkpoint_optimizer())`` returns early once the name is taken (``if name in checkpoint
#    or component is None: return``), so a ``torchrl.checkpoint.Checkpoint`` keeps the optimiser the
#    trainer was built with, and ``Checkpoint`` has no public way to replace a component:
#    :func:`_replace_checkpoint_component` sets the value of its private ``_components`` record.
# 2. torchrl/checkpoint/_checkpoint.py, ``Checkpoint.load``: ``for name in sorted(adapters)``
#    restores components in name order, ``"optimizer"`` before ``"trainer_module.<hook>"``, and
#    ``Trainer.load_from_file`` never calls ``Trainer.load_state_dict`` for such a checkpoint:
#    :func:`before_load` reads the hook's saved state first (``Checkpoint.read_component``) and
#    re-applies the switch before TorchRL's load, on ``trainer.load_from_file`` (resolving the path
#    with TorchRL's own private ``Trainer._resolve_checkpoint_path``, so that a rotation directory
#    reads its newest checkpoint) and on ``trainer.checkpoint.load`` (which
#    ``CheckpointRotation.load_latest`` calls).
# 3. ``Trainer.load_state_dict`` (``save_trainer`` / ``load_from_file`` with the legacy torch or
#    memmap backend) loads the optimiser's state before the registered components':
#    :func:`before_load` wraps it the same way.


def _replace_checkpoint_component(checkpoint, old, new) -> None:
    """Every component of ``checkpoint`` (a ``torchrl.checkpoint.Checkpoint``) that is ``old``
    becomes ``new`` (see the TORCHRL WORKAROUND above, point 1)."""
    records = getattr(checkpoint, "_components", None)
    for record in (records or {}).values():
        if record.value is old:
            record.value = new


def _saved_component(path, name: str):
    """The state component ``name`` saved in the ``torchrl.checkpoint`` checkpoint at ``path``, or
    ``None`` (not such a checkpoint, or no such component)."""
    from torchrl.checkpoint import Checkpoint

    try:
        if not Checkpoint.is_checkpoint(path):
            return None
    except TypeError:  # a file-like object: TorchRL's legacy torch backend
        return None
    return Checkpoint.read_component(path, name, default=None)


def before_load(trainer, name: str, fn: Callable[[dict], None]) -> None:
    """Call ``fn(state)``, with the state the component ``name`` of ``trainer`` saved, before
    TorchRL restores the optimiser's state, on each of TorchRL's load paths (see the TORCHRL
    WORKAROUND above): ``trainer.load_state_dict(state_dict)``, ``trainer.load_from_file(path)``
    (a ``torchrl.checkpoint`` directory or archive, a rotation directory, or a legacy file) and
    ``trainer.checkpoint.load(path)``. ``fn`` must do nothing when called again with the same state.
    """
    original_load_state_dict = trainer.load_state_dict

    def load_state_dict(state_dict):
        mine = state_dict.get(name) if hasattr(state_dict, "get") else None
        if mine:
            fn(mine)
        return original_load_state_dict(state_dict)

    trainer.load_state_dict = load_state_dict
    component = f"trainer_module.{name}"  # the name Trainer._sync_checkpoint_components gives it
    original_load_from_file = trainer.load_from_file

    def load_from_file(file, **kwargs):
        mine = _saved_component(trainer._resolve_checkpoint_path(file), component)
        if mine:
            fn(mine)
        return original_load_from_file(file, **kwargs)

    trainer.load_from_file = load_from_file
    checkpoint = getattr(trainer, "checkpoint", None)
    if checkpoint is not None:
        original_load = checkpoint.load

        def load(path, *args, components=None, **kwargs):
            if components is None or component in components:
                mine = _saved_component(path, component)
                if mine:
                    fn(mine)
            return original_load(path, *args, components=components, **kwargs)

        checkpoint.load = load
