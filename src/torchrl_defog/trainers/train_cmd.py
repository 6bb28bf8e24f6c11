"""``defog train``: train DeFog (or a vanilla DT baseline) from a preset, with overrides."""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields

HELP = "train DeFog or a baseline from a preset (any config field overridable)"


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    """``--preset`` plus one ``--<field>`` flag per :class:`RunConfig` field and ``--set k=v``;
    each flag's help is its field's documentation and the default preset's value."""
    from ..configs import RunConfig, field_docs, get_preset

    default_preset = "hopper-medium-small"
    p.add_argument("--preset", default=default_preset,
                   help="preset name (`defog train --list-presets` prints them); the fields below override it")
    p.add_argument("--list-presets", action="store_true", help="print the preset names and exit")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field (repeatable; the same as --FIELD VALUE)")
    g = p.add_argument_group("config fields (override the preset)")
    defaults, docs = get_preset(default_preset), field_docs(RunConfig)
    for f in fields(RunConfig):
        if f.name == "preset":  # chosen by --preset above
            continue
        flag = f"--{f.name.replace('_', '-')}"
        value = getattr(defaults, f.name)
        shown = ",".join(str(x) for x in value) if isinstance(value, (list, tuple)) else value
        text = f"{docs.get(f.name, '')} Default: the preset's ({default_preset}: {shown})".replace("%", "%%")
        if isinstance(value, bool):  # `--compile` alone means true
            g.add_argument(flag, dest=f"cfg_{f.name}", default=None, metavar="V", nargs="?", const="true", help=text)
        else:
            g.add_argument(flag, dest=f"cfg_{f.name}", default=None, metavar="V", help=text)


def config_from_args(args: argparse.Namespace):
    from ..configs import RunConfig, get_preset, parse_override

    overrides = {}
    for f in fields(RunConfig):
        v = getattr(args, f"cfg_{f.name}", None)
        if v is not None:
            overrides[f.name] = parse_override(RunConfig, f.name, v)
    for item in args.set:
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        overrides[k.strip()] = parse_override(RunConfig, k.strip(), v)
    return get_preset(args.preset, **overrides)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_arguments(p)
    p.add_argument("--out", required=False, default=None,
                   help="run directory (required, default: none): checkpoint.pt, main.pt, final.pt, config.json, logs/")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--download", action="store_true",
                   help="fetch the dataset (--dataset, a Minari hub id such as mujoco/hopper/medium-v0) from "
                        "the Minari server into --dataset-root first, unless it is there")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def fetch_dataset(cfg) -> None:
    """``--download``: make sure ``cfg``'s dataset is under its root, fetching it from the Minari
    server when it is not (:func:`~torchrl_defog.data.minari.download_dataset`: one line and no
    retries when offline). A command-line flag, not a :class:`RunConfig` field (the run does not
    depend on how its dataset arrived); refused under ``torchrun`` (every rank would fetch it):
    download first, then launch."""
    import os

    from ..data.minari import resolve_dataset_path

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ValueError("--download is refused under torchrun (every process would fetch the dataset): run "
                         "`defog train --download ...` once without torchrun, or `minari download ID`, then launch")
    resolve_dataset_path(cfg.dataset_id, root=cfg.dataset_root, download=True)


def run(args: argparse.Namespace) -> int:
    from ..configs import list_presets

    if args.list_presets:
        print("\n".join(list_presets()))
        return 0
    try:
        cfg = config_from_args(args)
    except ValueError as err:
        print(f"defog train: error: {err}", file=sys.stderr)
        return 2
    if args.out is None:
        print("defog train: error: --out is required", file=sys.stderr)
        return 2
    from ..data.minari import DownloadError
    from ..interrupt import exit_code
    from .recipe import train_run

    try:
        if args.download:
            fetch_dataset(cfg)
        out = train_run(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    except (ValueError, FileExistsError, FileNotFoundError, DownloadError) as err:
        print(f"defog train: error: {err}", file=sys.stderr)
        return 2
    if out.get("interrupted"):
        print(f"interrupted: checkpoint saved to {out['checkpoint']} (continue with --resume)")
        return exit_code()
    print(f"trained {cfg.method} on {cfg.dataset_id}: final model {out['final']}")
    if "online" in out:
        o = out["online"]
        print(f"online stage: {o['collections']} collections, {o['env_steps']} env steps at drop rate "
              f"{o['drop_rate']:g}, exploration return-to-go {o['target_return']:.0f}; offline model {out['offline']}")
    return 0
