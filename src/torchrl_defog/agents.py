"""A trained agent from a checkpoint: :func:`load_agent` rebuilds the policy a training run
stored (``final.pt``, ``main.pt``, ``offline.pt``, ``checkpoint.pt``) through the run's method and
env family, and wraps it for acting in an env (:meth:`Method.inference_policy`).

It sits below evaluation and training (both use it); the method is looked up in the method
registry by the name the checkpoint's config records.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import torch

from ._registry import METHOD_REGISTRY, family_for
from .configs import RunConfig
from .io import load_checkpoint

__all__ = ["Agent", "load_agent", "build_policy"]


@dataclass
class Agent:
    """A trained policy ready for evaluation."""

    name: str
    cfg: RunConfig
    policy: torch.nn.Module
    inference: torch.nn.Module
    stats: object
    step: int
    path: Optional[Path] = None

    @property
    def train_process(self) -> dict:
        """How this policy was trained to frame dropping, as plain data: the drop process of each
        offline stage it went through (``{"main": ..., "finetune": ...}``, ``None`` where a stage
        dropped nothing; a main-stage snapshot has no ``"finetune"``). Sweeps record it."""
        out = METHOD_REGISTRY.get(self.cfg.method).train_drop_processes(self.cfg)
        if self.step <= int(self.cfg.steps):  # e.g. main.pt: the later stages had not run
            out.pop("finetune", None)
        return out


def _inference_policy(cfg: RunConfig, policy):
    return METHOD_REGISTRY.get(cfg.method).inference_policy(cfg, policy)


def build_policy(cfg: RunConfig, stats, model_kwargs: Optional[dict] = None):
    """The actor network and its policy for ``cfg``: what the run's method builds with its env
    family (``method="dt"`` reads no drop span; the TD3+BC methods get their MLP ``Actor``);
    ``model_kwargs`` default to the method's for ``stats``."""
    method, family = METHOD_REGISTRY.get(cfg.method), family_for(cfg.env)
    kw = model_kwargs if model_kwargs is not None else method.model_kwargs(cfg, family, stats)
    return method.build_policy(cfg, family, stats, kw)


def load_agent(path: Union[str, Path], name: Optional[str] = None) -> Agent:
    """Rebuild the policy stored in a checkpoint (``final.pt``, ``main.pt`` or ``checkpoint.pt``)."""
    from .data import DatasetStats
    from .errors import CheckpointError

    path = Path(path)

    ck = load_checkpoint(path)
    if "policy_state" not in ck:
        raise CheckpointError(path, f"holds no policy (keys: {sorted(ck)})")
    try:
        cfg = RunConfig.from_dict(ck["config"])
        stats = DatasetStats.from_dict(ck["stats"])
        _, policy = build_policy(cfg, stats, ck["model_kwargs"])
        policy.load_state_dict(ck["policy_state"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        detail = " ".join(str(err).split())
        raise CheckpointError(path, f"does not describe a policy this torchrl_defog builds ({type(err).__name__}: "
                                    f"{detail[:300]}{'...' if len(detail) > 300 else ''})") from None
    policy.eval()
    return Agent(
        name=name or cfg.method, cfg=cfg, policy=policy, inference=_inference_policy(cfg, policy),
        stats=stats, step=int(ck.get("step", 0)), path=path,
    )
