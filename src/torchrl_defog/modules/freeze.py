"""Freeze-trunk finetuning (paper section 3.2.4, Appendix C.3)."""
from __future__ import annotations

from collections.abc import Iterable

from torch import nn

from .actors import _DeFogActorBase

__all__ = ["freeze_trunk"]

TRAINABLE_GROUPS = ("drop_span", "action_head", "timestep", "aux_heads")


def _find_actor(actor: nn.Module) -> _DeFogActorBase:
    if isinstance(actor, _DeFogActorBase):
        return actor
    for module in actor.modules():
        if isinstance(module, _DeFogActorBase):
            return module
    raise TypeError(
        f"freeze_trunk needs a DeFogActor / OnlineDeFogActor (or a module containing one, such as "
        f"the ProbabilisticActor of make_defog_policy), got {type(actor).__name__}."
    )


def _group(net: _DeFogActorBase, name: str) -> list[nn.Module]:
    model = net.transformer
    if name == "drop_span":
        if model.embed_drop_span is None:
            raise ValueError("train='drop_span' but the model has no drop-span table (implicit=True).")
        return [model.embed_drop_span]
    if name == "timestep":
        if model.embed_timestep is None:
            raise ValueError("train='timestep' but the model has no timestep embedding.")
        return [model.embed_timestep]
    if name == "action_head":
        if hasattr(net, "action_layer"):
            return [net.action_layer]
        return [net.action_layer_mean, net.action_layer_logstd]
    if name == "aux_heads":
        if not net.aux_heads:
            raise ValueError("train='aux_heads' but the actor was built with aux_heads=False.")
        return [net.aux_state_head, net.aux_return_head]
    raise ValueError(f"unknown group {name!r} in train; choose among {TRAINABLE_GROUPS}.")


def freeze_trunk(
    actor: nn.Module,
    train: Iterable[str] | str = ("drop_span", "action_head"),
    *,
    frozen_dropout: bool = True,
) -> list[nn.Parameter]:
    """Freezes every parameter of a DeFog actor except the groups in ``train``; returns those.

    The paper's freeze-trunk stage trains only the drop-span encoder and the action predictor
    after the main stage has converged; the three variants of its Appendix C.3 are
    ``train=("drop_span",)``, ``("action_head",)`` and ``("drop_span", "action_head")`` (default).
    Everything else is frozen (``requires_grad=False``): state / action / return encoders,
    timestep embedding, GPT-2 blocks and position table, embedding LayerNorm. Groups:
    ``"drop_span"``, ``"action_head"`` (``action_layer`` or the mean / log-std heads),
    ``"timestep"``, ``"aux_heads"``. Calling it again re-applies from scratch (groups not
    listed become frozen). Since the loss modules of TorchRL share the actor's parameter
    objects, gradients through :class:`~torchrl.objectives.DTLoss` /
    :class:`~torchrl.objectives.OnlineDTLoss` then reach only the returned parameters; pass
    these to the optimizer (or keep the old one: frozen parameters get no gradient, but AdamW's
    weight decay would still shrink them, so a new optimizer over the returned list is safer).

    Dropout in frozen modules: with ``frozen_dropout=True`` (default, the authors' behaviour)
    the trunk's dropout layers keep following ``train()`` / ``eval()``, so the trainable parts
    are finetuned under the same feature noise as in the main stage. ``frozen_dropout=False``
    sets their ``p`` to 0 (persistently, ``train()`` does not bring it back): the trainable
    parts then see exactly the eval-time features.

    Args:
        actor (nn.Module): a :class:`DeFogActor` / :class:`OnlineDeFogActor`, or a module
            containing one (e.g. the policy of :func:`make_defog_policy`).
        train (str or iterable of str): groups kept trainable.

    Keyword Args:
        frozen_dropout (bool): see above.

    Returns:
        the list of parameters left trainable.

    Examples:
        >>> from torchrl_defog.modules import DeFogActor, freeze_trunk
        >>> cfg = DeFogActor.default_config()
        >>> cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 32, 1, 1, 64
        >>> actor = DeFogActor(4, 2, cfg, max_drop_span=20)
        >>> params = freeze_trunk(actor, train=("drop_span", "action_head"))
        >>> [p.shape for p in params]
        [torch.Size([21, 32]), torch.Size([2, 32]), torch.Size([2])]
        >>> sum(p.requires_grad for p in actor.parameters())
        3
    """
    net = _find_actor(actor)
    if isinstance(train, str):
        train = (train,)
    modules = [m for name in dict.fromkeys(train) for m in _group(net, name)]
    net.requires_grad_(False)
    trainable = []
    for module in modules:
        for p in module.parameters():
            p.requires_grad_(True)
            trainable.append(p)
    if not frozen_dropout:
        for module in net.transformer.modules():
            if isinstance(module, nn.Dropout):
                module.p = 0.0
    return trainable
