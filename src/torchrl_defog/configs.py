"""Typed run configurations and the paper's per-dataset presets.

A :class:`RunConfig` holds everything one training run needs (dataset, model, optimisation, the
two DeFog stages, evaluation). Presets are named ``<env>-<level>`` (the paper's Appendix B
table, full-size model), ``<env>-<level>-small`` (same drop rates and target, a model and
step budget sized for 2 CPU cores) and ``<env>-<level>-base`` (3x the small training compute,
the budget of RESULTS.md's nine-setting table). Every field can be overridden, e.g. from the CLI with
``--set steps=2000`` or ``--steps 2000``.

Examples:
    >>> from torchrl_defog.configs import get_preset
    >>> cfg = get_preset("hopper-medium-small", steps=100)
    >>> cfg.target_return, cfg.drop_rate, cfg.finetune_drop_rate, cfg.steps
    (4000.0, 0.5, 0.8, 100)
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, fields
from typing import Any, Dict, List, Optional, Tuple

from ._validation import check_device_name, check_precision, check_rate

__all__ = ["RunConfig", "PRESETS", "get_preset", "list_presets", "ENV_TARGETS"]

METHODS = ("defog", "dt", "td3bc", "td3bc_masked")
HEADS = ("gaussian", "deterministic")


@dataclass
class RunConfig:
    """One DeFog (or baseline) training run.

    Attributes are grouped as in the paper's Appendix B; the defaults are the ``small`` preset
    for Hopper medium.
    """

    # -- data ---------------------------------------------------------------------------------
    env: str = "hopper"
    """Environment short name (hopper, halfcheetah, walker2d)."""
    level: str = "medium"
    """Dataset level (expert, medium, medium-replay, random)."""
    dataset: Optional[str] = None
    """Minari dataset id or path; None means ``defog/<env>/<level>-v0`` under the Minari root."""
    dataset_root: Optional[str] = None
    """Directory holding Minari datasets (defaults to MINARI_DATASETS_PATH / ~/.minari)."""

    # -- method -------------------------------------------------------------------------------
    method: str = "defog"
    """``defog`` (train-time dropping + drop-span embedding + freeze-trunk), ``dt`` (vanilla),
    ``td3bc`` (TD3+BC on clean data) or ``td3bc_masked`` (TD3+BC on data dropped at
    ``drop_rate``, the paper's Appendix C.1); the TD3+BC ones use the ``td3bc_*`` fields."""
    seed: int = 0
    """One seed fixes data masks, model init and evaluation drops."""

    # -- model --------------------------------------------------------------------------------
    hidden: int = 64
    n_layer: int = 2
    n_head: int = 1
    context_len: int = 20
    dropout: float = 0.1
    head: str = "gaussian"
    """``gaussian`` (ODT-style, the paper) or ``deterministic`` (tanh + MSE, the authors' code)."""
    max_drop_span: int = 64
    """Size of the drop-span embedding table; longer spans are clamped to it."""
    timestep_embedding: bool = False
    """Add a timestep embedding to all tokens (the authors' code does; ODT/paper omit it)."""
    max_timestep: int = 1024
    rtg_scale: float = 1000.0
    """Return-to-go is divided by this at the model input."""

    # -- optimisation -------------------------------------------------------------------------
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 1e-3
    warmup_steps: int = 300
    grad_clip: float = 0.25
    steps: int = 3000
    """Main-stage gradient steps."""

    # -- train-time dropping ------------------------------------------------------------------
    drop_rate: float = 0.5
    """Main-stage train-time drop rate (ignored for method=dt)."""
    drop_rate_start: Optional[float] = None
    """If set, the main-stage rate rises linearly from this to ``drop_rate`` over the main stage
    (the paper's Atari "0-0.8 linear increase"); None keeps ``drop_rate`` constant."""
    update_interval: int = 100
    """Re-draw the dataset drop mask every this many sampled batches (paper: 100)."""
    length_weighted: bool = True
    """Draw trajectories in proportion to their length (authors' choice)."""
    markov_drop: Optional[Tuple[float, float]] = None
    """If set, ``(p1, p2)``: the main-stage train-time mask is the two-state Markov process of the
    paper's Appendix C.2 (:class:`~torchrl_defog.MarkovDrop`: a frame after a delivered one is
    dropped with ``p1``, after a dropped one with ``p2``) instead of Bernoulli at ``drop_rate``
    (CLI: ``--set markov_drop=0.2,0.9``)."""
    max_delay: int = 0
    """Train-time frame delays: with each mask draw every kept frame also arrives up to this many
    steps late (uniform), the model sees the newest arrived frame with its age as the span
    (``FrameDropSampler(max_delay=...)``); 0 (default, the paper) for none."""

    # -- freeze-trunk stage -------------------------------------------------------------------
    finetune_steps: int = 600
    """Freeze-trunk gradient steps (0 disables the stage). Paper: one fifth of the main stage."""
    finetune_drop_rate: float = 0.8
    finetune_train: Tuple[str, ...] = ("drop_span", "action_head")
    """What stays trainable in the freeze-trunk stage (paper Appendix C.3 variants)."""
    init_from: Optional[str] = None
    """Start from the policy weights of this checkpoint (e.g. another run's ``main.pt``; model
    sizes must match). With ``steps=0`` the run is only the freeze-trunk stage, which is how the
    Appendix C.3 finetuning variants share one main stage."""

    # -- online stage (ODT-style finetuning in the env, after the offline stages) ---------------
    online_steps: Optional[int] = None
    """Online-stage gradient steps (None: no online stage). Every ``online_updates_per_rollout``
    of them, the policy first collects ``online_rollouts`` whole trajectories in the env (with
    ``FrameDropTransform`` at ``online_drop_rate``), which enter the trajectory replay buffer."""
    online_updates_per_rollout: int = 300
    """Gradient steps between two collections (ODT: 300)."""
    online_rollouts: int = 1
    """Trajectories collected per collection (ODT: 1)."""
    online_buffer_size: int = 1000
    """Trajectories in the online replay buffer (FIFO, seeded with the best offline ones; ODT: 1000)."""
    online_target_return: Optional[float] = None
    """Exploration return-to-go of the collecting policy (unscaled); None: ``online_target_scale``
    times the best offline trajectory return (ODT conditions on twice the expert return)."""
    online_target_scale: float = 2.0
    """Multiple of the best offline return used when ``online_target_return`` is None."""
    online_drop_rate: Optional[float] = None
    """Drop rate of the collecting env and of the online buffer's train-time mask; None: the
    main-stage ``drop_rate`` (method defog) or 0 (method dt: ODT without dropping)."""
    online_lr: Optional[float] = 1e-4
    """Learning rate of the online stage (ODT's 1e-4; None: ``lr``); a fresh AdamW over all
    parameters. At the small presets' ``lr`` (1e-3) the online stage collapsed the policy
    (RESULTS.md)."""
    online_env: Optional[str] = None
    """Env stepped online (None: ``env``); its spaces must be the dataset's."""
    online_frames_per_batch: int = 50
    """Collector polling granularity (env steps per internal batch; at most this many steps of
    the unfinished episode after the last collected trajectory are discarded)."""

    # -- evaluation ---------------------------------------------------------------------------
    target_return: float = 4000.0
    eval_drop_rates: Tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    eval_episodes: int = 5
    eval_max_steps: int = 1000
    eval_every: int = 0
    """Evaluate (undropped) every this many steps during training; 0 = only at the end."""

    # -- bookkeeping --------------------------------------------------------------------------
    log_every: int = 50
    checkpoint_every: int = 500
    logger: str = "csv"
    """TorchRL logger backend: csv, tensorboard, wandb or none."""
    num_threads: int = 0
    """torch intra-op threads (0 = torch default)."""

    # -- hardware -----------------------------------------------------------------------------
    device: str = "auto"
    """``auto`` (CUDA if available, else CPU), ``cpu``, ``cuda``, ``cuda:N`` or ``mps``: model,
    loss, optimiser, dataset storage and drop mask all live there."""
    precision: str = "auto"
    """``fp32``, ``bf16`` (autocast, fp32 master weights and loss reductions) or ``auto`` (the
    faster one that passes the parity tests on the device, see :mod:`torchrl_defog.devices`)."""
    compile: bool = False
    """``torch.compile`` the actor network (falls back to eager, with a warning, if it fails)."""

    # -- TD3+BC baselines (method td3bc / td3bc_masked; TD3+BC paper defaults) ----------------
    td3bc_alpha: float = 2.5
    """Weight of the Q term against behaviour cloning."""
    td3bc_tau: float = 0.005
    """Polyak rate of the target networks."""
    td3bc_policy_noise: float = 0.2
    """Std of the target policy smoothing noise."""
    td3bc_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise."""
    td3bc_policy_freq: int = 2
    """Actor and target updates once every this many critic updates."""
    td3bc_gamma: float = 0.99
    td3bc_lr: float = 3e-4
    """Adam learning rate of actor and critics (no weight decay, warm-up or clipping)."""
    td3bc_hidden: int = 256
    """Width of the two hidden layers of actor and critics."""
    td3bc_batch_size: int = 256
    """Transitions per batch."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> "RunConfig":
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {self.head!r}")
        check_rate(self.drop_rate, "drop_rate")
        if isinstance(self.max_delay, bool) or int(self.max_delay) != self.max_delay or self.max_delay < 0:
            raise ValueError(f"max_delay must be an integer >= 0, got {self.max_delay!r}")
        check_rate(self.finetune_drop_rate, "finetune_drop_rate")
        if self.markov_drop is not None:
            md = self.markov_drop
            if isinstance(md, str):  # `--set markov_drop=0.2,0.9`
                md = [t for t in md.replace(" ", "").split(",") if t]
            try:
                md = tuple(float(v) for v in md)
            except (TypeError, ValueError):
                raise ValueError(f"markov_drop must be two rates (p1, p2), got {self.markov_drop!r}") from None
            if len(md) != 2:
                raise ValueError(f"markov_drop must be two rates (p1, p2), got {self.markov_drop!r}")
            check_rate(md[0], "markov_drop p1")
            check_rate(md[1], "markov_drop p2")
            self.markov_drop = md
            if self.drop_rate_start is not None:
                raise ValueError("markov_drop and drop_rate_start cannot be combined (choose one train-time process)")
        if self.drop_rate_start is not None:
            self.drop_rate_start = float(self.drop_rate_start)  # `--set` passes text
            check_rate(self.drop_rate_start, "drop_rate_start")
        for r in self.eval_drop_rates:
            check_rate(r, "eval_drop_rates")
        for name in ("hidden", "n_layer", "n_head", "context_len", "batch_size", "max_drop_span",
                     "update_interval", "eval_episodes", "eval_max_steps", "max_timestep"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("steps", "finetune_steps", "warmup_steps", "eval_every", "log_every", "checkpoint_every"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        check_device_name(self.device)
        check_precision(self.precision)
        if self.hidden % self.n_head:
            raise ValueError(f"hidden ({self.hidden}) must be divisible by n_head ({self.n_head})")
        if not self.target_return > 0:
            raise ValueError(
                f"target_return must be positive (a return to reach), got {self.target_return!r}"
            )
        if self.rtg_scale <= 0:
            raise ValueError(f"rtg_scale must be > 0, got {self.rtg_scale!r}")
        self._validate_online()
        for name in ("td3bc_policy_freq", "td3bc_hidden", "td3bc_batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("td3bc_tau", "td3bc_gamma"):
            check_rate(getattr(self, name), name)
        for name in ("td3bc_alpha", "td3bc_policy_noise", "td3bc_noise_clip", "td3bc_lr"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        return self

    def _validate_online(self) -> None:
        if self.online_steps is not None:
            if isinstance(self.online_steps, bool) or int(self.online_steps) < 1:
                raise ValueError(
                    f"online_steps must be a positive number of gradient steps (or None for no online "
                    f"stage), got {self.online_steps!r}"
                )
            self.online_steps = int(self.online_steps)
            if self.method not in ("defog", "dt"):
                raise ValueError(f"an online stage needs method defog or dt, got {self.method!r}")
        for name in ("online_updates_per_rollout", "online_rollouts", "online_buffer_size", "online_frames_per_batch"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.online_target_return is not None:
            self.online_target_return = float(self.online_target_return)  # `--set` passes text
            if not self.online_target_return > 0:
                raise ValueError(
                    f"online_target_return (the exploration return-to-go) must be positive, got "
                    f"{self.online_target_return!r}"
                )
        if not float(self.online_target_scale) > 0:
            raise ValueError(f"online_target_scale must be positive, got {self.online_target_scale!r}")
        if self.online_drop_rate is not None:
            self.online_drop_rate = float(self.online_drop_rate)
            check_rate(self.online_drop_rate, "online_drop_rate")
        if self.online_lr is not None:
            self.online_lr = float(self.online_lr)
            if not self.online_lr > 0:
                raise ValueError(f"online_lr must be > 0, got {self.online_lr!r}")

    # -- (de)serialisation --------------------------------------------------------------------
    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "RunConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown RunConfig field(s) {unknown}; known fields: {sorted(known)}")
        kwargs = {}
        for f in fields(cls):
            if f.name in d:
                v = d[f.name]
                kwargs[f.name] = tuple(v) if isinstance(v, list) else v
        return cls(**kwargs)

    def replace(self, **overrides) -> "RunConfig":
        return RunConfig.from_dict({**self.to_dict(), **overrides})

    @property
    def dataset_id(self) -> str:
        return self.dataset or f"defog/{self.env}/{self.level}-v0"

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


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
        out[f"{env}-{level}"] = RunConfig(**base, **_PAPER_COMMON)
        out[f"{env}-{level}-small"] = RunConfig(**base, **_SMALL_COMMON)
        out[f"{env}-{level}-base"] = RunConfig(**base, **_BASE_COMMON)
    # a tiny preset for tests / smoke runs
    out["tiny"] = RunConfig(
        env="hopper", level="medium", hidden=16, n_layer=1, n_head=1, context_len=5, batch_size=8,
        steps=20, finetune_steps=10, warmup_steps=5, update_interval=5, max_drop_span=16,
        eval_episodes=2, eval_drop_rates=(0.0, 0.8), eval_max_steps=50, log_every=5,
        checkpoint_every=10, target_return=4000.0, drop_rate=0.5, finetune_drop_rate=0.8,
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
            out[f"{game}-{level}"] = RunConfig(**base, **_ATARI_PAPER)
            out[f"{game}-{level}-small"] = RunConfig(**base, **_ATARI_SMALL)
    return out


PRESETS: Dict[str, RunConfig] = _build_presets()


def list_presets() -> List[str]:
    return sorted(PRESETS)


def get_preset(name: str, **overrides) -> RunConfig:
    """A copy of preset ``name`` with ``overrides`` applied (validated)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; available: {', '.join(list_presets())}")
    return PRESETS[name].replace(**overrides)
