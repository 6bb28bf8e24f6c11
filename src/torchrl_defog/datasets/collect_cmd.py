"""``defog collect``: write a D4RL-like Minari dataset from the shipped behaviour policies."""
from __future__ import annotations

import argparse
import sys

from .registry import ATARI_ENVS, ATARI_LEVELS, ENVS, LEVELS

HELP = ("generate a D4RL-like Minari dataset from the shipped behaviour policies (MuJoCo: expert / medium / "
        "medium-replay / random; Atari: expert / medium / mixed)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default="hopper", choices=sorted(ENVS) + sorted(ATARI_ENVS), help="environment")
    p.add_argument(
        "--level", default="medium", choices=list(dict.fromkeys(LEVELS + ATARI_LEVELS)),
        help="MuJoCo: expert / medium / medium-replay / random; Atari: expert / medium / mixed",
    )
    size = p.add_mutually_exclusive_group()
    size.add_argument("--episodes", type=int, default=None, help="number of episodes (default: the level's size)")
    size.add_argument(
        "--steps", type=int, default=None,
        help="number of transitions (exact; the last episode is cut). Default: the level's size",
    )
    size.add_argument("--tiny", action="store_true", help="a few hundred steps (tests, demos)")
    p.add_argument("--seed", type=int, default=0, help="seed of the policy's noise and the env resets")
    p.add_argument(
        "--out", default=None,
        help="root directory of the Minari datasets (default: $MINARI_DATASETS_PATH, "
        "else ~/.minari/datasets)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _collect_atari(args: argparse.Namespace):
    from .atari import collect_atari_dataset

    if args.steps is not None:
        raise ValueError("Atari datasets are sized by --episodes, not --steps")
    return collect_atari_dataset(
        args.env, args.level, episodes=2 if args.tiny else args.episodes, seed=args.seed,
        out=args.out, overwrite=args.overwrite, progress=not args.no_progress,
        **({"max_episode_steps": 150} if args.tiny else {}),
    )


def run(args: argparse.Namespace) -> int:
    from .generate import collect_dataset

    try:
        if args.env in ATARI_ENVS:
            r = _collect_atari(args)
        else:
            r = collect_dataset(
                args.env, args.level, episodes=args.episodes, steps=args.steps, seed=args.seed,
                out=args.out, size="tiny" if args.tiny else "default", overwrite=args.overwrite,
                progress=not args.no_progress,
            )
    except (ValueError, FileExistsError, FileNotFoundError) as err:
        print(f"defog collect: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # Ctrl-C / SIGTERM: the partial dataset was removed on the way out
        from ..interrupt import exit_code

        print("interrupted: no dataset written (a partial one is never left); rerun the same command to collect it")
        return exit_code(err)
    print(
        f"wrote {r.dataset_id} to {r.path}\n"
        f"  {r.episodes} episodes, {r.transitions} transitions in {r.seconds:.1f} s\n"
        f"  mean return {r.mean_return:.1f}, normalised score {r.normalized_score:.1f}"
    )
    return 0
