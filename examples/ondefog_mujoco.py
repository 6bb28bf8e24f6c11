"""Online DeFog on MuJoCo in one file: offline DeFog, then ODT-style finetuning.

1. an offline dataset (the project's Hopper medium-replay: much low-reward data);
2. offline DeFog: train-time frame dropping over the dataset (``make_defog_buffer``),
   the drop-span Decision Transformer, TorchRL's ``OnlineDTLoss`` (Gaussian policy,
   entropy target);
3. the online stage (the Online Decision Transformer, Zheng et al. 2022, with DeFog's
   dropping): a replay of whole trajectories seeded with the best offline ones
   (``TrajectoryReplayBuffer``); repeatedly, a TorchRL ``Collector`` rolls out the
   current policy, sampling its actions and conditioned on an exploration return-to-go
   (twice the best offline return), in the env with ``FrameDropTransform`` at the
   training drop rate; the trajectory enters the buffer with its return-to-go relabelled
   in hindsight from the true rewards; then gradient steps on windows dropped at
   training time as offline;
4. evaluation: return versus test drop rate, before and after the online stage.

``defog train --online-steps N`` does the same with checkpoints, exact resume and
logging (``--method dt`` for the ODT baseline without dropping); this script keeps only
the algorithm.

Run: ``python examples/ondefog_mujoco.py`` (about 10 minutes on 2 CPU cores), or
``python examples/ondefog_mujoco.py --steps 50 --online-iters 2 --updates-per-iter 5
--eval-episodes 1 --max-steps 50``.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass

import torch
from torchrl.objectives import OnlineDTLoss

from torchrl_defog import OnlineDeFogActor, make_defog_buffer
from torchrl_defog.data import DatasetStats, load_dataset
from torchrl_defog.data.trajectory_buffer import (TrajectoryReplayBuffer,
                                                  top_trajectories)
from torchrl_defog.datasets import collect_dataset, dataset_id_for
from torchrl_defog.eval import evaluate_drop_rates
from torchrl_defog.modules import DeFogInferenceWrapper, make_defog_policy
from torchrl_defog.trainers.online import (OnlineCollector, make_online_env,
                                           online_target_return)


@dataclass
class Args:
    env: str = "hopper"
    """MuJoCo task (hopper, halfcheetah, walker2d)."""
    level: str = "medium-replay"
    """Dataset level; medium-replay caps offline learning (much low-reward data)."""
    data_root: str = "runs/example_data"
    seed: int = 0
    hidden: int = 64
    n_layer: int = 2
    context_len: int = 20
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-3
    grad_clip: float = 0.25
    steps: int = 3000
    """Offline gradient steps (no freeze-trunk stage here, for brevity)."""
    drop_rate: float = 0.8
    """Train-time drop rate, offline and online (the collecting env drops frames at it
    too)."""
    update_interval: int = 100
    online_iters: int = 20
    """Online iterations: one collected trajectory, then ``updates_per_iter`` gradient
    steps."""
    updates_per_iter: int = 100
    """Gradient steps per online iteration (ODT: 300)."""
    buffer_size: int = 1000
    """Trajectories in the online replay (ODT: 1000)."""
    target_scale: float = 2.0
    """Exploration return-to-go = this x the best offline return (ODT: 2x the expert
    return)."""
    target_return: float = 4000.0
    """Return-to-go the agent is conditioned on at evaluation."""
    max_steps: int = 1000
    eval_rates: str = "0,0.4,0.8,0.9"
    eval_episodes: int = 5


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    for f in dataclasses.fields(Args):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default),
                       default=f.default)
    return Args(**vars(p.parse_args(argv)))


def train_steps(loss_module, rb, optimizer, n_steps, grad_clip):
    params = [p for g in optimizer.param_groups for p in g["params"]]
    for _ in range(n_steps):
        # [B, K] windows, dropped frames read at the last kept index
        losses = loss_module(rb.sample())
        loss = (losses["loss_log_likelihood"] + losses["loss_entropy"]
                + losses["loss_alpha"])
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, grad_clip)  # after backward
        optimizer.step()
    return losses["loss_log_likelihood"].item()


def sweep(policy, args, label):
    rates = [float(r) for r in args.eval_rates.split(",")]
    agent = DeFogInferenceWrapper(policy, inference_context=args.context_len)
    s = evaluate_drop_rates(agent, args.env, drop_rates=rates,
                            episodes=args.eval_episodes,
                            seed=args.seed + 1000,
                            target_return=args.target_return, max_steps=args.max_steps,
                            agent=label,
                            progress=False)
    scores = [f"drop {r['drop_rate']:.1f} -> {r['normalized_mean']:.1f}"
              for r in s.summary()]
    print(label + ": " + "  ".join(scores))
    return s


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)

    # 1. data
    try:
        collect_dataset(args.env, args.level, out=args.data_root, progress=False)
    except FileExistsError:
        pass
    data = load_dataset(dataset_id_for(args.env, args.level), root=args.data_root)
    stats = DatasetStats.from_dataset(data)

    # 2. offline DeFog
    cfg = OnlineDeFogActor.default_config()
    cfg.n_embd, cfg.n_layer = args.hidden, args.n_layer
    cfg.n_head, cfg.n_inner = 1, 4 * args.hidden
    net = OnlineDeFogActor(stats.obs_dim, stats.act_dim, cfg, max_drop_span=64,
                           obs_loc=stats.obs_mean, obs_scale=stats.obs_std,
                           rtg_scale=1000.0)
    policy = make_defog_policy(net)
    loss_module = OnlineDTLoss(policy, alpha_init=0.1,
                               target_entropy=-float(stats.act_dim))
    optimizer = torch.optim.AdamW(loss_module.parameters(), lr=args.lr,
                                  weight_decay=args.weight_decay)
    rb = make_defog_buffer(data, context_len=args.context_len,
                           batch_size=args.batch_size,
                           drop_rate=args.drop_rate,
                           update_interval=args.update_interval, seed=args.seed)
    t0 = time.perf_counter()
    train_steps(loss_module, rb, optimizer, args.steps, args.grad_clip)
    print(f"offline: {args.steps} steps in {time.perf_counter() - t0:.0f} s")
    before = sweep(policy, args, "offline DeFog")

    # 3. the online stage: whole-trajectory replay, exploration target, hindsight
    # relabelling
    online_rb = TrajectoryReplayBuffer(args.buffer_size, context_len=args.context_len,
                                       batch_size=args.batch_size,
                                       drop_rate=args.drop_rate,
                                       update_interval=args.update_interval,
                                       seed=args.seed + 1)
    # best offline trajectories, worst first out
    online_rb.extend(top_trajectories(data, args.buffer_size))
    target = online_target_return(data, args.target_scale)
    env = make_online_env(args.env, target_return=target, drop_rate=args.drop_rate,
                          seed=args.seed + 2,
                          max_steps=args.max_steps)
    collector = OnlineCollector(env, policy, context_len=args.context_len,
                                seed=args.seed + 3)
    t0, env_steps = time.perf_counter(), 0
    for it in range(args.online_iters):
        trajs, info = collector.collect(it)  # sampled actions, dropout off, lossy env
        online_rb.extend(trajs)  # return-to-go relabelled from the true rewards
        env_steps += info["env_steps"]
        nll = train_steps(loss_module, online_rb, optimizer, args.updates_per_iter,
                          args.grad_clip)
        print(f"[online {it + 1}/{args.online_iters}] return {info['return']:7.1f}  "
              f"length {info['length']:5.0f}  dropped {info['dropped_fraction']:.2f}  "
              f"nll {nll:.3f}  (target {target:.0f})")
    collector.close()
    updates = args.online_iters * args.updates_per_iter
    print(f"online: {env_steps} env steps, {updates} updates "
          f"in {time.perf_counter() - t0:.0f} s")

    # 4. return versus test drop rate after the online stage
    after = sweep(policy, args, "online DeFog")
    return {"before": before, "after": after, "policy": policy, "env_steps": env_steps}


if __name__ == "__main__":
    main()
