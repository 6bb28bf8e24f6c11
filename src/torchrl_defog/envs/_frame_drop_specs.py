"""State keys and specs of :class:`~torchrl_defog.envs.FrameDropTransform`.

The transform's state lives in private entries (registered in the state spec, carried by
``step_mdp`` and batched envs): the draw counter, the drop span, and per held entry its held
value (``"_frame_drop_held_<key>"``) and, for step inputs of the env below, its true value
(``"_frame_drop_true_<key>"``).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Optional

import torch
from tensordict import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded

# private state entries (registered in the state spec, carried by step_mdp and batched envs)
_COUNTER_KEY = "_frame_drop_counter"
_SPAN_KEY = "_frame_drop_span"
_HELD_PREFIX = "_frame_drop_held_"
_TRUE_PREFIX = "_frame_drop_true_"


def _flat_key(key: NestedKey) -> str:
    return key if isinstance(key, str) else ".".join(key)


def held_layout(in_keys: Sequence[NestedKey], state_spec: Optional[Composite]) -> list:
    """``[(key, held_key, true_key or None)]`` for every entry of ``in_keys``; ``true_key`` only
    for the keys in ``state_spec`` (the step inputs of the env below)."""
    inputs = set(state_spec.keys(True, True)) if state_spec is not None else set()
    return [
        (key, _HELD_PREFIX + _flat_key(key), (_TRUE_PREFIX + _flat_key(key)) if key in inputs else None)
        for key in in_keys
    ]


def check_in_keys(in_keys: Sequence[NestedKey], observation_spec: Composite) -> None:
    """A ``KeyError`` naming the available keys when an entry of ``in_keys`` is not observed."""
    available = list(observation_spec.keys(True, True))
    for key in in_keys:
        if key not in available:
            hint = (" To hold 'return_to_go', place the transform after TargetReturn(..., "
                    "out_keys=['return_to_go'])." if key == "return_to_go" else "")
            raise KeyError(
                f"FrameDropTransform: in_key {key!r} is not in the observation spec of the env "
                f"it is attached to; available keys: {available}.{hint}"
            )


def added_specs(observation_spec: Composite, layout: list, max_drop_span: Optional[int],
                drop_span_key: NestedKey, dropped_key: NestedKey) -> tuple:
    """Specs of the entries the transform adds: (observation entries, state entries)."""
    shape = observation_spec.shape
    device = observation_spec.device
    scalar = (*shape, 1)
    if max_drop_span is None:
        span_spec = Unbounded(shape=scalar, dtype=torch.int64, device=device)
    else:
        span_spec = Bounded(0, max_drop_span, shape=scalar, dtype=torch.int64, device=device)
    # private state: what the next step reads. The public entries (in_keys, drop span,
    # dropped flag) are outputs only, so later transforms may rewrite or reshape them freely.
    state = {
        _COUNTER_KEY: Unbounded(shape=scalar, dtype=torch.int64, device=device),
        _SPAN_KEY: span_spec.clone(),
    }
    for key, held_key, true_key in layout:
        state[held_key] = observation_spec[key].clone()
        if true_key is not None:
            state[true_key] = observation_spec[key].clone()
    added = {
        drop_span_key: span_spec,
        dropped_key: Categorical(2, shape=scalar, dtype=torch.bool, device=device),
        **state,
    }
    return added, state
