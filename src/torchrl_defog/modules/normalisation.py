"""Normalisation stated, not guessed: the env or the model scales the inputs, not both.

A DeFog model normalises inside (``return_to_go / rtg_scale``, default ``rtg_scale=1000``;
``(observation - obs_loc) / obs_scale``), so it takes raw values. TorchRL's dt / odt pipeline
normalises in the env instead (``RewardScaling(0.001)`` before ``TargetReturn``, an
``ObservationNorm``); a default DeFog model on that pipeline scales the return-to-go twice. Use
the actors' TorchRL pipeline mode there (``DeFogActor(..., normalize=False)``: ``rtg_scale=1``,
unit observation statistics), and :func:`check_env_normalisation` to catch the mix.
"""
from __future__ import annotations

import warnings

import torch
from torch import nn

__all__ = ["check_env_normalisation"]


def _env_transforms(env) -> list:
    """The transforms of ``env`` and of the ``TransformedEnv`` s it wraps, ``Compose`` flattened
    (those inside the workers of a batched env are not visible)."""
    from torchrl.envs import Compose, TransformedEnv

    def flat(transform):
        if isinstance(transform, Compose):
            return [t for inner in transform.transforms for t in flat(inner)]
        return [transform]

    found = []
    while isinstance(env, TransformedEnv):
        found += flat(env.transform)
        env = env.base_env
    return found


def _defog_model(policy: nn.Module):
    from .transformer import DropSpanDecisionTransformer

    model = next((m for m in policy.modules() if isinstance(m, DropSpanDecisionTransformer)), None)
    if model is None:
        raise TypeError(
            "check_env_normalisation needs a DeFog policy (a module holding a "
            f"DropSpanDecisionTransformer), got {type(policy).__name__}."
        )
    return model


def _is_identity(loc, scale) -> bool:
    if isinstance(loc, nn.UninitializedBuffer) or isinstance(scale, nn.UninitializedBuffer):
        return False  # statistics still to come (ObservationNorm.init_stats): it will normalise
    return bool((torch.as_tensor(loc) == 0).all() and (torch.as_tensor(scale) == 1).all())


def _fmt(value: torch.Tensor) -> str:
    value = torch.as_tensor(value).detach().float().cpu().flatten()
    return f"{value[0].item():g}" if value.numel() == 1 or bool((value == value[0]).all()) else "[...]"


def check_env_normalisation(env, policy: nn.Module, *, warn: bool = True) -> list[str]:
    """Finds what both the env and the DeFog model normalise, and warns once per finding.

    Reads the env's transforms (a ``TransformedEnv``, nested ones included; transforms inside
    the workers of a ``ParallelEnv`` / ``SerialEnv`` are not visible) and the normalisation
    buffers of the DeFog model inside ``policy`` (a net, an actor, a policy from
    :func:`~torchrl_defog.modules.make_defog_policy`, a
    :class:`~torchrl_defog.modules.DeFogInferenceWrapper` or TorchRL's
    ``DecisionTransformerInferenceWrapper``):

    - return-to-go scaled twice: a ``RewardScaling`` with ``scale != 1`` in the env and a model
      ``rtg_scale != 1``;
    - observations normalised twice: an ``ObservationNorm`` that is not the identity (or not
      initialised yet) in the env and model statistics other than ``obs_loc=0``, ``obs_scale=1``.

    The fix is one side only: the actors' TorchRL pipeline mode (``normalize=False``) for an env
    that normalises, or raw env values for a model that does.

    Args:
        env (EnvBase): the env the policy runs in.
        policy (nn.Module): the DeFog policy (see above).

    Keyword Args:
        warn (bool): issue each finding as a one-line ``UserWarning``. Defaults to ``True``.

    Returns:
        list of str: the findings (empty when the normalisation is stated once).

    Examples:
        >>> import warnings
        >>> from torchrl.envs import (Compose, GymEnv, RewardScaling, TargetReturn,
        ...                           TransformedEnv)
        >>> from torchrl_defog.modules import (DeFogActor, check_env_normalisation,
        ...                                    make_defog_policy)
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> # TorchRL's dt pipeline scales rewards
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), Compose(
        ...     RewardScaling(loc=0.0, scale=0.001), TargetReturn(3.6,
        ...                                                       out_keys=["return_to_go"])))
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     found = check_env_normalisation(env, make_defog_policy(DeFogActor(3, 1, cfg)))
        >>> print(found[0])
        the return-to-go is scaled twice: the env's RewardScaling(scale=0.001) and the model's
        rtg_scale=1000; build the actor with normalize=False (TorchRL pipeline) or drop the
        RewardScaling.
        >>> [str(w.message) for w in caught] == found
        True
        >>> check_env_normalisation(env, make_defog_policy(DeFogActor(3, 1, cfg,
        ...                                                           normalize=False)))
        []
    """
    from torchrl.envs import ObservationNorm, RewardScaling

    model = _defog_model(policy)
    transforms = _env_transforms(env)
    findings = []
    rtg_scale = float(model.rtg_scale)
    for t in transforms:
        if isinstance(t, RewardScaling) and not bool((t.scale == 1).all()) and rtg_scale != 1.0:
            findings.append(
                f"the return-to-go is scaled twice: the env's RewardScaling(scale={_fmt(t.scale)}) and "
                f"the model's rtg_scale={rtg_scale:g}; build the actor with normalize=False (TorchRL "
                f"pipeline) or drop the RewardScaling."
            )
            break
    if not _is_identity(model.obs_loc, model.obs_scale):
        for t in transforms:
            if isinstance(t, ObservationNorm) and not _is_identity(t.loc, t.scale):
                findings.append(
                    "the observations are normalised twice: the env's ObservationNorm and the "
                    "model's obs_loc / obs_scale; build the actor with normalize=False (TorchRL "
                    "pipeline) or drop the ObservationNorm."
                )
                break
    if warn:
        for message in findings:
            warnings.warn(message, UserWarning, stacklevel=2)
    return findings
