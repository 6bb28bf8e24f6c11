"""Environments and dataset levels known to the dataset generator, with D4RL reference scores.

The env table, :func:`env_entry` and :func:`normalized_score` live in
:mod:`torchrl_defog.envs.registry` (which the loader and the env factories use too) and are
re-exported here; the dataset levels are the generator's own.
"""
from __future__ import annotations

from ..envs.registry import ATARI_ENVS, ENVS, EnvEntry, env_entry, normalized_score

__all__ = ["EnvEntry", "ENVS", "ATARI_ENVS", "ATARI_LEVELS", "LEVELS", "env_entry", "check_level", "normalized_score"]

LEVELS = ("expert", "medium", "medium-replay", "random")

# std of the Gaussian action noise of the expert and medium levels (also used to pick medium)
ACTION_NOISE = 0.1

ATARI_LEVELS = ("expert", "medium", "mixed")


def check_level(level: str) -> str:
    if level not in LEVELS:
        raise ValueError(f"unknown level {level!r}; expected one of {list(LEVELS)}")
    return level
