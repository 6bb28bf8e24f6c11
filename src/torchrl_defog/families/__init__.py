"""Env families: MuJoCo (flat observations, continuous actions) and Atari (pixels, discrete
actions), chosen from the family registry by env name (:func:`family_for`).

Examples:
    >>> from torchrl_defog.families import family_for
    >>> family_for("hopper").name, family_for("ALE/Breakout-v5").name
    ('mujoco', 'atari')
    >>> family_for("breakout").continuous_actions, family_for("hopper").supports_online
    (False, True)
"""
from .base import FAMILY_REGISTRY, EnvFamily, family_for, get_family, register_family, trunk_kwargs

__all__ = ["EnvFamily", "family_for", "get_family", "register_family", "trunk_kwargs", "FAMILY_REGISTRY"]
