"""Reproduce RESULTS.md: return versus test drop rate for DeFog, DeFog without finetuning and DT.

For every env and seed: regenerate the medium dataset from the bundled behaviour policy, train
DeFog (main + freeze-trunk) and a vanilla DT with the ``<env>-medium-small`` preset, evaluate the
three agents at test drop rates 0.0 ... 0.9, then aggregate over seeds, plot and check the
paper's claims. Every finished piece is reused on a re-run (training resumes from its
checkpoint), so the script can be interrupted and restarted.

    python benchmarks/results.py --envs hopper walker2d halfcheetah --seeds 0 1 2 --workers 2

Each worker process uses one torch thread (two small-model workers on two cores beat one
two-thread worker).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

AGENTS = ("DeFog", "DeFog (no finetune)", "DT")


def _job(env: str, seed: int, out: str, episodes: int, steps, finetune_steps, rates, max_steps) -> str:
    """Train the two runs of (env, seed) and sweep the three agents; returns a log line."""
    import torch

    torch.set_num_threads(1)
    from torchrl_defog.configs import get_preset
    from torchrl_defog.datasets import collect_dataset, dataset_id_for
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent, train_run

    t0 = time.perf_counter()
    out = Path(out)
    data_root = out / "data"
    if not (data_root / dataset_id_for(env, "medium")).exists():
        try:
            collect_dataset(env, "medium", seed=0, out=data_root, progress=False)
        except FileExistsError:
            pass  # another worker made it meanwhile
    overrides = dict(seed=seed, dataset_root=str(data_root), logger="csv", num_threads=1)
    if steps:
        overrides["steps"] = steps
    if finetune_steps is not None:
        overrides["finetune_steps"] = finetune_steps
    base = get_preset(f"{env}-medium-small", **overrides)
    ckpts = {}
    for method in ("defog", "dt"):
        run_dir = out / "runs" / env / f"seed{seed}" / method
        if not (run_dir / "final.pt").exists():
            train_run(base.replace(method=method), run_dir,
                      resume=(run_dir / "checkpoint.pt").exists(), progress=False)
        ckpts[method] = run_dir
    specs = {"DeFog": ckpts["defog"] / "final.pt", "DeFog (no finetune)": ckpts["defog"] / "main.pt",
             "DT": ckpts["dt"] / "final.pt"}
    for name, path in specs.items():
        js = out / "sweeps" / env / f"seed{seed}" / f"{name.replace(' ', '_').replace('(', '').replace(')', '')}.json"
        if js.exists():
            continue
        agent = load_agent(path, name=name)
        sweep = evaluate_drop_rates(agent.inference, env, drop_rates=rates, episodes=episodes,
                                    seed=1000 + seed, target_return=base.target_return,
                                    max_steps=max_steps, agent=name, progress=False)
        sweep.to_json(js)
    return f"{env} seed {seed}: done in {time.perf_counter() - t0:.0f} s"


def _claims(rows, env):
    by = {(r["agent"], round(r["drop_rate"], 3)): r for r in rows if r["env"] == env}

    def m(agent, rate):
        return by[(agent, rate)]["return_mean"]

    out = []
    d0, t0 = m("DeFog", 0.0), m("DT", 0.0)
    ok1 = d0 >= 0.9 * t0
    out.append(("1. DeFog at 0.0 within 10% of DT at 0.0 (or above)",
                ok1, f"DeFog {d0:.0f} vs DT {t0:.0f} ({100 * (d0 - t0) / max(abs(t0), 1e-9):+.1f}%)"))
    d8, t8 = m("DeFog", 0.8), m("DT", 0.8)
    ok2 = d8 >= 0.7 * d0 and t8 <= 0.4 * t0
    out.append(("2. DeFog keeps >= 70% of its 0.0 score at 0.8; DT keeps <= 40%",
                ok2, f"DeFog {100 * d8 / d0:.0f}% ({d8:.0f}/{d0:.0f}), DT {100 * t8 / t0:.0f}% ({t8:.0f}/{t0:.0f})"))
    rates = sorted({k[1] for k in by})
    diffs = [m("DeFog", r) - m("DeFog (no finetune)", r) for r in rates]
    high = [m("DeFog", r) - m("DeFog (no finetune)", r) for r in rates if r >= 0.7]
    mean_all = sum(diffs) / len(diffs)
    mean_high = sum(high) / max(len(high), 1)
    noft0 = m("DeFog (no finetune)", 0.0)
    ok3 = mean_all >= -0.05 * max(abs(noft0), 1.0) and mean_high > 0
    out.append(("3. finetuning does not hurt (mean over rates) and helps at drop >= 0.7",
                ok3, f"mean gain {mean_all:+.0f}, mean gain at >= 0.7 {mean_high:+.0f}"))
    return out


def write_report(out: Path, envs, seeds, episodes, command: str, seconds: float) -> Path:
    from torchrl_defog.eval import DropRateSweep, aggregate_seeds, plot_drop_curves

    rows = []
    for env in envs:
        for seed in seeds:
            for js in sorted((out / "sweeps" / env / f"seed{seed}").glob("*.json")):
                rows += DropRateSweep.from_json(js).summary()
    agg = aggregate_seeds(rows)
    png = plot_drop_curves(agg, out / "results.png", normalized=True)
    lines = [
        "# Results: return versus test drop rate (MuJoCo, `small` preset)",
        "",
        f"Produced by `{command}` ({seconds / 60:.0f} min on 2 CPU cores).",
        f"Datasets: the project's own medium datasets (`defog collect --env <env> --level medium`),",
        f"seeds {list(seeds)}, {episodes} evaluation episodes per drop rate and seed, D4RL-normalised",
        "score (mean over seeds, ± standard error across seeds).",
        "",
        f"![return versus drop rate]({png.name})",
        "",
    ]
    for env in envs:
        env_rows = [r for r in agg if r["env"] == env]
        if not env_rows:
            continue
        rates = sorted({r["drop_rate"] for r in env_rows})
        lines += [f"## {env}-medium", "", "| agent | " + " | ".join(f"{r:g}" for r in rates) + " |",
                  "|---|" + "---|" * len(rates)]
        for agent in AGENTS:
            cells = []
            for rate in rates:
                rr = [r for r in env_rows if r["agent"] == agent and r["drop_rate"] == rate]
                cells.append(f"{rr[0]['normalized_mean']:.1f} ± {rr[0]['normalized_sem']:.1f}" if rr else "-")
            lines.append(f"| {agent} | " + " | ".join(cells) + " |")
        lines += ["", "Claims of the paper (raw returns, mean over seeds):", ""]
        for claim, ok, detail in _claims(env_rows, env):
            lines.append(f"- **{'PASS' if ok else 'FAIL'}** {claim}: {detail}")
        lines.append("")
    path = out / "RESULTS.md"
    path.write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps(agg, indent=2))
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "halfcheetah"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--steps", type=int, default=None, help="override main-stage steps")
    p.add_argument("--finetune-steps", type=int, default=None)
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--rates", default="0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="outputs/results")
    p.add_argument("--report-only", action="store_true")
    args = p.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    out = Path(args.out)
    t0 = time.perf_counter()
    if not args.report_only:
        jobs = [(env, seed) for seed in args.seeds for env in args.envs]
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            futs = [pool.submit(_job, env, seed, str(out), args.episodes, args.steps, args.finetune_steps,
                                rates, args.max_steps) for env, seed in jobs]
            for (env, seed), f in zip(jobs, futs):
                try:
                    print(f.result(), flush=True)
                except Exception as err:  # report and go on with the other jobs
                    print(f"{env} seed {seed}: FAILED: {type(err).__name__}: {err}", flush=True)
    command = "python benchmarks/results.py " + " ".join(argv if argv is not None else sys.argv[1:])
    path = write_report(out, args.envs, args.seeds, args.episodes, command.strip(), time.perf_counter() - t0)
    print(path.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
