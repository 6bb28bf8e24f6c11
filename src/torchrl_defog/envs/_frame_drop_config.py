"""Argument and env checks of :class:`~torchrl_defog.envs.FrameDropTransform`: drop processes, span bound, reset keys."""
from __future__ import annotations

from collections.abc import Sequence

import torch

from ..drop import DropProcess, as_drop_process, check_rate


def resolve_processes(drop_rate, process) -> list:
    """The drop processes of ``FrameDropTransform(drop_rate, process=process)``: one, or one per sub-env."""
    if process is not None:
        if isinstance(process, DropProcess):
            return [process]
        if isinstance(process, Sequence) and not isinstance(process, str):
            procs = [as_drop_process(None, p) for p in process]
            if not procs:
                raise ValueError("process must be a DropProcess or a non-empty sequence of them, got []")
            return procs
        return [as_drop_process(None, process)]  # raises a TypeError naming the type
    if isinstance(drop_rate, torch.Tensor):
        if drop_rate.ndim > 1:
            raise ValueError(
                f"drop_rate must be a number or a 1-D sequence (one rate per sub-env), "
                f"got a tensor of shape {tuple(drop_rate.shape)}"
            )
        drop_rate = drop_rate.reshape(-1).tolist() if drop_rate.ndim == 1 else drop_rate.item()
    if isinstance(drop_rate, Sequence) and not isinstance(drop_rate, str):
        if len(drop_rate) == 0:
            raise ValueError("drop_rate must be a number or a non-empty sequence, got []")
        return [as_drop_process(check_rate(r, f"drop_rate[{i}]")) for i, r in enumerate(drop_rate)]
    return [as_drop_process(drop_rate)]


def check_max_drop_span(max_drop_span):
    """``max_drop_span`` as an ``int`` (or ``None``); a ``ValueError`` unless it is a positive integer."""
    if max_drop_span is not None:
        if isinstance(max_drop_span, bool) or int(max_drop_span) != max_drop_span or max_drop_span < 1:
            raise ValueError(f"max_drop_span must be a positive integer or None, got {max_drop_span!r}")
        max_drop_span = int(max_drop_span)
    return max_drop_span


def check_reset_keys(reset_keys) -> None:
    """A ``RuntimeError`` unless the env has a single reset key (one done signal per sub-env)."""
    if len(reset_keys) != 1:
        raise RuntimeError(
            "FrameDropTransform supports envs with a single reset key (one done signal per "
            f"sub-env), but the env it is attached to has reset keys {list(reset_keys)}; "
            "multi-agent / nested-done envs are not supported"
        )
