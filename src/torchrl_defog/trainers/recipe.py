"""From a :class:`~torchrl_defog.configs.RunConfig` to a trained agent and back.

``train_run`` is generic wiring: the run's method (:mod:`~torchrl_defog.trainers.algorithms`,
chosen by ``cfg.method``) and env family (:mod:`~torchrl_defog.families`, by ``cfg.env``) build
the dataset, policy, loss, buffer and optimiser; the method's stages register their hooks on an
:class:`OfflineTrainer`; each stage's end leaves its snapshot. ``load_agent`` rebuilds the
inference policy from a checkpoint for :func:`~torchrl_defog.eval.evaluate_drop_rates`.

Files in ``out_dir``:

- ``config.json``: the run's config;
- ``checkpoint.pt``: the latest resumable state (atomic writes, also on Ctrl-C);
- ``main.pt``: the model at the end of the main stage ("DeFog without finetuning");
- ``offline.pt``: the model at the end of the last offline stage (before an online stage);
- ``final.pt``: the model at the end of training;
- ``logs/``: TorchRL CSV (or TensorBoard / W&B) logs.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import torch

from .._registry import family_for
from ..agents import Agent, _inference_policy, build_policy, load_agent  # noqa: F401  (re-exported: old imports)
from ..configs import METHODS, RunConfig
from ..devices import set_num_threads
from ..families import trunk_kwargs  # noqa: F401  (moved there; re-exported for old imports)
from ..lock import locked_run
from .algorithms.base import Run, drop_schedule
from .checkpoint import load_checkpoint, save_checkpoint
from .distributed import DistInfo, cleanup_distributed, init_distributed
from .hooks import CheckpointHook, EvalHook, LogHook
from .trainer import OfflineTrainer

__all__ = ["train_run", "load_agent", "build_policy", "build_loss", "Agent", "drop_schedule", "run_device",
           "run_trainer"]


def build_loss(cfg: RunConfig, policy, action_dim: int):
    """The loss of a sequence policy of ``cfg``'s env family (``OnlineDTLoss`` for the Gaussian
    head, ``DTLoss`` for the deterministic one, cross-entropy for Atari)."""
    from types import SimpleNamespace

    return family_for(cfg.env).sequence_loss(cfg, policy, SimpleNamespace(act_dim=int(action_dim)))


def _make_logger(cfg: RunConfig, out_dir: Path, dist: DistInfo):
    if cfg.logger in ("none", "") or not dist.is_main:
        return None
    from torchrl.record.loggers import get_logger

    kind = cfg.logger
    kwargs = {}
    if kind == "wandb":
        kwargs = {"project": "torchrl_defog", "config": cfg.to_dict()}
    return get_logger(kind, logger_name=str(out_dir / "logs"), experiment_name=cfg.method, **kwargs)


def run_device(cfg: RunConfig, dist: Optional[DistInfo] = None):
    """``(device, precision)`` of a run: ``cfg.device`` / ``cfg.precision`` resolved (see
    :mod:`torchrl_defog.devices`; the method may say what ``auto`` means for it); under
    ``torchrun`` on CUDA each rank takes its local GPU."""
    import os

    from ..devices import resolve_device

    device = resolve_device(cfg.device)
    if dist is not None and dist.enabled and device.type == "cuda" and device.index is None:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", dist.rank)))
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return device, METHODS.get(cfg.method).resolve_precision(cfg, device)


def _init_policy_from(policy, path, model_kwargs: dict) -> None:
    """Load the policy weights of checkpoint ``path`` (``RunConfig.init_from``)."""
    ckpt = load_checkpoint(path)
    if "policy_state" not in ckpt:
        raise ValueError(f"init_from={str(path)!r} holds no policy weights (keys: {sorted(ckpt)})")
    def flat(d, prefix=""):
        out = {}
        for k, v in (d or {}).items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            elif not k.endswith("pdrop"):  # dropout rates may differ between the stages
                out[prefix + k] = v
        return out

    theirs, ours = flat(ckpt.get("model_kwargs")), flat(model_kwargs)
    diff = {k: (theirs[k], v) for k, v in ours.items() if k in theirs and theirs[k] != v}
    if diff:
        raise ValueError(
            f"init_from={str(path)!r} was trained with other model sizes: "
            + ", ".join(f"{k} {a!r} there, {b!r} here" for k, (a, b) in sorted(diff.items()))
        )
    policy.load_state_dict(ckpt["policy_state"])


def _prepare_out_dir(out_dir: Path, dist: DistInfo, resume: bool) -> bool:
    if dist.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "checkpoint.pt"
    if not resume and dist.is_main and ckpt_path.exists():
        raise FileExistsError(
            f"{str(ckpt_path)!r} exists: pass resume=True (CLI: --resume) to continue that run, "
            "or choose another output directory"
        )
    if resume and not ckpt_path.exists():
        if not (out_dir / "config.json").is_file():
            raise FileNotFoundError(f"--resume given but {str(ckpt_path)!r} does not exist")
        # the run was stopped before its first checkpoint: start it again from step 0
        print(f"note: {out_dir} has no checkpoint yet: --resume starts the run from step 0")
        resume = False
    return resume


def _payload(run: Run, trainer: OfflineTrainer, stage_note: str = "") -> dict:
    cfg, info = run.cfg, run.info
    return {
        "config": cfg.to_dict(),
        "model_kwargs": run.model_kwargs,
        "stats": run.stats.to_dict(),
        "dataset": {"id": cfg.dataset_id, "env_id": getattr(info, "env_id", None), "level": getattr(info, "level", None)},
        "policy_state": run.policy.state_dict(),
        "step": trainer.step,
        "stage": stage_note or trainer.stage,
    }


def _snapshots(stages) -> list:
    """The files each stage leaves at its end: its own snapshot, and ``offline.pt`` for the last
    offline stage."""
    last_offline = max((i for i, s in enumerate(stages) if s.offline), default=None)
    return [([s.snapshot] if s.snapshot else []) + (["offline.pt"] if i == last_offline else [])
            for i, s in enumerate(stages)]


def train_run(
    cfg: RunConfig,
    out_dir: Union[str, Path],
    *,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Train one agent: every stage of ``cfg.method`` (DeFog: main, freeze-trunk, then online
    when ``cfg.online_steps`` is set).

    A field the method does not read, set away from the preset's value, is refused first
    (:meth:`~torchrl_defog.trainers.algorithms.Method.check_fields`). Launched by ``torchrun``
    with several processes, a method that supports it trains data-parallel (DDP): each rank its
    own batches and drop-mask stream (``seed + rank``), gradients averaged, rank 0 writing.

    Returns a dict with the output paths (``final``, ``main``, ``offline``, ``checkpoint``,
    ``config``), the trainer's last logs and the stages' summaries (``online``).
    """
    METHODS.get(cfg.method).check_fields(cfg)  # before anything is written
    return _train_run(cfg, out_dir, resume=resume, progress=progress)


@locked_run
def _train_run(cfg: RunConfig, out_dir: Union[str, Path], *, resume: bool, progress: bool) -> dict:
    method, family = METHODS.get(cfg.method), family_for(cfg.env)
    out_dir = Path(out_dir)
    dist = init_distributed()
    if dist.enabled and not method.supports_ddp:
        raise NotImplementedError(f"method {cfg.method!r} trains on one process; launch it without torchrun")
    resume = _prepare_out_dir(out_dir, dist, resume)
    set_num_threads(cfg.num_threads)
    ckpt_path = out_dir / "checkpoint.pt"

    data, stats, info = family.load_data(cfg)
    family.check_dataset(cfg, info)
    device, precision = run_device(cfg, dist)
    run = Run(cfg=cfg, method=method, family=family, data=data, stats=stats, info=info, device=device,
              dist=dist, out_dir=out_dir)
    torch.manual_seed(cfg.seed)  # model init: identical on every rank
    run.model_kwargs = method.model_kwargs(cfg, family, stats)
    run.net, run.policy = method.build_policy(cfg, family, stats, run.model_kwargs)
    run.policy.to(device)
    if cfg.init_from:
        _init_policy_from(run.policy, cfg.init_from, run.model_kwargs)
    method.build(run)
    stages = method.stages(cfg)
    for stage in stages:
        stage.prepare(run)
    ends = []
    for stage in stages:
        ends.append((ends[-1] if ends else 0) + stage.steps(cfg))
    trainer = OfflineTrainer(
        run.loss, run.buffer, run.optimizer, total_steps=ends[-1], scheduler=run.scheduler,
        progress=progress and dist.is_main, distributed=dist.enabled, device=device, precision=precision,
        compile=cfg.compile, allow_slow_precision=cfg.allow_slow_precision,
        allow_cpu_compile=cfg.allow_cpu_compile, **run.trainer_kwargs,
    )
    run.logger = _make_logger(cfg, out_dir, dist)

    def payload(stage_note: str = ""):
        return _payload(run, trainer, stage_note)

    for op in run.batch_ops:
        trainer.register_op("batch_process", op)
    for hook in run.hooks:
        trainer.register_hook(hook)
    snapshots = _snapshots(stages)
    for i, stage in enumerate(stages):
        if i > 0 and snapshots[i - 1]:
            trainer.register_op("pre_step", _snapshot_op(out_dir, payload, ends[i - 1], stages[i - 1].name,
                                                         snapshots[i - 1], dist.is_main))
        stage.register(trainer, run, start=ends[i - 1] if i else 0)
    trainer.register_hook(LogHook(run.logger, cfg.log_every))
    if cfg.eval_every and dist.is_main:
        trainer.register_hook(EvalHook(_periodic_eval(cfg, method, run.policy, run.stats), cfg.eval_every, run.policy, run.logger))
    trainer.register_hook(CheckpointHook(ckpt_path, cfg.checkpoint_every, extra=payload, enabled=dist.is_main))

    paths = run_trainer(trainer, cfg, out_dir, ckpt_path, resume=resume, write_config=dist.is_main)
    if paths.get("interrupted"):
        return paths
    extra = {"distributed": _check_ranks(run.policy, run.sampler)} if dist.enabled else {}
    if dist.is_main:
        save_checkpoint(out_dir / "final.pt", {**payload(), **extra})
        for name in snapshots[-1]:  # the snapshots of the last stage are the end of training
            save_checkpoint(out_dir / name, payload(Path(name).stem))
    paths.update(final=out_dir / "final.pt", main=out_dir / "main.pt", offline=out_dir / "offline.pt",
                 logs=trainer.last_logs)
    for stage in stages:
        paths.update(stage.summary() or {})
    cleanup_distributed(dist)
    return paths


def _snapshot_op(out_dir: Path, payload, at_step: int, stage_name: str, names, enabled: bool):
    """A ``pre_step`` op writing ``names`` when the stage ``stage_name`` has run to ``at_step``."""

    def snapshot(tr):
        if tr.step == at_step and tr.stage == stage_name and enabled:
            for name in names:
                save_checkpoint(out_dir / name, payload(Path(name).stem))

    return snapshot


def _periodic_eval(cfg: RunConfig, method, policy, stats):
    from ..eval import evaluate_drop_rates
    from ..eval.sweep import ReferenceScores, _usable

    lo, hi = getattr(stats, "ref_min_score", None), getattr(stats, "ref_max_score", None)
    # the dataset's own reference returns when it has them (as defog eval), else the env's
    reference = ReferenceScores(float(lo), float(hi), f"dataset:{cfg.dataset_id}") if _usable(lo, hi) else None

    def periodic_eval(tr):
        sweep = evaluate_drop_rates(
            method.inference_policy(cfg, policy), cfg.env, drop_rates=[0.0], episodes=cfg.eval_episodes,
            seed=cfg.seed + 10_000, target_return=cfg.target_return, max_steps=cfg.eval_max_steps,
            progress=False, agent=cfg.method, reference=reference,
        )
        row = sweep.summary()[0]
        return {"return": row["return_mean"], "normalized": row["normalized_mean"]}

    return periodic_eval


def run_trainer(trainer, cfg: RunConfig, out_dir: Path, ckpt_path: Path, *, resume: bool,
                write_config: bool = True) -> dict:
    """Restore ``trainer`` from ``ckpt_path`` (``resume``) or write ``config.json``, train, and
    return the run's paths (with ``interrupted=True`` after Ctrl-C)."""
    from .checkpoint import atomic_write_text, require_keys
    from .resume import check_same_run, truncate_csv_logs

    if resume:
        ck = require_keys(load_checkpoint(ckpt_path), ckpt_path, "trainer", "config")
        check_same_run(ck, cfg, ckpt_path)
        trainer.load_state_dict(ck["trainer"])
    elif write_config:
        atomic_write_text(out_dir / "config.json", cfg.to_json())
    if write_config:  # logged steps past the checkpoint (or of a run that never checkpointed) go
        truncate_csv_logs(out_dir / "logs", trainer.step)
    trainer.train()
    paths = {"checkpoint": ckpt_path, "config": out_dir / "config.json"}
    if trainer.interrupted:
        paths["interrupted"] = True
    return paths


def _check_ranks(policy, sampler) -> dict:
    """After DDP training: parameters must agree on every rank, drop masks must not."""
    import torch.distributed as tdist

    def checksum(t):
        return torch.tensor([float(t.double().sum()), float((t.double() ** 2).sum())], dtype=torch.float64)

    params = torch.stack([checksum(p.detach()) for p in policy.parameters()]).flatten()
    mask = checksum(sampler.drop_mask.long()) if sampler.drop_mask is not None else torch.zeros(2, dtype=torch.float64)
    world = tdist.get_world_size()
    all_params = [torch.zeros_like(params) for _ in range(world)]
    all_masks = [torch.zeros_like(mask) for _ in range(world)]
    tdist.all_gather(all_params, params)
    tdist.all_gather(all_masks, mask)
    return {
        "world_size": world,
        "params_in_sync": all(torch.equal(all_params[0], p) for p in all_params),
        "masks_differ": len({tuple(m.tolist()) for m in all_masks}) == world,
    }
