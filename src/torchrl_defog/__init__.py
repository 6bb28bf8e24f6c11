"""torchrl_defog: DeFog (Decision Transformer under Random Frame Dropping) for TorchRL.

Public names are re-exported here lazily so that ``import torchrl_defog`` stays cheap and a
missing optional piece only fails when it is used.
"""
from __future__ import annotations

import importlib

from .drop import BernoulliDrop, DropProcess, LinearDropRate, MarkovDrop

__version__ = "0.1.0"

# name -> submodule that defines it
_LAZY = {
    "FrameDropTransform": "torchrl_defog.envs",
    "FrameDropSampler": "torchrl_defog.data",
    "make_defog_buffer": "torchrl_defog.data",
    "DropSpanDecisionTransformer": "torchrl_defog.modules",
    "DeFogActor": "torchrl_defog.modules",
    "OnlineDeFogActor": "torchrl_defog.modules",
    "DeFogInferenceWrapper": "torchrl_defog.modules",
    "freeze_trunk": "torchrl_defog.modules",
    "evaluate_drop_rates": "torchrl_defog.eval",
}

__all__ = ["BernoulliDrop", "MarkovDrop", "DropProcess", "LinearDropRate", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        module = importlib.import_module(_LAZY[name])
        return getattr(module, name)
    raise AttributeError(f"module 'torchrl_defog' has no attribute {name!r}")
