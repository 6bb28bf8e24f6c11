"""Behaviour policies (ARS) and D4RL-like Minari datasets for Hopper, HalfCheetah and Walker2d.

See ``README.md`` next to this file for the levels, default sizes and how the shipped policies
were trained.
"""
from .generate import (
    ACTION_NOISE,
    DEFAULT_STEPS,
    CollectResult,
    collect_dataset,
    dataset_id_for,
    datasets_root,
    generate_dataset,
    write_minari_dataset,
)
from .registry import ENVS, LEVELS, EnvEntry, env_entry, normalized_score

__all__ = [
    "ACTION_NOISE",
    "DEFAULT_STEPS",
    "ENVS",
    "LEVELS",
    "CollectResult",
    "EnvEntry",
    "collect_dataset",
    "dataset_id_for",
    "datasets_root",
    "env_entry",
    "generate_dataset",
    "normalized_score",
    "write_minari_dataset",
]
