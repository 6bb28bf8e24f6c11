"""Moved: the Atari pieces of a run are the Atari env family,
:class:`torchrl_defog.families.atari.AtariFamily` (registry name ``"atari"``).

These functions keep old imports working and delegate to it.
"""
from __future__ import annotations

from ..families.atari import AtariFamily

__all__ = ["load_data", "model_kwargs", "build_policy", "build_loss", "env_factory"]

_FAMILY = AtariFamily()


def load_data(cfg):
    """(data, stats, info) of ``cfg``'s Atari dataset: :meth:`AtariFamily.load_data`."""
    return _FAMILY.load_data(cfg)


def model_kwargs(cfg, stats, frame_shape=(4, 84, 84)) -> dict:
    """:meth:`AtariFamily.model_kwargs`."""
    return _FAMILY.model_kwargs(cfg, stats, frame_shape)


def build_policy(cfg, stats, kwargs=None, *, sample: bool = True):
    """(net, policy) of ``cfg``'s method: :meth:`AtariFamily.sequence_policy` (``method="dt"``
    reads no drop span)."""
    from ..configs import METHODS

    kw = kwargs or model_kwargs(cfg, stats)
    return _FAMILY.sequence_policy(cfg, stats, kw, drop_span_key=getattr(METHODS.get(cfg.method), "drop_span_key", None),
                                   sample=sample)


def build_loss(cfg, policy):
    """:meth:`AtariFamily.sequence_loss` (cross-entropy)."""
    return _FAMILY.sequence_loss(cfg, policy, None)


def env_factory(game: str):
    """:meth:`AtariFamily.env_factory`."""
    return _FAMILY.env_factory(game)
