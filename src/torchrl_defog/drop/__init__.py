"""Drop processes and drop-span arithmetic: the one vocabulary of frame dropping.

The same objects drive the env side (:class:`~torchrl_defog.envs.FrameDropTransform`, one
draw per step and sub-env) and the dataset side (:class:`~torchrl_defog.data.FrameDropSampler`,
one vectorised draw over the whole offline dataset), so a model is trained and tested under one
definition of "a frame was dropped".

Conventions (paper, section 3.1 and 3.2.2):

- ``dropped[t]`` is True when frame ``t`` is not delivered; the first frame of every episode /
  trajectory is always delivered.
- the drop span ``k_t`` is the number of steps since the last delivered frame: 0 for a delivered
  frame, so a keep/drop pattern K, D, D, K, D gives spans 0, 1, 2, 0, 1.

Everything here is pure torch and never touches the global RNG.
"""
from __future__ import annotations

from .._validation import check_rate
from .counter import counter_uniform, splitmix64_int
from .process import BernoulliDrop, DropProcess, MarkovDrop, as_drop_process, markov_sequence
from .random_rate import RandomRateDrop
from .schedule import (
    ConstantDropRate,
    LinearDropRate,
    as_drop_schedule,
    drop_process_from_state,
    drop_process_to_state,
    drop_schedule,
    drop_schedule_from_state,
    drop_schedule_to_state,
)
from .spans import arrival_spans, drop_spans, last_kept_index

__all__ = [
    "DropProcess",
    "BernoulliDrop",
    "MarkovDrop",
    "RandomRateDrop",
    "markov_sequence",
    "as_drop_process",
    "check_rate",
    "last_kept_index",
    "drop_spans",
    "arrival_spans",
    "counter_uniform",
    "ConstantDropRate",
    "LinearDropRate",
    "as_drop_schedule",
    "drop_schedule",
    "drop_process_to_state",
    "drop_process_from_state",
    "drop_schedule_to_state",
    "drop_schedule_from_state",
]

