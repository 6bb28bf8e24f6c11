"""Behaviour policies (ARS) and D4RL-like Minari datasets for Hopper, HalfCheetah and Walker2d.

The levels, their default sizes and how the shipped policies were trained are in the user
guide's datasets page (``docs/guides/datasets.md``). The generator (gymnasium, Minari, TorchRL) is imported on first use, so that the
``defog`` command line and the registry stay cheap to import.
"""
from .._lazy import lazy_exports
from .registry import ACTION_NOISE, ENVS, LEVELS, EnvEntry, env_entry, normalized_score

_EXPORTS = {name: ".generate" for name in (
    "DEFAULT_STEPS", "CollectResult", "collect_dataset", "dataset_id_for", "datasets_root",
    "generate_dataset", "write_minari_dataset",
)}
__all__ = ["ACTION_NOISE", "ENVS", "LEVELS", "EnvEntry", "env_entry", "normalized_score", *_EXPORTS]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
