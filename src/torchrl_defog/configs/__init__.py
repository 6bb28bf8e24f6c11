"""Typed run configurations and the paper's per-dataset presets.

- :mod:`.run`: :class:`RunConfig`, the schema (one flat dataclass: checkpoint, ``config.json`` and
  CLI format) and its shared validation; :data:`METHODS`, the method registry's names;
- :mod:`.parse`: ``--set name=value`` text to typed values; :mod:`.docs`: the fields' help text;
- :mod:`.presets`: the paper's Appendix B presets and the CPU-sized ``small`` / ``base`` / ``tiny``.

Every field can be overridden, e.g. from the CLI with ``--set steps=2000`` or ``--steps 2000``.

Examples:
    >>> from torchrl_defog.configs import get_preset
    >>> cfg = get_preset("hopper-medium-small", steps=100)
    >>> cfg.target_return, cfg.drop_rate, cfg.finetune_drop_rate, cfg.steps
    (4000.0, 0.5, 0.8, 100)
"""
from .docs import field_docs
from .parse import parse_override
from .presets import ENV_TARGETS, PRESETS, _PAPER_TABLE, get_preset, list_presets
from .run import METHODS, RunConfig

__all__ = ["RunConfig", "METHODS", "PRESETS", "get_preset", "list_presets", "ENV_TARGETS", "parse_override",
           "field_docs"]
