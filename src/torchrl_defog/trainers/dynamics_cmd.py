"""``defog dynamics``: train the dynamics model that predicts lost frames, report its open-loop error."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

HELP = "train a dynamics model on a dataset (the predictor of lost frames) and report its k-step error"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..configs.docs import field_docs
    from ..configs.dynamics import DynamicsConfig

    docs = field_docs(DynamicsConfig)

    p.add_argument("--env", default="hopper", help="environment short name (hopper, walker2d, halfcheetah)")
    p.add_argument("--level", default="medium", help="dataset level (expert, medium, medium-replay, ...)")
    p.add_argument("--dataset", default=None,
                   help="a Minari dataset id or path (default: defog/<env>/<level>-v0)")
    p.add_argument("--dataset-root", default=None, help="where dataset ids are looked up (default: Minari's, $MINARI_DATASETS_PATH)")
    p.add_argument("--out", required=True, help="directory for dynamics.pt (weights-only) and dynamics.json")
    p.add_argument("--device", default="cpu", help="torch device to train on")
    p.add_argument("--num-threads", type=int, default=1, help="torch threads (0: torch's default, every core)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("model and training")
    for f in fields(DynamicsConfig):
        flag = f"--{f.name.replace('_', '-')}"
        if f.type in (bool, "bool"):
            g.add_argument(flag, dest=f"dyn_{f.name}", action="store_true", help=docs[f.name])
        else:
            kind = {"int": int, "float": float}[f.type if isinstance(f.type, str) else f.type.__name__]
            g.add_argument(flag, dest=f"dyn_{f.name}", type=kind, default=f.default, metavar=f.name.upper(),
                          help=docs[f.name])


def run(args: argparse.Namespace) -> int:
    import torch

    from ..data import load_dataset
    from ..datasets import dataset_id_for
    from .dynamics import DynamicsConfig, train_dynamics

    if args.num_threads > 0:
        torch.set_num_threads(args.num_threads)
    cfg = DynamicsConfig(**{f.name: getattr(args, f"dyn_{f.name}") for f in fields(DynamicsConfig)})
    dataset = args.dataset or dataset_id_for(args.env, args.level)
    data = load_dataset(dataset, root=args.dataset_root)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stage = out / "dynamics_checkpoint.pt"
    if stage.exists() and not args.resume:
        print(f"defog dynamics: error: {stage} holds an interrupted run: continue it with --resume, or remove it",
              file=sys.stderr)
        return 2
    try:
        model, report = train_dynamics(data, cfg, progress=not args.no_progress, device=args.device,
                                       checkpoint=stage)
    except KeyboardInterrupt:
        print(f"defog dynamics: interrupted; saved {stage}; continue with the same command and --resume",
              file=sys.stderr)
        raise
    report["dataset"] = str(dataset)
    model.save(out / "dynamics.pt", report=report)
    from ..io import atomic_write_text

    atomic_write_text(out / "dynamics.json", json.dumps(report, indent=1))
    ol = report["open_loop"]
    print(f"dynamics model for {dataset}: {report['train_transitions']} training transitions, "
          f"{report['cpu_s']:.0f} CPU s; open-loop error on held-out episodes (MSE in dataset std units):")
    print("  k      model     hold")
    for k in sorted({1, 2, 5, 10, len(ol["k"])} & set(ol["k"])):
        print(f"  {k:<4} {ol['model'][k - 1]:8.4f} {ol['hold'][k - 1]:8.4f}")
    print(f"wrote {out / 'dynamics.pt'} and {out / 'dynamics.json'}")
    return 0
