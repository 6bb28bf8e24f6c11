"""``defog ars``: train an ARS behaviour policy and write ``datasets/policies/<env>.npz``.

``defog ars --env walker2d`` retrains a shipped policy exactly (the presets in ``ARS_PRESETS``
are the shipped runs); ``--checkpoint F --resume`` continues an interrupted run bit-identically.
Ctrl-C or SIGTERM stops after the last complete iteration and still writes the file.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from .ars_config import CLI_FLAGS
from .registry import ENVS

HELP = "train an ARS behaviour policy and write datasets/policies/<env>.npz"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", required=True, choices=sorted(ENVS), help="MuJoCo env whose policy is trained (required)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search directions and the env resets")
    for flag, typ in CLI_FLAGS.items():
        p.add_argument("--" + flag.replace("_", "-"), type=typ, default=None,
                       help="default: the env's preset (ARS_PRESETS)")
    p.add_argument("--max-seconds", type=float, default=None, help="wall-clock cap in seconds (default: none)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="write the training state here (atomically) every few iterations (default: no checkpoint)")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint if it exists")
    p.add_argument("--out", type=Path, default=None, help="policy file to write (default: the package's policies/<env>.npz)")
    p.add_argument("--reselect-only", action="store_true",
                   help="no training: only re-pick the medium policy of an existing file, among "
                        "its stored checkpoints (those before its current medium)")


def run(a: argparse.Namespace) -> int:
    import signal
    from dataclasses import asdict

    from .ars import (ARS_PRESETS, ARSConfig, reproduce_command, reselect_medium, save_policies,
                      select_policies, train_ars)

    out = a.out or Path(__file__).parent / "policies" / f"{a.env}.npz"
    if a.reselect_only:
        reselect_medium(out)
        return 0
    if a.resume and a.checkpoint is None:
        raise SystemExit("defog ars: --resume needs --checkpoint")
    cfg = ARSConfig(**{**asdict(ARS_PRESETS[a.env]), "seed": a.seed})
    for flag in CLI_FLAGS:
        if getattr(a, flag) is not None:
            setattr(cfg, flag, getattr(a, flag))
    cfg.max_seconds = a.max_seconds
    signal.signal(signal.SIGTERM, _interrupt)
    record = train_ars(cfg, checkpoint=a.checkpoint, resume=a.resume)
    sel = select_policies(record)
    completed = len(record["history"]["timesteps"])
    save_policies(record, sel, out, reproduce_command(cfg, completed))
    print(f"wrote {out}")
    return 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> None:
    """``python -m torchrl_defog.datasets.ars ...``: the same as ``defog ars ...``."""
    p = argparse.ArgumentParser(prog="python -m torchrl_defog.datasets.ars", description=HELP)
    add_arguments(p)
    run(p.parse_args(argv))


if __name__ == "__main__":
    main()
