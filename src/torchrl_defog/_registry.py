"""Name -> object registries for methods and env families.

Built-in entries are ``"module:attribute"`` strings resolved on first use, so a registry can sit
at the bottom of the package (``configs`` validates method names against it) while the objects
live in higher layers (:mod:`torchrl_defog.trainers.algorithms`, :mod:`torchrl_defog.families`),
and looking a name up imports only that entry. A user's own method or family is registered as
an object: ``register_method(MyMethod())`` (one file, no library change).

Examples:
    >>> from torchrl_defog._registry import Registry
    >>> reg = Registry("widget")
    >>> _ = reg.register("json_dumps", "json:dumps")
    >>> "json_dumps" in reg, list(reg)
    (True, ['json_dumps'])
    >>> reg.get("json_dumps")([1])
    '[1]'
    >>> reg.get("nope")
    Traceback (most recent call last):
    ...
    ValueError: unknown widget 'nope'; registered: ['json_dumps']
"""
from __future__ import annotations

import importlib
from typing import Any, Dict, Iterator

__all__ = ["Registry", "METHOD_REGISTRY", "FAMILY_REGISTRY", "family_for"]


class Registry:
    """An ordered mapping of names to objects (or lazy ``"module:attribute"`` references).

    It behaves as a read-only sequence of its names (``in``, iteration, ``len``), so it can serve
    as argparse ``choices`` and as ``configs.METHODS``.
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: Dict[str, Any] = {}

    def register(self, name: str, obj: Any, *, replace: bool = False) -> Any:
        """Register ``obj`` (an object or a ``"module:attribute"`` string) under ``name``."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.kind} name must be a non-empty string, got {name!r}")
        if name in self._entries and not replace:
            raise ValueError(f"{self.kind} {name!r} is already registered (pass replace=True to override it)")
        self._entries[name] = obj
        return obj

    def unregister(self, name: str) -> None:
        self._entries.pop(name, None)

    def get(self, name: str) -> Any:
        if name not in self._entries:
            raise ValueError(f"unknown {self.kind} {name!r}; registered: {list(self._entries)}")
        obj = self._entries[name]
        if isinstance(obj, str):
            module, _, attr = obj.partition(":")
            obj = getattr(importlib.import_module(module), attr)
            if isinstance(obj, type):
                obj = obj()
            self._entries[name] = obj
        return obj

    def items(self):
        return [(name, self.get(name)) for name in self._entries]

    def __contains__(self, name) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._entries))

    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, i):
        return list(self._entries)[i]

    def __repr__(self) -> str:
        return repr(tuple(self._entries))


#: Training methods: name -> :class:`~torchrl_defog.trainers.algorithms.Method`.
METHOD_REGISTRY = Registry("method")
for _name, _ref in (
    ("defog", "torchrl_defog.trainers.algorithms.defog:DeFogMethod"),
    ("dt", "torchrl_defog.trainers.algorithms.dt:DTMethod"),
    ("td3bc", "torchrl_defog.trainers.algorithms.td3bc:TD3BCMethod"),
    ("td3bc_masked", "torchrl_defog.trainers.algorithms.td3bc:TD3BCMaskedMethod"),
):
    METHOD_REGISTRY.register(_name, _ref)

#: Env families: name -> :class:`~torchrl_defog.families.EnvFamily`. The first registered
#: family (``mujoco``) also takes env names no other family claims.
FAMILY_REGISTRY = Registry("env family")
for _name, _ref in (
    ("mujoco", "torchrl_defog.families.mujoco:MuJoCoFamily"),
    ("atari", "torchrl_defog.families.atari:AtariFamily"),
):
    FAMILY_REGISTRY.register(_name, _ref)
del _name, _ref


def family_for(env: str):
    """The env family of ``env``: the most recently registered family whose ``owns(env)`` is
    true (so a user's family can claim names), else the first registered one (``mujoco``: any
    gymnasium env with flat observations and continuous actions)."""
    names = list(FAMILY_REGISTRY)
    for name in reversed(names):
        family = FAMILY_REGISTRY.get(name)
        if family.owns(env):
            return family
    return FAMILY_REGISTRY.get(names[0])
