"""The Hydra entry point: ``python -m torchrl_defog.hydra`` (``defog-hydra``).

One run::

    python -m torchrl_defog.hydra preset=tiny method=dt seed=2 optim.lr=1e-4

A grid (``-m``), on any Hydra launcher (``basic``: one run after the other in this process;
``submitit_local``: one process per run, ``hydra.sweeper.max_batch_size`` at once;
``submitit_slurm`` / ``defog_slurm``: a Slurm job array)::

    python -m torchrl_defog.hydra -m preset=tiny method=defog,dt seed=0,1 drop_sweep.enabled=true \\
        hydra/launcher=submitit_local hydra.sweeper.max_batch_size=2

Each run trains into Hydra's output directory (``hydra.run.dir``, or ``hydra.sweep.dir`` /
``hydra.sweep.subdir``; by default ``outputs/<preset>/<method>/seed<seed>[/<other overrides>]``)
the files ``defog train --out`` writes (``config.json`` is the same text for the same settings).
Running the same command again continues what is unfinished: a run whose ``final.pt`` is there is
skipped, a run with a checkpoint resumes from it (``resume=auto``), a drop-rate sweep file that
exists is kept. Errors (an unknown option or key, a field the method does not read) are one line.
"""
from __future__ import annotations

import difflib
import json
import logging
import sys
import time
from pathlib import Path
from typing import List, Optional, Sequence

from hydra.errors import CompactHydraException
from omegaconf import DictConfig, OmegaConf

__all__ = ["main", "task", "DeFogHydraError", "check_overrides", "check_run", "agents_of", "CONFIG_MODULE",
           "CONFIG_NAME"]

log = logging.getLogger(__name__)

CONFIG_MODULE = "torchrl_defog.hydra.conf"
CONFIG_NAME = "defog"
PROG = "defog-hydra"


class DeFogHydraError(CompactHydraException):
    """A run that cannot start or go on; Hydra prints its one-line message."""


# -- the task ---------------------------------------------------------------------------------------
def _unread_mode(cfg: DictConfig, multirun: bool) -> str:
    mode = cfg.unread_fields
    return ("reset" if multirun else "error") if mode == "auto" else mode


def agents_of(run_cfg, label: str):
    """``[(agent name, checkpoint file)]`` a finished run yields: ``final.pt`` as ``label``, and
    ``main.pt`` as ``"<label> (main)"`` when a freeze-trunk stage follows a main stage that
    trained (``Method.stages``).

    Examples:
        >>> from torchrl_defog.configs import get_preset
        >>> agents_of(get_preset("tiny"), "DeFog")
        [('DeFog', 'final.pt'), ('DeFog (main)', 'main.pt')]
        >>> dt, ft_only = get_preset("tiny", method="dt"), get_preset("tiny", steps=0)
        >>> agents_of(dt, "DT"), agents_of(ft_only, "ft")
        ([('DT', 'final.pt')], [('ft', 'final.pt')])
    """
    from ..trainers.algorithms import get_method

    offline = [s for s in get_method(run_cfg.method).stages(run_cfg) if s.offline]
    out = [(label, "final.pt")]
    if len(offline) > 1 and offline[0].snapshot == "main.pt" and run_cfg.steps > 0:
        out.append((f"{label} (main)", "main.pt"))
    return out


def _ensure_dataset(run_cfg, wait_s: float = 3600.0, poll_s: float = 5.0) -> None:
    """Collect the run's dataset when it is not under ``dataset_root`` (``collect_missing``); when
    another job is collecting it, wait for it (the finished dataset appears by one rename)."""
    from ..datasets import collect_dataset, dataset_id_for

    if run_cfg.dataset is not None or run_cfg.dataset_root is None:
        return
    target = Path(run_cfg.dataset_root) / dataset_id_for(run_cfg.env, run_cfg.level)
    if target.exists():
        return
    log.info("collect_missing: making dataset %s under %s from the bundled behaviour policy (it is not there)",
             dataset_id_for(run_cfg.env, run_cfg.level), run_cfg.dataset_root)
    try:
        collect_dataset(run_cfg.env, run_cfg.level, seed=0, out=run_cfg.dataset_root, progress=False)
    except FileExistsError:  # another job collects it (its lock), or has just finished
        deadline = time.monotonic() + wait_s
        while not target.exists():
            if time.monotonic() > deadline:
                raise
            time.sleep(poll_s)


def _drop_sweep(cfg: DictConfig, run_cfg, out_dir: Path) -> List[str]:
    """The missing ``sweeps/<agent>.json`` of the run (as ``defog eval`` writes them)."""
    from ..eval.eval_cmd import evaluate_checkpoints

    ds = cfg.drop_sweep
    label = ds.label or ds.labels.get(run_cfg.method, run_cfg.method)
    sweeps = out_dir / "sweeps"
    todo = [f"{name}={out_dir / fname}" for name, fname in agents_of(run_cfg, label)
            if not (sweeps / f"{name.replace('/', '_')}.json").exists()]
    if todo:
        rates = None if ds.drop_rates is None else [float(r) for r in ds.drop_rates]
        evaluate_checkpoints(todo, drop_rates=rates, episodes=int(ds.episodes), max_steps=int(ds.max_steps),
                             seed=int(ds.seed_offset) + run_cfg.seed, target_return=None, out=sweeps,
                             progress=False, workers=ds.workers)
    return [t.split("=", 1)[0] for t in todo]


def _diff(a, b) -> str:
    da, db = a.to_dict(), b.to_dict()
    return ", ".join(f"{k} ({da[k]!r} / {db[k]!r})" for k in sorted(da) if da[k] != db[k])


def task(cfg: DictConfig) -> dict:
    """One job: build the run's config, train (or resume, or skip) it in Hydra's output directory,
    then its drop-rate sweep when ``drop_sweep.enabled``; returns a summary dict."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from hydra.utils import instantiate

    from .schema import ConfigError, run_config
    from .trainers import RunDirError

    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    multirun = hc.mode == RunMode.MULTIRUN

    def fail(message: str):
        if not multirun:  # one line, no Hydra frame around it
            print(message, file=sys.stderr)
            raise SystemExit(2)
        raise DeFogHydraError(message)  # Hydra names the job, the other jobs go on

    try:
        run_cfg, reset = run_config(cfg, unread=_unread_mode(cfg, multirun))
    except ConfigError as err:
        fail(f"{PROG}: error: {err}")
    if reset:
        log.info("note: %s does not read %s: the preset's values stay for this run", run_cfg.method, ", ".join(reset))
    t0 = time.perf_counter()
    try:
        if cfg.collect_missing:
            _ensure_dataset(run_cfg)
        trainer = instantiate(cfg.trainer, out_dir=str(out_dir))
        if trainer.cfg != run_cfg:  # the trainer node reads the sections: they cannot disagree
            raise ConfigError(f"the trainer node and the sections disagree: {_diff(trainer.cfg, run_cfg)}")
        out = trainer.train()
    except (ConfigError, RunDirError, ValueError, FileNotFoundError, FileExistsError) as err:
        fail(f"{PROG}: error: {' '.join(str(err).split())}")
    if out["status"] == "interrupted":  # Ctrl-C / SIGTERM stops the grid too
        from ..interrupt import exit_code

        print(f"{PROG}: interrupted: checkpoint saved in {out_dir}; run the same command to continue", file=sys.stderr)
        raise SystemExit(exit_code())
    trained = time.perf_counter() - t0
    log.info("%s %s: %s", run_cfg.method, out_dir, out["status"])
    swept = _drop_sweep(cfg, run_cfg, out_dir) if cfg.drop_sweep.enabled else []
    timing = out_dir / "timing.json"  # what the report's cost table reads (a skipped run keeps its own)
    if out["status"] != "skipped" or (swept and not timing.exists()):
        train_s = 0.0 if out["status"] == "skipped" else trained
        timing.write_text(json.dumps({"run": cfg.drop_sweep.label or run_cfg.method, "train_s": round(train_s, 1),
                                      "total_s": round(time.perf_counter() - t0, 1)}))
    return {"status": out["status"], "out_dir": str(out_dir), "swept": swept}


# -- checking the command line before Hydra runs ----------------------------------------------------
class _Groups:
    """The config groups and their options, read once from the search path's repository (Hydra's
    ``list_groups`` / ``get_group_options`` copy the whole ``ConfigStore`` at each call)."""

    def __init__(self, loader):
        from hydra.core.object_type import ObjectType

        repo = getattr(loader, "repository", None)
        self._list = (lambda g: repo.get_group_options(g, ObjectType.GROUP)) if repo is not None else loader.list_groups
        self._options = (lambda g: repo.get_group_options(g, ObjectType.CONFIG)) if repo is not None else \
            loader.get_group_options
        self._cache = {}

    def _cached(self, kind, group):
        if (kind, group) not in self._cache:
            self._cache[kind, group] = (self._list if kind == "groups" else self._options)(group)
        return self._cache[kind, group]

    def is_group(self, key: str) -> bool:
        parent, _, name = key.rpartition("/")
        return name in self._cached("groups", parent)

    def options(self, group: str) -> List[str]:
        return self._cached("options", group)


def _key_error(schema: DictConfig, key: str) -> Optional[str]:
    """Why ``key`` is not a key of the entry point's ``schema`` (None when it is, or lies inside
    a dict)."""
    from .schema import FIELD_PATHS

    if key.split(".", 1)[0] == "trainer":
        name = key.split(".", 1)[1] if "." in key else ""
        hint = f": set {FIELD_PATHS[name]} instead" if name in FIELD_PATHS else ""
        return f"{PROG}: error: {key!r}: the trainer node follows the sections (method=NAME chooses it){hint}"
    node, done = schema, []
    for part in key.split("."):
        if not isinstance(node, DictConfig) or OmegaConf.get_type(node) is dict:
            return None  # inside a plain dict or a value: Hydra decides
        if part not in node:
            head = ".".join(done)
            choices = sorted(str(k) for k in node)
            near = difflib.get_close_matches(part, choices, n=1)
            hint = f"; did you mean {'.'.join(done + near)}?" if near else ""
            where = f"{head} has" if head else "top-level keys"
            return f"{PROG}: error: unknown key {key!r}{hint} ({where}: {', '.join(choices)})"
        node = node._get_node(part)
        done.append(part)
    return None


def check_overrides(overrides: Sequence[str]) -> Optional[str]:
    """The one-line error of the first override that names an unknown option of a config group
    (``preset``, ``method``, ``experiment``, ``hydra/launcher``, ...), with the valid choices,
    or an unknown key, with the keys there; None when all are known (Hydra checks the rest).

    Examples:
        >>> check_overrides(["method=dt,bc"])
        "defog-hydra: error: unknown method 'bc'; choose one of: defog, dt, td3bc, td3bc_masked"
        >>> check_overrides(["optim.lrr=1e-4"])
        "defog-hydra: error: unknown key 'optim.lrr'; did you mean optim.lr? (optim has:
        grad_clip, lr, steps, warmup_steps, weight_decay)"
        >>> check_overrides(["preset=tiny", "optim.lr=1e-4"]) is None
        True
    """
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import Glob

    from .schema import DeFogRunSchema

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception:  # bad syntax: Hydra says so itself
        return None
    schema = OmegaConf.structured(DeFogRunSchema)
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        groups = _Groups(GlobalHydra.instance().config_loader())
        for o in parsed:
            key = o.key_or_group
            if o.package or o.is_add() or o.is_delete() or key == "hydra" or key.startswith("hydra."):
                continue
            if groups.is_group(key):
                options = groups.options(key)
                value = o.value()
                if isinstance(value, Glob):
                    continue
                for choice in (o.sweep_string_iterator() if o.is_sweep_override() else [value]):
                    if choice is not None and str(choice) not in options:
                        return f"{PROG}: error: unknown {key} {str(choice)!r}; choose one of: {', '.join(options)}"
            elif not key.startswith("hydra/"):
                error = _key_error(schema, key)
                if error:
                    return error
    return None


def check_run(overrides: Sequence[str]) -> Optional[str]:
    """The one-line error of a single run's composed config (``run_config``: bad values, fields
    the method does not read), or None (also for a multirun: its jobs are checked one by one)."""
    from hydra import compose, initialize_config_module
    from hydra.types import RunMode

    from .schema import ConfigError, run_config

    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        try:
            cfg = compose(CONFIG_NAME, list(overrides), return_hydra_config=True)
        except Exception:  # sweep syntax, or what Hydra reports better itself
            return None
        if cfg.hydra.mode == RunMode.MULTIRUN:
            return None
        try:
            run_config(cfg, unread=_unread_mode(cfg, multirun=False))
        except ConfigError as err:
            return f"{PROG}: error: {err}"
    return None


def main(argv: Optional[Sequence[str]] = None) -> None:
    """``defog-hydra`` / ``python -m torchrl_defog.hydra``: check the overrides (:func:`check_overrides`,
    and for a single run :func:`check_run`: one-line errors on stderr, exit status 2), then hand
    the command line (``argv``, default ``sys.argv[1:]``) to Hydra (``hydra.main`` on
    ``defog.yaml``, the task :func:`task`).

    Examples:
        >>> main(["preset=tiny", "method=td3bc", "network.hidden=32"])
        Traceback (most recent call last):
        ...
        SystemExit: 2
    """
    import hydra
    from hydra._internal.utils import get_args_parser

    from .store import register

    register()
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        known = get_args_parser().parse_args(args)
    except SystemExit:  # Hydra reports its own usage errors
        known = None
    if known is not None and not (known.help or known.hydra_help or known.info or known.shell_completion):
        error = check_overrides(known.overrides)
        if error is None and not known.cfg and not known.multirun:
            error = check_run(known.overrides)
        if error:
            print(error, file=sys.stderr)
            raise SystemExit(2)
    from ..interrupt import exit_code, sigterm_as_interrupt

    saved = sys.argv
    sys.argv = [PROG] + args
    try:
        with sigterm_as_interrupt():  # SIGTERM saves as Ctrl-C does, exit status 143
            hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name=CONFIG_NAME)(task)()
    except KeyboardInterrupt as err:  # outside a training (a sweep, a dataset being written): what is done stays
        print(f"{PROG}: interrupted: run the same command to continue (finished runs and sweeps are kept)",
              file=sys.stderr)
        raise SystemExit(exit_code(err)) from None
    finally:
        sys.argv = saved
