"""The environments the project knows: gymnasium ids and reference scores (D4RL for MuJoCo,
random / human for Atari), and the normalised score computed from them.

Torch-free and env-free (numpy only), so that the data loader, the env factories and everything
above them can look an env up without importing the dataset generator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EnvEntry", "ENVS", "ATARI_ENVS", "env_entry", "normalized_score"]


@dataclass(frozen=True)
class EnvEntry:
    """A MuJoCo task: gymnasium id and D4RL reference returns (random / expert)."""

    name: str
    env_id: str
    ref_min_score: float
    ref_max_score: float


# D4RL reference returns (normalised score = 100 * (R - min) / (max - min)).
ENVS: dict[str, EnvEntry] = {
    "hopper": EnvEntry("hopper", "Hopper-v5", -20.272305, 3234.3),
    "halfcheetah": EnvEntry("halfcheetah", "HalfCheetah-v5", -280.178953, 12135.0),
    "walker2d": EnvEntry("walker2d", "Walker2d-v5", 1.629008, 4592.3),
}


# Atari games (random / human reference scores); datasets made by datasets/atari.py
ATARI_ENVS: dict[str, EnvEntry] = {
    "breakout": EnvEntry("breakout", "ALE/Breakout-v5", 1.7, 30.5),
    "qbert": EnvEntry("qbert", "ALE/Qbert-v5", 163.9, 13455.0),
    "seaquest": EnvEntry("seaquest", "ALE/Seaquest-v5", 68.4, 42054.7),
}


def env_entry(env: str) -> EnvEntry:
    """Look ``env`` up by short name (``"hopper"``, ``"breakout"``) or gymnasium id (``"Hopper-v5"``)."""
    key = str(env).lower()
    for table in (ENVS, ATARI_ENVS):
        if key in table:
            return table[key]
        for entry in table.values():
            if entry.env_id.lower() == key:
                return entry
    raise ValueError(
        f"unknown env {env!r}; expected one of {sorted(ENVS) + sorted(ATARI_ENVS)} "
        f"(or {sorted(e.env_id for e in ENVS.values())})"
    )


def normalized_score(env: str, returns):
    """D4RL-normalised score ``100 * (R - ref_min) / (ref_max - ref_min)``.

    Accepts a scalar (returns a float) or an array / tensor of returns (returns the same type).

    Examples:
        >>> round(normalized_score("hopper", 3234.3), 6)
        100.0
        >>> round(normalized_score("Walker2d-v5", 1.629008), 6)
        0.0
    """
    e = env_entry(env)
    scale = 100.0 / (e.ref_max_score - e.ref_min_score)
    if np.isscalar(returns):
        return float((returns - e.ref_min_score) * scale)
    return (returns - e.ref_min_score) * scale
