"""Input checks of :class:`~torchrl_defog.modules.DropSpanDecisionTransformer`'s forward."""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["check_inputs"]


def _compiling() -> bool:
    return torch.compiler.is_compiling()


def check_inputs(model: nn.Module, observation, action, return_to_go, drop_span, timestep, mask) -> None:
    """Raises on inputs of the wrong shape, dtype or value for ``model``
    (a :class:`~torchrl_defog.modules.DropSpanDecisionTransformer`)."""
    if observation.ndim < 2:
        raise ValueError(
            "observation must be [*batch, K, state_dim] (a context of K steps), got shape "
            f"{tuple(observation.shape)}."
        )
    lead = observation.shape[:-1]
    expected = {
        "observation": (observation, model.state_dim),
        "action": (action, model.action_dim),
        "return_to_go": (return_to_go, 1),
    }
    for name, (value, last) in expected.items():
        if value.shape[:-1] != lead or value.shape[-1] != last:
            raise ValueError(
                f"{name} must have shape {(*lead, last)} ([*batch, K, {last}]), got "
                f"{tuple(value.shape)} (observation is {tuple(observation.shape)})."
            )
    for name, value in (("drop_span", drop_span), ("timestep", timestep)):
        if value is None:
            continue
        if value.dtype.is_floating_point or value.dtype == torch.bool or value.is_complex():
            raise TypeError(f"{name} must be an integer tensor, got dtype {value.dtype}.")
        if value.shape != (*lead, 1):
            raise ValueError(
                f"{name} must have shape {(*lead, 1)} ([*batch, K, 1]), got "
                f"{tuple(value.shape)} (observation is {tuple(observation.shape)})."
            )
        # a value check reads the device: on CPU always (free), elsewhere in eval mode only
        # (training spans come from the sampler); never inside a compiled graph
        if value.numel() and (value.device.type == "cpu" or not model.training) and not _compiling():
            if bool(value.min() < 0):
                raise ValueError(f"{name} must be >= 0, got min {int(value.min())}.")
    if mask is not None and mask.shape != lead:
        raise ValueError(
            f"mask must have shape {tuple(lead)} ([*batch, K]), got {tuple(mask.shape)}."
        )
    if 3 * lead[-1] > model.n_positions:
        raise ValueError(
            f"context length K={lead[-1]} needs 3*K={3 * lead[-1]} positions, more than the "
            f"model's n_positions={model.n_positions}."
        )
    if model.embed_timestep is not None and timestep is None:
        raise ValueError(
            "this model has a timestep embedding (max_timestep set): pass timestep."
        )
    if model.implicit and drop_span is None:
        raise ValueError("implicit=True needs drop_span to shift the timestep embedding.")
