"""RESULTS.md's report builder: the paper's Figure 3 (return versus test drop rate) over run directories.

The report (RESULTS.md, summary.json, results_grid.png, the ablation figures) is built from run
directories: a directory with a ``config.json`` (the run's setting and seed) and a ``sweeps/``
folder of drop-rate sweeps (``DropRateSweep`` JSON files, one per agent). The Hydra grid writes
exactly that (``drop_sweep.enabled=true``), and so do ``defog train --out RUN`` followed by
``defog eval NAME=RUN/final.pt --out RUN/sweeps --seed 1000+SEED``:

    python -m torchrl_defog.hydra experiment=figure3 hydra/launcher=submitit_local hydra.sweeper.max_batch_size=2
    python benchmarks/results.py --from outputs/figure3 --out outputs/figure3      # the report

``--from`` takes any number of folders (Hydra sweep dirs, trees of ``defog train`` outputs); each
(setting, seed, agent) must come from one run. ``--report-only`` builds the report over ``--out``.

Without ``--from`` / ``--report-only`` it still schedules the grid itself, as before (a process
pool on this machine): for every setting (env x level), seed and run, regenerate the dataset from
the bundled behaviour policy, train the run with the ``<env>-<level>-<budget>`` preset into
``<out>/runs/<setting>/seed<seed>/<run>`` and sweep each agent it yields into that run's
``sweeps/``. Runs and the agents they yield:

    defog          DeFog (main + freeze-trunk) -> "DeFog", and its main.pt -> "DeFog (main)"
    dt             vanilla Decision Transformer -> "DT"
    td3bc          TD3+BC on clean data -> "TD3+BC"
    td3bc_masked   TD3+BC on data dropped at the preset's rate (Appendix C.1) -> "TD3+BC (masked)"
    markov         DeFog, main-stage mask Markov (p1, p2) = (0.2, 0.9) (Appendix C.2)
    ft_drop_span   freeze-trunk stage on the defog run's main.pt, drop-span embedding only (C.3)
    ft_action_head freeze-trunk stage on the defog run's main.pt, action head only (C.3)
    schedule       DeFog with the main-stage rate rising linearly from 0 to the preset's rate

Everything finished is skipped on a re-run (a training run resumes from its checkpoint, a sweep
file that exists is kept), and any subset can be given, so the table can be built over several
sittings and in two processes at once (give them disjoint subsets, or the same one: a run being
trained by the other process is locked and skipped). Checkpoints stay out of git, so on a fresh
clone a finetune variant (``ft_*``) whose defog run is finished trains that run again for its
``main.pt`` (its sweeps are kept; the cost is ``main_remade_cpu_s`` in the variant's
timing.json). Sweeps of the older layout
(``<out>/sweeps/<setting>/seed<seed>/*.json``) are read too.

    python benchmarks/results.py --workers 2                       # the whole table (~3 h here)
    python benchmarks/results.py --envs walker2d --levels expert --runs markov ft_drop_span ft_action_head
    python benchmarks/results.py --seeds 2 --agents DT "DeFog (main)"     # a subset of agents
    python benchmarks/results.py --report-only

Each worker process uses one torch thread (two one-thread workers on two cores beat one
two-thread worker at these model sizes).
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ENVS = ("hopper", "walker2d", "halfcheetah")
LEVELS = ("expert", "medium", "medium-replay")
MAIN_RUNS = ("defog", "dt", "td3bc", "td3bc_masked")
ABLATION_RUNS = ("markov", "ft_drop_span", "ft_action_head", "schedule")
# The random-rate recipe's candidates (a train-time rate per trajectory, RandomRateDrop): run ->
# (agent name, the RunConfig fields it sets). Chosen on DEV_SETTINGS, then confirmed on all nine.
CANDIDATES = {
    "rr_main": ("DeFog U(0,1), finetune constant", {"drop_rate_range": (0.0, 1.0)}),
    "rr_both": ("DeFog U(0,1) both stages", {"drop_rate_range": (0.0, 1.0), "finetune_drop_rate_range": (0.0, 1.0)}),
    "rr_hi": ("DeFog U(0,1), finetune U(0.5,1)",
              {"drop_rate_range": (0.0, 1.0), "finetune_drop_rate_range": (0.5, 1.0)}),
    "rr_window": ("DeFog U(0,1) per 20-step window", {"drop_rate_range": (0.0, 1.0),
                                                      "finetune_drop_rate_range": (0.0, 1.0), "drop_rate_window": 20}),
}
CANDIDATE_RUNS = tuple(CANDIDATES)
DEV_SETTINGS = ("walker2d-expert", "hopper-medium", "halfcheetah-expert")
RECIPE = "rr_both"
"""The candidate chosen on DEV_SETTINGS (a CANDIDATES key), fixed once chosen: the report checks it
against the rule, the confirmation grid runs it on all nine settings."""
# Is claim 2 a matter of budget? The chosen recipe and DT at 3x and 10x the base training steps
# (main, freeze-trunk and warm-up steps; 1x are the grid's own runs): run -> (what, factor)
BUDGET_RUNS = {"recipe_x3": ("recipe", 3), "recipe_x10": ("recipe", 10), "dt_x3": ("dt", 3), "dt_x10": ("dt", 10)}
BUDGET_SETTINGS = ("hopper-medium", "walker2d-medium")
BUDGET_SEEDS = (0, 1)


def _budget_agent(run: str) -> str:
    what, k = BUDGET_RUNS[run]
    base = "DT" if what == "dt" else (CANDIDATES[RECIPE][0] if RECIPE else "the recipe")
    return f"{base} x{k}"
"""The three settings the random-rate recipe is chosen on (named before any candidate ran); the
other six test the choice."""
# run -> [(agent name, checkpoint file)]
AGENTS_OF = {
    "defog": [("DeFog", "final.pt"), ("DeFog (main)", "main.pt")],
    "dt": [("DT", "final.pt")],
    "td3bc": [("TD3+BC", "final.pt")],
    "td3bc_masked": [("TD3+BC (masked)", "final.pt")],
    "markov": [("DeFog Markov 0.2/0.9", "final.pt"), ("DeFog Markov 0.2/0.9 (main)", "main.pt")],
    "ft_drop_span": [("DeFog f/drop-span", "final.pt")],
    "ft_action_head": [("DeFog f/action-head", "final.pt")],
    "schedule": [("DeFog 0-to-rate schedule", "final.pt"), ("DeFog 0-to-rate schedule (main)", "main.pt")],
    **{run: [(name, "final.pt"), (f"{name} (main)", "main.pt")] for run, (name, _) in CANDIDATES.items()},
}
AGENTS_OF.update({run: [(_budget_agent(run), "final.pt")] for run in BUDGET_RUNS})
SCHEDULE = "DeFog 0-to-rate schedule"
MAIN_AGENTS = ("DeFog", "DeFog (main)", SCHEDULE, "DT", "TD3+BC", "TD3+BC (masked)")
VARIANTS = {"DeFog": "DeFog (main)", SCHEDULE: f"{SCHEDULE} (main)"}
"""The DeFog variants whose claims the report checks, each with its main-stage agent (claim 3)."""
TABLE_AGENTS = MAIN_AGENTS[:3] + (VARIANTS[SCHEDULE],) + MAIN_AGENTS[3:]
"""The rows of each setting's table: the grid's agents and the schedule's main stage."""
MARKOV = (0.2, 0.9)
LEARNED = 5.0
"""Normalised score at drop 0 below which claim 2 (retention at 0.8) is not judged."""


def slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip("_")


def run_config(setting: str, seed: int, run: str, out: Path, budget: str, td3bc_steps: int, overrides=None):
    """The RunConfig of one run (the preset, ``overrides``, then what the run changes)."""
    from torchrl_defog.configs import get_preset

    cfg = get_preset(f"{setting}-{budget}", seed=seed, dataset_root=str(out / "data"), logger="csv",
                     num_threads=1, eval_every=0, **(overrides or {}))
    if run == "defog":
        return cfg
    if run == "dt":
        return _as_method(cfg, "dt")
    if run in ("td3bc", "td3bc_masked"):
        return _as_method(cfg, run).replace(steps=td3bc_steps)
    if run == "markov":
        return cfg.replace(markov_drop=MARKOV)
    if run in ("ft_drop_span", "ft_action_head"):
        main = run_dir(out, setting, seed, "defog") / "main.pt"
        return cfg.replace(steps=0, init_from=str(main), finetune_train=(run[3:],))
    if run == "schedule":
        return cfg.replace(drop_rate_start=0.0)
    if run in CANDIDATES:
        return cfg.replace(**CANDIDATES[run][1])
    if run in BUDGET_RUNS:
        what, k = BUDGET_RUNS[run]
        if what == "recipe":
            if RECIPE is None:
                raise ValueError(f"{run}: no random-rate recipe is chosen yet (RECIPE in benchmarks/results.py)")
            cfg = cfg.replace(**CANDIDATES[RECIPE][1])
            return cfg.replace(steps=cfg.steps * k, finetune_steps=cfg.finetune_steps * k,
                               warmup_steps=cfg.warmup_steps * k)
        return _as_method(cfg, "dt").replace(steps=cfg.steps * k, warmup_steps=cfg.warmup_steps * k)
    raise ValueError(f"unknown run {run!r}; known: {MAIN_RUNS + ABLATION_RUNS + CANDIDATE_RUNS + tuple(BUDGET_RUNS)}")


_NOTED = set()


def _as_method(cfg, method: str):
    """``cfg`` for ``method``: grid overrides the method does not read are put back to the
    preset's values, and said once per method (a single run would refuse them)."""
    from torchrl_defog.trainers.algorithms import for_method

    out, dropped = for_method(cfg, method)
    if dropped and method not in _NOTED:
        _NOTED.add(method)
        print(f"note: {method} does not read {', '.join(dropped)}: the preset's values stay for its runs")
    return out


def run_dir(out: Path, setting: str, seed: int, run: str) -> Path:
    return out / "runs" / setting / f"seed{seed}" / run


def sweep_path(out: Path, setting: str, seed: int, run: str, agent: str) -> Path:
    """Where the scheduler writes ``agent``'s sweep: its run's ``sweeps/``, named as ``defog eval``
    names it (the older layout's ``<out>/sweeps/...`` file counts as done too)."""
    return run_dir(out, setting, seed, run) / "sweeps" / f"{sweep_stem(agent)}.json"


def sweep_stem(agent: str) -> str:
    """The file stem ``defog eval`` gives an agent's sweep."""
    return agent.replace("/", "_")


def _swept(out: Path, setting: str, seed: int, run: str, agent: str) -> bool:
    legacy = out / "sweeps" / setting / f"seed{seed}" / f"{slug(agent)}.json"
    return sweep_path(out, setting, seed, run, agent).exists() or legacy.exists()


def _ensure_dataset(out: Path, setting: str, size=None) -> None:
    from torchrl_defog.datasets import collect_dataset, dataset_id_for

    env, level = setting.split("-", 1)
    if (out / "data" / dataset_id_for(env, level)).exists():
        return
    from torchrl_defog.errors import LockedError

    path = out / "data" / dataset_id_for(env, level)
    try:
        collect_dataset(env, level, seed=0, out=out / "data", progress=False, **({"size": size} if size else {}))
    except LockedError:  # another worker is making it (a FileExistsError too): wait for its rename
        deadline = time.monotonic() + 3600
        while not path.exists():
            if time.monotonic() > deadline:
                raise
            time.sleep(5)
    except FileExistsError:
        pass  # another worker made it meanwhile


def _job(setting: str, seed: int, run: str, out: str, budget: str, episodes: int, rates, max_steps: int,
         td3bc_steps: int, wait_s: float, overrides=None, dataset_size=None, agents=None) -> str:
    """Train one run (or resume it) and sweep the agents it yields; returns a log line."""
    import torch

    torch.set_num_threads(1)
    from torchrl_defog.errors import LockedError
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.interrupt import raise_interrupted
    from torchrl_defog.trainers.recipe import load_agent, train_run

    t0, c0 = time.perf_counter(), time.process_time()
    out = Path(out)
    cfg = run_config(setting, seed, run, out, budget, td3bc_steps, overrides)
    rd = run_dir(out, setting, seed, run)
    _check_same_run(rd, cfg)  # also for a finished run: its sweeps are not this grid's
    todo = [(a, f) for a, f in AGENTS_OF[run]
            if (agents is None or a in agents) and not _swept(out, setting, seed, run, a)]
    if not todo:
        return f"{setting} seed {seed} {run}: already done"
    _ensure_dataset(out, setting, dataset_size)
    dataset_cpu = time.process_time() - c0
    remade = {}
    if cfg.init_from and not Path(cfg.init_from).exists():
        remade = _remake_main(setting, seed, out, budget, td3bc_steps, overrides)
    t0, c0 = time.perf_counter(), time.process_time()  # a run's cost leaves the dataset out
    if cfg.init_from:  # the finetune variants start from the defog run's main stage
        deadline = time.monotonic() + wait_s
        while not Path(cfg.init_from).exists():
            if time.monotonic() > deadline:
                return f"{setting} seed {seed} {run}: SKIPPED: {cfg.init_from} not there after {wait_s:.0f} s"
            time.sleep(10)
    trained = trained_cpu = 0.0
    resumed = (rd / "checkpoint.pt").exists() or (rd / "config.json").exists()
    if not (rd / "final.pt").exists():
        try:
            if train_run(cfg, rd, resume=resumed, progress=False).get("interrupted"):  # Ctrl-C / SIGTERM
                raise_interrupted(f"{setting} seed {seed} {run}: interrupted, checkpoint saved")
        except LockedError as err:
            return f"{setting} seed {seed} {run}: SKIPPED (another process trains it): {err}"
        trained, trained_cpu = time.perf_counter() - t0, time.process_time() - c0
    for agent_name, fname in todo:
        agent = load_agent(rd / fname, name=agent_name)
        sweep = evaluate_drop_rates(agent.inference, cfg.env, drop_rates=rates, episodes=episodes,
                                    seed=1000 + seed, target_return=cfg.target_return,
                                    max_steps=max_steps, agent=agent_name, progress=False)
        sweep.train_process = agent.train_process
        sweep.to_json(sweep_path(out, setting, seed, run, agent_name))  # atomic
    total, total_cpu = time.perf_counter() - t0, time.process_time() - c0
    timing = {"run": run, "train_s": round(trained, 1), "total_s": round(total, 1),
              "train_cpu_s": round(trained_cpu, 1), "total_cpu_s": round(total_cpu, 1),
              "steps": cfg.steps, "cpu": _cpu_label(), "code": _code_version(), "resumed": bool(trained and resumed),
              "dataset_cpu_s": round(dataset_cpu, 1), **remade}
    old = json.loads((rd / "timing.json").read_text()) if (rd / "timing.json").is_file() else {}
    if old.get("train_s", 0) > 0 and not trained:  # a re-sweep keeps the training run's cost
        timing.update({k: old[k] for k in ("train_s", "train_cpu_s", "cpu", "resumed") if k in old})
    (rd / "timing.json").write_text(json.dumps(timing))
    return f"{setting} seed {seed} {run}: done (train {trained_cpu:.0f} CPU s, total {total_cpu:.0f} CPU s)"


def _remake_main(setting: str, seed: int, out: Path, budget: str, td3bc_steps: int, overrides=None) -> dict:
    """Train the defog run of ``setting``/``seed`` again when it is finished but its ``main.pt``
    is not there (checkpoints stay out of git, so a fresh clone has the run's sweeps and no
    checkpoint): the finetune variants need it, and nobody else would make it. Same config, same
    seed: on the CPU kind and code of the first run, the same weights. Its sweeps are kept; the
    cost is returned apart (``main_remade_*`` in the finetune run's timing.json), so the
    finetune run's own cost stays its own. An unfinished defog run is left to its own job."""
    from torchrl_defog.errors import LockedError
    from torchrl_defog.interrupt import raise_interrupted
    from torchrl_defog.trainers.recipe import train_run

    rd = run_dir(out, setting, seed, "defog")
    if not _job_done(out, setting, seed, "defog"):
        return {}
    cfg = run_config(setting, seed, "defog", out, budget, td3bc_steps, overrides)
    _check_same_run(rd, cfg)
    print(f"note: {rd / 'main.pt'} is not there (checkpoints are not in git): training that run again "
          f"for it; its sweeps are kept", flush=True)
    c0 = time.process_time()
    try:  # resume: from its checkpoint if one is there, else from step 0 in the same directory
        if train_run(cfg, rd, resume=(rd / "checkpoint.pt").exists() or (rd / "config.json").exists(),
                     progress=False).get("interrupted"):
            raise_interrupted(f"{setting} seed {seed} defog (remade): interrupted, checkpoint saved")
    except LockedError:  # another process is remaking it: the caller waits for main.pt
        return {}
    return {"main_remade_cpu_s": round(time.process_time() - c0, 1), "main_remade_on": _cpu_label(),
            "main_remade_code": _code_version()}


@functools.lru_cache(maxsize=None)
def _code_version() -> str:
    """The package's code a run came from: ``src@<git tree hash of src/>`` (the same for every
    commit that leaves the package alone; ``+dirty`` with uncommitted changes under src/), read
    once per process: the code a process runs is the code it loaded, whatever is committed later."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        rev = "src@" + subprocess.run(["git", "rev-parse", "--short", "HEAD:src"], cwd=root, capture_output=True,
                                      text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "src"], cwd=root, capture_output=True,
                               text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("+dirty" if dirty else "")


def _cpu_label() -> str:
    """The CPU model and its widest vector ISA, as the cost table reports it."""
    from torchrl_defog.devices import cpu_flags, cpu_model

    flags = cpu_flags()
    isa = ("AMX-BF16" if "amx_bf16" in flags else "AVX-512" if "avx512f" in flags
           else "AVX2" if "avx2" in flags else "no AVX2")
    return f"{cpu_model()} ({isa})"


def _check_same_run(rd: Path, cfg) -> None:
    """Refuse to resume or re-sweep a run directory trained with another step budget (e.g. the
    TD3+BC runs of ``--td3bc-steps 3000`` when 30000 is asked for)."""
    path = rd / "config.json"
    if path.is_file():
        have = json.loads(path.read_text()).get("steps")
        if have is not None and have != cfg.steps:
            raise ValueError(f"{rd}: trained with steps={have}, this grid asks for steps={cfg.steps}; "
                             f"move the directory away or pass the matching --td3bc-steps")


# -- report -----------------------------------------------------------------------------------
def find_runs(roots) -> list:
    """The run directories under ``roots`` (folders with a ``config.json``), sorted."""
    runs = set()
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            raise SystemExit(f"{root}: no such directory")
        for cfg in root.rglob("config.json"):
            if not any(p.startswith(".") for p in cfg.relative_to(root).parts[:-1]):
                runs.add(cfg.parent)
    return sorted(runs)


def _setting(cfg: dict) -> str:
    return f"{cfg['env']}-{cfg['level']}"


def load_rows(roots):
    """Per-seed summary rows of every sweep of the run directories under ``roots`` (and of the
    older ``<root>/sweeps/<setting>/seed<seed>/`` layout), ``env`` set to the setting name;
    sorted, so that the same sweeps give the same report whatever the directories' names."""
    from torchrl_defog.eval import DropRateSweep

    found = []  # (setting, seed, path)
    for rd in find_runs(roots):
        cfg = json.loads((rd / "config.json").read_text())
        found += [(_setting(cfg), int(cfg["seed"]), js) for js in sorted((rd / "sweeps").glob("*.json"))]
    for root in roots:
        found += [(js.parent.parent.name, int(js.parent.name[4:]), js)
                  for js in sorted((Path(root) / "sweeps").glob("*/seed*/*.json"))]
    rows, seen = [], {}
    for setting, seed, js in found:
        for r in DropRateSweep.from_json(js).summary():
            key = (setting, seed, r["agent"], r["condition"])
            if seen.setdefault(key, js) != js:
                raise SystemExit(f"two sweeps of {r['agent']!r} on {setting} seed {seed}: {seen[key]} and {js}")
            rows.append({**r, "env": setting, "seed": seed})
    return sorted(rows, key=lambda r: (r["env"], r["agent"], r["seed"], r["drop_rate"], str(r["condition"])))


def budget_of(roots) -> str:
    """The preset family of the runs under ``roots`` (``base`` for ``hopper-medium-base``, ``tiny``,
    ``paper`` for the paper's own presets), ``/``-joined when they differ."""
    names = set()
    for rd in find_runs(roots):
        cfg = json.loads((rd / "config.json").read_text())
        preset, prefix = cfg.get("preset") or "defaults", _setting(cfg)
        names.add(preset[len(prefix) + 1:] if preset.startswith(prefix + "-") else "paper" if preset == prefix else preset)
    return "/".join(sorted(names)) or "base"


def claims(agg, setting, defog="DeFog", main=None):
    """The paper's three claims on one setting for the DeFog variant ``defog`` (its main-stage
    agent ``main``, default ``VARIANTS[defog]``): (name, pass or None if data missing, detail)."""
    by = {(r["agent"], round(r["drop_rate"], 3)): r for r in agg if r["env"] == setting}
    main = main or VARIANTS[defog]

    def m(agent, rate):
        r = by.get((agent, rate))
        return None if r is None else r["normalized_mean"]

    out = []
    d0, t0 = m(defog, 0.0), m("DT", 0.0)
    if None in (d0, t0):
        out.append(("1", None, "missing"))
    else:
        out.append(("1", d0 >= t0 - 0.1 * abs(t0), f"{d0:.1f} vs {t0:.1f}"))
    d8, t8 = m(defog, 0.8), m("DT", 0.8)
    if None in (d0, t0, d8, t8):
        out.append(("2", None, "missing"))
    elif d0 < LEARNED:  # keeping 100% of nothing is no robustness
        out.append(("2", None, f"DeFog did not learn: {d0:.1f} at drop 0"))
    else:
        kd, kt = d8 / d0 if d0 > 0 else float("nan"), t8 / t0 if t0 > 0 else float("nan")
        ok = d0 > 0 and t0 > 0 and kd >= 0.7 and kt <= 0.4
        out.append(("2", ok, f"DeFog {100 * kd:.0f}%, DT {100 * kt:.0f}%"))
    rates = sorted({k[1] for k in by if k[0] == defog})
    pairs = [(m(defog, r), m(main, r)) for r in rates]
    if not rates or any(None in p for p in pairs):
        out.append(("3", None, "missing"))
    else:
        diffs = [a - b for a, b in pairs]
        high = [a - b for (a, b), r in zip(pairs, rates) if r >= 0.7]
        mean_all, mean_high = sum(diffs) / len(diffs), sum(high) / max(len(high), 1)
        ok = mean_all >= -0.05 * max(abs(m(main, 0.0)), 1.0) and mean_high > 0
        out.append(("3", ok, f"{mean_all:+.1f} all, {mean_high:+.1f} at >= 0.7"))
    return out


def _mean_over_rates(agg, setting, agent):
    vals = [r["normalized_mean"] for r in agg if r["env"] == setting and r["agent"] == agent]
    return sum(vals) / len(vals) if vals else None


def _seeds(agg, setting, agent) -> int:
    """The most seeds any test rate of ``agent`` on ``setting`` has (0 when it has none)."""
    return max((r["seeds"] for r in agg if r["env"] == setting and r["agent"] == agent), default=0)


def default_verdict(agg, settings, agent=None, label="the schedule", min_seeds=3, versus="the constant rate",
                    becomes="becomes the base presets' default", stays="the constant rate stays the default",
                    base=("DeFog (constant)", "constant")):
    """The rule for a train-time process becoming the presets' default (``agent``, default the
    0-to-rate schedule): does it beat the constant rate on the mean over test rates on at least 6
    of 9 settings without losing claim 1 where the constant rate has it? Returns (lines of the
    section, decision True / False / None while settings or seeds, fewer than ``min_seeds`` per
    agent, are missing)."""
    agent = agent or SCHEDULE
    lines = [f"| setting | {base[0]} mean | {label} mean | {label} better | claim 1 {base[1]} | "
             f"claim 1 {label} | seeds ({base[1]} / {label}) |",
             "|---|---|---|---|---|---|---|"]
    wins, lost, complete, thin = 0, [], 0, 0
    cell = lambda ok: "PASS" if ok else "FAIL" if ok is not None else "n/a"  # noqa: E731
    for s in settings:
        a, b = _mean_over_rates(agg, s, "DeFog"), _mean_over_rates(agg, s, agent)
        if a is None or b is None:
            continue
        complete += 1
        c_const, c_new = claims(agg, s)[0][1], claims(agg, s, agent, VARIANTS.get(agent, f"{agent} (main)"))[0][1]
        wins += b > a
        if c_const and c_new is False:
            lost.append(s)
        n_const, n_new = _seeds(agg, s, "DeFog"), _seeds(agg, s, agent)
        thin += min(n_const, n_new) < min_seeds
        lines.append(f"| {s} | {a:.1f} | {b:.1f} | {'yes' if b > a else 'no'} | {cell(c_const)} | {cell(c_new)} | "
                     f"{n_const} / {n_new} |")
    decision = None if complete < len(settings) or thin else (wins >= 6 and not lost)
    verdict = (f"{label[:1].upper() + label[1:]} beats {versus} on {wins} of {complete} settings with both "
               f"agents" + (f" and loses claim 1 on {', '.join(lost)}" if lost else ", losing claim 1 nowhere")
               + ". Rule: at least 6 of 9 and no claim 1 lost. ")
    verdict += (f"Not decided yet: {len(settings) - complete} of {len(settings)} settings missing, "
                f"{thin} with fewer than {min_seeds} seeds." if decision is None
                else f"Decision: {label} {becomes}." if decision
                else f"Decision: {stays}.")
    return lines + ["", verdict], decision


def schedule_verdict(agg, settings, min_seeds=3):
    """:func:`default_verdict` of the 0-to-rate schedule."""
    return default_verdict(agg, settings, SCHEDULE, "the schedule", min_seeds)


def choose_recipe(agg, dev=DEV_SETTINGS, min_seeds=2):
    """The random-rate candidates on the development settings: (lines of the section, the chosen
    run or None while runs are missing). The choice: the highest mean over test rates averaged
    over ``dev`` among the candidates that lose claim 1 on no development setting where the
    constant rate holds it."""
    head = " | ".join(f"{s} mean (drop 0 / 0.8)" for s in dev)
    lines = [f"| candidate | {head} | development mean | claim 1 lost on | seeds |",
             "|---|" + "---|" * (len(dev) + 3)]

    def row(agent):
        cells, means, seeds = [], [], []
        for s in dev:
            mean = _mean_over_rates(agg, s, agent)
            by = {round(r["drop_rate"], 3): r["normalized_mean"] for r in agg if r["env"] == s and r["agent"] == agent}
            cells.append("-" if mean is None else f"{mean:.1f} ({by.get(0.0, float('nan')):.1f} / "
                                                  f"{by.get(0.8, float('nan')):.1f})")
            means.append(mean)
            seeds.append(_seeds(agg, s, agent))
        return cells, means, seeds

    c_cells, c_means, c_seeds = row("DeFog")
    lines.append("| DeFog (constant rate, the paper's) | " + " | ".join(c_cells) + " | "
                 + (f"{sum(c_means) / len(c_means):.1f}" if None not in c_means else "-") + " | - | "
                 + "/".join(map(str, c_seeds)) + " |")
    best, best_mean, complete = None, None, True
    for run, (agent, _) in CANDIDATES.items():
        cells, means, seeds = row(agent)
        if None in means or min(seeds) < min_seeds:
            complete = False
        lost = [s for s in dev if claims(agg, s)[0][1] and claims(agg, s, agent, f"{agent} (main)")[0][1] is False]
        dev_mean = None if None in means else sum(means) / len(means)
        lines.append(f"| {agent} | " + " | ".join(cells) + " | " + ("-" if dev_mean is None else f"{dev_mean:.1f}")
                     + f" | {', '.join(lost) or 'none'} | " + "/".join(map(str, seeds)) + " |")
        if dev_mean is not None and not lost and (best_mean is None or dev_mean > best_mean):
            best, best_mean = run, dev_mean
    if not complete:
        return lines + ["", f"Not chosen yet: candidates with fewer than {min_seeds} seeds on a development setting."], None
    choice = (f"Choice: **{CANDIDATES[best][0]}** ({best}), the highest development mean ({best_mean:.1f}) of the "
              "candidates that keep claim 1." if best else "No candidate keeps claim 1: the constant rate stays.")
    if RECIPE is not None and RECIPE != best:
        choice += f" (RECIPE in benchmarks/results.py says {RECIPE}: the recorded choice and the rule disagree.)"
    return lines + ["", choice], best


def _table(agg, setting, agents):
    rows = [r for r in agg if r["env"] == setting]
    rates = sorted({r["drop_rate"] for r in rows})
    lines = ["| agent | " + " | ".join(f"{r:g}" for r in rates) + " | mean | seeds |",
             "|---|" + "---|" * (len(rates) + 2)]
    for agent in agents:
        ar = {r["drop_rate"]: r for r in rows if r["agent"] == agent}
        if not ar:
            continue
        cells = [f"{ar[d]['normalized_mean']:.1f} ± {_sem(ar[d])}" if d in ar else "-" for d in rates]
        mean = sum(r["normalized_mean"] for r in ar.values()) / len(ar)
        lines.append(f"| {agent} | " + " | ".join(cells) + f" | **{mean:.1f}** | {max(r['seeds'] for r in ar.values())} |")
    return lines


def _means_table(agg, settings, agents):
    """One row per setting, one column per agent: the mean over test rates (as each setting's
    table has it), with the number of seeds where it is not the most any cell has."""
    def mean_of(setting, agent):
        mean = _mean_over_rates(agg, setting, agent)
        return None if mean is None else (mean, _seeds(agg, setting, agent))

    cells = {(s, a): mean_of(s, a) for s in settings for a in agents}
    agents = [a for a in agents if any(cells[s, a] for s in settings)]
    full = max((c[1] for c in cells.values() if c), default=0)
    lines = ["| setting | " + " | ".join(agents) + " |", "|---|" + "---|" * len(agents)]
    for s in settings:
        row = []
        for a in agents:
            c = cells[s, a]
            row.append("-" if c is None else f"{c[0]:.1f}" + ("" if c[1] == full else f" ({c[1]} seed{'s' * (c[1] > 1)})"))
        lines.append(f"| {s} | " + " | ".join(row) + " |")
    return lines, full


def _sem(r) -> str:
    v = r.get("normalized_sem")
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def _timing(roots):
    per_run = {}
    for rd in find_runs(roots):
        if (rd / "timing.json").is_file():
            t = json.loads((rd / "timing.json").read_text())
            per_run.setdefault(t.get("run", rd.name), []).append(t)
    return per_run


def finished_files(out: Path) -> list:
    """What a results tree keeps in git: each finished run's (one with a ``timing.json``)
    ``config.json``, ``timing.json`` and sweeps, and the report files. A run still training is
    left out: its ``config.json`` alone would make a fresh clone resume a run with no checkpoint."""
    files = []
    for timing in sorted(out.glob("runs/*/seed*/*/timing.json")):
        rd = timing.parent
        files += [rd / "config.json", timing] + sorted((rd / "sweeps").glob("*.json"))
    files += [f for f in sorted(out.glob("*")) if f.suffix in (".md", ".json", ".png") and f.is_file()]
    return [f for f in files if f.exists()]


def cost_table(timing) -> list:
    """The cost-per-run section: process CPU seconds of one thread (training alone, and with the
    sweeps), per run kind and CPU; runs resumed in a later process, and runs whose number
    includes collecting their dataset (``dataset_in_train``, the first runs of this tree), count
    in ``runs`` and the hours but not in the means. Timings of the first tables, which only
    had wall seconds, are reported as such."""
    lines = ["## Cost per run (one CPU thread; training, and training + sweeps)", "",
             "| run | CPU | runs | train CPU s (mean) | total CPU s (mean) | CPU hours (all runs, total) |",
             "|---|---|---|---|---|---|"]
    for run, ts in sorted(timing.items()):
        for cpu in sorted({t.get("cpu", "not recorded") for t in ts}):
            sel = [t for t in ts if t.get("cpu", "not recorded") == cpu]
            cpu_s = "train_cpu_s" in sel[0]
            tk, sk = ("train_cpu_s", "total_cpu_s") if cpu_s else ("train_s", "total_s")
            whole = [t for t in sel if t.get(tk, 0) > 0 and not (t.get("resumed") or t.get("dataset_in_train"))]
            unit = "" if cpu_s else " (wall s)"
            mean = lambda k: f"{sum(t[k] for t in whole) / len(whole):.0f}{unit}" if whole else "-"  # noqa: E731
            hours = sum(t.get(sk, 0) for t in sel) / 3600
            lines.append(f"| {run} | {cpu} | {len(sel)} | {mean(tk)} | {mean(sk)} | {hours:.2f} |")
    codes = {}
    for ts in timing.values():
        for t in ts:
            codes[t.get("code", "not recorded")] = codes.get(t.get("code", "not recorded"), 0) + 1
    lines += ["", "Code versions of the runs: " + ", ".join(f"`{c}` ({n} runs)" for c, n in sorted(codes.items()))
              + ("" if len(codes) == 1 else " (more than one: their numbers may differ in rounding)")]
    return lines + [""]


def _train_cpu(roots) -> dict:
    """``{(setting, seed, agent): training CPU s}`` of the runs with a timing."""
    out = {}
    for rd in find_runs(roots):
        if not (rd / "timing.json").is_file():
            continue
        cfg, t = json.loads((rd / "config.json").read_text()), json.loads((rd / "timing.json").read_text())
        for agent, _ in AGENTS_OF.get(t.get("run", rd.name), []):
            out[(_setting(cfg), int(cfg["seed"]), agent)] = t.get("train_cpu_s")
    return out


def budget_section(agg, roots, out: Path) -> list:
    """Claim 2 against compute: the share of the drop-0 score kept at drop 0.8 of the recipe and DT
    at 1x, 3x and 10x the base training steps, with each run's training CPU seconds (a table and
    ``budget_claim2.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    cpu = _train_cpu(roots)
    recipe = CANDIDATES[RECIPE][0] if RECIPE else None
    series = {"DT": [("DT", 1)] + [(_budget_agent(r), k) for r, (w, k) in BUDGET_RUNS.items() if w == "dt"]}
    if recipe:
        series[recipe] = [(recipe, 1)] + [(_budget_agent(r), k) for r, (w, k) in BUDGET_RUNS.items() if w == "recipe"]
    lines = ["## Claim 2 against compute (share of the drop-0 score kept at drop 0.8)", "",
             "| setting | agent | steps | drop 0 | drop 0.8 | kept | train CPU s per run (mean) | seeds |",
             "|---|---|---|---|---|---|---|---|"]
    fig, axes = plt.subplots(1, len(BUDGET_SETTINGS), figsize=(5 * len(BUDGET_SETTINGS), 3.6), squeeze=False)
    reading = []  # per setting and agent: the share kept at each step factor measured
    for ax, s in zip(axes[0], BUDGET_SETTINGS):
        ticks = {}  # step factor -> the CPU seconds of its points
        for name, points in series.items():
            xs, ys, shares = [], [], []
            for agent, k in points:
                by = {round(r["drop_rate"], 3): r for r in agg if r["env"] == s and r["agent"] == agent}
                if 0.0 not in by or 0.8 not in by:
                    continue
                d0, d8 = by[0.0]["normalized_mean"], by[0.8]["normalized_mean"]
                secs = [v for (ss, _, a), v in cpu.items() if ss == s and a == agent and v]
                mean_s = sum(secs) / len(secs) if secs else None
                kept = d8 / d0 if d0 > LEARNED else float("nan")
                lines.append(f"| {s} | {agent} | x{k} | {d0:.1f} | {d8:.1f} | "
                             + ("-" if kept != kept else f"{100 * kept:.0f}%") + " | "
                             + ("-" if mean_s is None else f"{mean_s:.0f}") + f" | {by[0.0]['seeds']} |")
                if kept != kept:  # nan: no drop-0 score to keep a share of
                    continue
                shares.append(f"{100 * kept:.0f}% at x{k}")
                if mean_s is not None:
                    xs.append(mean_s)
                    ys.append(100 * kept)
                    ticks.setdefault(k, []).append(mean_s)
            if shares:
                reading.append(f"- {s}, {name}: " + ", ".join(shares))
            if xs:
                ax.plot(xs, ys, marker="o", label=name)
                for x, y in zip(xs, ys):  # each point's CPU seconds beside it
                    ax.annotate(f"{x:.0f} s", (x, y), textcoords="offset points", xytext=(0, 6),
                                ha="center", fontsize=7)
        ax.axhline(70, color="grey", ls="--", lw=0.8)
        ax.set_xscale("log")
        # one tick per step factor, at the geometric mean of its points' CPU seconds
        where = {k: math.exp(sum(map(math.log, v)) / len(v)) for k, v in sorted(ticks.items())}
        ax.set_xticks(list(where.values()), [f"x{k}" for k in where])
        ax.margins(y=0.12)  # room for the labels of the top points
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(s)
        ax.set_xlabel("training steps (x the base preset); points: training CPU s per run")
        ax.set_ylabel("% of drop-0 score kept at 0.8")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    png = out / "budget_claim2.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    lines += ["", f"![claim 2 against compute]({png.name})", "",
              "Claim 2 asks DeFog to keep >= 70% (dashed line) and DT <= 40%. The share kept at 0.8, "
              "by step factor (means over the seeds finished):", ""] + reading
    todo = [(s, r, seed) for s in BUDGET_SETTINGS for r in BUDGET_RUNS for seed in BUDGET_SEEDS
            if (s, seed, _budget_agent(r)) not in cpu]  # cpu: a key per finished (setting, seed, agent)
    if todo:
        env_levels = [s.split("-", 1) for s, _, _ in todo]
        envs = sorted({env for env, _ in env_levels})
        levels = sorted({level for _, level in env_levels})
        runs = [r for r in BUDGET_RUNS if r in {run for _, run, _ in todo}]
        seeds = sorted({seed for _, _, seed in todo})
        lines += ["", f"Budget runs not finished yet ({len(todo)} of "
                  f"{len(BUDGET_SETTINGS) * len(BUDGET_RUNS) * len(BUDGET_SEEDS)}): "
                  + "; ".join(f"{s} {r} seed {seed}" for s, r, seed in todo) + ". This runs them (finished "
                  f"runs are skipped, one CPU thread each): `python benchmarks/results.py --out {out} --envs "
                  f"{' '.join(envs)} --levels {' '.join(levels)} --seeds {' '.join(map(str, seeds))} --runs "
                  f"{' '.join(runs)} --workers 2`."]
    return lines + [""]


def write_report(out: Path, budget: str, command: str, roots=None) -> Path:
    """RESULTS.md, summary.json and the figures in ``out``, from the runs under ``roots``
    (default: ``out``)."""
    from torchrl_defog.eval import aggregate_seeds, plot_drop_grid

    roots = [Path(r) for r in (roots or [out])]
    rows = load_rows(roots)
    if not rows:
        runs = find_runs(roots)
        hint = (f"{len(runs)} run directories there have no sweeps/*.json: a Hydra grid writes them with "
                "drop_sweep.enabled=true; for runs already trained, `defog eval NAME=RUN/final.pt --out RUN/sweeps` "
                "writes them") if runs else "train the grid first (python benchmarks/results.py), or point --from at it"
        raise SystemExit(f"no sweep files under {', '.join(map(str, roots))}: {hint}")
    out.mkdir(parents=True, exist_ok=True)
    agg = aggregate_seeds(rows)
    episodes = "/".join(str(n) for n in sorted({r["episodes"] for r in rows}))
    settings = [f"{e}-{lv}" for e in ENVS for lv in LEVELS]
    present = [s for s in settings if any(r["env"] == s for r in agg)]
    present += sorted({r["env"] for r in agg} - set(settings))
    recipe = CANDIDATES[RECIPE][0] if RECIPE is not None else None
    variants = dict(VARIANTS, **({recipe: f"{recipe} (main)"} if recipe else {}))
    main_agents = list(MAIN_AGENTS[:3]) + ([recipe] if recipe else []) + list(MAIN_AGENTS[3:])
    table_agents = list(TABLE_AGENTS[:4]) + ([recipe, variants[recipe]] if recipe else []) + list(TABLE_AGENTS[4:])
    main_rows = [r for r in agg if r["agent"] in main_agents]
    grid = plot_drop_grid(main_rows, out / "results_grid.png", panels=settings, agents=main_agents,
                          title=f"return versus test drop rate ({budget} budget, mean ± s.e. over seeds)")
    lines = [
        f"# Results: return versus test drop rate, nine MuJoCo datasets (`{budget}` preset)",
        "",
        f"Produced by `{command}`; D4RL-normalised score, mean ± standard error across seeds,",
        f"{episodes} evaluation episodes per test drop rate and seed.",
        "",
        f"![return versus drop rate]({grid.name})",
        "",
        "## The paper's claims, per setting",
        "",
        "1: DeFog at drop 0 within 10% of DT at 0 (or above). 2: DeFog keeps >= 70% of its drop-0 score",
        "at 0.8 while DT keeps <= 40%. 3: finetuning does not hurt on average and helps at >= 0.7.",
        "",
        "Each claim for the paper's constant train rate (DeFog), for the 0-to-rate schedule",
        f"({SCHEDULE})" + (f" and for the random-rate recipe ({recipe})" if recipe else "") + ", side by side.",
        "",
        "| setting | " + " | ".join(("" if v == "DeFog" else ("schedule" if v == SCHEDULE else "recipe") + ": ")
                                    + f"claim {c}" for v in variants for c in (1, 2, 3)) + " |",
        "|---|" + "---|" * (3 * len(variants)),
    ]
    for s in present:
        cells = [("PASS" if ok else "FAIL" if ok is not None else "n/a") + f" ({d})"
                 for defog, main in variants.items() for _, ok, d in claims(agg, s, defog, main)]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines.append("")
    everywhere = settings + [s for s in present if s not in settings]
    if any(r["agent"] == SCHEDULE for r in agg):
        verdict, _ = schedule_verdict(agg, everywhere)
        lines += ["## The 0-to-rate schedule against the constant rate (mean over test rates)", ""] + verdict + [""]
    candidate_agents = {a for name, _ in CANDIDATES.values() for a in (name, f"{name} (main)")}
    if any(r["agent"] in candidate_agents for r in agg):
        section, _ = choose_recipe(agg)
        lines += ["## The random-rate recipe: candidates on the development settings", "",
                  f"Development settings, named before any candidate ran: {', '.join(DEV_SETTINGS)}; the other "
                  "six test the choice. Mean over test rates (drop 0 / drop 0.8 in brackets); claim 1 lost: a "
                  "development setting where the constant rate holds claim 1 and the candidate does not.", ""]
        lines += section + [""]
    if recipe and any(r["agent"] == recipe for r in agg):
        verdict, _ = default_verdict(agg, everywhere, recipe, "the random-rate recipe")
        test = [s for s in everywhere if s not in DEV_SETTINGS]
        lines += ["## The random-rate recipe against the constant rate (mean over test rates)", "",
                  f"Chosen on {', '.join(DEV_SETTINGS)}; tested on {', '.join(test)}.", ""] + verdict + [""]
    means, full = _means_table(agg, present, table_agents)
    lines += ["## Mean over the test rates, every setting", "",
              f"Each agent's mean over the test rates (the **mean** column of the tables below); "
              f"a cell with fewer than {full} seeds says how many.", ""] + means + [""]
    for s in present:
        lines += [f"## {s}", ""] + _table(agg, s, table_agents + sorted(
            {r["agent"] for r in agg if r["env"] == s and r["agent"] in candidate_agents} - set(table_agents))) + [""]
    extra = sorted({r["agent"] for r in agg} - set(MAIN_AGENTS) - set(VARIANTS.values()) - candidate_agents
                   - {a for run in BUDGET_RUNS for a, _ in AGENTS_OF[run]})
    ablation_settings = [s for s in present if any(r["env"] == s and r["agent"] in extra for r in agg)]
    for s in ablation_settings:
        ab_agents = [a for pair in VARIANTS.items() for a in pair] + extra
        png = plot_drop_grid([r for r in agg if r["env"] == s and r["agent"] in ab_agents],
                             out / f"ablation_{s}.png", panels=[s], agents=ab_agents, ncols=1,
                             title=f"{s}: ablations")
        lines += [f"## Ablations on {s}", "", f"![ablations]({png.name})", ""] + _table(agg, s, ab_agents) + [""]
    timing = _timing(roots)
    budget_agents = {a for run in BUDGET_RUNS for a, _ in AGENTS_OF[run]}
    if any(r["agent"] in budget_agents for r in agg):
        lines += budget_section(agg, roots, out)
    if timing:
        lines += cost_table(timing)
    path = out / "RESULTS.md"
    path.write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps(agg, indent=2))
    return path


def jobs_for(args):
    settings = [f"{e}-{lv}" for e in args.envs for lv in args.levels]
    jobs = []
    runs = args.runs
    if args.agents:  # the runs that yield the requested agents
        runs = [r for r in AGENTS_OF if any(a in args.agents for a, _ in AGENTS_OF[r])]
    for seed in args.seeds:  # seed-major: a finished seed is a complete figure
        for s in settings:
            for run in runs:
                jobs.append((s, seed, run))
    # the finetune variants wait for their defog run: queue them last
    return sorted(jobs, key=lambda j: j[2].startswith("ft_"))


def _job_done(out: Path, setting: str, seed: int, run: str, agents=None) -> bool:
    """Whether every sweep the job would write is there (the job would say "already done")."""
    return all(_swept(out, setting, seed, run, a) for a, _ in AGENTS_OF[run] if agents is None or a in agents)


class _Progress:
    """The grid's progress: jobs run of those to run, and the time left at the pace so far (wall
    time, so it counts the workers; jobs that were already done count for nothing)."""

    def __init__(self, todo: int, total: int, t0: float):
        self.todo, self.total, self.t0, self.ran = todo, total, t0, 0

    def start_line(self) -> str:
        return f"{self.total} jobs: {self.total - self.todo} already done, {self.todo} to run"

    def after(self, was_done: bool) -> str:
        """The counter after a job; ``was_done``: it was already done when the grid started."""
        if was_done or not self.todo:
            return ""
        self.ran += 1
        left = max(self.todo - self.ran, 0)
        eta = (time.perf_counter() - self.t0) / self.ran * left
        return f", {self.ran}/{self.todo} run" + (f", ~{_duration(eta)} left" if left else "")


def _duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 5400 else f"{seconds / 60:.0f} min"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    p.add_argument("--levels", nargs="+", default=list(LEVELS), choices=LEVELS)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--runs", nargs="+", default=list(MAIN_RUNS),
                   choices=MAIN_RUNS + ABLATION_RUNS + CANDIDATE_RUNS + tuple(BUDGET_RUNS))
    all_agents = [a for r in AGENTS_OF.values() for a, _ in r]
    p.add_argument("--agents", nargs="+", default=None, choices=all_agents, metavar="AGENT",
                   help=f"only these agents (instead of --runs): {', '.join(repr(a) for a in all_agents)}")
    p.add_argument("--budget", default=None, choices=("small", "base"),
                   help="preset family (default: base; for a report, the runs' own)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--td3bc-steps", type=int, default=30000,
                   help="TD3+BC critic updates (10x the first table's 3000; the TD3+BC paper trains 1M)")
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--rates", default="0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--wait", type=float, default=3600.0, help="seconds a finetune variant waits for its main stage")
    p.add_argument("--out", default="results/base",
                   help="the results tree; its sweeps, configs and timings are committed (results/.gitignore)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field of every run (smoke runs, probes)")
    p.add_argument("--dataset-size", default=None, help="collect_dataset size (e.g. tiny, for smoke runs)")
    p.add_argument("--report-only", action="store_true", help="build the report over --out, train nothing")
    p.add_argument("--from", dest="roots", nargs="+", default=None, metavar="DIR",
                   help="build the report over the run directories under these folders (Hydra sweep dirs, "
                        "defog train outputs), train nothing")
    p.add_argument("--list-finished", action="store_true",
                   help="print the files of --out to commit (finished runs' config, timing and sweeps, "
                        "the report), one per line, and exit: "
                        "python benchmarks/results.py --list-finished | xargs -d '\\n' git add")
    args = p.parse_args(argv)
    if args.list_finished:
        for path in finished_files(Path(args.out)):
            print(path)
        return 0
    from torchrl_defog.configs import RunConfig, parse_override

    overrides = {}
    for item in args.set:
        if "=" not in item:
            p.error(f"--set expects FIELD=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        try:
            overrides[name] = parse_override(RunConfig, name, value)
        except ValueError as err:
            p.error(str(err))
    rates = [float(r) for r in args.rates.split(",")]
    _code_version()  # now, before any run: what this process loaded
    out = Path(args.out)
    report_only = args.report_only or args.roots is not None
    roots = [Path(r) for r in args.roots] if args.roots else [out]
    budget = args.budget or (budget_of(roots) if report_only else "base")
    args.budget = budget
    if not report_only:
        jobs = jobs_for(args)
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        t0 = time.perf_counter()
        done_at_start = {j for j in jobs if _job_done(out, *j, args.agents)}
        progress = _Progress(len(jobs) - len(done_at_start), len(jobs), t0)
        print(progress.start_line(), flush=True)

        def job_args(s, seed, run):
            return (s, seed, run, str(out), args.budget, args.episodes, rates, args.max_steps, args.td3bc_steps,
                    args.wait, overrides, args.dataset_size, args.agents)

        def report(line_or_err, s, seed, run):
            if isinstance(line_or_err, Exception):  # report and go on with the other jobs
                line_or_err = f"{s} seed {seed} {run}: FAILED: {type(line_or_err).__name__}: {line_or_err}"
            print(f"[{(time.perf_counter() - t0) / 60:5.1f} min{progress.after((s, seed, run) in done_at_start)}] "
                  f"{line_or_err}",
                  flush=True)

        from torchrl_defog.interrupt import exit_code, pool_initializer, run_task, sigterm_as_interrupt, stop_workers

        try:
            with sigterm_as_interrupt():  # SIGTERM as Ctrl-C: the trainings save, the workers end cleanly
                if args.workers <= 1:  # in this process, one job after the other
                    import torch

                    threads = torch.get_num_threads()
                    try:
                        for j in jobs:
                            try:
                                report(_job(*job_args(*j)), *j)
                            except Exception as err:
                                report(err, *j)
                    finally:
                        torch.set_num_threads(threads)
                else:
                    with ProcessPoolExecutor(max_workers=args.workers, initializer=pool_initializer) as pool:
                        futs = {pool.submit(run_task, _job, *job_args(*j)): j for j in jobs}
                        try:
                            for f in futs:  # in submission order, each as soon as it (and those before) ended
                                try:
                                    report(f.result(), *futs[f])
                                except Exception as err:
                                    report(err, *futs[f])
                        except KeyboardInterrupt:
                            stop_workers(pool)  # forward the stop, wait for the workers' checkpoints
                            raise
        except KeyboardInterrupt as err:
            print(f"interrupted: finished runs, checkpoints and sweeps are in {out}; run the same command to "
                  f"continue", flush=True)
            return exit_code(err)
    command = "python benchmarks/results.py " + " ".join(argv if argv is not None else sys.argv[1:])
    path = write_report(out, budget, command.strip(), roots)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
