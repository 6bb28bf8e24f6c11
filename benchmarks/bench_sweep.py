"""Wall time of the drop-rate sweep (10 rates x 10 episodes, Hopper, small-preset DeFog model).

The evaluation of ``defog eval`` / ``evaluate_drop_rates``: 100 episodes of up to 1000 steps in
one batched env, the policy batched over all of them. Timed for each worker count (processes
stepping the MuJoCo envs), startup included (env construction, worker processes), in
alternating order over several repeats; the returns must be identical for every worker count.

    python benchmarks/bench_sweep.py [--workers 1 2] [--repeats 3] [--episodes 10] [--threads 2]
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch

from torchrl_defog.configs import get_preset
from torchrl_defog.data import DatasetStats
from torchrl_defog.eval import evaluate_drop_rates
from torchrl_defog.trainers.recipe import _inference_policy, build_policy


def small_policy(env="hopper", seed=0):
    """An (untrained) <env>-medium-small DeFog policy: the same compute as a trained one."""
    cfg = get_preset(f"{env}-medium-small")
    torch.manual_seed(seed)
    obs, act = {"hopper": (11, 3), "halfcheetah": (17, 6), "walker2d": (17, 6)}[env]
    stats = DatasetStats.from_dict({
        "obs_mean": [0.0] * obs, "obs_std": [1.0] * obs, "action_low": [-1.0] * act, "action_high": [1.0] * act,
        "obs_dim": obs, "act_dim": act, "max_episode_length": 1000, "num_episodes": 1, "num_transitions": 1000,
        "return_max": 0.0, "return_mean": 0.0, "return_min": 0.0, "return_std": 0.0,
    })
    _, policy = build_policy(cfg, stats)
    return cfg, _inference_policy(cfg, policy)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--env", default="hopper", help="hopper, halfcheetah, walker2d (untrained policy: any)")
    p.add_argument("--checkpoint", default=None,
                   help="a trained policy (e.g. runs/quickstart/defog/final.pt); default: an untrained "
                        "small-preset model, whose episodes end after a few dozen steps")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    if args.checkpoint:
        from torchrl_defog.trainers.recipe import load_agent

        agent = load_agent(args.checkpoint)
        cfg, policy = agent.cfg, agent.inference
    else:
        cfg, policy = small_policy(args.env)
    rates = [i / 10 for i in range(10)]
    times = {w: [] for w in args.workers}
    returns = {}
    for r in range(args.repeats):
        for w in (args.workers if r % 2 == 0 else args.workers[::-1]):
            t0 = time.perf_counter()
            sweep = evaluate_drop_rates(policy, args.env, drop_rates=rates, episodes=args.episodes, seed=0,
                                        target_return=cfg.target_return, max_steps=args.max_steps,
                                        progress=False, workers=w)
            times[w].append(time.perf_counter() - t0)
            returns.setdefault(w, [e["return"] for e in sweep.episodes])
    steps = sum(e["length"] for e in sweep.episodes)
    print(f"sweep: 10 rates x {args.episodes} episodes, {args.env}, {steps} env steps in all, "
          f"{args.repeats} repeats, {args.threads} torch threads, medians (startup included)")
    base = statistics.median(times[args.workers[0]])
    for w in args.workers:
        med = statistics.median(times[w])
        print(f"  workers={w}: {med:6.2f} s  ({base / med:.2f}x workers={args.workers[0]})  "
              f"all: {', '.join(f'{t:.2f}' for t in times[w])}")
    same = all(returns[w] == returns[args.workers[0]] for w in args.workers)
    print(f"  identical returns across worker counts: {same}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
