"""``method="defog"``: Algorithm 1 of the paper: train-time frame dropping over the whole
dataset, the drop-span embedding on the state and return-to-go tokens, then the freeze-trunk
stage (with an online stage: OnDeFog)."""
from __future__ import annotations

from typing import List

from .base import (
    DROP_FIELDS,
    FINETUNE_FIELDS,
    FreezeTrunkStage,
    MainStage,
    OnlineStage,
    ReadsDropSchedule,
    Stage,
    finetune_process,
)
from .dt import DTMethod

__all__ = ["DeFogMethod"]


class DeFogMethod(ReadsDropSchedule, DTMethod):
    """DeFog: :class:`~.dt.DTMethod` with the drop-span input, the main stage's drop process
    (:func:`~.base.drop_schedule`: Bernoulli, linear or Markov, with optional delays) and the
    freeze-trunk stage.

    Examples:
        >>> from torchrl_defog.configs import get_preset
        >>> from torchrl_defog.trainers.algorithms import get_method
        >>> [s.name for s in get_method("defog").stages(get_preset("tiny", online_steps=4))]
        ['main', 'finetune', 'online']
    """

    name = "defog"
    reads = DTMethod.reads | DROP_FIELDS | FINETUNE_FIELDS
    drop_span_key = "drop_span"

    def stages(self, cfg) -> List[Stage]:
        out: List[Stage] = [MainStage()]
        if cfg.finetune_steps > 0:
            out.append(FreezeTrunkStage())
        if cfg.online_steps is not None:
            out.append(OnlineStage())
        return out

    def default_online_drop_rate(self, cfg) -> float:
        return float(cfg.drop_rate)

    def finetune_drop_process(self, cfg):
        return finetune_process(cfg)
