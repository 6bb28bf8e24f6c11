"""The paper's per-dataset presets and the CPU-sized ones.

Names are ``<env>-<level>`` (the paper's Appendix B table, full-size model), ``<env>-<level>-small``
(same drop rates and target, a model and step budget sized for 2 CPU cores),
``<env>-<level>-base`` (3x the small training compute, the budget of RESULTS.md's nine-setting
table), the Atari ``<game>-<level>[-small]`` ones (Appendix B.2) and ``tiny`` (tests, smoke runs).
A preset is a :class:`~torchrl_defog.configs.RunConfig` whose ``preset`` field names it: a field a
method does not read must keep the preset's value (see
:meth:`~torchrl_defog.trainers.algorithms.Method.check_fields`).

Examples:
    >>> from torchrl_defog.configs import get_preset
    >>> cfg = get_preset("hopper-medium-small", steps=100)
    >>> cfg.target_return, cfg.drop_rate, cfg.finetune_drop_rate, cfg.steps, cfg.preset
    (4000.0, 0.5, 0.8, 100, 'hopper-medium-small')
"""
from __future__ import annotations

from typing import Dict, List

from .run import PRESET_TABLE, RunConfig

__all__ = ["PRESETS", "get_preset", "list_presets", "ENV_TARGETS"]


# -- presets ---------------------------------------------------------------------------------
# Paper, Appendix B: target return, training drop rate, finetuning drop rate per dataset.
_PAPER_TABLE = {
    ("halfcheetah", "expert"): (12000.0, 0.5, 0.5),
    ("halfcheetah", "medium"): (12000.0, 0.8, 0.8),
    ("halfcheetah", "medium-replay"): (12000.0, 0.8, 0.8),
    ("hopper", "expert"): (4000.0, 0.9, 0.9),
    ("hopper", "medium"): (4000.0, 0.5, 0.8),
    ("hopper", "medium-replay"): (4000.0, 0.8, 0.8),
    ("walker2d", "expert"): (5000.0, 0.9, 0.9),
    ("walker2d", "medium"): (5000.0, 0.8, 0.8),
    ("walker2d", "medium-replay"): (5000.0, 0.8, 0.8),
}
ENV_TARGETS = {"hopper": 4000.0, "halfcheetah": 12000.0, "walker2d": 5000.0}

# Paper, Appendix B common parameters (MuJoCo).
_PAPER_COMMON = dict(
    hidden=512, n_layer=4, n_head=4, context_len=20, dropout=0.1, lr=1e-4, weight_decay=1e-3,
    batch_size=256, steps=100_000, finetune_steps=20_000, warmup_steps=10_000, update_interval=100,
    grad_clip=0.25, max_drop_span=1000, eval_episodes=10, eval_every=10_000, checkpoint_every=5_000,
    log_every=100,
)
# Sized for 2 CPU cores: ~25 ms per training step, a few minutes per run.
_SMALL_COMMON = dict(
    hidden=64, n_layer=2, n_head=1, context_len=20, dropout=0.1, lr=1e-3, weight_decay=1e-3,
    batch_size=32, steps=3000, finetune_steps=600, warmup_steps=300, update_interval=100,
    grad_clip=0.25, max_drop_span=64, eval_episodes=5,
)


# Between small and the paper (issue #13): 3.0x the small preset's training compute (steps x
# batch at the same model; 5400 x 64 against 3600 x 32), the paper's weight decay, clipping,
# mask interval and 10% warm-up, 10 evaluation episodes. Measured with two runs side by side on
# 2 cores (one thread each, bf16, AMX CPU): ~40 ms per step, ~4 min per DeFog run, ~3.2 min per
# DT run. The head (deterministic) was chosen by a pilot on hopper-medium (RESULTS.md).
_BASE_COMMON = dict(
    hidden=64, n_layer=2, n_head=1, context_len=20, dropout=0.1, lr=1e-3, weight_decay=1e-3,
    batch_size=64, steps=4500, finetune_steps=900, warmup_steps=450, update_interval=100,
    grad_clip=0.25, max_drop_span=64, eval_episodes=10, checkpoint_every=500, head="deterministic",
)


def _build_presets() -> Dict[str, RunConfig]:
    out = {}
    for (env, level), (target, rate, ft_rate) in _PAPER_TABLE.items():
        base = dict(env=env, level=level, target_return=target, drop_rate=rate, finetune_drop_rate=ft_rate)
        out[f"{env}-{level}"] = RunConfig(**base, **_PAPER_COMMON, preset=f"{env}-{level}")
        out[f"{env}-{level}-small"] = RunConfig(**base, **_SMALL_COMMON, preset=f"{env}-{level}-small")
        out[f"{env}-{level}-base"] = RunConfig(**base, **_BASE_COMMON, preset=f"{env}-{level}-base")
    # a tiny preset for tests / smoke runs
    out["tiny"] = RunConfig(
        env="hopper", level="medium", hidden=16, n_layer=1, n_head=1, context_len=5, batch_size=8,
        steps=20, finetune_steps=10, warmup_steps=5, update_interval=5, max_drop_span=16,
        eval_episodes=2, eval_drop_rates=(0.0, 0.8), eval_max_steps=50, log_every=5,
        checkpoint_every=10, target_return=4000.0, drop_rate=0.5, finetune_drop_rate=0.8, preset="tiny",
    )
    out.update(_atari_presets())
    return out


# Paper, Appendix B.2 (Atari): target return, training drop rate (start, end), finetuning rate.
_ATARI_TABLE = {
    "qbert": (14000.0, (None, 0.4), 0.5),
    "seaquest": (1150.0, (0.0, 0.8), 0.8),
    "breakout": (90.0, (0.0, 0.8), 0.8),
}
# return-to-go divisor per game (returns of order 1-10 at the model input)
_ATARI_RTG_SCALE = {"qbert": 1000.0, "seaquest": 100.0, "breakout": 10.0}
_ATARI_PAPER = dict(
    hidden=128, n_layer=6, n_head=8, context_len=30, dropout=0.1, lr=6e-4, weight_decay=0.1,
    batch_size=128, grad_clip=1.0, update_interval=1000, steps=100_000, finetune_steps=20_000,
    warmup_steps=10_000, max_drop_span=100, timestep_embedding=True, max_timestep=10_000,
    eval_episodes=10, eval_max_steps=27_000, checkpoint_every=5_000, log_every=100,
)
# Sized for one CPU thread: ~0.2 s per step (the CNN dominates), a few minutes per run.
_ATARI_SMALL = dict(
    hidden=64, n_layer=2, n_head=2, context_len=8, dropout=0.1, lr=6e-4, weight_decay=0.1,
    batch_size=16, grad_clip=1.0, update_interval=50, steps=800, finetune_steps=200,
    warmup_steps=100, max_drop_span=32, timestep_embedding=True, max_timestep=2048,
    eval_episodes=3, eval_max_steps=1000, checkpoint_every=200, log_every=50,
)


def _atari_presets() -> Dict[str, RunConfig]:
    out = {}
    for game, (target, (start, rate), ft_rate) in _ATARI_TABLE.items():
        for level in ("expert", "medium", "mixed"):
            base = dict(
                env=game, level=level, target_return=target, drop_rate=rate, drop_rate_start=start,
                finetune_drop_rate=ft_rate, rtg_scale=_ATARI_RTG_SCALE[game],
            )
            out[f"{game}-{level}"] = RunConfig(**base, **_ATARI_PAPER, preset=f"{game}-{level}")
            out[f"{game}-{level}-small"] = RunConfig(**base, **_ATARI_SMALL, preset=f"{game}-{level}-small")
    return out


PRESETS: Dict[str, RunConfig] = _build_presets()
PRESET_TABLE.update(PRESETS)


def list_presets() -> List[str]:
    return sorted(PRESETS)


def get_preset(name: str, **overrides) -> RunConfig:
    """A copy of preset ``name`` with ``overrides`` applied (validated)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; available: {', '.join(list_presets())}")
    if overrides.get("preset", name) != name:
        raise ValueError(f"get_preset({name!r}) cannot set preset={overrides['preset']!r}: choose that preset instead")
    return PRESETS[name].replace(**overrides)
