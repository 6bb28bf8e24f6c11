"""Does an ensemble predict lost frames better than one network? The check behind
``DynamicsConfig.ensemble_size``'s default.

For each setting: the predictor of ``benchmarks/predicted.py`` (its recipe ``DYNAMICS``, one
network) against the same recipe with ``--members`` networks (``defog dynamics --ensemble-size``),
on the open-loop error of the held-out episodes and on the returns of DT and DeFog with the lost
frames predicted (the same checkpoints, test conditions and episode seeds as the predicted-frame
tree). The single model's numbers are read from that tree; the ensemble is trained once into
``--out`` (its ``dynamics.json`` is kept in git), its sweeps written beside it.

    python benchmarks/predicted_ensemble.py [--settings hopper-medium walker2d-medium] [--members 5]
        [--out results/base/predicted_ensemble] [--tree results/base/predicted] [--grid results/base]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import predicted as P  # noqa: E402  (the predicted-frame driver: recipe, agents, test conditions)
import results as grid  # noqa: E402

SWEPT = ("DT + predictor", "DeFog + predictor")


def train_ensemble(setting: str, members: int, out: Path, data_root: Path) -> Path:
    from torchrl_defog.data import load_dataset
    from torchrl_defog.datasets import dataset_id_for
    from torchrl_defog.io import atomic_write_text
    from torchrl_defog.trainers.dynamics import DynamicsConfig, train_dynamics

    sd = out / setting / f"ensemble{members}"
    if (sd / "dynamics.pt").exists():
        return sd / "dynamics.pt"
    env, level = setting.split("-", 1)
    cfg = DynamicsConfig(**{**P.DYNAMICS, "ensemble_size": members}, seed=0)
    model, report = train_dynamics(load_dataset(dataset_id_for(env, level), root=data_root), cfg, progress=False,
                                   checkpoint=sd / "dynamics_checkpoint.pt")
    sd.mkdir(parents=True, exist_ok=True)
    atomic_write_text(sd / "dynamics.json", json.dumps(report, indent=1))
    model.save(sd / "dynamics.pt", report=report)
    return sd / "dynamics.pt"


def main(argv=None) -> int:
    import torch

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--settings", nargs="+", default=["hopper-medium", "walker2d-medium"], help="settings")
    p.add_argument("--members", type=int, default=5, help="networks in the ensemble")
    p.add_argument("--out", default="results/base/predicted_ensemble", help="where the ensembles and sweeps go")
    p.add_argument("--tree", default=str(P.TREE), help="the predicted-frame tree (the single model's numbers)")
    p.add_argument("--grid", default="results/base", help="the grid whose checkpoints are swept")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out, tree, grid_out = Path(args.out), Path(args.tree), Path(args.grid)
    rows = []
    for setting in args.settings:
        path = train_ensemble(setting, args.members, out, grid_out / "data")
        sd = out / setting / f"ensemble{args.members}"
        for name in SWEPT:
            run, _, fill = P.AGENTS[name]
            checkpoint = grid.run_dir(grid_out, setting, 0, run) / "final.pt"
            if not checkpoint.exists():  # not remade: a checkpoint trained again on another CPU would not
                continue                 # be the one the single model's sweep used
            P.sweep_agent(setting, 0, name, checkpoint, fill, path, sd, 10, 1000)
        single = json.loads((tree / setting / "seed0" / "dyn" / "dynamics.json").read_text())
        ens = json.loads((sd / "dynamics.json").read_text())
        rows.append((setting, single, ens, sd))
    print(f"| setting | predictor | CPU s | open-loop k=1 / 5 / 10 / 20 | "
          + " | ".join(f"{a}: mean 0-0.9, drop 0.8" for a in SWEPT) + " |")
    print("|---|---|---|---|" + "---|" * len(SWEPT))
    from torchrl_defog.eval import DropRateSweep

    for setting, single, ens, sd in rows:
        for label, rep, sweeps in (("1 network", single, tree / setting / "seed0" / "sweeps"),
                                   (f"{args.members} networks", ens, sd / "sweeps")):
            ol = " / ".join(f"{rep['open_loop']['model'][k - 1]:.4f}" for k in (1, 5, 10, 20))
            cells = []
            for a in SWEPT:
                if not (sd / "sweeps" / f"{grid.sweep_stem(a)}.json").exists():
                    cells.append("n/a (its checkpoint is not on this machine)")
                    continue
                summ = {r["condition"]: r["normalized_mean"]
                        for r in DropRateSweep.from_json(sweeps / f"{grid.sweep_stem(a)}.json").summary()}
                bern = [summ[f"{r:g}"] for r in P.BERNOULLI]
                cells.append(f"{sum(bern) / len(bern):.1f}, {summ['0.8']:.1f}")
            print(f"| {setting} | {label} | {rep['cpu_s']:.0f} | {ol} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
