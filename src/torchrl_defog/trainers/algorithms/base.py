"""The method protocol: one object per training method, chosen from the method registry by name.

A :class:`Method` builds a run's policy, loss, buffer, optimiser and method-level hooks
(:meth:`Method.build`) and declares its stages (:meth:`Method.stages`); each :class:`Stage`
(:class:`MainStage`, :class:`FreezeTrunkStage`, :class:`OnlineStage`) switches the trainer to
itself at its first step and names the snapshot it leaves (``main.pt``: the end of the main
stage; ``offline.pt``: the end of the last offline stage). It also says which
:class:`~torchrl_defog.configs.RunConfig` fields it reads (:attr:`Method.reads`): a run that sets
another one (away from its preset's value) is refused by :meth:`Method.check_fields`.
:func:`~torchrl_defog.trainers.recipe.train_run` is the generic wiring around these objects.

A new method is one file: subclass :class:`Method` (or :class:`~.dt.DTMethod` to reuse the
Decision Transformer trunk) and ``register_method(MyMethod())``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field, fields
from typing import Any, Callable, ClassVar, FrozenSet, List, Optional

from ..._registry import METHOD_REGISTRY

__all__ = [
    "Method", "Stage", "MainStage", "FreezeTrunkStage", "OnlineStage", "Run", "register_method", "get_method",
    "for_method", "drop_schedule", "ReadsDropSchedule", "COMMON_FIELDS", "SEQUENCE_FIELDS", "DROP_FIELDS", "FINETUNE_FIELDS", "ONLINE_FIELDS",
    "TD3BC_FIELDS",
]

#: Fields every method reads: data, seed, step budget, bookkeeping, hardware, evaluation.
COMMON_FIELDS: FrozenSet[str] = frozenset({
    "env", "level", "dataset", "dataset_root", "preset", "method", "seed", "steps", "update_interval",
    "length_weighted", "init_from", "target_return", "eval_drop_rates", "eval_episodes", "eval_max_steps",
    "eval_every", "log_every", "checkpoint_every", "logger", "num_threads", "device", "precision",
    "allow_slow_precision", "compile", "allow_cpu_compile",
})
#: The Decision Transformer trunk and its optimisation (DT, DeFog).
SEQUENCE_FIELDS: FrozenSet[str] = frozenset({
    "hidden", "n_layer", "n_head", "context_len", "dropout", "head", "max_drop_span", "timestep_embedding",
    "max_timestep", "rtg_scale", "batch_size", "lr", "weight_decay", "warmup_steps", "grad_clip",
})
#: The main stage's train-time drop process (DeFog, TD3+BC masked).
DROP_FIELDS: FrozenSet[str] = frozenset({
    "drop_rate", "drop_rate_start", "markov_drop", "max_delay", "drop_rate_range", "drop_rate_window",
    "predictor",
})
#: The freeze-trunk stage (DeFog).
FINETUNE_FIELDS: FrozenSet[str] = frozenset({
    "finetune_steps", "finetune_drop_rate", "finetune_train", "finetune_drop_rate_range",
})
#: The online stage (DT = ODT, DeFog = OnDeFog).
ONLINE_FIELDS: FrozenSet[str] = frozenset({
    "online_steps", "online_updates_per_rollout", "online_rollouts", "online_buffer_size",
    "online_target_return", "online_target_scale", "online_drop_rate", "online_lr", "online_env",
    "online_frames_per_batch",
})
#: TD3+BC's own hyper-parameters.
TD3BC_FIELDS: FrozenSet[str] = frozenset({
    "td3bc_alpha", "td3bc_tau", "td3bc_policy_noise", "td3bc_noise_clip", "td3bc_policy_freq", "td3bc_gamma",
    "td3bc_lr", "td3bc_hidden", "td3bc_batch_size",
})


def drop_schedule(cfg):
    """The main-stage train-time drop process: ``cfg.drop_rate``; with ``cfg.drop_rate_start`` set,
    a linear schedule from it to ``drop_rate`` over the main stage's mask draws (the paper's
    Atari 0 -> 0.8); with ``cfg.markov_drop`` set, that :class:`~torchrl_defog.MarkovDrop`; with
    ``cfg.drop_rate_range`` set, a :class:`~torchrl_defog.RandomRateDrop` over it."""
    from ...drop import LinearDropRate, MarkovDrop

    if cfg.drop_rate_range is not None:
        return random_rate(cfg.drop_rate_range, cfg)
    if cfg.markov_drop is not None:
        return MarkovDrop(*cfg.markov_drop)
    if cfg.drop_rate_start is None:
        return cfg.drop_rate
    return LinearDropRate(cfg.drop_rate_start, cfg.drop_rate, max(cfg.steps // cfg.update_interval, 1))


def random_rate(rate_range, cfg):
    """The :class:`~torchrl_defog.RandomRateDrop` of ``rate_range`` (``cfg.drop_rate_window``)."""
    from ...drop import RandomRateDrop

    return RandomRateDrop(*rate_range, window=cfg.drop_rate_window)


def finetune_process(cfg):
    """The freeze-trunk stage's drop process: Bernoulli at ``cfg.finetune_drop_rate``, or a rate
    per trajectory from ``cfg.finetune_drop_rate_range``."""
    from ...drop import BernoulliDrop

    if cfg.finetune_drop_rate_range is not None:
        return random_rate(cfg.finetune_drop_rate_range, cfg)
    return BernoulliDrop(cfg.finetune_drop_rate)


@dataclass
class Run:
    """What one training run is made of; filled in by
    :func:`~torchrl_defog.trainers.recipe.train_run` and the method's
    :meth:`Method.build`, read by the stages."""

    cfg: Any
    method: "Method"
    family: Any
    data: Any
    stats: Any
    info: Any
    device: Any
    dist: Any
    out_dir: Any
    model_kwargs: dict = field(default_factory=dict)
    net: Any = None
    policy: Any = None
    loss: Any = None
    buffer: Any = None
    optimizer: Any = None
    scheduler: Any = None
    #: ``callable(params=None) -> optimizer`` (stages that switch optimisers use it)
    new_optimizer: Optional[Callable] = None
    #: extra ``OfflineTrainer`` keywords (``grad_clip``, ``check_every``)
    trainer_kwargs: dict = field(default_factory=dict)
    #: ``batch_process`` ops, then hooks, registered before the stages'
    batch_ops: List[Callable] = field(default_factory=list)
    hooks: List[Any] = field(default_factory=list)
    logger: Any = None

    @property
    def sampler(self):
        return getattr(self.buffer, "sampler", None)


class Stage:
    """One stage of a run: ``name`` is ``trainer.stage`` while it runs; it starts at the step
    where the previous stages end; ``snapshot`` (or None) is the file holding the model at its
    end; ``offline`` says whether it learns from the dataset only (the last offline stage also
    leaves ``offline.pt``)."""

    name: ClassVar[str] = ""
    snapshot: ClassVar[Optional[str]] = None
    offline: ClassVar[bool] = True

    def steps(self, cfg) -> int:
        raise NotImplementedError

    def prepare(self, run: Run) -> None:
        """Build and check what the stage needs before the trainer exists (called in order)."""

    def register(self, trainer, run: Run, *, start: int) -> None:
        """Register the hooks that switch ``trainer`` to this stage at step ``start``."""

    def summary(self) -> Optional[dict]:
        return None


class MainStage(Stage):
    """The main stage: ``cfg.steps`` steps with the method's own loss, optimiser and buffer."""

    name = "main"
    snapshot = "main.pt"

    def steps(self, cfg) -> int:
        return int(cfg.steps)


class FreezeTrunkStage(Stage):
    """DeFog's freeze-trunk stage (paper 3.2.4): ``cfg.finetune_steps`` steps training only
    ``cfg.finetune_train`` at ``cfg.finetune_drop_rate`` (or a rate per trajectory from
    ``cfg.finetune_drop_rate_range``), mask interval one fifth of the main one."""

    name = "finetune"

    def steps(self, cfg) -> int:
        return int(cfg.finetune_steps)

    def register(self, trainer, run: Run, *, start: int) -> None:
        from ..hooks import FreezeTrunkHook

        cfg = run.cfg
        trainer.register_hook(
            FreezeTrunkHook(
                run.policy, run.sampler, at_step=start, process=run.method.finetune_drop_process(cfg),
                update_interval=max(cfg.update_interval // 5, 1),
                make_optimizer=lambda params: run.new_optimizer(params),
                train=cfg.finetune_train,
                extra_params=[p for n, p in run.loss.named_parameters() if n.endswith("log_alpha") and p.requires_grad],
            )
        )


class OnlineStage(Stage):
    """The ODT-style online stage: ``cfg.online_steps`` steps on a trajectory buffer the policy
    fills by acting in the env (see :mod:`~torchrl_defog.trainers.online`)."""

    name = "online"
    offline = False

    def __init__(self):
        self.setup = None

    def steps(self, cfg) -> int:
        return int(cfg.online_steps)

    def prepare(self, run: Run) -> None:
        from ..online import prepare_online_stage

        self.setup = prepare_online_stage(run.cfg, run.data, run.stats, run.info, run.policy, run.loss,
                                          dist=run.dist, device=run.device)

    def register(self, trainer, run: Run, *, start: int) -> None:
        trainer.register_hook(self.setup.hook(at_step=start, logger=run.logger))

    def summary(self) -> Optional[dict]:
        return {"online": self.setup.summary()} if self.setup is not None else None


class Method:
    """Base class of training methods (see the module docstring).

    Class attributes: ``name`` (registry name), ``reads`` (the fields it reads besides
    :data:`COMMON_FIELDS`), ``supports_online``, ``supports_ddp``, ``keeps_context`` (the policy
    acts on a context window: controllers and inference wrappers apply), ``auto_precision``
    (what ``precision="auto"`` means for it: None for the device's default).
    """

    name: ClassVar[str] = ""
    reads: ClassVar[FrozenSet[str]] = frozenset()
    supports_online: ClassVar[bool] = False
    supports_ddp: ClassVar[bool] = True
    keeps_context: ClassVar[bool] = True
    auto_precision: ClassVar[Optional[str]] = None

    # -- config ---------------------------------------------------------------------------
    def validate(self, cfg) -> None:
        """Check the values of the method's own fields (``ValueError`` naming the field)."""

    def all_reads(self, cfg) -> FrozenSet[str]:
        return COMMON_FIELDS | self.reads

    def check_fields(self, cfg) -> None:
        """Refuse a field the method does not read that the run sets away from its preset (or
        the defaults): ``ValueError`` naming the field, its value and the method. A field of a
        stage the run does not have (online fields without ``online_steps``, freeze-trunk
        fields with ``finetune_steps=0``) only warns."""
        reads = self.all_reads(cfg)
        base = cfg.baseline()
        for f in fields(cfg):
            value, default = getattr(cfg, f.name), getattr(base, f.name)
            if f.name in reads or value == default:
                continue
            raise ValueError(
                f"method {self.name!r} does not read {f.name} (set to {value!r}, preset/default "
                f"{default!r}): leave it at {default!r} or choose a method that reads it"
            )
        idle = []
        if cfg.online_steps is None:
            idle += [n for n in sorted(ONLINE_FIELDS & reads) if getattr(cfg, n) != getattr(base, n)]
        if "finetune_steps" in reads and not cfg.finetune_steps:
            idle += [n for n in sorted(FINETUNE_FIELDS & reads) if n != "finetune_steps"
                     and getattr(cfg, n) != getattr(base, n)]
        if idle:
            warnings.warn(f"method {self.name!r}: {', '.join(idle)} set but its stage is off "
                          f"(online_steps={cfg.online_steps}, finetune_steps={cfg.finetune_steps}): ignored",
                          stacklevel=2)

    def stages(self, cfg) -> List[Stage]:
        """The stages of a run of ``cfg``, in order (zero-step stages left out, except main)."""
        out: List[Stage] = [MainStage()]
        if cfg.online_steps is not None:
            out.append(OnlineStage())
        return out

    def default_online_drop_rate(self, cfg) -> float:
        return 0.0

    def drop_process(self, cfg):
        """The main stage's train-time drop process (0: none)."""
        return 0.0

    def max_delay(self, cfg) -> int:
        """The main stage's train-time frame delays (0: none)."""
        return 0

    def fill(self, cfg) -> dict:
        """How the buffer fills a dropped frame: ``make_defog_buffer`` keyword arguments
        (``{}``: the held frame)."""
        return {}

    def finetune_drop_process(self, cfg):
        """The freeze-trunk stage's train-time drop process (``None``: the method has no such stage)."""
        return None

    def train_drop_processes(self, cfg) -> dict:
        """The train-time drop processes of a run of ``cfg`` as plain data, per offline stage
        (``{"main": ..., "finetune": ...}``; ``None`` for a stage that drops nothing): what a
        sweep of its checkpoint records of how it was trained."""
        from ...drop import as_drop_schedule, drop_schedule_to_state

        main = self.drop_process(cfg)
        out = {"main": None if isinstance(main, (int, float)) and main == 0 else
               drop_schedule_to_state(as_drop_schedule(main))}
        ft = self.finetune_drop_process(cfg) if getattr(cfg, "finetune_steps", 0) else None
        if ft is not None:
            out["finetune"] = drop_schedule_to_state(as_drop_schedule(ft))
        return out

    # -- building -------------------------------------------------------------------------
    def model_kwargs(self, cfg, family, stats) -> dict:
        raise NotImplementedError

    def build_policy(self, cfg, family, stats, model_kwargs: dict):
        """``(net, policy)`` for training and for checkpoint loading."""
        raise NotImplementedError

    def build(self, run: Run) -> None:
        """Fill ``run.loss``, ``run.buffer``, ``run.optimizer`` (``run.scheduler``,
        ``run.new_optimizer``, ``run.trainer_kwargs``, ``run.batch_ops``, ``run.hooks``)."""
        raise NotImplementedError

    def inference_policy(self, cfg, policy):
        """What acts in an env (a context-keeping wrapper for sequence models)."""
        return policy

    def resolve_precision(self, cfg, device) -> str:
        from ...devices import resolve_precision

        if cfg.precision == "auto" and self.auto_precision is not None:
            return self.auto_precision
        return resolve_precision(cfg.precision, device, allow_slow=cfg.allow_slow_precision)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class ReadsDropSchedule:
    """Mixin of the methods that train on frame-dropped data: the main stage's drop process is
    :func:`drop_schedule` (Bernoulli, linear or Markov) with ``cfg.max_delay`` delays. List it
    before :class:`Method` (or its subclass) in the bases; add :data:`DROP_FIELDS` to ``reads``."""

    def drop_process(self, cfg):
        return drop_schedule(cfg)

    def max_delay(self, cfg) -> int:
        return cfg.max_delay

    def fill(self, cfg) -> dict:
        if cfg.predictor is None:
            return {}
        from ...modules.dynamics import DynamicsModel

        return {"placeholder": "predicted", "predictor": DynamicsModel.from_checkpoint(cfg.predictor)}


def for_method(cfg, name: str):
    """``(cfg for method name, dropped)``: ``cfg`` with ``method=name`` and every field that
    method does not read put back to the preset's (or default) value; ``dropped`` names those
    fields. For grids that apply one set of overrides to several methods and say what did not
    apply (a single run is refused instead, see :meth:`Method.check_fields`).

    Examples:
        >>> from torchrl_defog.configs import get_preset
        >>> cfg, dropped = for_method(get_preset("tiny", finetune_steps=3, lr=0.01), "td3bc")
        >>> cfg.method, cfg.finetune_steps, dropped
        ('td3bc', 10, ['finetune_steps', 'lr'])
    """
    method = get_method(name)
    probe = cfg.replace(method=name) if cfg.online_steps is None or method.supports_online else \
        cfg.replace(method=name, online_steps=None)
    reads, base = method.all_reads(probe), probe.baseline()
    back = {f.name: getattr(base, f.name) for f in fields(probe)
            if f.name not in reads and getattr(probe, f.name) != getattr(base, f.name)}
    return probe.replace(**back), sorted(back)


def register_method(method: Method, *, replace: bool = False) -> Method:
    """Register ``method`` under ``method.name`` (then ``RunConfig(method=name)``,
    ``train_run`` and ``defog train --method name`` use it)."""
    if not isinstance(method, Method):
        raise TypeError(f"register_method expects a Method instance, got {type(method).__name__}")
    return METHOD_REGISTRY.register(method.name, method, replace=replace)


def get_method(name: str) -> Method:
    """The registered method ``name`` (``ValueError`` listing the registered ones otherwise)."""
    return METHOD_REGISTRY.get(name)
