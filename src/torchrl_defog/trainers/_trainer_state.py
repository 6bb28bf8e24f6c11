"""Resuming an :class:`~torchrl_defog.trainers.OfflineTrainer`: what its checkpoint holds and the
order it is restored in.

A checkpoint holds the step and stage, the loss module (the model), the optimiser and scheduler,
the frame-drop sampler's state (drop mask, generator, counters: the storage is the dataset itself),
the hooks' states, the global torch RNG (dropout), and the state of the TorchRL components
registered on the loop (``register_module``). Restoring loads the hooks' states first and lets
them re-establish stage-dependent structure (``on_load``: the freeze-trunk hook re-freezes the
trunk and rebuilds its optimiser) before the optimiser state is loaded, since the optimiser saved
after the freeze-trunk switch is the finetune one, over the trainable parameters only.
"""
from __future__ import annotations

import torch

__all__ = ["trainer_state", "load_trainer_state"]


def trainer_state(trainer) -> dict:
    """The state of ``trainer`` (an :class:`~torchrl_defog.trainers.OfflineTrainer`) a checkpoint holds."""
    # Only the sampler's state (drop mask, RNG, counters): the storage is the dataset itself.
    sampler = getattr(trainer.replay_buffer, "_sampler", None)
    modules = trainer._torchrl_modules()
    return {
        "step": trainer.step,
        "stage": trainer.stage,
        "loss_module": trainer.loss_module.state_dict(),
        "optimizer": trainer.optimizer.state_dict(),
        "scheduler": None if trainer.scheduler is None else trainer.scheduler.state_dict(),
        "sampler": sampler.state_dict() if sampler is not None and hasattr(sampler, "state_dict") else None,
        # a hook without state is None (TorchRL's hooks give {}; checkpoints stay as they were)
        "hooks": [(h.state_dict() or None) if hasattr(h, "state_dict") else None for h in trainer._hooks],
        "rng": {"torch": torch.get_rng_state()},
        **({"modules": {name: m.state_dict() for name, m in modules.items()}} if modules else {}),
    }


def load_trainer_state(trainer, state: dict) -> None:
    """Restore ``trainer`` from :func:`trainer_state`'s output, in the order resuming needs."""
    trainer.step = int(state["step"])
    trainer.stage = state.get("stage", "main")
    trainer.loss_module.load_state_dict(state["loss_module"])
    for hook, hstate in zip(trainer._hooks, state.get("hooks", [])):
        if hstate is not None and hasattr(hook, "load_state_dict"):
            hook.load_state_dict(hstate)
    # hooks re-establish stage-dependent structure (frozen trunk, new optimiser) first
    for hook in trainer._hooks:
        if hasattr(hook, "on_load"):
            hook.on_load(trainer)
    trainer.optimizer.load_state_dict(state["optimizer"])
    if trainer.scheduler is not None and state.get("scheduler") is not None:
        trainer.scheduler.load_state_dict(state["scheduler"])
    sampler = getattr(trainer.replay_buffer, "_sampler", None)
    if state.get("sampler") is not None and sampler is not None:
        sampler.load_state_dict(state["sampler"])
    torch.set_rng_state(state["rng"]["torch"])
    modules = trainer._torchrl_modules()
    for name, mstate in state.get("modules", {}).items():
        if name not in modules:
            raise KeyError(f"the checkpoint holds the state of TorchRL component {name!r}, which this trainer "
                           f"has not registered (registered: {sorted(modules)})")
        modules[name].load_state_dict(mstate)
