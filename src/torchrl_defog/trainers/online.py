"""The online stage: ODT-style finetuning in the lossy env itself, after the offline stages.

The Online Decision Transformer (Zheng, Zhang, Grover, ICML 2022) finetunes an offline-pretrained
DT by alternating (1) rolling out the current stochastic policy, conditioned on an exploration
return-to-go (a multiple of the best offline return), and (2) gradient steps of its
entropy-regularised loss (TorchRL's ``OnlineDTLoss``) on windows of a FIFO replay of whole
trajectories, seeded with the best offline ones, whose returns-to-go are relabelled in hindsight
from the true rewards. The frame-dropping version (OnDeFog) keeps DeFog's two mechanisms online:
the collecting env drops frames (:class:`~torchrl_defog.envs.FrameDropTransform` at the training
rate, so the policy explores as a lossy agent does) and the updates read the same train-time
dropped windows as offline (:class:`~torchrl_defog.data.TrajectoryReplayBuffer`).

Pieces, all TorchRL's or the project's:

- :func:`make_online_env`: ``GymEnv`` -> ``DoubleToFloat`` -> ``StepCounter`` -> ``InitTracker``
  -> ``TargetReturn(exploration target, mode="reduce")`` -> a copy of the true observation ->
  ``FrameDropTransform`` (the eval pipeline with one env);
- :class:`OnlineCollector`: a TorchRL :class:`~torchrl.collectors.Collector` with
  ``trajs_per_batch`` (whole trajectories) around :class:`~torchrl_defog.modules.DeFogInferenceWrapper`,
  sampling actions (``ExplorationType.RANDOM``) with dropout off; each collection re-seeds and
  resets the env, so it is a pure function of (seed, collection index, weights, torch RNG);
- :class:`OnlineStageHook`: an :class:`~torchrl_defog.trainers.OfflineTrainer` hook that switches
  to the online stage (all parameters trainable again, a fresh AdamW, the trajectory buffer as
  the trainer's replay buffer) and collects before every ``updates_per_rollout``-th step. Its
  state (the buffer's trajectories, the collection log) goes into the checkpoint, so ``--resume``
  continues exactly.

What the buffer stores: the *true* observations of the collected steps (the robot's on-board
log; the link dropped frames on the way to the policy), the actions taken and the true rewards.
Frames are then dropped at training time by the buffer's mask, as for the offline data.
"""
from __future__ import annotations

import math
from typing import List, Optional

import torch
from tensordict import TensorDictBase

from ..data.trajectories import TrajectoryIndex

__all__ = [
    "make_online_env", "check_env_spaces", "OnlineCollector", "OnlineStageHook", "online_target_return",
    "TRUE_OBSERVATION_KEY",
]

#: Where the collecting env keeps the undropped observation (copied before FrameDropTransform).
TRUE_OBSERVATION_KEY = "true_observation"


def _env_id(env: str) -> str:
    from .._registry import family_for

    try:
        return family_for(env).env_entry(env).env_id
    except ValueError:
        return env  # a gymnasium id


def make_online_env(
    env: str,
    *,
    target_return: float,
    drop_rate: float,
    seed: int,
    max_steps: int = 1000,
    hold_keys=("observation", "return_to_go"),
):
    """The collecting env: one gymnasium env through the evaluation pipeline, plus a copy of the
    true observation under :data:`TRUE_OBSERVATION_KEY` taken before the frames are dropped."""
    from torchrl.envs import (
        Compose, DoubleToFloat, GymEnv, InitTracker, RenameTransform, StepCounter, TargetReturn, TransformedEnv,
    )

    from ..envs import FrameDropTransform

    if not target_return > 0:
        raise ValueError(f"the exploration return-to-go must be positive, got {target_return!r}")
    return TransformedEnv(
        GymEnv(_env_id(env)),
        Compose(
            DoubleToFloat(),
            StepCounter(max_steps=max_steps),
            InitTracker(),
            TargetReturn(float(target_return), mode="reduce", out_keys=["return_to_go"]),
            RenameTransform(["observation"], [TRUE_OBSERVATION_KEY], create_copy=True),
            FrameDropTransform(float(drop_rate), in_keys=list(hold_keys), seed=int(seed)),
        ),
    )


def check_env_spaces(env, stats, env_name: str, dataset_id: str) -> None:
    """Raise ``ValueError`` when the env's observation or action shape is not the dataset's."""
    obs_shape = tuple(env.observation_spec["observation"].shape[-1:])
    act_shape = tuple(env.full_action_spec[env.action_key].shape[-1:])
    want_obs, want_act = (int(stats.obs_dim),), (int(stats.act_dim),)
    if obs_shape != want_obs or act_shape != want_act:
        raise ValueError(
            f"online env {env_name!r} has observation shape {obs_shape} and action shape {act_shape}, "
            f"but dataset {dataset_id!r} has {want_obs} and {want_act}: the online stage must step the "
            f"env the dataset was recorded on"
        )


def online_target_return(data: TensorDictBase, scale: float, target: Optional[float] = None) -> float:
    """The exploration return-to-go: ``target`` if given, else ``scale`` times the best trajectory
    return of ``data`` (ODT: twice the expert return). Raises ``ValueError`` if not positive."""
    if target is not None:
        value = float(target)
        what = "online_target_return"
    else:
        index = TrajectoryIndex.from_data(data)
        reward = data.get(("next", "reward")).reshape(-1).double()
        csum = torch.cat([reward.new_zeros(1), reward.cumsum(0)])
        best = float((csum[index.starts + index.lengths] - csum[index.starts]).max())
        value = float(scale) * best
        what = f"online_target_scale ({scale}) x the best offline return ({best:.1f})"
    if not (math.isfinite(value) and value > 0):
        raise ValueError(
            f"the exploration return-to-go must be positive, got {value!r} from {what}; set "
            f"online_target_return to a positive return to reach"
        )
    return value


class OnlineCollector:
    """Collects whole trajectories with the current policy in the frame-dropping env.

    Args:
        env: the collecting env (see :func:`make_online_env`).
        policy: the DeFog policy (``ProbabilisticActor``); wrapped in a
            :class:`~torchrl_defog.modules.DeFogInferenceWrapper` with ``context_len``.

    Keyword Args:
        context_len: K of the inference context.
        trajectories: whole trajectories per collection.
        frames_per_batch: the TorchRL collector's polling granularity.
        seed: base seed; collection ``i`` re-seeds the env (initial states and drop stream)
            with ``seed + i`` and resets it.
        device: the policy's device (the env runs on CPU).
    """

    def __init__(self, env, policy, *, context_len: int, trajectories: int = 1, frames_per_batch: int = 50,
                 seed: int = 0, device=None):
        from torchrl.collectors import Collector
        from torchrl.envs.utils import ExplorationType

        from ..modules import DeFogInferenceWrapper

        self.env = env
        self.policy = policy
        self.wrapper = DeFogInferenceWrapper(policy, inference_context=context_len)
        self.trajectories = int(trajectories)
        self.seed = int(seed)
        with torch.random.fork_rng():  # building the collector must not move the training RNG
            self.collector = Collector(
                env, self.wrapper, frames_per_batch=int(frames_per_batch), total_frames=-1,
                trajs_per_batch=self.trajectories, traj_format="cat",
                exploration_type=ExplorationType.RANDOM,
                policy_device=device, env_device="cpu", storing_device="cpu",
            )
        self._iterator = None

    def collect(self, index: int) -> tuple[List[TensorDictBase], dict]:
        """Collection ``index``: ``trajectories`` whole trajectories (true observations, actions,
        true rewards, done flags) and a dict of statistics."""
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        if self._iterator is None:
            self._iterator = iter(self.collector)
        was_training = self.policy.training
        self.policy.eval()  # dropout off; actions are still sampled (RANDOM)
        try:
            self.collector.set_seed(self.seed + int(index))
            self.collector.reset()
            self.wrapper.reset()
            with set_exploration_type(ExplorationType.RANDOM):
                batch = next(self._iterator)
        finally:
            self.policy.train(was_training)
        index_ = TrajectoryIndex.from_data(batch, traj_key=("collector", "traj_ids"))
        trajs, returns, dropped = [], [], []
        for s, n in zip(index_.starts.tolist(), index_.lengths.tolist()):
            t = batch[s: s + n]
            obs = t.get(TRUE_OBSERVATION_KEY, None)
            traj = t.select("action", ("next", "reward"), ("next", "done"), ("next", "terminated"),
                            ("next", "truncated"), strict=False)
            traj.set("observation", t.get("observation") if obs is None else obs)
            trajs.append(traj)
            returns.append(float(t.get(("next", "reward")).double().sum()))
            fd = t.get(("next", "frame_dropped"), None)
            dropped.append(float(fd.float().mean()) if fd is not None else 0.0)
        stats = {
            "return": sum(returns) / len(returns),
            "length": sum(int(t.shape[0]) for t in trajs) / len(trajs),
            "env_steps": int(sum(int(t.shape[0]) for t in trajs)),
            "dropped_fraction": sum(dropped) / len(dropped),
        }
        return trajs, stats

    def close(self) -> None:
        try:
            self.collector.shutdown()
        except Exception:  # noqa: BLE001 - closing is best effort
            pass


class OnlineStageHook:
    """Switches an :class:`~torchrl_defog.trainers.OfflineTrainer` to the online stage at step
    ``at_step`` and collects new trajectories before every ``updates_per_rollout``-th step of it.

    At the switch every parameter that was trainable before the offline stages is trainable
    again (the freeze-trunk stage is undone: ODT finetunes the whole model), the optimiser (and
    scheduler) are rebuilt over them, the trainer samples from ``buffer`` from then on and its
    stage is ``"online"``.

    Args:
        loss_module: the TorchRL loss (its trainable parameters are recorded at construction).
        buffer: the :class:`~torchrl_defog.data.TrajectoryReplayBuffer` (seeded with offline data).
        make_collector: ``callable() -> OnlineCollector``, built at the switch.
        at_step: first step of the online stage (the offline stages' length).
        updates_per_rollout: gradient steps per collection.
        make_optimizer: ``callable(params) -> optimizer``.
        make_scheduler: optional ``callable(optimizer) -> scheduler``.
        logger: optional TorchRL logger (``online/return``, ``online/length``, ...).
    """

    def __init__(self, loss_module, buffer, make_collector, *, at_step: int, updates_per_rollout: int,
                 make_optimizer, make_scheduler=None, logger=None):
        if int(updates_per_rollout) < 1:
            raise ValueError(f"updates_per_rollout must be >= 1, got {updates_per_rollout!r}")
        self.loss_module = loss_module
        self.buffer = buffer
        self.make_collector = make_collector
        self.at_step = int(at_step)
        self.updates_per_rollout = int(updates_per_rollout)
        self.make_optimizer = make_optimizer
        self.make_scheduler = make_scheduler
        self.logger = logger
        self.params = [p for p in loss_module.parameters() if p.requires_grad]
        self.collector: Optional[OnlineCollector] = None
        self.switched = False
        self.history: List[dict] = []

    @property
    def env_steps(self) -> int:
        return int(sum(h["env_steps"] for h in self.history))

    def register(self, trainer) -> None:
        trainer.register_op("pre_step", self._maybe_collect)
        trainer.register_op("end", lambda tr: self.close())

    def _maybe_collect(self, trainer) -> None:
        if trainer.step < self.at_step:
            return
        if not self.switched:
            self._switch(trainer)
        k = trainer.step - self.at_step
        if k % self.updates_per_rollout == 0:
            self._collect(trainer, k // self.updates_per_rollout)

    def _switch(self, trainer) -> None:
        from .hooks import FreezeTrunkHook

        for p in self.params:
            p.requires_grad_(True)
        for hook in getattr(trainer, "_hooks", []):
            if isinstance(hook, FreezeTrunkHook):
                hook.switched = True  # a resumed online stage must not be frozen again
        trainer.optimizer = self.make_optimizer(self.params)
        trainer.scheduler = self.make_scheduler(trainer.optimizer) if self.make_scheduler else None
        trainer.replay_buffer = self.buffer
        trainer.stage = "online"
        if self.collector is None:
            self.collector = self.make_collector()
        self.switched = True

    def _collect(self, trainer, index: int) -> None:
        trajs, stats = self.collector.collect(index)
        evicted = self.buffer.extend(trajs)
        entry = {"step": int(trainer.step), "collection": int(index), **stats,
                 "buffer_trajectories": self.buffer.num_trajectories, "evicted": int(evicted)}
        self.history.append(entry)
        if self.logger is not None:
            for k in ("return", "length", "env_steps", "dropped_fraction", "buffer_trajectories"):
                self.logger.log_scalar(f"online/{k}", float(entry[k]), step=trainer.step)
            self.logger.log_scalar("online/total_env_steps", float(self.env_steps), step=trainer.step)

    def on_load(self, trainer) -> None:
        if trainer.step >= self.at_step and trainer.stage == "online":
            self._switch(trainer)

    def close(self) -> None:
        if self.collector is not None:
            self.collector.close()
            self.collector = None

    def state_dict(self) -> dict:
        return {
            "switched": self.switched,
            "history": [dict(h) for h in self.history],
            "buffer": self.buffer.state_dict() if self.switched else None,
        }

    def load_state_dict(self, state: dict) -> None:
        self.history = [dict(h) for h in state.get("history", [])]
        if state.get("buffer") is not None:
            self.buffer.load_state_dict(state["buffer"])
        self.switched = False  # on_load re-applies the switch when needed


def online_drop_rate(cfg) -> float:
    """The online stage's drop rate (collecting env and buffer mask): ``cfg.online_drop_rate``,
    else the main-stage ``drop_rate`` for DeFog and 0 for a vanilla DT (ODT)."""
    from ..configs import METHODS

    if cfg.online_drop_rate is not None:
        return float(cfg.online_drop_rate)
    return float(METHODS.get(cfg.method).default_online_drop_rate(cfg))


class OnlineSetup:
    """What :func:`prepare_online_stage` checked and built: the exploration target, the seeded
    trajectory buffer and the factories of the collector and the hook."""

    def __init__(self, cfg, policy, loss, buffer, target: float, drop_rate: float, env_name: str, device):
        self.cfg, self.policy, self.loss, self.buffer = cfg, policy, loss, buffer
        self.target, self.drop_rate, self.env_name, self.device = target, drop_rate, env_name, device
        self._hook: Optional[OnlineStageHook] = None

    def make_collector(self) -> OnlineCollector:
        cfg = self.cfg
        seed = cfg.seed * 1_000_003 + 500_009
        env = make_online_env(self.env_name, target_return=self.target, drop_rate=self.drop_rate,
                              seed=seed, max_steps=cfg.eval_max_steps)
        return OnlineCollector(env, self.policy, context_len=cfg.context_len, trajectories=cfg.online_rollouts,
                               frames_per_batch=cfg.online_frames_per_batch, seed=seed, device=self.device)

    def hook(self, *, at_step: int, logger=None) -> OnlineStageHook:
        from .trainer import make_optimizer, warmup_schedule

        cfg = self.cfg
        lr = cfg.online_lr if cfg.online_lr is not None else cfg.lr
        self._hook = OnlineStageHook(
            self.loss, self.buffer, self.make_collector, at_step=at_step,
            updates_per_rollout=cfg.online_updates_per_rollout,
            make_optimizer=lambda params: make_optimizer(self.loss, lr=lr, weight_decay=cfg.weight_decay, params=params),
            make_scheduler=lambda opt: warmup_schedule(opt, cfg.warmup_steps),
            logger=logger,
        )
        return self._hook

    def summary(self) -> dict:
        hook = self._hook
        history = hook.history if hook is not None else []
        return {
            "target_return": self.target,
            "drop_rate": self.drop_rate,
            "collections": len(history),
            "env_steps": int(sum(h["env_steps"] for h in history)),
            "returns": [h["return"] for h in history],
        }


def prepare_online_stage(cfg, data, stats, info, policy, loss, *, dist=None, device=None) -> OnlineSetup:
    """Check everything the online stage needs before any training step and build its buffer.

    Raises ``ValueError`` for an online env whose spaces are not the dataset's, a non-positive
    exploration target, an Atari or DDP run (not supported online).
    """
    from .._registry import family_for
    from ..data.trajectory_buffer import TrajectoryReplayBuffer, top_trajectories

    env_name = cfg.online_env or cfg.env
    for name in (cfg.env, env_name):
        family = family_for(name)
        if not family.supports_online:
            raise ValueError(f"the online stage is not supported for {family.name} envs (env {name!r})")
    if dist is not None and dist.enabled:
        raise ValueError("the online stage runs in one process (no DDP): drop torchrun or the online stage")
    target = online_target_return(data, cfg.online_target_scale, cfg.online_target_return)
    drop_rate = online_drop_rate(cfg)
    with torch.random.fork_rng():  # checking the env must not move the training RNG
        env = make_online_env(env_name, target_return=target, drop_rate=drop_rate, seed=0,
                              max_steps=cfg.eval_max_steps)
        try:
            check_env_spaces(env, stats, env_name, cfg.dataset_id)
        finally:
            env.close()
    buffer = TrajectoryReplayBuffer(
        cfg.online_buffer_size, context_len=cfg.context_len, batch_size=cfg.batch_size, drop_rate=drop_rate,
        update_interval=cfg.update_interval, length_weighted=True, seed=cfg.seed * 1_000_003 + 17,
        device=device,
    )
    buffer.extend(top_trajectories(data, cfg.online_buffer_size))
    return OnlineSetup(cfg, policy, loss, buffer, target, drop_rate, env_name, device)
