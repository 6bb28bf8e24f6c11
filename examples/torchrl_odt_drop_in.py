"""DeFog in TorchRL's Online Decision Transformer script, online phase on its Trainer.

TorchRL's sota ``decision_transformer/online_dt.py`` (with its ``utils.py``) pretrains
an ODT offline: the dt.py env pipeline (``RewardScaling -> TargetReturn ->
TensorDictPrimer(action) -> DoubleToFloat -> ObservationNorm -> UnsqueezeTransform(->
*_cat) -> CatFrames``), an ``OnlineDTActor`` behind a
``ProbabilisticActor(TanhNormal)``, ``OnlineDTLoss`` with
``action_target="action_cat"``, a transformer optimiser and a temperature optimiser
stepped by hand, the LR warm-up, and ``DecisionTransformerInferenceWrapper`` for
evaluation. This script keeps that layout, top to bottom, swaps in DeFog, and adds the
online phase the sota script leaves out, built from TorchRL's pieces: a ``Collector`` in
the frame-dropping pipeline, ``Trainer`` with ``ReplayBufferTrainer`` and
``UpdateWeights``, and the package's ``EvalHook`` / ``LogHook`` / ``CheckpointHook``.
Every line that differs from online_dt.py for DeFog is marked ``# DEFOG:``:

1. the env: ``FrameDropTransform`` right after ``TargetReturn`` (before the ``*_cat``
   copies) and ``drop_span`` stacked with the other ``*_cat`` entries; the collecting
   env copies the true frame before it (``RenameTransform(create_copy=True)``), so the
   online buffer stores what the robot saw, not what the link delivered;
2. the offline buffer: the dataset with train-time frame dropping
   (``make_defog_buffer``), renamed to ``*_cat`` (``drop_span`` too), reward scaling and
   observation normalisation as transforms;
3. the actor: ``OnlineDeFogActor(normalize=False)`` behind ``make_defog_policy`` with
   the stacked key names and ``drop_span_cat`` (an input without spans is refused, not
   silently span-free);
4. the online buffer: ``TrajectoryReplayBuffer`` (whole trajectories, hindsight
   returns-to-go, the same train-time dropping), seeded with the best offline
   trajectories, TorchRL's ``transform=``; it stores true frames and raw rewards: the
   collector's rewards are ``RewardScaling``'d, so a ``batch_process`` op puts them back
   in the dataset's units before ``ReplayBufferTrainer`` extends the buffer (the buffer
   refuses a batch on another scale);
5. evaluation: the return per test drop rate, each episode in its own env.

Run it (about a minute on 2 CPU cores at the default tiny size; the dataset is
regenerated from the bundled Hopper policy)::

    python examples/torchrl_odt_drop_in.py --drop-rate 0.8
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Tuple

import torch
from torchrl.collectors import Collector
from torchrl.envs import (
    CatFrames,
    Compose,
    DoubleToFloat,
    GymEnv,
    ObservationNorm,
    RenameTransform,
    RewardScaling,
    TargetReturn,
    TensorDictPrimer,
    TransformedEnv,
    UnsqueezeTransform,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.tensordict_module import DecisionTransformerInferenceWrapper
from torchrl.objectives import OnlineDTLoss
from torchrl.record.loggers.csv import CSVLogger
from torchrl.trainers import (DefaultOptimizationStepper, ReplayBufferTrainer, Trainer,
                              UpdateWeights)

# DEFOG: the dataset with frame dropping
from torchrl_defog.data import load_dataset, make_defog_buffer
# DEFOG
from torchrl_defog.data.trajectory_buffer import (TrajectoryReplayBuffer,
                                                  top_trajectories)
from torchrl_defog.envs import FrameDropTransform  # DEFOG
from torchrl_defog.modules import OnlineDeFogActor, make_defog_policy  # DEFOG
# DEFOG: the package's hooks
from torchrl_defog.trainers import CheckpointHook, EvalHook, LogHook

# DEFOG: the collecting env's copy of the undropped frame
TRUE_OBSERVATION = "true_observation"


@dataclass
class Config:
    """odt_config.yaml's fields that matter here (names as there), plus DeFog's."""

    env_name: str = "Hopper-v5"
    # DEFOG: the project's D4RL-like dataset (no hub here)
    dataset: str = "defog/hopper/medium-v0"
    dataset_root: str = "runs/torchrl_odt_drop_in/data"
    dataset_steps: int = 3000
    seed: int = 0
    reward_scaling: float = 0.001
    eval_target_return: float = 3600.0
    collect_target_return: float = 7200.0
    stacked_frames: int = 20  # online_dt.py's context (CatFrames N, inference_context)
    batch_size: int = 32
    # online_dt.py: 1e-4 with Lamb over ~10k steps; Adam at this tiny budget
    lr: float = 1e-3
    weight_decay: float = 5e-4
    warmup_steps: int = 30
    pretrain_gradient_steps: int = 300
    clip_grad: float = 0.25
    alpha_init: float = 0.1
    target_entropy: float = -3.0  # -action_dim (online_dt.py: "auto")
    n_embd: int = 64
    n_layer: int = 2
    n_head: int = 1
    dropout: float = 0.1
    device: str = "cpu"
    drop_rate: float = 0.5  # DEFOG: train-time (and collection-time) frame dropping
    # DEFOG: re-draw the dataset's drop mask every this many batches
    update_interval: int = 100
    max_drop_span: int = 64  # DEFOG: size of the drop-span embedding table
    online_frames: int = 400  # the online phase: env steps collected in all
    frames_per_batch: int = 200  # env steps per collection
    max_frames_per_traj: int = 200
    optim_steps_per_batch: int = 10  # gradient steps per collection
    online_capacity: int = 100  # trajectories kept online (ODT: 1000)
    # the best offline trajectories the online buffer starts from
    online_seed_trajectories: int = 20
    # online gradient steps between the periodic evaluations (0: none)
    eval_every: int = 10
    eval_drop_rates: Tuple[float, ...] = (0.0, 0.8)  # DEFOG: the test drop rates
    eval_episodes: int = 2
    eval_steps: int = 200
    out: str = "runs/torchrl_odt_drop_in"
    pretrain_log_interval: int = 20


# ====================================================================
# Environment (online_dt.py's utils.make_transformed_env)
# ----------------------------------------------------------------------
def make_env(cfg: Config, obs_loc, obs_std, drop_rate: float, seed: int,
             train: bool = False):
    base = GymEnv(cfg.env_name, device="cpu")
    base.set_seed(seed)
    env = TransformedEnv(base)
    env.append_transform(RewardScaling(loc=0, scale=cfg.reward_scaling,
                                       in_keys=["reward"], standard_normal=False))
    target = cfg.collect_target_return if train else cfg.eval_target_return
    env.append_transform(TargetReturn(target * cfg.reward_scaling,
                                      out_keys=["return_to_go"], mode="reduce"))
    # DEFOG: the collector keeps the true frame (the robot's own log) for the online
    # buffer
    if train:
        env.append_transform(RenameTransform(["observation"], [TRUE_OBSERVATION],
                                             create_copy=True))
    # DEFOG: frames are lost here, after TargetReturn and before anything derives *_cat
    # copies: a dropped step repeats the last delivered observation and return-to-go,
    # drop_span counts the steps since it
    env.append_transform(FrameDropTransform(
        drop_rate=drop_rate, in_keys=["observation", "return_to_go"], seed=seed))
    env.append_transform(TensorDictPrimer(action=base.action_spec))
    env.append_transform(DoubleToFloat())
    env.append_transform(ObservationNorm(loc=obs_loc, scale=obs_std,
                                         in_keys="observation", standard_normal=True))
    env.append_transform(UnsqueezeTransform(
        -2,
        # DEFOG: + drop_span
        in_keys=["observation", "action", "return_to_go", "drop_span"],
        # DEFOG: + drop_span_cat
        out_keys=["observation_cat", "action_cat", "return_to_go_cat", "drop_span_cat"],
    ))
    env.append_transform(CatFrames(
        # DEFOG: + drop_span_cat
        in_keys=["observation_cat", "action_cat", "return_to_go_cat", "drop_span_cat"],
        N=cfg.stacked_frames, dim=-2, padding="constant",
    ))
    return env


# ====================================================================
# Replay buffers (online_dt.py's utils.make_offline_replay_buffer /
# make_online_replay_buffer)
# ----------------------------------------------------------------------
def buffer_transform(cfg: Config, obs_loc, obs_std):
    """The ``*_cat`` layout the model reads: the same for the offline and the online
    buffer."""
    return Compose(
        RenameTransform(
            # DEFOG: + drop_span
            in_keys=["action", "observation", "return_to_go", "drop_span"],
            out_keys=["action_cat", "observation_cat", "return_to_go_cat",
                      "drop_span_cat"],
        ),
        RewardScaling(loc=0, scale=cfg.reward_scaling, in_keys=["return_to_go_cat"],
                      standard_normal=False),
        ObservationNorm(loc=obs_loc, scale=obs_std, in_keys=["observation_cat"],
                        standard_normal=True),
    )


def make_offline_replay_buffer(cfg: Config):
    from torchrl_defog.datasets import generate_dataset

    root = Path(cfg.dataset_root)
    # DEFOG: regenerate the dataset from the bundled policy
    if not (root / cfg.dataset).exists():
        generate_dataset("hopper", "medium", steps=cfg.dataset_steps, out=root,
                         seed=cfg.seed)
    # flat TED TensorDict with return_to_go (undiscounted)
    data = load_dataset(cfg.dataset, root=str(root))
    obs_loc = data["observation"].mean(0).float()
    obs_std = data["observation"].std(0).float().clamp_min(1e-6)
    # DEFOG: the buffer drops frames over the whole dataset (first frame of each
    # trajectory kept)
    buffer = make_defog_buffer(data, context_len=cfg.stacked_frames,
                               batch_size=cfg.batch_size,
                               drop_rate=cfg.drop_rate,
                               update_interval=cfg.update_interval, seed=cfg.seed,
                               device=cfg.device)
    buffer.append_transform(buffer_transform(cfg, obs_loc, obs_std))
    return buffer, obs_loc, obs_std, data


def make_online_replay_buffer(cfg: Config, data, obs_loc, obs_std):
    # DEFOG: whole trajectories, the offline data's units, the same train-time dropping;
    # seeded with the best offline trajectories (ODT), which also records the reward
    # scale
    buffer = TrajectoryReplayBuffer(
        cfg.online_capacity, context_len=cfg.stacked_frames, batch_size=cfg.batch_size,
        drop_rate=cfg.drop_rate,
        update_interval=cfg.update_interval, seed=cfg.seed + 1,
        transform=buffer_transform(cfg, obs_loc, obs_std),
        true_observation_key=TRUE_OBSERVATION,
    )
    buffer.extend(top_trajectories(data, cfg.online_seed_trajectories))
    return buffer


# ====================================================================
# Model, loss, optimisers (online_dt.py's utils.make_odt_model / make_odt_loss /
# make_odt_optimizer)
# ----------------------------------------------------------------------
def make_odt_model(cfg: Config, state_dim: int, action_dim: int):
    transformer = OnlineDeFogActor.default_config()
    transformer.n_embd, transformer.n_layer = cfg.n_embd, cfg.n_layer
    transformer.n_head = cfg.n_head
    transformer.n_inner = 4 * cfg.n_embd
    transformer.resid_pdrop = transformer.attn_pdrop = cfg.dropout
    # DEFOG: the drop-span embedding on the state and return-to-go tokens;
    # normalize=False: the env and the buffers normalise (online_dt.py's pipeline), the
    # model does not normalise again
    net = OnlineDeFogActor(state_dim, action_dim, transformer,
                           max_drop_span=cfg.max_drop_span, normalize=False)
    for m in net.modules():  # GPT-2's embedding dropout follows cfg.dropout too
        if isinstance(m, torch.nn.Dropout):
            m.p = cfg.dropout
    policy = make_defog_policy(
        net,
        observation_key="observation_cat", action_key="action_cat",
        return_to_go_key="return_to_go_cat",
        drop_span_key="drop_span_cat",  # DEFOG
    )
    return net, policy


def make_odt_loss(cfg: Config, actor):
    loss = OnlineDTLoss(actor, alpha_init=cfg.alpha_init,
                        target_entropy=cfg.target_entropy)
    loss.set_keys(action_target="action_cat")
    return loss


def make_odt_optimizer(cfg: Config, loss_module):
    # online_dt.py's Lamb comes from a package outside TorchRL; Adam here
    params = loss_module.actor_network_params.flatten_keys().values()
    dt_optimizer = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay,
                                    eps=1.0e-8)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        dt_optimizer, lambda s: min((s + 1) / cfg.warmup_steps, 1))
    log_temp_optimizer = torch.optim.Adam([loss_module.log_alpha], lr=1e-4,
                                          betas=[0.9, 0.999])
    return dt_optimizer, log_temp_optimizer, scheduler


# ====================================================================
# Evaluation: one env per episode and test drop rate
# ----------------------------------------------------------------------
def evaluate(cfg: Config, inference_policy, obs_loc, obs_std) -> dict:
    out = {}
    for rate in cfg.eval_drop_rates:  # DEFOG: return versus test drop rate
        returns = []
        for ep in range(cfg.eval_episodes):
            env = make_env(cfg, obs_loc, obs_std, drop_rate=rate,
                           seed=cfg.seed + 10_000 + ep)
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                td = env.rollout(max_steps=cfg.eval_steps, policy=inference_policy,
                                 auto_cast_to_device=True)
            returns.append(float(td["next", "reward"].sum()) / cfg.reward_scaling)
            env.close()
        out[rate] = sum(returns) / len(returns)
    return out


class SpanProbe:
    """DEFOG: the largest drop span that reached the model, per phase (training,
    evaluation, collection): what a DeFog pipeline must deliver and a silent key mix-up
    would lose."""

    def __init__(self, net):
        self.phase, self.max_span = "pretrain", {}
        net.register_forward_pre_hook(self._seen, with_kwargs=True)

    def _seen(self, module, args, kwargs):
        span = kwargs.get("drop_span", args[3] if len(args) > 3 else None)
        seen = -1 if span is None else int(span.max())
        self.max_span[self.phase] = max(self.max_span.get(self.phase, -1), seen)


def main(cfg: Config) -> dict:
    device = torch.device(cfg.device)
    torch.manual_seed(cfg.seed)
    offline_buffer, obs_loc, obs_std, data = make_offline_replay_buffer(cfg)
    # model init and dropout, whether the dataset was just made or not
    torch.manual_seed(cfg.seed)
    net, actor = make_odt_model(cfg, data["observation"].shape[-1],
                                data["action"].shape[-1])
    probe = SpanProbe(net)  # DEFOG
    policy = actor.to(device)
    loss_module = make_odt_loss(cfg, policy)
    transformer_optim, temperature_optim, scheduler = make_odt_optimizer(cfg,
                                                                         loss_module)
    inference_policy = DecisionTransformerInferenceWrapper(
        policy=policy, inference_context=cfg.stacked_frames)
    inference_policy.set_tensor_keys(observation="observation_cat", action="action_cat",
                                     return_to_go="return_to_go_cat")
    # (DeFog's actor reads drop_span_cat itself and treats the slots this wrapper masks
    # as span 0)

    # ---- pretraining: online_dt.py's loop --------------------------------------------
    t0, losses = time.perf_counter(), []
    for i in range(cfg.pretrain_gradient_steps):
        data_batch = offline_buffer.sample()
        loss_vals = loss_module(data_batch.to(device))
        transformer_loss = loss_vals["loss_log_likelihood"] + loss_vals["loss_entropy"]
        temperature_loss = loss_vals["loss_alpha"]
        transformer_optim.zero_grad()
        transformer_loss.backward()
        # clipped after backward (online_dt.py clips before it: a no-op)
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.clip_grad)
        transformer_optim.step()
        temperature_optim.zero_grad()
        temperature_loss.backward()
        temperature_optim.step()
        scheduler.step()
        losses.append(float(transformer_loss.detach()))
        last = i == cfg.pretrain_gradient_steps - 1
        if cfg.pretrain_log_interval and (i % cfg.pretrain_log_interval == 0 or last):
            print(f"pretrain step {i:5d}  loss {losses[-1]:.4f}  "
                  f"({time.perf_counter() - t0:.1f} s)", flush=True)
    probe.phase = "evaluation"
    policy.eval()
    pretrained = evaluate(cfg, inference_policy, obs_loc, obs_std)
    policy.train()

    # ---- the online phase: TorchRL's Trainer, a Collector in the frame-dropping
    # pipeline ----------
    online_buffer = make_online_replay_buffer(cfg, data, obs_loc, obs_std)  # DEFOG
    collector = Collector(
        # DEFOG: drops
        make_env(cfg, obs_loc, obs_std, drop_rate=cfg.drop_rate, seed=cfg.seed + 1,
                 train=True),
        inference_policy, frames_per_batch=cfg.frames_per_batch,
        total_frames=cfg.online_frames,
        max_frames_per_traj=cfg.max_frames_per_traj,
        exploration_type=ExplorationType.RANDOM,
        # the env stacks the context itself (CatFrames)
        auto_register_policy_transforms=False,
    )
    # one optimiser with online_dt.py's two parameter groups: TorchRL's Trainer steps
    # one
    optimizer = torch.optim.Adam([
        {"params": list(loss_module.actor_network_params.flatten_keys().values()),
         "lr": cfg.lr,
         "weight_decay": cfg.weight_decay},
        {"params": [loss_module.log_alpha], "lr": 1e-4},
    ], eps=1.0e-8)
    out_dir = Path(cfg.out)
    logger = CSVLogger(exp_name="online", log_dir=str(out_dir / "logs"))
    trainer = Trainer(
        collector=collector, total_frames=cfg.online_frames, frame_skip=1,
        optim_steps_per_batch=cfg.optim_steps_per_batch, loss_module=loss_module,
        optimizer=optimizer,
        optimization_stepper=DefaultOptimizationStepper(), clip_grad_norm=True,
        clip_norm=cfg.clip_grad,
        progress_bar=False, logger=logger, log_interval=cfg.frames_per_batch,
    )

    # the collector's forward passes count as collection
    def collection_starts() -> None:
        probe.phase = "collection"

    def training_starts(batch):
        probe.phase = "training"
        return batch

    # DEFOG: the collector's rewards are RewardScaling'd
    def back_to_dataset_units(batch):
        batch.set(("next", "reward"), batch.get(("next",
                                                 "reward")) / cfg.reward_scaling)
        return batch

    # before the buffer's extend
    trainer.register_op("batch_process", back_to_dataset_units)
    ReplayBufferTrainer(online_buffer, batch_size=cfg.batch_size).register(trainer)
    trainer.register_op("pre_optim_steps", lambda: training_starts(None))
    trainer.register_op("post_steps", collection_starts)
    UpdateWeights(collector, update_weights_interval=1).register(trainer)

    # DEFOG: the package's EvalHook, at the highest test drop rate
    def periodic_eval(tr) -> dict:
        probe.phase, was = "evaluation", probe.phase
        small = Config(**{**vars(cfg), "eval_drop_rates": (max(cfg.eval_drop_rates),),
                          "eval_episodes": 1})
        out = {"return": evaluate(small, inference_policy, obs_loc,
                                  obs_std)[max(cfg.eval_drop_rates)]}
        probe.phase = was
        return out

    EvalHook(periodic_eval, cfg.eval_every, policy, logger).register(trainer)  # DEFOG
    # DEFOG: the average losses every eval_every steps
    LogHook(logger, cfg.eval_every).register(trainer)
    # DEFOG: written when it ends
    CheckpointHook(out_dir / "online_checkpoint.pt", 0).register(trainer)
    probe.phase = "collection"
    trainer.train()

    probe.phase = "evaluation"
    policy.eval()
    returns = evaluate(cfg, inference_policy, obs_loc, obs_std)
    for rate in cfg.eval_drop_rates:
        print(f"test drop rate {rate:.1f}: mean return {pretrained[rate]:.1f} "
              f"after pretraining, {returns[rate]:.1f} after the online phase "
              f"({cfg.eval_episodes} episodes)")
    return {"losses": losses, "pretrained": pretrained, "returns": returns,
            "spans": dict(probe.max_span),
            "online_buffer": online_buffer, "optim_steps": trainer._optim_count,
            "train_seconds": time.perf_counter() - t0}


def parse_args(argv=None) -> Config:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Config):
        default = getattr(Config(), f.name)
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, bool):
            p.add_argument(flag, action="store_true", default=default)
        elif isinstance(default, tuple):
            p.add_argument(flag, type=lambda s: tuple(float(x) for x in s.split(",")),
                           default=default)
        else:
            p.add_argument(flag, type=type(default), default=default)
    return Config(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    main(parse_args())
