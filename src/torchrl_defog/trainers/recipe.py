"""From a :class:`~torchrl_defog.configs.RunConfig` to a trained agent and back.

``train_run`` is Algorithm 1 as a straight line: dataset (Minari -> TED TensorDict) ->
``make_defog_buffer`` -> actor -> TorchRL loss -> :class:`OfflineTrainer` with the stage hooks
(main stage, then freeze-trunk) -> checkpoints. ``load_agent`` rebuilds the inference policy
from a checkpoint for :func:`~torchrl_defog.eval.evaluate_drop_rates`.

Files in ``out_dir``:

- ``config.json``: the run's config;
- ``checkpoint.pt``: the latest resumable state (atomic writes, also on Ctrl-C);
- ``main.pt``: the model at the end of the main stage ("DeFog without finetuning");
- ``final.pt``: the model at the end of training;
- ``logs/``: TorchRL CSV (or TensorBoard / W&B) logs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import torch

from ..configs import RunConfig
from ..lock import locked_run
from .checkpoint import load_checkpoint, save_checkpoint
from .distributed import DistInfo, init_distributed
from .hooks import CheckpointHook, EvalHook, FreezeTrunkHook, LogHook
from .trainer import OfflineTrainer, make_optimizer, warmup_schedule

__all__ = ["train_run", "load_agent", "build_policy", "build_loss", "Agent"]


def _is_atari(cfg: RunConfig) -> bool:
    from ..envs.atari import is_atari

    return is_atari(cfg.env)


def drop_schedule(cfg: RunConfig):
    """The main-stage train-time drop rate: ``cfg.drop_rate``; with ``cfg.drop_rate_start`` set,
    a linear schedule from it to ``drop_rate`` over the main stage's mask draws (the paper's
    Atari 0 -> 0.8); with ``cfg.markov_drop`` set, that :class:`~torchrl_defog.MarkovDrop`."""
    from ..drop import LinearDropRate, MarkovDrop

    if cfg.markov_drop is not None:
        return MarkovDrop(*cfg.markov_drop)
    if cfg.drop_rate_start is None:
        return cfg.drop_rate
    return LinearDropRate(cfg.drop_rate_start, cfg.drop_rate, max(cfg.steps // cfg.update_interval, 1))


def trunk_kwargs(cfg: RunConfig) -> dict:
    """The GPT-2 config and drop-span / timestep / return-to-go keywords of ``cfg``'s model."""
    return dict(
        config=dict(
            n_embd=cfg.hidden, n_layer=cfg.n_layer, n_head=cfg.n_head, n_inner=4 * cfg.hidden,
            activation="relu", n_positions=max(1024, 3 * cfg.context_len),
            resid_pdrop=cfg.dropout, attn_pdrop=cfg.dropout,
        ),
        max_drop_span=cfg.max_drop_span,
        max_timestep=cfg.max_timestep if cfg.timestep_embedding else None,
        rtg_scale=cfg.rtg_scale,
    )


def _model_kwargs(cfg: RunConfig, stats) -> dict:
    if _is_atari(cfg):
        from . import atari_recipe

        return atari_recipe.model_kwargs(cfg, stats)
    return dict(state_dim=int(stats.obs_dim), action_dim=int(stats.act_dim), **trunk_kwargs(cfg))


def build_policy(cfg: RunConfig, stats, model_kwargs: Optional[dict] = None):
    """The actor network and its ``ProbabilisticActor`` policy for ``cfg``.

    ``method="dt"`` reads no drop span (a vanilla Decision Transformer input); the TD3+BC
    methods get their MLP ``Actor`` (see :mod:`~torchrl_defog.trainers.td3bc`)."""
    if cfg.method.startswith("td3bc"):
        from .td3bc import build_td3bc_actor

        actor = build_td3bc_actor(cfg, stats, model_kwargs)
        return actor.module, actor
    if _is_atari(cfg):
        from . import atari_recipe

        return atari_recipe.build_policy(cfg, stats, model_kwargs)
    from ..modules import DeFogActor, OnlineDeFogActor, make_defog_policy

    kw = dict(model_kwargs or _model_kwargs(cfg, stats))
    state_dim, action_dim, config = kw.pop("state_dim"), kw.pop("action_dim"), kw.pop("config")
    cls = OnlineDeFogActor if cfg.head == "gaussian" else DeFogActor
    net = cls(
        state_dim, action_dim, config,
        obs_loc=torch.as_tensor(stats.obs_mean, dtype=torch.float32),
        obs_scale=torch.as_tensor(stats.obs_std, dtype=torch.float32),
        **kw,
    )
    policy = make_defog_policy(
        net,
        drop_span_key="drop_span" if cfg.method == "defog" else None,
        timestep_key="timestep",
    )
    return net, policy


def build_loss(cfg: RunConfig, policy, action_dim: int):
    """TorchRL's ``OnlineDTLoss`` (Gaussian head, the paper) or ``DTLoss`` (deterministic)."""
    from torchrl.objectives import DTLoss, OnlineDTLoss

    if _is_atari(cfg):
        from . import atari_recipe

        return atari_recipe.build_loss(cfg, policy)
    if cfg.head == "gaussian":
        # TorchRL's sota odt.py values: alpha 0.1, target entropy -action_dim
        return OnlineDTLoss(policy, alpha_init=0.1, target_entropy=-float(action_dim))
    return DTLoss(policy, loss_function="l2")


@dataclass
class Agent:
    """A trained policy ready for evaluation."""

    name: str
    cfg: RunConfig
    policy: torch.nn.Module
    inference: torch.nn.Module
    stats: object
    step: int
    path: Optional[Path] = None


def _inference_policy(cfg: RunConfig, policy):
    if cfg.method.startswith("td3bc"):
        return policy  # a plain Actor on the held observation: no context to keep
    from ..modules import DeFogInferenceWrapper

    return DeFogInferenceWrapper(policy, context_len=cfg.context_len)


def _load_data(cfg: RunConfig):
    from ..data import DatasetStats, load_dataset
    from ..data.minari import dataset_info

    if _is_atari(cfg):
        from . import atari_recipe

        return atari_recipe.load_data(cfg)
    from ..datasets.registry import ENVS

    # env given: the dataset's spaces must fit the env, checked before any episode is read
    data = load_dataset(cfg.dataset_id, root=cfg.dataset_root, env=cfg.env if cfg.env.lower() in ENVS else None)
    info = dataset_info(cfg.dataset_id, root=cfg.dataset_root)
    stats = DatasetStats.from_dataset(data, info=info)  # action bounds from the action space
    return data, stats, info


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
    :mod:`torchrl_defog.devices`); under ``torchrun`` on CUDA each rank takes its local GPU."""
    import os

    from ..devices import resolve_device, resolve_precision

    device = resolve_device(cfg.device)
    if dist is not None and dist.enabled and device.type == "cuda" and device.index is None:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", dist.rank)))
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return device, resolve_precision(cfg.precision, device)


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


@locked_run
def train_run(
    cfg: RunConfig,
    out_dir: Union[str, Path],
    *,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Train one agent (both DeFog stages when ``cfg.method == "defog"``).

    Launched by ``torchrun`` with several processes, this trains data-parallel (DDP): each rank
    its own batches and drop-mask stream (``seed + rank``), gradients averaged, rank 0 writing.

    Returns a dict with the output paths (``final``, ``main``, ``checkpoint``, ``config``) and the
    trainer's last logs.
    """
    from ..data import make_defog_buffer

    cfg.validate()
    out_dir = Path(out_dir)
    dist = init_distributed()
    if dist.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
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

    data, stats, info = _load_data(cfg)
    if info.env_id is not None:
        from ..datasets import env_entry

        try:
            expected = env_entry(cfg.env).env_id
        except ValueError:
            expected = None
        if expected is not None and info.env_id != expected:
            raise ValueError(
                f"dataset {cfg.dataset_id!r} was recorded on {info.env_id!r} but the config's env "
                f"{cfg.env!r} is {expected!r}"
            )

    if cfg.method.startswith("td3bc"):
        from .td3bc import train_td3bc

        return train_td3bc(cfg, out_dir, data=data, stats=stats, info=info, dist=dist, resume=resume, progress=progress)

    device, precision = run_device(cfg, dist)
    torch.manual_seed(cfg.seed)  # model init: identical on every rank
    model_kwargs = _model_kwargs(cfg, stats)
    net, policy = build_policy(cfg, stats, model_kwargs)
    policy.to(device)
    loss = build_loss(cfg, policy, int(stats.act_dim)).to(device)
    torch.manual_seed(cfg.seed + 7919 * dist.rank)  # dropout stream of this rank

    if cfg.init_from:
        _init_policy_from(policy, cfg.init_from, model_kwargs)
    drop_rate = drop_schedule(cfg) if cfg.method == "defog" else 0.0
    rb = make_defog_buffer(
        data,
        context_len=cfg.context_len,
        batch_size=cfg.batch_size,
        drop_rate=drop_rate,
        update_interval=cfg.update_interval,
        length_weighted=cfg.length_weighted,
        seed=cfg.seed * 1_000_003 + dist.rank,
        device=device,
        max_delay=cfg.max_delay if cfg.method == "defog" else 0,
    )
    sampler = rb.sampler

    def new_optimizer(params=None):
        return make_optimizer(loss, lr=cfg.lr, weight_decay=cfg.weight_decay, params=params)

    optimizer = new_optimizer()
    finetune = cfg.method == "defog" and cfg.finetune_steps > 0
    total = cfg.steps + (cfg.finetune_steps if finetune else 0)
    online = cfg.online_steps is not None
    if online:
        from .online import prepare_online_stage

        online_setup = prepare_online_stage(cfg, data, stats, info, policy, loss, dist=dist, device=device)
        offline_total, total = total, total + cfg.online_steps
    trainer = OfflineTrainer(
        loss, rb, optimizer, total_steps=total, scheduler=warmup_schedule(optimizer, cfg.warmup_steps),
        grad_clip=cfg.grad_clip, progress=progress and dist.is_main, distributed=dist.enabled,
        device=device, precision=precision, compile=cfg.compile, check_every=cfg.log_every or None,
    )
    logger = _make_logger(cfg, out_dir, dist)

    def payload(stage_note: str = ""):
        return {
            "config": cfg.to_dict(),
            "model_kwargs": model_kwargs,
            "stats": stats.to_dict(),
            "dataset": {"id": cfg.dataset_id, "env_id": info.env_id, "level": info.level},
            "policy_state": policy.state_dict(),
            "step": trainer.step,
            "stage": stage_note or trainer.stage,
        }

    if finetune:
        # "DeFog without finetuning": snapshot the model right before the switch.
        def snapshot_main(tr):
            if tr.step == cfg.steps and tr.stage == "main" and dist.is_main:
                save_checkpoint(out_dir / "main.pt", payload("main"))

        trainer.register_op("pre_step", snapshot_main)
        trainer.register_hook(
            FreezeTrunkHook(
                policy, sampler, at_step=cfg.steps, drop_rate=cfg.finetune_drop_rate,
                update_interval=max(cfg.update_interval // 5, 1),
                make_optimizer=lambda params: new_optimizer(params),
                train=cfg.finetune_train,
                extra_params=[p for n, p in loss.named_parameters() if n.endswith("log_alpha") and p.requires_grad],
            )
        )
    if online:
        # the model at the end of the offline stages: the "offline DeFog / DT" baseline of this run
        def snapshot_offline(tr):
            if tr.step == offline_total and tr.stage != "online" and dist.is_main:
                save_checkpoint(out_dir / "offline.pt", payload("offline"))
                if not finetune:
                    save_checkpoint(out_dir / "main.pt", payload("main"))

        trainer.register_op("pre_step", snapshot_offline)
        trainer.register_hook(online_setup.hook(at_step=offline_total, logger=logger))
    trainer.register_hook(LogHook(logger, cfg.log_every))
    if cfg.eval_every and dist.is_main:
        from ..eval import evaluate_drop_rates

        def periodic_eval(tr):
            sweep = evaluate_drop_rates(
                _inference_policy(cfg, policy), cfg.env, drop_rates=[0.0], episodes=cfg.eval_episodes,
                seed=cfg.seed + 10_000, target_return=cfg.target_return, max_steps=cfg.eval_max_steps,
                progress=False, agent=cfg.method,
            )
            row = sweep.summary()[0]
            return {"return": row["return_mean"], "normalized": row["normalized_mean"]}

        trainer.register_hook(EvalHook(periodic_eval, cfg.eval_every, policy, logger))
    trainer.register_hook(
        CheckpointHook(ckpt_path, cfg.checkpoint_every, extra=payload, enabled=dist.is_main)
    )

    paths = run_trainer(trainer, cfg, out_dir, ckpt_path, resume=resume, write_config=dist.is_main)
    if paths.get("interrupted"):
        return paths
    extra = {"distributed": _check_ranks(policy, sampler)} if dist.enabled else {}
    if dist.is_main:
        save_checkpoint(out_dir / "final.pt", {**payload(), **extra})
        if not finetune and not online:
            save_checkpoint(out_dir / "main.pt", payload("main"))
    paths.update(final=out_dir / "final.pt", main=out_dir / "main.pt", logs=trainer.last_logs)
    if online:
        paths.update(offline=out_dir / "offline.pt", online=online_setup.summary())
    from .distributed import cleanup_distributed

    cleanup_distributed(dist)
    return paths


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


def load_agent(path: Union[str, Path], name: Optional[str] = None) -> Agent:
    """Rebuild the policy stored in a checkpoint (``final.pt``, ``main.pt`` or ``checkpoint.pt``)."""
    from ..data import DatasetStats

    path = Path(path)
    from ..errors import CheckpointError

    ck = load_checkpoint(path)
    if "policy_state" not in ck:
        raise CheckpointError(path, f"holds no policy (keys: {sorted(ck)})")
    try:
        cfg = RunConfig.from_dict(ck["config"])
        stats = DatasetStats.from_dict(ck["stats"])
        _, policy = build_policy(cfg, stats, ck["model_kwargs"])
        policy.load_state_dict(ck["policy_state"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        detail = " ".join(str(err).split())
        raise CheckpointError(path, f"does not describe a policy this torchrl_defog builds ({type(err).__name__}: "
                                    f"{detail[:300]}{'...' if len(detail) > 300 else ''})") from None
    policy.eval()
    return Agent(
        name=name or cfg.method, cfg=cfg, policy=policy, inference=_inference_policy(cfg, policy),
        stats=stats, step=int(ck.get("step", 0)), path=path,
    )
