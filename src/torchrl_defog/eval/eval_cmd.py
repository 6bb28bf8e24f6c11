"""``defog eval``: return versus test drop rate for one or more checkpoints."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "evaluate checkpoints across test drop rates (CSV/JSON table and a PNG plot)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoints", nargs="+", metavar="[NAME=]CHECKPOINT",
                   help="checkpoint files (final.pt / main.pt); NAME= labels the curve")
    p.add_argument("--drop-rates", default=None,
                   help="comma-separated test drop rates (default: each checkpoint's eval_drop_rates, "
                        "0,0.1,...,0.9 unless its run set others)")
    p.add_argument("--markov", default=None, metavar="P_DD",
                   help="use Markov drops with this p_drop_to_drop (stationary rate = each drop rate)")
    p.add_argument("--env", default=None, help="evaluate on this env (default: the checkpoint's)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target-return", type=float, default=None, help="default: the checkpoint's")
    p.add_argument("--out", default="eval", help="output directory")
    p.add_argument("--workers", type=int, default=None,
                   help="processes stepping the envs (default: as many as measured faster; same results for any N)")
    p.add_argument("--device", default="cpu", help="where the policies run (cpu, cuda, cuda:N, auto)")
    p.add_argument("--no-progress", action="store_true")


def parse_rates(text: str):
    from .._validation import check_rate

    try:
        rates = [check_rate(float(t), "drop rate") for t in text.replace(" ", "").split(",") if t]
    except ValueError as err:
        raise ValueError(f"--drop-rates {text!r}: {err}") from None
    if not rates:
        raise ValueError(f"no drop rates in {text!r}")
    if len(set(rates)) != len(rates):
        raise ValueError(f"duplicate drop rates in {text!r}")
    return rates


def markov_with_rate(rate: float, p_dd: float):
    """A Markov process with stationary drop rate ``rate`` and burst persistence ``p_dd``."""
    from ..drop import BernoulliDrop, MarkovDrop, check_rate

    p_dd = check_rate(p_dd, "p_drop_to_drop")
    if rate == 0.0:
        return BernoulliDrop(0.0)
    p_kd = rate * (1.0 - p_dd) / (1.0 - rate) if rate < 1.0 else 1.0
    if p_kd > 1.0:
        raise ValueError(f"drop rate {rate} is unreachable with p_drop_to_drop={p_dd}")
    return MarkovDrop(p_kd, p_dd)


def check_agent_env(agent, env: str) -> None:
    """A checkpoint can only act in an env of its family with its observation / action sizes."""
    from ..families import family_for

    family, trained = family_for(env), family_for(agent.cfg.env)
    spec = family.env_entry(env)
    if family is not trained:
        raise ValueError(
            f"checkpoint {str(agent.path)!r} was trained on {agent.cfg.env!r} ({trained.name}) and cannot act in "
            f"{spec.env_id!r} ({family.name})"
        )
    obs_dim, act_dim = family.probe_dims(env, agent.stats)
    if (obs_dim, act_dim) != (int(agent.stats.obs_dim), int(agent.stats.act_dim)):
        raise ValueError(
            f"checkpoint {str(agent.path)!r} was trained on {agent.cfg.env!r} (observation size "
            f"{int(agent.stats.obs_dim)}, action size {int(agent.stats.act_dim)}) and cannot act in "
            f"{spec.env_id!r} (observation size {obs_dim}, action size {act_dim})"
        )


def evaluate_checkpoints(specs, *, drop_rates, episodes, max_steps, seed, target_return, out, progress=True,
                         markov=None, env=None, workers=None, device="cpu"):
    from ..trainers.recipe import load_agent
    from .plot import plot_drop_curves
    from .sweep import evaluate_drop_rates

    out = Path(out)
    sweeps = []
    for spec in specs:
        name, _, path = spec.rpartition("=")
        agent = load_agent(path, name=name or None)
        if str(device) != "cpu":
            from ..devices import resolve_device

            agent.policy.to(resolve_device(str(device)))
        agent_env = env or agent.cfg.env
        check_agent_env(agent, agent_env)
        rates = list(agent.cfg.eval_drop_rates) if drop_rates is None else drop_rates
        conds = rates if markov is None else [markov_with_rate(r, markov) for r in rates]
        sweep = evaluate_drop_rates(
            agent.inference, agent_env, drop_rates=conds, episodes=episodes, seed=seed,
            target_return=target_return or agent.cfg.target_return, max_steps=max_steps,
            agent=agent.name, progress=progress, workers=workers,
        )
        stem = agent.name.replace("/", "_")
        sweep.to_json(out / f"{stem}.json")
        sweep.to_csv(out / f"{stem}.csv")
        sweeps.append(sweep)
    rows = [r for s in sweeps for r in s.summary()]
    png = plot_drop_curves(rows, out / "drop_curve.png")
    return sweeps, png


def run(args: argparse.Namespace) -> int:
    try:
        rates = None if args.drop_rates is None else parse_rates(args.drop_rates)
        sweeps, png = evaluate_checkpoints(
            args.checkpoints, drop_rates=rates, episodes=args.episodes, max_steps=args.max_steps,
            seed=args.seed, target_return=args.target_return, out=args.out,
            progress=not args.no_progress, markov=None if args.markov is None else float(args.markov),
            env=args.env, workers=args.workers, device=args.device,
        )
    except (ValueError, FileNotFoundError) as err:
        print(f"defog eval: error: {err}", file=sys.stderr)
        return 2
    print(format_matrix(sweeps) if len(sweeps) > 1 else format_table(sweeps[0].summary()))
    print(f"plot: {png}")
    return 0


def format_matrix(sweeps) -> str:
    """Return (normalised score) per drop condition, one column per agent."""
    names = [s.agent for s in sweeps]
    summaries = [{r["condition"]: r for r in s.summary()} for s in sweeps]
    conds = list(summaries[0])
    w = max(len(n) for n in names) + 2
    lines = [f"{'drop':>6}" + "".join(f"{n:>{max(w, 16)}}" for n in names)]
    for c in conds:
        cells = []
        for summ in summaries:
            r = summ.get(c)
            cells.append("-" if r is None else f"{r['return_mean']:.0f} ({r['normalized_mean']:.1f})")
        lines.append(f"{c:>6}" + "".join(f"{x:>{max(w, 16)}}" for x in cells))
    return "\n".join(lines)


def format_table(rows) -> str:
    w = max([len("agent")] + [len(r["agent"]) for r in rows]) + 2
    head = f"{'agent':<{w}}{'drop':>6}{'return':>10}{'± sem':>9}{'norm':>8}"
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['agent']:<{w}}{r['condition']:>6}{r['return_mean']:>10.1f}{r['return_sem']:>9.1f}{r['normalized_mean']:>8.1f}"
        )
    return "\n".join(lines)
