"""Drop-span arithmetic over flat sequences of trajectories (delivered frames, spans, late frames)."""
from __future__ import annotations

from typing import Optional

import torch

from .process import _as_start


def last_kept_index(dropped: torch.Tensor, traj_start: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Index of the last delivered frame at or before each position of a flat sequence.

    Trajectory starts count as delivered, so the result never crosses a trajectory start.
    """
    dropped = torch.as_tensor(dropped).bool()
    kept = ~dropped
    if traj_start is not None:
        kept = kept | _as_start(traj_start)
    else:
        kept = kept.clone()
        kept[0] = True
    idx = torch.arange(kept.shape[0], device=kept.device)
    return torch.where(kept, idx, torch.full_like(idx, -1)).cummax(0).values


def drop_spans(dropped: torch.Tensor, traj_start: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Drop span of every position (int64): ``i - last_kept_index(i)``.

    Examples:
        >>> import torch
        >>> from torchrl_defog.drop import drop_spans
        >>> drop_spans(torch.tensor([False, True, True, False, True])).tolist()
        [0, 1, 2, 0, 1]
    """
    last = last_kept_index(dropped, traj_start)
    return torch.arange(last.shape[0], device=last.device) - last


# -- late frames as drop spans -------------------------------------------------------------
def arrival_spans(
    delay: torch.Tensor,
    traj_start: Optional[torch.Tensor] = None,
    dropped: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """Age of the newest arrived frame at every step of a flat sequence of trajectories.

    A frame ``j`` sent with delay ``d_j`` arrives at step ``j + d_j`` (a lost frame never
    arrives). At step ``i`` an agent holds the newest frame that has arrived by then,
    ``j*(i) = max{j <= i : j + d_j <= i}``, and sees it with age ``i - j*(i)``: to DeFog that age
    is the drop span (a frame delivered ``a`` steps late is a span of ``a``; a lost frame is a
    span that keeps growing). The first frame of every trajectory is delivered on time. With all
    delays 0 this is exactly :func:`drop_spans`.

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
        >>> from torchrl_defog.drop import arrival_spans
        >>> # frame 1 is 2 steps late (arrives at 3), frame 2 on time, frame 4 lost
        >>> dropped = torch.tensor([0, 0, 0, 0, 1, 0]).bool()
        >>> arrival_spans(torch.tensor([0, 2, 0, 0, 0, 0]), dropped=dropped)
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
