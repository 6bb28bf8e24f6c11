"""Text -> typed values for ``--set name=value`` and the per-field CLI flags."""
from __future__ import annotations

from dataclasses import fields

__all__ = ["parse_override"]


def parse_override(cfg_cls, name: str, text: str):
    """Parse ``text`` into the type of field ``name`` of ``cfg_cls`` (for ``--set name=value``)."""
    by_name = {f.name: f for f in fields(cfg_cls)}
    if name not in by_name:
        raise ValueError(f"unknown config field {name!r}; known fields: {sorted(by_name)}")
    default = getattr(cfg_cls(), name)
    if isinstance(default, bool):
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{name} expects a boolean, got {text!r}")
    if isinstance(default, tuple):
        items = [t for t in text.replace(" ", "").split(",") if t]
        if default and isinstance(default[0], float):
            return tuple(float(t) for t in items)
        return tuple(items)
    if default is None:
        return None if text.lower() in ("none", "") else text
    try:
        return type(default)(text)
    except ValueError:
        raise ValueError(f"{name} expects {type(default).__name__}, got {text!r}") from None
