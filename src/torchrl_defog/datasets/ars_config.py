"""Settings of an ARS run: :class:`ARSConfig`, the shipped policies' runs (``ARS_PRESETS``) and
the ``defog ars`` command line that retrains a run (:func:`reproduce_command`).

Plain data, imported by the trainer (:mod:`torchrl_defog.datasets.ars`) and by the command
(:mod:`torchrl_defog.datasets.ars_cmd`).
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ARSConfig", "ARS_PRESETS", "CLI_FLAGS", "reproduce_command"]


@dataclass
class ARSConfig:
    """Hyper-parameters of one ARS run (defaults: the paper's Hopper values)."""

    env: str = "hopper"
    n_directions: int = 8  # N: perturbation directions per iteration
    top_directions: int = 4  # b: best directions used in the update
    step_size: float = 0.01  # alpha
    noise: float = 0.025  # nu: perturbation scale
    reward_shift: float = 1.0  # subtracted from every training reward (survival bonus)
    max_iterations: int = 180
    max_seconds: float | None = None  # optional wall-clock cap (makes the run timing-dependent)
    target_return: float | None = None  # stop once the evaluated return reaches it
    eval_every: int = 5
    eval_episodes: int = 3
    seed: int = 0
    n_envs: int = 16
    action_noise: float = 0.0  # Gaussian action-noise std in every training / eval rollout
    checkpoint_every: int = 10


# fields that may differ between a checkpoint and the run resuming it
_RESUMABLE = ("max_iterations", "max_seconds", "target_return", "checkpoint_every")


# The shipped policies' runs (max_iterations: where each was stopped). Hopper: the paper's V2-t
# values. Walker2d and HalfCheetah: N=16, b=8 (the paper's settings learnt too slowly or
# oscillated here); HalfCheetah also trains with the datasets' action noise, because a policy
# trained without it (5600 noise-free) lost 37% of its return under action noise 0.1.
ARS_PRESETS: dict[str, ARSConfig] = {
    "hopper": ARSConfig("hopper", 8, 4, 0.01, 0.025, 1.0, max_iterations=180),
    "halfcheetah": ARSConfig("halfcheetah", 16, 8, 0.02, 0.03, 0.0, max_iterations=642,
                             action_noise=0.1),
    "walker2d": ARSConfig("walker2d", 16, 8, 0.02, 0.03, 1.0, max_iterations=508),
}


# ARSConfig fields settable from the command line
CLI_FLAGS = {"n_directions": int, "top_directions": int, "max_iterations": int,
             "step_size": float, "noise": float, "action_noise": float}


def reproduce_command(cfg: ARSConfig, completed_iterations: int) -> str:
    """The ``defog ars`` command that retrains exactly this run (flags that differ from the
    preset; ``--max-iterations`` is the number of iterations actually completed)."""
    preset = ARS_PRESETS[cfg.env]
    parts = ["defog ars", f"--env {cfg.env}"]
    if cfg.seed != preset.seed:
        parts.append(f"--seed {cfg.seed}")
    for flag in CLI_FLAGS:
        value = completed_iterations if flag == "max_iterations" else getattr(cfg, flag)
        if value != getattr(preset, flag):
            parts.append(f"--{flag.replace('_', '-')} {value}")
    return " ".join(parts)
