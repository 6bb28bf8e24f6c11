"""Breakout return versus test drop rate for DeFog and DT, CPU-sized (one torch thread).

Collects the Breakout expert dataset if missing (``defog collect``), trains DeFog (linear
0 -> 0.8 train-time drop rate, then freeze-trunk at 0.8) and a vanilla DT with the
``breakout-expert-small`` preset through the ordinary recipe, evaluates both over the test drop
rates and writes ``<out>/breakout_curve.json`` and ``.png``.

Usage::

    python benchmarks/atari_curve.py --out docs/atari            # ~15 min of one CPU core
    python benchmarks/atari_curve.py --quick --out /tmp/atari    # a smoke run (~1 min)
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tensordict.nn import set_interaction_type


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/atari")
    p.add_argument("--data", default="/tmp/defog_atari_data", help="Minari datasets root")
    p.add_argument("--work", default="/tmp/defog_atari_runs", help="checkpoints")
    p.add_argument("--episodes", type=int, default=12, help="dataset episodes")
    p.add_argument("--steps", type=int, default=None, help="main-stage steps (preset: 800)")
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--rates", default="0,0.2,0.4,0.6,0.8,0.9")
    p.add_argument("--quick", action="store_true", help="tiny run: smoke test only")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--agents", default=None,
                   help="evaluate these checkpoints instead of training: defog=PATH,dt=PATH")
    p.add_argument("--argmax", action="store_true", help="argmax actions (default: sampled)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    from torchrl_defog.configs import get_preset
    from torchrl_defog.datasets.atari import collect_atari_dataset
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.eval.plot import plot_drop_curves
    from torchrl_defog.trainers.recipe import load_agent, train_run

    root = Path(args.data)
    if not (root / "defog/breakout/expert-v0").exists():
        r = collect_atari_dataset("breakout", "expert", episodes=2 if args.quick else args.episodes,
                                  out=root, max_episode_steps=200 if args.quick else 2000)
        print(f"collected {r.dataset_id}: {r.episodes} episodes, {r.transitions} steps, mean {r.mean_return:.1f}")
    over = dict(dataset_root=str(root), seed=args.seed, logger="none", num_threads=1)
    if args.quick:
        over.update(steps=20, finetune_steps=5, warmup_steps=5, update_interval=5, eval_max_steps=100)
    elif args.steps is not None:
        over.update(steps=args.steps, finetune_steps=args.steps // 4)
    rates = [float(x) for x in args.rates.split(",")]
    rows, timings = [], {}
    given = dict(kv.split("=", 1) for kv in args.agents.split(",")) if args.agents else {}
    for method in ("defog", "dt"):
        cfg = get_preset("breakout-expert-small", method=method, **over)
        if method in given:
            final = Path(given[method])
        else:
            run_dir = Path(args.work) / f"{method}-s{args.seed}-{int(time.time())}"
            t0 = time.perf_counter()
            final = train_run(cfg, run_dir, progress=False)["final"]
            timings[f"{method}_train_s"] = time.perf_counter() - t0
        agent = load_agent(final, name=method.upper() if method == "dt" else "DeFog")
        t0 = time.perf_counter()
        with set_interaction_type("mode" if args.argmax else "random"):
            sweep = evaluate_drop_rates(
                agent.inference, "breakout", drop_rates=rates,
                episodes=1 if args.quick else args.eval_episodes, seed=args.seed + 10_000,
                target_return=cfg.target_return, max_steps=cfg.eval_max_steps, agent=agent.name,
                progress=False,
            )
        timings[f"{method}_eval_s"] = time.perf_counter() - t0
        rows += sweep.summary()
        for r in sweep.summary():
            print(f"{agent.name:6s} drop {r['drop_rate']:.1f}: return {r['return_mean']:6.1f} "
                  f"+- {r['return_sem']:.1f} (len {r['length_mean']:.0f})", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_d = get_preset("breakout-expert-small", **over).to_dict()
    (out / "breakout_curve.json").write_text(json.dumps(
        {"config": cfg_d, "timings_s": timings, "summary": rows, "quick": args.quick,
         "actions": "argmax" if args.argmax else "sampled", "checkpoints": given}, indent=2))
    plot_drop_curves(rows, out / "breakout_curve.png", title="Breakout (CPU-sized run)")
    print(json.dumps(timings))


if __name__ == "__main__":
    main()
