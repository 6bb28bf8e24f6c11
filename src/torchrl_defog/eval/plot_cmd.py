"""``defog plot``: plot sweep JSON files (several seeds are averaged per agent)."""
from __future__ import annotations

import argparse
import sys

HELP = "plot return versus drop rate from sweep JSON files (seeds averaged per agent)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sweeps", nargs="+", help="JSON files written by `defog eval`")
    p.add_argument("--out", default="drop_curve.png", help="PNG file to write")
    p.add_argument("--normalized", action="store_true", help="plot D4RL-normalised scores")
    p.add_argument("--title", default=None, help="plot title (default: none)")


def run(args: argparse.Namespace) -> int:
    from .plot import aggregate_seeds, plot_drop_curves
    from .sweep import DropRateSweep

    try:
        rows = [r for path in args.sweeps for r in DropRateSweep.from_json(path).summary()]
        png = plot_drop_curves(aggregate_seeds(rows), args.out, normalized=args.normalized, title=args.title)
    except (ValueError, FileNotFoundError) as err:
        print(f"defog plot: error: {err}", file=sys.stderr)
        return 2
    print(f"plot: {png}")
    return 0
