"""The K-step context of a DeFog policy, in plain torch (no TensorDict, no TorchRL).

One implementation of the context-keeping logic, shared by
:class:`~torchrl_defog.deploy.DeFogController` (and the exported policy file, which is this code
traced by ``torch.export``) and :class:`~torchrl_defog.modules.DeFogInferenceWrapper` (and so
the drop-rate sweep and the renderer, which run through it). It lives in the modules layer, which
the wrapper belongs to; ``torchrl_defog.deploy.context`` re-exports it.

Layout of a context (``[N, K, ...]`` per entry, as a training window of the
``FrameDropSampler``): valid steps are left-aligned (slot 0 is the oldest kept step); an episode
younger than K fills slots ``0..fill-1``, the unfilled slots lie after the current one where the
causal attention mask hides them; once full, the context rolls left by one and the current step
is written to slot K - 1. The action slot of the current step is zero when the policy runs (the
state token at t predicts a_t); :func:`record_action` then writes the action taken there.
"""
from __future__ import annotations

import torch

__all__ = ["push_context", "record_action"]


def _expand(flag: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return flag.reshape(flag.shape + (1,) * (like.ndim - flag.ndim))


def push_context(
    buffers: dict[str, torch.Tensor],
    fill: torch.Tensor,
    start: torch.Tensor,
    current: dict[str, torch.Tensor],
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor]:
    """Appends the current step to each row's context.

    Args:
        buffers: ``[N, K, ...]`` per entry (``"action"`` included).
        fill (int64 ``[N]``): filled slots of each row before this step.
        start (bool ``[N]``): rows whose episode starts at this step (context restarts).
        current: ``[N, ...]`` per entry except ``"action"`` (written as zero).

    Returns:
        ``(new buffers, new fill, position, mask)``: ``position`` (int64 ``[N]``) is the slot of
        the current step, ``mask`` (bool ``[N, K]``) the filled slots. Branch-free (traceable by
        ``torch.export``); the inputs are not modified.
    """
    some = next(iter(buffers.values()))
    K = some.shape[1]
    device = some.device
    fill = torch.where(start, torch.zeros_like(fill), fill)
    full = fill >= K
    pos = fill.clamp(max=K - 1)
    at_pos = torch.arange(K, device=device).unsqueeze(0) == pos.unsqueeze(1)  # [N, K]
    out = {}
    for arg, buf in buffers.items():
        buf = torch.where(_expand(full, buf), buf.roll(-1, dims=1), buf)
        if arg == "action":
            value = torch.zeros_like(buf[:, 0])
        else:
            value = current[arg].to(buf.dtype)
        out[arg] = torch.where(_expand(at_pos, buf), value.unsqueeze(1), buf)
    fill = fill + 1
    mask = torch.arange(K, device=device).unsqueeze(0) < fill.unsqueeze(1)
    return out, fill, pos, mask


def record_action(action_buffer: torch.Tensor, position: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``action_buffer`` (``[N, K, A]``) with ``action`` (``[N, A]``) written at slot ``position``."""
    K = action_buffer.shape[1]
    at_pos = torch.arange(K, device=action_buffer.device).unsqueeze(0) == position.unsqueeze(1)
    return torch.where(at_pos.unsqueeze(-1), action.to(action_buffer.dtype).unsqueeze(1), action_buffer)
