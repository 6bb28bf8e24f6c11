"""Training methods, one object each, chosen from the method registry by name (TorchRL's
``trainers/algorithms`` namespace): ``defog`` (:class:`DeFogMethod`), ``dt``
(:class:`DTMethod`), ``td3bc`` / ``td3bc_masked`` (:class:`TD3BCMethod`,
:class:`TD3BCMaskedMethod`). See :mod:`.base` for the protocol and the stages.

Examples:
    >>> from torchrl_defog.trainers.algorithms import get_method
    >>> m = get_method("defog")
    >>> m.name, m.supports_online, "finetune_drop_rate" in m.reads
    ('defog', True, True)
"""
from .base import (
    COMMON_FIELDS, DROP_FIELDS, FINETUNE_FIELDS, ONLINE_FIELDS, SEQUENCE_FIELDS, TD3BC_FIELDS, FreezeTrunkStage,
    MainStage, Method, OnlineStage, ReadsDropSchedule, Run, Stage, drop_schedule, for_method, get_method,
    register_method,
)
from .defog import DeFogMethod
from .dt import DTMethod
from .td3bc import TD3BCMaskedMethod, TD3BCMethod

__all__ = [
    "Method", "Stage", "MainStage", "FreezeTrunkStage", "OnlineStage", "Run", "register_method", "get_method",
    "for_method", "drop_schedule", "ReadsDropSchedule", "DTMethod", "DeFogMethod", "TD3BCMethod", "TD3BCMaskedMethod", "COMMON_FIELDS",
    "SEQUENCE_FIELDS", "DROP_FIELDS", "FINETUNE_FIELDS", "ONLINE_FIELDS", "TD3BC_FIELDS",
]
