"""Loading a vanilla TorchRL Decision Transformer checkpoint into a DeFog module."""
from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

__all__ = ["load_vanilla_dt_state_dict", "register_defog_model"]

_NEW_PREFIXES = ("embed_drop_span.", "embed_timestep.")
_NEW_BUFFERS = ("obs_loc", "obs_scale", "rtg_scale")

# the DeFog model classes whose new parts load_vanilla_dt_state_dict resets:
# DropSpanDecisionTransformer registers itself (this module does not import it: no import circle)
_DEFOG_MODELS: list[type] = []


def register_defog_model(cls: type) -> type:
    """Class decorator: :func:`load_vanilla_dt_state_dict` resets the new parts of ``cls``'s
    instances (``embed_drop_span``, ``embed_timestep``, ``obs_loc``, ``obs_scale``,
    ``rtg_scale``)."""
    _DEFOG_MODELS.append(cls)
    return cls


def load_vanilla_dt_state_dict(
    module: nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    *,
    zero_new: bool = True,
    vanilla_normalization: bool = True,
) -> list[str]:
    """Loads a vanilla TorchRL DT (or ``DTActor`` / ``OnlineDTActor``) state dict into a DeFog one.

    Every key of ``state_dict`` must exist in ``module`` (a mismatch raises, naming the keys);
    keys of ``module`` it lacks must be DeFog's new parts (drop-span / timestep embeddings,
    normalisation buffers, auxiliary heads). With ``zero_new=True`` the new embedding tables are
    zeroed, and with ``vanilla_normalization=True`` (default) the normalisation buffers are set
    to what a vanilla TorchRL DT does (none: ``obs_loc=0``, ``obs_scale=1``, ``rtg_scale=1``,
    whatever the module was built with), so the loaded model reproduces the vanilla model's
    outputs exactly; the new tables' gradients are not zero, so finetuning (e.g.
    :func:`freeze_trunk`) learns them. Pass ``vanilla_normalization=False`` to keep the
    module's own normalisation (for a vanilla model trained on normalised inputs).

    Returns:
        the names of ``module``'s entries that were not in ``state_dict``.

    Examples:
        >>> from torchrl.modules import DTActor
        >>> from torchrl_defog.modules import DeFogActor, load_vanilla_dt_state_dict
        >>> cfg = DTActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_inner = 32, 1, 64
        >>> vanilla = DTActor(4, 2, transformer_config=cfg)
        >>> defog = DeFogActor(4, 2, transformer_config=cfg)
        >>> sorted(load_vanilla_dt_state_dict(defog, vanilla.state_dict()))[:2]
        ['transformer.embed_drop_span.weight', 'transformer.obs_loc']
    """
    result = module.load_state_dict(state_dict, strict=False)
    if result.unexpected_keys:
        raise KeyError(
            f"state_dict has keys the DeFog module lacks: {sorted(result.unexpected_keys)}."
        )
    allowed = [
        k
        for k in result.missing_keys
        if k.rsplit(".", 1)[-1] in _NEW_BUFFERS
        or any(p in k for p in _NEW_PREFIXES)
        or ".aux_" in f".{k}"
    ]
    others = sorted(set(result.missing_keys) - set(allowed))
    if others:
        raise KeyError(f"state_dict misses trunk entries of the DeFog module: {others}.")
    with torch.no_grad():
        for mod in module.modules():
            if not isinstance(mod, tuple(_DEFOG_MODELS)):
                continue
            if zero_new:
                for emb in (mod.embed_drop_span, mod.embed_timestep):
                    if emb is not None:
                        emb.weight.zero_()
            if vanilla_normalization:
                for name, value in (("obs_loc", 0.0), ("obs_scale", 1.0), ("rtg_scale", 1.0)):
                    if name not in state_dict and not any(k.endswith("." + name) for k in state_dict):
                        getattr(mod, name).fill_(value)
    return list(result.missing_keys)
