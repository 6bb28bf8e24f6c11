"""torchrl_defog: DeFog (Decision Transformer under Random Frame Dropping) for TorchRL.

Public names are re-exported here lazily so that ``import torchrl_defog`` stays cheap and a
missing optional piece only fails when it is used.
"""
from __future__ import annotations

from ._lazy import lazy_exports

__version__ = "0.1.0"

# name -> submodule that defines it
_EXPORTS = {
    "BernoulliDrop": ".drop",
    "MarkovDrop": ".drop",
    "RandomRateDrop": ".drop",
    "DropProcess": ".drop",
    "LinearDropRate": ".drop",
    "FrameDropTransform": ".envs",
    "FrameDropSampler": ".data",
    "make_defog_buffer": ".data",
    "make_transition_buffer": ".data",
    "DropSpanDecisionTransformer": ".modules",
    "DeFogActor": ".modules",
    "OnlineDeFogActor": ".modules",
    "DeFogInferenceWrapper": ".modules",
    "freeze_trunk": ".modules",
    "evaluate_drop_rates": ".eval",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
