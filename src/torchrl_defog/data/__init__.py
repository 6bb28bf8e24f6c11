"""torchrl_defog.data: offline datasets, train-time frame dropping, dataset statistics.

- :func:`make_defog_buffer` builds a TorchRL replay buffer of frame-dropped context windows
  from a flat TED dataset; it combines :class:`FrameDropSampler` (windows, drop mask, spans)
  with :class:`FrameDropStorage` (reads dropped frames at the last delivered index), which
  share a :class:`DropState` (the mask the sampler draws and the storage reads); the sample's
  entry names are TorchRL-style keys (:class:`SampleKeys`, ``FrameDropSampler.set_keys`` /
  ``make_defog_buffer(keys=...)``), written before the buffer's transforms run;
  :func:`make_transition_buffer` serves ``[B]`` agent-view transitions for transition losses.
- :class:`TrajectoryIndex` / :func:`add_trajectory_keys`: trajectory boundaries, ``timestep``
  and ``return_to_go`` of flat datasets.
- ``load_dataset`` (Minari -> TED TensorDict) and ``DatasetStats`` are loaded on first use.
"""
from __future__ import annotations

import importlib

from .buffer import make_defog_buffer, make_transition_buffer
from .mask import DropState, SampleKeys
from .sampler import MASK_KEY, FrameDropSampler
from .storage import PLACEHOLDERS, FrameDropStorage, FrameDropWindow
from .trajectories import DONE_KEYS, TrajectoryIndex, add_trajectory_keys

_LAZY = {
    "load_dataset": ".minari",
    "dataset_info": ".minari",
    "DatasetInfo": ".minari",
    "episode_returns": ".minari",
    "check_not_all_zero": ".minari",
    "DatasetStats": ".stats",
}

__all__ = [
    "make_defog_buffer",
    "make_transition_buffer",
    "FrameDropSampler",
    "FrameDropStorage",
    "FrameDropWindow",
    "DropState",
    "SampleKeys",
    "TrajectoryIndex",
    "add_trajectory_keys",
    "MASK_KEY",
    "DONE_KEYS",
    "PLACEHOLDERS",
    *_LAZY,
]


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
