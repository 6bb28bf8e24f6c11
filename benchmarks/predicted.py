"""The predicted-frame agents on the grid: a dynamics model fills the frames the link loses.

For every setting (env x level) and seed, on the `base` presets and the package's own datasets:

    dyn          a DynamicsModel trained on the dataset (`train_dynamics`, the recipe DYNAMICS below)
    defog_pred   DeFog trained on windows whose dropped frames are the model's rollouts through the
                 dataset's actions (`RunConfig.predictor`), spans kept

and the agents, each swept over the same test conditions (Bernoulli 0.0 ... 0.9 and three bursty
Markov processes), the same episode seeds and the same drop draws (`seed = 1000 + seed`):

    DT, DeFog, TD3+BC                       the grid's runs as they are (lost frame = held frame)
    DT + predictor, TD3+BC + predictor      the same checkpoints, `PredictedFrameTransform` at test
    DeFog + predictor                       DeFog's checkpoint with the predictor, span 0 on a
                                            predicted frame (the model takes it for a delivered one)
    DeFog + predictor (span kept)           the same with the true drop span
    DeFog, predicted fills                  defog_pred with the predictor at test, span kept

The grid's checkpoints are not in git: a finished grid run without `final.pt` is trained again in
place (same config and seed, the same weights on the same CPU kind and code; its committed files
are left as they were, the cost goes to this tree's timing.json as `remade_cpu_s`). Everything
finished is skipped on a re-run; a killed run resumes. Files go to `results/base/predicted/
<setting>/seed<seed>/`; git keeps `config.json`, `timing.json`, `dynamics.json` and `sweeps/*.json`.

    python benchmarks/predicted.py --settings hopper-medium --seeds 0      # one setting and seed
    python benchmarks/predicted.py --report                                # the report only

One torch thread per process: run two processes on disjoint seeds on a 2-core machine.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results as grid  # noqa: E402  (the grid's run configs, directories and report helpers)

#: Named before any predicted-frame run: the recipe of the predictor is fixed on these three,
#: the other six run without retuning.
DEV_SETTINGS = ("hopper-medium", "walker2d-medium", "halfcheetah-expert")
#: The predictor's recipe (DynamicsConfig fields), fixed on DEV_SETTINGS.
DYNAMICS = dict(hidden=256, depth=3, ensemble_size=1, steps=20000, batch_size=256, lr=1e-3, horizon=20)
BERNOULLI = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
#: Bursty test drops: MarkovDrop(p1, p2) with p2 = 0.9 (mean burst 10 frames) and the stationary
#: drop rate r = p1 / (p1 + 1 - p2) of 0.2, 0.5 and 0.8.
BURSTY = ((0.025, 0.9), (0.1, 0.9), (0.4, 0.9))
#: agent -> (run it comes from, checkpoint, fill at test: None (held frame), "span" or "zero")
AGENTS = {
    "DT": ("dt", "final.pt", None),
    "DT + predictor": ("dt", "final.pt", "span"),
    "DeFog": ("defog", "final.pt", None),
    "DeFog + predictor": ("defog", "final.pt", "zero"),
    "DeFog + predictor (span kept)": ("defog", "final.pt", "span"),
    "TD3+BC": ("td3bc", "final.pt", None),
    "TD3+BC + predictor": ("td3bc", "final.pt", "span"),
    "DeFog, predicted fills": ("defog_pred", "final.pt", "span"),
}
GRID_RUNS = ("dt", "defog", "td3bc")
TREE = Path("results/base/predicted")


def setting_dir(out: Path, setting: str, seed: int) -> Path:
    return out / setting / f"seed{seed}"


def test_processes():
    from torchrl_defog import MarkovDrop
    from torchrl_defog.drop import as_drop_process

    return [as_drop_process(r) for r in BERNOULLI] + [MarkovDrop(p1, p2) for p1, p2 in BURSTY]


def _timing(sd: Path) -> dict:
    path = sd / "timing.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def _record(sd: Path, **entries) -> None:
    from torchrl_defog.io import atomic_write_text

    timing = _timing(sd)
    timing.update(entries, cpu=grid._cpu_label(), code=grid._code_version())
    atomic_write_text(sd / "timing.json", json.dumps(timing, indent=1, sort_keys=True))


def train_predictor(setting: str, seed: int, out: Path, data_root: Path) -> Path:
    """The dynamics model of ``setting``/``seed`` (trained once; its report in dynamics.json)."""
    from torchrl_defog.data import load_dataset
    from torchrl_defog.datasets import dataset_id_for
    from torchrl_defog.io import atomic_write_text
    from torchrl_defog.trainers.dynamics import DynamicsConfig, train_dynamics

    sd = setting_dir(out, setting, seed)
    path = sd / "dyn" / "dynamics.pt"
    if path.exists():
        return path
    env, level = setting.split("-", 1)
    dataset = dataset_id_for(env, level)
    cfg = DynamicsConfig(**DYNAMICS, seed=seed)
    model, report = train_dynamics(load_dataset(dataset, root=data_root), cfg, progress=False)
    report["dataset"] = dataset
    (sd / "dyn").mkdir(parents=True, exist_ok=True)
    atomic_write_text(sd / "dyn" / "dynamics.json", json.dumps(report, indent=1))
    model.save(path, report=report)
    _record(sd, dyn_cpu_s=report["cpu_s"])
    return path


def grid_checkpoint(setting: str, seed: int, run: str, grid_out: Path, sd: Path, wait_s: float = 7200) -> Path:
    """The grid run's ``final.pt``, trained again in place when it is missing (its committed
    config.json is written back as it was)."""
    from torchrl_defog.errors import LockedError
    from torchrl_defog.trainers.recipe import train_run

    rd = grid.run_dir(grid_out, setting, seed, run)
    final = rd / "final.pt"
    if final.exists():
        return final
    cfg = grid.run_config(setting, seed, run, grid_out, "base", 30000)
    grid._check_same_run(rd, cfg)
    kept = (rd / "config.json").read_text() if (rd / "config.json").is_file() else None
    c0 = time.process_time()
    try:
        train_run(cfg, rd, resume=(rd / "checkpoint.pt").exists() or kept is not None, progress=False)
    except LockedError:  # another process trains it: wait for its final.pt
        deadline = time.monotonic() + wait_s
        while not final.exists():
            if time.monotonic() > deadline:
                raise
            time.sleep(10)
        return final
    finally:
        if kept is not None:
            (rd / "config.json").write_text(kept)
    _record(sd, **{f"{run}_remade_cpu_s": round(time.process_time() - c0, 1)})
    return final


def train_with_fills(setting: str, seed: int, grid_out: Path, sd: Path, predictor: Path) -> Path:
    """DeFog trained on predicted fills (``RunConfig.predictor``)."""
    from torchrl_defog.trainers.recipe import train_run

    rd = sd / "defog_pred"
    if (rd / "final.pt").exists():
        return rd / "final.pt"
    cfg = grid.run_config(setting, seed, "defog", grid_out, "base", 30000).replace(predictor=str(predictor.resolve()))
    c0 = time.process_time()
    train_run(cfg, rd, resume=(rd / "checkpoint.pt").exists() or (rd / "config.json").exists(), progress=False)
    _record(sd, defog_pred_train_cpu_s=round(time.process_time() - c0, 1))
    return rd / "final.pt"


def sweep_agent(setting: str, seed: int, agent_name: str, checkpoint: Path, fill, predictor: Path, sd: Path,
                episodes: int, max_steps: int) -> None:
    from torchrl_defog.agents import load_agent
    from torchrl_defog.envs import PredictedFrameTransform
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.modules import DynamicsModel

    path = sd / "sweeps" / f"{grid.sweep_stem(agent_name)}.json"
    if path.exists():
        return
    c0 = time.process_time()
    agent = load_agent(checkpoint, name=agent_name)
    fill_transform = None
    if fill is not None:
        model = DynamicsModel.from_checkpoint(predictor)
        fill_transform = lambda: PredictedFrameTransform(model, zero_span=fill == "zero")  # noqa: E731
    env = setting.split("-", 1)[0]
    cfg = grid.run_config(setting, seed, "defog", Path("results/base"), "base", 30000)
    sweep = evaluate_drop_rates(agent.inference, env, drop_rates=test_processes(), episodes=episodes,
                                seed=1000 + seed, target_return=cfg.target_return, max_steps=max_steps,
                                agent=agent_name, progress=False, fill_transform=fill_transform)
    sweep.train_process = agent.train_process
    sweep.to_json(path)
    _record(sd, **{f"sweep_cpu_s/{agent_name}": round(time.process_time() - c0, 1)})


def run_setting(setting: str, seed: int, out: Path, grid_out: Path, episodes: int, max_steps: int) -> str:
    import torch

    torch.set_num_threads(1)
    sd = setting_dir(out, setting, seed)
    sd.mkdir(parents=True, exist_ok=True)
    if not (sd / "config.json").exists():
        (sd / "config.json").write_text(json.dumps({
            "setting": setting, "seed": seed, "dynamics": DYNAMICS, "bernoulli": BERNOULLI, "bursty": BURSTY,
            "episodes": episodes, "max_steps": max_steps, "eval_seed": 1000 + seed, "grid": str(grid_out),
        }, indent=1))
    grid._ensure_dataset(grid_out, setting)
    predictor = train_predictor(setting, seed, out, grid_out / "data")
    for name, (run, ckpt, fill) in AGENTS.items():
        if (sd / "sweeps" / f"{grid.sweep_stem(name)}.json").exists():
            continue
        if run == "defog_pred":
            checkpoint = train_with_fills(setting, seed, grid_out, sd, predictor)
        else:
            checkpoint = grid_checkpoint(setting, seed, run, grid_out, sd)
        sweep_agent(setting, seed, name, checkpoint, fill, predictor, sd, episodes, max_steps)
        print(f"{setting} seed {seed}: {name} swept", flush=True)
    return f"{setting} seed {seed}: done"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--settings", nargs="+", default=list(DEV_SETTINGS), help="env-level settings to run")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="seeds to run")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per test condition")
    p.add_argument("--max-steps", type=int, default=1000, help="episode cap")
    p.add_argument("--out", default=str(TREE), help="the predicted-frame tree")
    p.add_argument("--grid", default="results/base", help="the grid whose runs give the test-time agents")
    p.add_argument("--report", action="store_true", help="build the report over --out, run nothing")
    args = p.parse_args(argv)
    out, grid_out = Path(args.out), Path(args.grid)
    if not args.report:
        for seed in args.seeds:
            for setting in args.settings:
                print(run_setting(setting, seed, out, grid_out, args.episodes, args.max_steps), flush=True)
    from predicted_report import write_report  # noqa: E402  (benchmarks/predicted_report.py)

    # the results page's summary follows the tree the page describes, not a scratch one
    print(f"wrote {write_report(out, grid_out, results_page=Path('RESULTS.md') if out == TREE else None)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
