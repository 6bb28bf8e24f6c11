"""``defog convert``: rewrite a checkpoint as a current, code-free one.

Checkpoints hold tensors and plain data and load with ``torch.load(weights_only=True)``; a file
that holds pickled Python objects (a checkpoint of an older torchrl_defog, with numpy arrays or
config objects) is refused everywhere. ``defog convert OLD NEW --trust`` unpickles it (running any
code it carries: only for files you made yourself), turns numpy arrays into tensors and numpy
scalars into numbers, and writes ``NEW`` in the current format. Files that already load safely
need no ``--trust``.
"""
from __future__ import annotations

import argparse
import sys

HELP = "rewrite an old checkpoint as a safe one (tensors and plain data; --trust to unpickle it)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="the checkpoint to convert")
    p.add_argument("dest", help="where to write the converted checkpoint")
    p.add_argument("--trust", action="store_true",
                   help="unpickle SOURCE without restriction; this runs any code it carries: only for your own files")


def run(args: argparse.Namespace) -> int:
    from .errors import CheckpointError
    from .trainers.checkpoint import CHECKPOINT_VERSION, convert_checkpoint

    try:
        info = convert_checkpoint(args.source, args.dest, trust=args.trust)
    except (CheckpointError, FileNotFoundError, TypeError) as err:
        print(f"defog convert: error: {err}", file=sys.stderr)
        return 2
    how = "unpickled with --trust" if info["unsafe"] else "read safely"
    print(f"wrote {args.dest} (checkpoint format {CHECKPOINT_VERSION}; {args.source} was format "
          f"{info['source_version']}, {how})")
    return 0
