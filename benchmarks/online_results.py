"""Online finetuning under frame dropping: offline DeFog vs ODT vs online-finetuned DeFog (OnDeFog).

Per (setting, seed), two training runs in the same harness (``train_run``), same offline budget:

- ``defog``: DeFog's offline stages (``<env>-<level>-small``: main + freeze-trunk), then
  ``--online-steps`` online: ``offline.pt`` is *offline DeFog*, ``final.pt`` *OnDeFog*;
- ``dt``: a vanilla DT for as many offline steps (main + finetune of the DeFog run), then the
  same online stage without any dropping: ``offline.pt`` is *DT*, ``final.pt`` *ODT*.

Each agent is swept over test drop rates 0.0-0.9 with ``evaluate_drop_rates`` (deterministic
actions). Every piece is resumable: a run with a checkpoint and no ``final.pt`` continues with
``resume=True``; a sweep already written is read back. Results: ``<out>/summary.json`` and a
markdown table on stdout.

    nice -n 10 python benchmarks/online_results.py --settings hopper:medium-replay --seeds 0 \\
        --dataset-root DATA --out outputs/online
    python benchmarks/online_results.py --report outputs/online/summary.json   # across seeds
    python benchmarks/online_results.py --plot docs/online.png outputs/online/summary.json ...
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

AGENTS = (("DeFog (offline)", "defog", "offline.pt"), ("OnDeFog", "defog", "final.pt"),
          ("DT (offline)", "dt", "offline.pt"), ("ODT", "dt", "final.pt"))
RATES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def run_config(env, level, method, seed, args):
    from torchrl_defog.configs import get_preset

    base = get_preset(f"{env}-{level}-small")
    kw = dict(
        seed=seed, dataset_root=args.dataset_root, logger="csv", num_threads=1, checkpoint_every=250,
        online_steps=args.online_steps, online_updates_per_rollout=args.updates_per_rollout,
        online_target_scale=args.target_scale,
    )
    if args.online_lr is not None:
        kw.update(online_lr=args.online_lr)
    if args.offline_steps is not None:
        kw.update(steps=args.offline_steps, finetune_steps=args.offline_steps // 5)
    if method == "dt":  # the same offline gradient budget as DeFog's two stages
        steps = kw.get("steps", base.steps) + kw.get("finetune_steps", base.finetune_steps)
        kw.update(method="dt", steps=steps)
    return base.replace(**kw)


def train(cfg, out_dir: Path) -> float:
    from torchrl_defog.trainers.recipe import train_run

    if (out_dir / "final.pt").exists():
        return 0.0
    t0 = time.perf_counter()
    train_run(cfg, out_dir, resume=(out_dir / "config.json").exists(), progress=False)
    return time.perf_counter() - t0


def sweep(path: Path, name: str, cfg, episodes: int, out: Path):
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.eval.sweep import DropRateSweep
    from torchrl_defog.trainers.recipe import load_agent

    if out.exists():
        return DropRateSweep.from_json(out)
    agent = load_agent(path, name=name)
    s = evaluate_drop_rates(agent.inference, cfg.env, drop_rates=RATES, episodes=episodes,
                            seed=cfg.seed + 10_000, target_return=cfg.target_return, agent=name,
                            progress=False, workers=1)
    s.to_json(out)
    return s


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--settings", nargs="+", default=["hopper:medium-replay"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--dataset-root", required=True)
    p.add_argument("--out", default="outputs/online")
    p.add_argument("--online-steps", type=int, default=2000)
    p.add_argument("--updates-per-rollout", type=int, default=100)
    p.add_argument("--target-scale", type=float, default=2.0)
    p.add_argument("--online-lr", type=float, default=None, help="learning rate of the online stage (config online_lr)")
    p.add_argument("--offline-steps", type=int, default=None, help="main-stage steps (finetune: one fifth)")
    p.add_argument("--episodes", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    for setting in args.settings:
        env, level = setting.split(":")
        for seed in args.seeds:
            key = f"{env}-{level}/seed{seed}"
            entry = summary.setdefault(key, {"train_s": {}, "online": {}, "agents": {}})
            cfgs = {}
            for method in ("defog", "dt"):
                cfg = run_config(env, level, method, seed, args)
                cfgs[method] = cfg
                run_dir = out / env / level / f"seed{seed}" / method
                dt = train(cfg, run_dir)
                if dt:
                    entry["train_s"][method] = dt
                from torchrl_defog.trainers import load_checkpoint

                ck = load_checkpoint(run_dir / "checkpoint.pt")
                hook = next(h for h in ck["trainer"]["hooks"] if isinstance(h, dict) and "buffer" in h)
                hist = hook["history"]
                entry["online"][method] = {
                    "collections": len(hist), "env_steps": int(sum(h["env_steps"] for h in hist)),
                    "updates": cfg.online_steps, "offline_updates": ck["trainer"]["step"] - cfg.online_steps,
                    "first_returns": [round(h["return"], 1) for h in hist[:3]],
                    "last_returns": [round(h["return"], 1) for h in hist[-3:]],
                }
                (out / "summary.json").write_text(json.dumps(summary, indent=2))
            for name, method, fname in AGENTS:
                run_dir = out / env / level / f"seed{seed}" / method
                t0 = time.perf_counter()
                s = sweep(run_dir / fname, name, cfgs[method], args.episodes, run_dir / f"sweep_{fname[:-3]}.json")
                entry["agents"][name] = {str(r["drop_rate"]): round(r["normalized_mean"], 1) for r in s.summary()}
                entry.setdefault("eval_s", {})[name] = time.perf_counter() - t0
                (out / "summary.json").write_text(json.dumps(summary, indent=2))
            print(f"## {key}")
            print("| agent | " + " | ".join(f"{r:g}" for r in RATES) + " |")
            print("|---|" + "---|" * len(RATES))
            for name, row in entry["agents"].items():
                print(f"| {name} | " + " | ".join(f"{row[str(r)]:.1f}" for r in RATES) + " |")
            print(json.dumps(entry["online"], indent=1))


def report(summary_path) -> str:
    """Mean ± standard error over seeds of every (setting, agent, test drop rate) in a summary."""
    import math

    summary = json.loads(Path(summary_path).read_text())
    by_setting = {}
    for key, entry in summary.items():
        setting = key.split("/seed")[0]
        for name, row in entry.get("agents", {}).items():
            for rate, value in row.items():
                by_setting.setdefault(setting, {}).setdefault(name, {}).setdefault(rate, []).append(value)
    lines = []
    for setting, agents in by_setting.items():
        seeds = max(len(v) for row in agents.values() for v in row.values())
        lines += [f"## {setting} ({seeds} seeds; mean ± s.e. of the D4RL-normalised return)",
                  "| agent | " + " | ".join(f"{r:g}" for r in RATES) + " |", "|---|" + "---|" * len(RATES)]
        for name, row in agents.items():
            cells = []
            for r in RATES:
                v = row.get(str(float(r)), row.get(str(r), []))
                if not v:
                    cells.append("-")
                    continue
                m = sum(v) / len(v)
                se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v)) if len(v) > 1 else 0.0
                cells.append(f"{m:.1f} ± {se:.1f}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(summary_paths, path) -> Path:
    """One panel per setting, one curve per agent (mean ± s.e. over seeds)."""
    import math

    from torchrl_defog.eval import plot_drop_curves

    values = {}
    for summary_path in summary_paths:
        for key, entry in json.loads(Path(summary_path).read_text()).items():
            setting = key.split("/seed")[0]
            for name, row in entry.get("agents", {}).items():
                for rate, v in row.items():
                    values.setdefault((setting, name, float(rate)), []).append(v)
    rows = []
    for (setting, name, rate), v in values.items():
        m = sum(v) / len(v)
        se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v)) if len(v) > 1 else 0.0
        rows.append({"env": setting, "agent": name, "drop_rate": rate, "normalized_mean": m, "normalized_sem": se})
    return plot_drop_curves(rows, path, normalized=True)


if __name__ == "__main__":
    import sys

    if len(sys.argv) >= 3 and sys.argv[1] == "--report":
        for summary_path in sys.argv[2:]:
            print(report(summary_path))
    elif len(sys.argv) >= 4 and sys.argv[1] == "--plot":
        print(plot(sys.argv[3:], sys.argv[2]))
    else:
        main()
