"""Late frames as drop spans: the age of the newest frame that has arrived.

:func:`arrival_spans` (a frame ``d`` steps late is a span of ``d``; with all delays 0 it is
exactly :func:`torchrl_defog.drop.drop_spans`) lives in :mod:`torchrl_defog.drop`, next to the
drop spans, since the train-time sampler uses it too; it is re-exported here. Torch only.
"""
from __future__ import annotations

from ..drop import arrival_spans

__all__ = ["arrival_spans"]
