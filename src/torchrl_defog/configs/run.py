"""The run configuration schema: :class:`RunConfig`, one flat dataclass.

A :class:`RunConfig` holds everything one training run needs (dataset, model, optimisation, the
stages, evaluation); it is also the checkpoint's and ``config.json``'s format and the CLI surface
(one ``--<field>`` flag each, ``--set name=value``). :meth:`RunConfig.validate` checks the values
every method shares and then asks the run's method (:data:`METHODS`, the method registry) and
env family to check theirs; which fields a method reads is the method's to say
(:meth:`~torchrl_defog.trainers.algorithms.Method.check_fields`).

Examples:
    >>> from torchrl_defog.configs import RunConfig
    >>> cfg = RunConfig(env="walker2d", method="dt", steps=100)
    >>> cfg.dataset_id, cfg.replace(seed=3).seed
    ('defog/walker2d/medium-v0', 3)
    >>> RunConfig(method="bc")
    Traceback (most recent call last):
    ...
    ValueError: method must be one of ('defog', 'dt', 'td3bc', 'td3bc_masked'), got 'bc'
"""
from __future__ import annotations

import dataclasses
import json
import warnings
from dataclasses import dataclass, fields
from typing import Any, Dict, Optional, Tuple

from .._registry import METHOD_REGISTRY, family_for
from .._validation import check_device_name, check_precision, check_rate

__all__ = ["RunConfig", "METHODS"]

#: The registered method names (a live view of the method registry).
METHODS = METHOD_REGISTRY

#: name -> preset config, filled by :mod:`.presets` (imported with the package).
PRESET_TABLE: Dict[str, "RunConfig"] = {}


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
    preset: Optional[str] = None
    """The preset this config was made from (set by :func:`get_preset`; None: the defaults
    below). A field the method does not read must keep the preset's value."""

    # -- method -------------------------------------------------------------------------------
    method: str = "defog"
    """``defog`` (train-time dropping + drop-span embedding + freeze-trunk), ``dt`` (vanilla),
    ``td3bc`` (TD3+BC on clean data) or ``td3bc_masked`` (TD3+BC on data dropped at
    ``drop_rate``, the paper's Appendix C.1); the TD3+BC ones use the ``td3bc_*`` fields."""
    seed: int = 0
    """One seed fixes data masks, model init and evaluation drops."""

    # -- model --------------------------------------------------------------------------------
    hidden: int = 64
    """Width of the transformer (embedding size)."""
    n_layer: int = 2
    """Transformer blocks."""
    n_head: int = 1
    """Attention heads per block (``hidden`` must be divisible by it)."""
    context_len: int = 20
    """Steps of context K the model sees (windows of K steps are sampled)."""
    dropout: float = 0.1
    """Dropout probability in the transformer."""
    head: str = "gaussian"
    """``gaussian`` (ODT-style, the paper) or ``deterministic`` (tanh + MSE, the authors' code)."""
    max_drop_span: int = 64
    """Size of the drop-span embedding table; longer spans are clamped to it."""
    timestep_embedding: bool = False
    """Add a timestep embedding to all tokens (the authors' code does; ODT/paper omit it)."""
    max_timestep: int = 1024
    """Size of the timestep embedding table (with ``timestep_embedding``)."""
    rtg_scale: float = 1000.0
    """Return-to-go is divided by this at the model input."""

    # -- optimisation -------------------------------------------------------------------------
    batch_size: int = 32
    """Windows per gradient step."""
    lr: float = 1e-4
    """AdamW learning rate of the offline stages."""
    weight_decay: float = 1e-3
    """AdamW weight decay."""
    warmup_steps: int = 300
    """Linear learning-rate warm-up steps, then constant."""
    grad_clip: float = 0.25
    """Gradient-norm clip, applied after backward (0: none)."""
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
    drop_rate_range: Optional[Tuple[float, float]] = None
    """If set, ``(low, high)``: the main-stage train-time rate is drawn per trajectory from
    ``U[low, high]``, anew with every mask (:class:`~torchrl_defog.RandomRateDrop`), instead of
    the constant ``drop_rate``: one model for every rate of the range (CLI:
    ``--set drop_rate_range=0,1``)."""
    drop_rate_window: Optional[int] = None
    """With ``drop_rate_range`` (and ``finetune_drop_rate_range``): draw the rate per window of
    this many steps of a trajectory instead of once per trajectory."""
    predictor: Optional[str] = None
    """Path of a dynamics-model checkpoint (``defog dynamics``): the dropped frames of the training
    data become the model's rollouts from the last delivered frame through the dataset's actions
    (``make_defog_buffer(placeholder="predicted")``, recomputed with every mask) instead of the
    held frame; the return-to-go stays held. None (default, the paper): the held frame."""
    max_delay: int = 0
    """Train-time frame delays: with each mask draw every kept frame also arrives up to this many
    steps late (uniform), the model sees the newest arrived frame with its age as the span
    (``FrameDropSampler(max_delay=...)``); 0 (default, the paper) for none."""

    # -- freeze-trunk stage -------------------------------------------------------------------
    finetune_steps: int = 600
    """Freeze-trunk gradient steps (0 disables the stage). Paper: one fifth of the main stage."""
    finetune_drop_rate: float = 0.8
    """Freeze-trunk train-time drop rate (constant)."""
    finetune_drop_rate_range: Optional[Tuple[float, float]] = None
    """If set, ``(low, high)``: the freeze-trunk stage draws its rate per trajectory from
    ``U[low, high]`` (as ``drop_rate_range`` does for the main stage) instead of the constant
    ``finetune_drop_rate``."""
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
    """Return-to-go the policy is conditioned on at evaluation (unscaled)."""
    eval_drop_rates: Tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    """Test drop rates of ``defog eval`` for this run's checkpoints when ``--drop-rates`` is not given."""
    eval_episodes: int = 5
    """Episodes per test drop rate (``defog eval``, the periodic evaluation)."""
    eval_max_steps: int = 1000
    """Cap on an evaluation episode's steps."""
    eval_every: int = 0
    """Evaluate (undropped) every this many steps during training; 0 = only at the end."""

    # -- bookkeeping --------------------------------------------------------------------------
    log_every: int = 50
    """Log the training scalars every this many steps (0: never)."""
    checkpoint_every: int = 500
    """Write ``checkpoint.pt`` every this many steps (0: only at the end and on Ctrl-C / SIGTERM)."""
    logger: str = "csv"
    """TorchRL logger backend: csv, tensorboard, wandb or none."""
    num_threads: int = 1
    """torch intra-op threads, 0 for torch's default of one per core: one trains the ``small`` and
    ``base`` models as fast as two and does not stall beside other jobs on a shared machine
    (BENCHMARKS.md, "Threads")."""

    # -- hardware -----------------------------------------------------------------------------
    device: str = "auto"
    """``auto`` (CUDA if available, else CPU), ``cpu``, ``cuda``, ``cuda:N`` or ``mps``: model,
    loss, optimiser, dataset storage and drop mask all live there."""
    precision: str = "auto"
    """``fp32``, ``bf16`` (autocast, fp32 master weights and loss reductions) or ``auto`` (the
    faster one that passes the parity tests on the device, see :mod:`torchrl_defog.devices`)."""
    allow_slow_precision: bool = False
    """Run an explicit ``precision="bf16"`` even on a CPU without fast bf16 matmuls (refused
    otherwise: 13x slower measured, see :mod:`torchrl_defog.devices`)."""
    compile: bool = False
    """``torch.compile`` the actor network (falls back to eager, with a warning, if it fails).
    Refused on CPUs, where it measured slower than eager (:func:`torchrl_defog.devices.check_compile`)."""
    allow_cpu_compile: bool = False
    """Compile on a CPU anyway."""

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
    """Discount of the critics' targets."""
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
            raise ValueError(f"method must be one of {tuple(METHODS)}, got {self.method!r}")
        check_rate(self.drop_rate, "drop_rate")
        if isinstance(self.max_delay, bool) or int(self.max_delay) != self.max_delay or self.max_delay < 0:
            raise ValueError(f"max_delay must be an integer >= 0, got {self.max_delay!r}")
        check_rate(self.finetune_drop_rate, "finetune_drop_rate")
        if self.markov_drop is not None:
            self.markov_drop = _two_rates(self.markov_drop, "markov_drop", "two rates (p1, p2)", ("p1", "p2"))
            if self.drop_rate_start is not None:
                raise ValueError("markov_drop and drop_rate_start cannot be combined (choose one train-time process)")
        for name in ("drop_rate_range", "finetune_drop_rate_range"):
            if getattr(self, name) is not None:
                low, high = _two_rates(getattr(self, name), name, "two rates (low, high)", ("low", "high"))
                if low > high:
                    raise ValueError(f"{name} must be (low, high) with low <= high, got {getattr(self, name)!r}")
                setattr(self, name, (low, high))
        if self.drop_rate_range is not None and (self.markov_drop is not None or self.drop_rate_start is not None):
            raise ValueError("drop_rate_range cannot be combined with markov_drop or drop_rate_start "
                             "(choose one train-time process)")
        if self.predictor is not None and self.max_delay:
            raise ValueError(f"predictor={self.predictor!r} fills dropped frames by rolling the model through the "
                             f"actions since the last delivered frame; it does not combine with max_delay="
                             f"{self.max_delay} (set max_delay=0)")
        if self.drop_rate_window is not None:
            w = self.drop_rate_window
            try:
                ok = not isinstance(w, bool) and int(w) == float(w) and int(w) >= 1
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError(f"drop_rate_window must be an integer >= 1 or None, got {w!r}")
            self.drop_rate_window = int(w)
            if self.drop_rate_range is None and self.finetune_drop_rate_range is None:
                warnings.warn("drop_rate_window is set but neither drop_rate_range nor finetune_drop_rate_range "
                              "is: no rate is drawn, so it changes nothing", stacklevel=3)
        if self.drop_rate_start is not None:
            self.drop_rate_start = float(self.drop_rate_start)  # `--set` passes text
            check_rate(self.drop_rate_start, "drop_rate_start")
        for r in self.eval_drop_rates:
            check_rate(r, "eval_drop_rates")
        for name in ("hidden", "n_layer", "n_head", "context_len", "batch_size", "max_drop_span",
                     "update_interval", "eval_episodes", "eval_max_steps", "max_timestep"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("steps", "finetune_steps", "warmup_steps", "eval_every", "log_every", "checkpoint_every",
                     "num_threads"):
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
        method = METHODS.get(self.method)
        method.validate(self)  # the method's own fields
        if self.online_steps is not None:
            if not getattr(method, "supports_online", False):
                raise ValueError(f"an online stage (online_steps) needs a method that supports one "
                                 f"({', '.join(m for m, o in METHODS.items() if getattr(o, 'supports_online', False))}), "
                                 f"got method {self.method!r}")
            for env in (self.env, self.online_env or self.env):
                family = family_for(env)
                if not family.supports_online:
                    raise ValueError(f"the online stage (online_steps) is not supported for {family.name} envs "
                                     f"(env {env!r})")
        return self

    def _validate_online(self) -> None:
        if self.online_steps is not None:
            if isinstance(self.online_steps, bool) or int(self.online_steps) < 1:
                raise ValueError(
                    f"online_steps must be a positive number of gradient steps (or None for no online "
                    f"stage), got {self.online_steps!r}"
                )
            self.online_steps = int(self.online_steps)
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

    def baseline(self) -> "RunConfig":
        """The config this one was made from: its preset, else the defaults (for the method's
        check of fields it does not read)."""
        if self.preset is None:
            return RunConfig(method=self.method)
        if self.preset not in PRESET_TABLE:
            raise ValueError(f"preset {self.preset!r} (the config's preset field) is not a known preset")
        return PRESET_TABLE[self.preset]

    @property
    def dataset_id(self) -> str:
        return self.dataset or f"defog/{self.env}/{self.level}-v0"

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _two_rates(value, name: str, what: str, parts) -> Tuple[float, float]:
    """``value`` (a pair, or text such as ``"0.2,0.9"`` from ``--set``) as two checked rates."""
    pair = value
    if isinstance(pair, str):
        pair = [t for t in pair.replace(" ", "").strip("()[]").split(",") if t]
    try:
        pair = tuple(float(v) for v in pair)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {what}, got {value!r}") from None
    if len(pair) != 2:
        raise ValueError(f"{name} must be {what}, got {value!r}")
    for v, part in zip(pair, parts):
        check_rate(v, f"{name} {part}")
    return pair
