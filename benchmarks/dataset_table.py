"""The dataset table: every env and level at its default size, from the shipped behaviour policies.

For each (env, level) the dataset is generated from scratch into a temporary Minari root (or
``--out``), timed, loaded back with ``load_dataset`` and summarised: transitions, episodes, mean
return, D4RL-normalised score, and for medium the share of the expert's mean return (D4RL's
medium is about 1/3 to 1/2 of expert). Run it on a quiet machine: the wall times are the point.

    python benchmarks/dataset_table.py                       # 3 envs x 4 levels, ~5 min
    python benchmarks/dataset_table.py --envs hopper --levels expert medium --markdown table.md
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from torchrl_defog.data.minari import load_dataset
from torchrl_defog.datasets import collect_dataset
from torchrl_defog.datasets.registry import ENVS, LEVELS, normalized_score

MAX_EPISODE_STEPS = 1000  # the three envs' time limit

# the acceptance targets (normalised expert score)
EXPERT_TARGET = {"hopper": 70.0, "walker2d": 70.0, "halfcheetah": 40.0}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["hopper", "halfcheetah", "walker2d"],
                   choices=sorted(ENVS))
    p.add_argument("--levels", nargs="+", default=list(LEVELS), choices=list(LEVELS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="Minari root (default: a temp dir)")
    p.add_argument("--markdown", type=Path, default=None, help="also write the table here")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    a = p.parse_args(argv)

    tmp = None
    root = a.out
    if root is None:
        tmp = tempfile.TemporaryDirectory(prefix="defog-datasets-")
        root = Path(tmp.name)
    rows = []
    try:
        for env in a.envs:
            expert_return = None
            for level in a.levels:
                t0 = time.perf_counter()
                r = collect_dataset(env, level, seed=a.seed, out=root, overwrite=True)
                seconds = time.perf_counter() - t0
                td = load_dataset(r.path)
                # recompute the score from what was written, not from the generator's summary:
                # per-episode returns, leaving out an episode cut short by the size limit
                ep = td["episode"].reshape(-1)
                ids, lengths = ep.unique_consecutive(return_counts=True)
                returns = torch.zeros(len(ids), dtype=torch.float64).index_add_(
                    0, torch.repeat_interleave(torch.arange(len(ids)), lengths),
                    td["next", "reward"].reshape(-1).double())
                last = lengths.cumsum(0) - 1
                term = td["next", "terminated"].reshape(-1)[last]
                complete = term | (lengths >= MAX_EPISODE_STEPS)
                n_eps = len(ids)
                mean_return = float(returns[complete].mean() if complete.any() else returns.mean())
                assert td.numel() == r.transitions and n_eps == r.episodes
                assert abs(mean_return - r.mean_return) <= 1e-3 * max(1.0, abs(mean_return))
                if level == "expert":
                    expert_return = mean_return
                share = (mean_return / expert_return
                         if level == "medium" and expert_return else None)
                rows.append(dict(env=env, level=level, transitions=td.numel(), episodes=n_eps,
                                 mean_return=mean_return,
                                 normalized=normalized_score(env, mean_return),
                                 share_of_expert=share, seconds=seconds))
                print(f"{env:12s} {level:14s} {td.numel():8d} transitions {n_eps:5d} episodes  "
                      f"return {mean_return:8.1f}  normalised {rows[-1]['normalized']:6.1f}  "
                      f"{seconds:6.1f}s", flush=True)
    finally:
        if tmp is not None:
            tmp.cleanup()

    lines = ["| env | level | transitions | episodes | mean return | normalised | wall time |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        norm = f"{r['normalized']:.1f}"
        if r["level"] == "expert" and r["env"] in EXPERT_TARGET:
            ok = r["normalized"] >= EXPERT_TARGET[r["env"]]
            norm += f" ({'meets' if ok else 'MISSES'} >= {EXPERT_TARGET[r['env']]:.0f})"
        if r["share_of_expert"] is not None:
            norm += f" ({r['share_of_expert']:.2f} of expert)"
        lines.append(f"| {r['env']} | {r['level']} | {r['transitions']} | {r['episodes']} | "
                     f"{r['mean_return']:.1f} | {norm} | {r['seconds']:.0f} s |")
    table = "\n".join(lines)
    print("\n" + table)
    if a.markdown:
        a.markdown.write_text(table + "\n")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
