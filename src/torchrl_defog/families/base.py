"""The env family protocol: what a run needs to know about the kind of env it trains for.

A family (MuJoCo, Atari, or a user's own) owns a set of env names and supplies the family-specific
pieces of a run: loading its offline datasets, the sequence model (a Decision Transformer trunk
with the family's state encoder and action head) and its loss, the evaluation env and what it
supports (continuous actions, an online stage). Methods (:mod:`torchrl_defog.trainers.algorithms`)
ask the run's family for these; nothing outside a family file tests env names.

A new family is one file: subclass :class:`EnvFamily` and register an instance::

    from torchrl_defog.families import EnvFamily, register_family

    class MyFamily(EnvFamily):
        name = "mine"
        def owns(self, env): return env.startswith("mine/")
        ...

    register_family(MyFamily())
"""
from __future__ import annotations

from typing import Any, Callable, Optional, Tuple

from .._registry import FAMILY_REGISTRY, family_for

__all__ = ["EnvFamily", "register_family", "get_family", "family_for", "trunk_kwargs", "FAMILY_REGISTRY"]


def trunk_kwargs(cfg) -> dict:
    """The GPT-2 config and drop-span / timestep / return-to-go keywords of ``cfg``'s trunk
    (shared by every family's sequence model)."""
    return dict(
        config=dict(
            n_embd=cfg.hidden, n_layer=cfg.n_layer, n_head=cfg.n_head, n_inner=4 * cfg.hidden,
            activation="relu", n_positions=max(1024, 3 * cfg.context_len),
            resid_pdrop=cfg.dropout, attn_pdrop=cfg.dropout,
        ),
        max_drop_span=cfg.max_drop_span,
        max_timestep=cfg.max_timestep if cfg.timestep_embedding else None,
        rtg_scale=cfg.rtg_scale,
    )


class EnvFamily:
    """Base class of env families. Subclasses set :attr:`name` and implement the methods a run
    uses (:meth:`owns`, :meth:`env_entry`, :meth:`load_data`, :meth:`model_kwargs`,
    :meth:`sequence_policy`, :meth:`sequence_loss`, :meth:`probe_dims`)."""

    #: registry name
    name: str = ""
    #: actions are continuous boxes (TD3+BC needs them)
    continuous_actions: bool = True
    #: the ODT-style online stage can collect in these envs
    supports_online: bool = False
    #: ``defog render`` can draw its bodies (MuJoCo scenes)
    supports_render: bool = False

    def owns(self, env: str) -> bool:
        """Whether ``env`` (a short name or an env id) belongs to this family."""
        raise NotImplementedError

    def env_entry(self, env: str):
        """The env's :class:`~torchrl_defog.datasets.registry.EnvEntry` (id, reference scores)."""
        raise NotImplementedError

    def load_data(self, cfg) -> Tuple[Any, Any, Any]:
        """``(data, stats, info)``: the flat TED TensorDict, its
        :class:`~torchrl_defog.data.DatasetStats` and the dataset's info of ``cfg``."""
        raise NotImplementedError

    def check_dataset(self, cfg, info) -> None:
        """Refuse a dataset recorded on another env than ``cfg.env``."""
        if info.env_id is None:
            return
        try:
            expected = self.env_entry(cfg.env).env_id
        except ValueError:
            return
        if info.env_id != expected:
            raise ValueError(
                f"dataset {cfg.dataset_id!r} was recorded on {info.env_id!r} but the config's env "
                f"{cfg.env!r} is {expected!r}"
            )

    def model_kwargs(self, cfg, stats) -> dict:
        """Constructor keywords of the family's sequence model (stored in checkpoints)."""
        raise NotImplementedError

    def sequence_policy(self, cfg, stats, model_kwargs: dict, *, drop_span_key: Optional[str]):
        """``(net, policy)``: the Decision Transformer actor of this family and its TorchRL policy
        (``drop_span_key=None``: a vanilla DT input)."""
        raise NotImplementedError

    def sequence_loss(self, cfg, policy, stats):
        """The TorchRL loss of the sequence policy."""
        raise NotImplementedError

    def env_factory(self, env: str) -> Optional[Callable]:
        """``env_seeds -> batched TorchRL env`` for
        :func:`~torchrl_defog.eval.evaluate_drop_rates`, or None for its gymnasium default."""
        return None

    def probe_dims(self, env: str, stats) -> Tuple[int, int]:
        """``(observation size, action size)`` an agent acting in ``env`` must have."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def register_family(family: EnvFamily, *, replace: bool = False) -> EnvFamily:
    """Register ``family`` under ``family.name``; envs it :meth:`~EnvFamily.owns` use it."""
    if not isinstance(family, EnvFamily):
        raise TypeError(f"register_family expects an EnvFamily instance, got {type(family).__name__}")
    return FAMILY_REGISTRY.register(family.name, family, replace=replace)


def get_family(name: str) -> EnvFamily:
    """The registered family ``name`` (``ValueError`` listing the registered ones otherwise)."""
    return FAMILY_REGISTRY.get(name)
