"""DeFog on MuJoCo in one file: Algorithm 1 of the paper, top to bottom.

1. an offline dataset (the project's Hopper medium, regenerated from the bundled
   policy);
2. train-time frame dropping: a drop mask over the whole dataset, re-drawn every
   ``update_interval`` batches (``make_defog_buffer``);
3. a Decision Transformer with a drop-span embedding on the state and return-to-go
   tokens, trained with TorchRL's ``OnlineDTLoss`` (Gaussian head, as the paper);
4. freeze-trunk finetuning: only the drop-span embedding and the action head train, at a
   higher drop rate, with a mask interval five times shorter;
5. evaluation under random frame dropping at test rates 0.0 ... 0.9
   (``FrameDropTransform``).

The library's ``defog train`` / ``defog eval`` do the same with checkpoints, resume,
logging and DDP; this script keeps only the algorithm.

Run: ``python examples/defog_mujoco.py`` (under 2 minutes on 2 CPU cores), or ``python
examples/defog_mujoco.py --steps 50 --finetune-steps 10 --eval-episodes 1`` to try it.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass

import torch
from torchrl.objectives import OnlineDTLoss

from torchrl_defog import (BernoulliDrop, OnlineDeFogActor, freeze_trunk,
                           make_defog_buffer)
from torchrl_defog.data import DatasetStats, load_dataset
from torchrl_defog.datasets import collect_dataset, dataset_id_for
from torchrl_defog.eval import evaluate_drop_rates
from torchrl_defog.modules import DeFogInferenceWrapper, make_defog_policy


@dataclass
class Args:
    env: str = "hopper"
    """MuJoCo task (hopper, halfcheetah, walker2d)."""
    data_root: str = "runs/example_data"
    """Where the Minari dataset is written / read."""
    seed: int = 0
    """Seeds the drop masks, the model init and the evaluation drops."""
    hidden: int = 64
    """Embedding size of the transformer (the paper: 512)."""
    n_layer: int = 2
    """Transformer blocks (the paper: 4)."""
    context_len: int = 20
    """K, steps of context."""
    batch_size: int = 32
    """Windows per batch (the paper: 256)."""
    lr: float = 1e-3
    """AdamW learning rate (the paper: 1e-4 with a 512-wide model)."""
    weight_decay: float = 1e-3
    warmup_steps: int = 300
    """Linear learning-rate warm-up, then constant."""
    grad_clip: float = 0.25
    steps: int = 3000
    """Main-stage gradient steps."""
    drop_rate: float = 0.5
    """Main-stage train-time drop rate (Hopper medium in the paper's table)."""
    update_interval: int = 100
    """Re-draw the dataset's drop mask every this many batches."""
    finetune_steps: int = 600
    """Freeze-trunk steps (one fifth of the main stage)."""
    finetune_drop_rate: float = 0.8
    target_return: float = 4000.0
    """Return-to-go the agent is conditioned on at evaluation."""
    eval_rates: str = "0,0.2,0.4,0.6,0.8,0.9"
    eval_episodes: int = 5


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    for f in dataclasses.fields(Args):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default),
                       default=f.default)
    return Args(**vars(p.parse_args(argv)))


def train_steps(loss_module, rb, optimizer, scheduler, n_steps, grad_clip, stage):
    params = [p for g in optimizer.param_groups for p in g["params"]]
    t0 = time.perf_counter()
    for step in range(1, n_steps + 1):
        # [B, K] windows, dropped frames read at the last kept index
        batch = rb.sample()
        losses = loss_module(batch)
        loss = (losses["loss_log_likelihood"] + losses["loss_entropy"]
                + losses["loss_alpha"])
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, grad_clip)  # after backward
        optimizer.step()
        scheduler.step()
        if step % 500 == 0 or step == n_steps:
            nll = losses["loss_log_likelihood"].item()
            print(f"[{stage}] step {step}/{n_steps}  nll {nll:.3f}  "
                  f"{step / (time.perf_counter() - t0):.1f} steps/s")


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)

    # 1. data
    dataset_id = dataset_id_for(args.env, "medium")
    try:
        collect_dataset(args.env, "medium", out=args.data_root, progress=False)
    except FileExistsError:
        pass  # already there
    data = load_dataset(dataset_id, root=args.data_root)
    stats = DatasetStats.from_dataset(data)

    # 2. train-time frame dropping over the whole dataset
    rb = make_defog_buffer(data, context_len=args.context_len,
                           batch_size=args.batch_size,
                           drop_rate=args.drop_rate,
                           update_interval=args.update_interval, seed=args.seed)

    # 3. the drop-span Decision Transformer and TorchRL's ODT loss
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
    warmup = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: min((s + 1) / args.warmup_steps, 1.0))
    train_steps(loss_module, rb, optimizer, warmup, args.steps, args.grad_clip, "main")

    # 4. freeze-trunk finetuning at a higher drop rate, mask re-drawn 5x as often
    trainable = freeze_trunk(policy, train=("drop_span",
                                            "action_head")) + [loss_module.log_alpha]
    rb.sampler.set_process(BernoulliDrop(args.finetune_drop_rate))
    rb.sampler.set_update_interval(max(args.update_interval // 5, 1))
    optimizer = torch.optim.AdamW(trainable, lr=args.lr, weight_decay=args.weight_decay)
    constant = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: 1.0)
    train_steps(loss_module, rb, optimizer, constant, args.finetune_steps,
                args.grad_clip, "finetune")

    # 5. return versus test drop rate, all rates and episodes in one batched env
    agent = DeFogInferenceWrapper(policy, inference_context=args.context_len)
    rates = [float(r) for r in args.eval_rates.split(",")]
    sweep = evaluate_drop_rates(agent, args.env, drop_rates=rates,
                                episodes=args.eval_episodes,
                                seed=args.seed + 1000, target_return=args.target_return,
                                agent="DeFog")
    for row in sweep.summary():
        print(f"drop {row['drop_rate']:.1f}: return {row['return_mean']:8.1f} "
              f"± {row['return_sem']:6.1f}"
              f"  (normalised {row['normalized_mean']:.1f})")
    return {"sweep": sweep, "policy": policy}


if __name__ == "__main__":
    main()
