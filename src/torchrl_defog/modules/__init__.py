"""torchrl_defog.modules: the DeFog model as TorchRL modules.

- :class:`DropSpanDecisionTransformer`: TorchRL's Decision Transformer with drop-span
  (and optional timestep) embeddings, an attention mask and in-module normalisation;
- :class:`DeFogActor` / :class:`OnlineDeFogActor`: the ``DTActor`` / ``OnlineDTActor``
  counterparts, and :func:`make_defog_policy` to wrap them in a ``ProbabilisticActor``;
- :class:`DeFogInferenceWrapper`: one action per env step from a rolling per-sub-env context;
- :func:`freeze_trunk`: the paper's freeze-trunk finetuning stage.
"""
from .actors import DeFogActor, OnlineDeFogActor, make_defog_policy
from .freeze import freeze_trunk
from .inference import DeFogInferenceWrapper
from .transformer import DropSpanDecisionTransformer, load_vanilla_dt_state_dict

__all__ = [
    "DropSpanDecisionTransformer",
    "DeFogActor",
    "OnlineDeFogActor",
    "make_defog_policy",
    "DeFogInferenceWrapper",
    "freeze_trunk",
    "load_vanilla_dt_state_dict",
]
