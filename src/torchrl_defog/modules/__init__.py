"""torchrl_defog.modules: the DeFog model as TorchRL modules.

- :class:`DropSpanDecisionTransformer`: TorchRL's Decision Transformer with drop-span
  (and optional timestep) embeddings, an attention mask and in-module normalisation;
- :class:`DeFogActor` / :class:`OnlineDeFogActor`: the ``DTActor`` / ``OnlineDTActor``
  counterparts, and :func:`make_defog_policy` to wrap them in a ``ProbabilisticActor``;
- :class:`DeFogInferenceWrapper`: one action per env step from a rolling per-sub-env context
  (or from TorchRL's stacked ``*_cat`` layout);
- :func:`check_env_normalisation`: warns when env and model both normalise (see the actors'
  ``normalize=False``, the TorchRL pipeline mode);
- :func:`freeze_trunk`: the paper's freeze-trunk finetuning stage;
- :class:`DynamicsModel`: a one-step dynamics model learned from the offline data, which
  predicts the frames a lossy link loses.
"""
from .._lazy import lazy_exports

# name -> submodule that defines it, imported on first access: ``torchrl_defog.modules.context``
# (plain torch, used by ``torchrl_defog.deploy``) does not pull in TorchRL and transformers
_EXPORTS = {
    "DropSpanDecisionTransformer": ".transformer", "load_vanilla_dt_state_dict": ".transformer",
    "DeFogActor": ".actors", "OnlineDeFogActor": ".actors", "make_defog_policy": ".actors",
    "DeFogInferenceWrapper": ".inference", "freeze_trunk": ".freeze",
    "check_env_normalisation": ".normalisation", "DynamicsModel": ".dynamics",
}
__all__ = [
    "DropSpanDecisionTransformer",
    "DeFogActor",
    "OnlineDeFogActor",
    "make_defog_policy",
    "DeFogInferenceWrapper",
    "check_env_normalisation",
    "freeze_trunk",
    "load_vanilla_dt_state_dict",
    "DynamicsModel",
]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
