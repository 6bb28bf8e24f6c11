"""``defog`` command line: one subcommand per module.

Each entry of ``SUBCOMMANDS`` names a module that defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; heavy imports belong inside ``run`` so that
``defog --help`` stays fast. Adding a subcommand is one line here.
"""
from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS: dict[str, str] = {
    "ars": "torchrl_defog.datasets.ars_cmd",
    "collect": "torchrl_defog.datasets.collect_cmd",
    "train": "torchrl_defog.trainers.train_cmd",
    "dynamics": "torchrl_defog.trainers.dynamics_cmd",
    "eval": "torchrl_defog.eval.eval_cmd",
    "plot": "torchrl_defog.eval.plot_cmd",
    "render": "torchrl_defog.eval.render_cmd",
    "convert": "torchrl_defog.convert",
    "quickstart": "torchrl_defog.quickstart",
    "export": "torchrl_defog.deploy.export_cmd",
    "remote": "torchrl_defog.deploy.remote_cmd",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="defog", description="DeFog (Decision Transformer under Random Frame Dropping)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .errors import InputError, LockedError

    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (InputError, LockedError) as err:  # a bad checkpoint / dataset, a busy run: one line
        print(f"defog {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
