"""Late frames as drop spans: the age of the newest frame that has arrived.

A frame ``j`` sent with delay ``d_j`` arrives at step ``j + d_j`` (a lost frame never arrives).
At step ``i`` an agent holds the newest frame that has arrived by then,
``j*(i) = max{j <= i : j + d_j <= i}``, and sees it with age ``i - j*(i)``: to DeFog that age is
the drop span (a frame delivered ``a`` steps late is a span of ``a``; a lost frame is a span that
keeps growing). The first frame of every trajectory is delivered on time. With all delays 0 this
is exactly :func:`torchrl_defog.drop.drop_spans`. Torch only.
"""
from __future__ import annotations

from typing import Optional

import torch

__all__ = ["arrival_spans"]


def arrival_spans(
    delay: torch.Tensor,
    traj_start: Optional[torch.Tensor] = None,
    dropped: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """Age of the newest arrived frame at every step of a flat sequence of trajectories.

    Args:
        delay (int64 ``[N]``): delay of each frame, ``>= 0``.
        traj_start (bool ``[N]``, optional): first step of each trajectory (its frame arrives at
            once, whatever its delay). Defaults to index 0 only.
        dropped (bool ``[N]``, optional): frames that never arrive (trajectory starts excepted).

    Returns:
        int64 ``[N]``: the span at each step; the state and return-to-go an agent sees at step
        ``i`` are the ones stored at ``i - span[i]``.

    Examples:
        >>> import torch
        >>> from torchrl_defog.deploy import arrival_spans
        >>> # frame 1 is 2 steps late (arrives at 3), frame 2 on time, frame 4 lost
        >>> arrival_spans(torch.tensor([0, 2, 0, 0, 0, 0]), dropped=torch.tensor([0, 0, 0, 0, 1, 0]).bool())
        tensor([0, 1, 0, 0, 1, 0])
    """
    delay = torch.as_tensor(delay, dtype=torch.long)
    if delay.ndim != 1:
        raise ValueError(f"delay must be [N], got shape {tuple(delay.shape)}.")
    n = delay.numel()
    if n and bool(delay.min() < 0):
        raise ValueError(f"delay must be >= 0, got min {int(delay.min())}.")
    idx = torch.arange(n, device=delay.device)
    if traj_start is None:
        traj_start = idx == 0
    traj_start = torch.as_tensor(traj_start, dtype=torch.bool, device=delay.device).reshape(n).clone()
    if n:
        traj_start[0] = True
    arrival = idx + delay.masked_fill(traj_start, 0)
    if dropped is not None:
        dropped = torch.as_tensor(dropped, dtype=torch.bool, device=delay.device).reshape(n)
        arrival = torch.where(dropped & ~traj_start, torch.full_like(arrival, torch.iinfo(torch.long).max), arrival)
    # newest[i] = max{j <= i : arrival[j] <= i}: frames arriving at step s, scattered at s, then a
    # running maximum (a trajectory's start frame arrives at its own index, so maxima never cross
    # from one trajectory into the next)
    newest = torch.full((n,), -1, dtype=torch.long, device=delay.device)
    ok = arrival < n
    newest.scatter_reduce_(0, arrival[ok], idx[ok], reduce="amax")
    newest = torch.cummax(newest, 0).values
    return idx - newest
