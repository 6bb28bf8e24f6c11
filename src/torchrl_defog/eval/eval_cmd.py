"""``defog eval``: return versus test drop rate for one or more checkpoints.

Normalised scores use the reference returns of the dataset each checkpoint was trained on when it
has them (``ref_min_score`` / ``ref_max_score``, as Minari hub datasets do), else the env's
built-in ones (D4RL; random / human for Atari); one line per checkpoint says which, and the sweep
JSON records it (``ref_source``). With neither, a warning is printed and normalised scores are NaN
(``-`` in the table). See :func:`reference_scores`.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = "evaluate checkpoints across test drop rates (CSV/JSON table and a PNG plot)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..configs import RunConfig, field_docs

    p.add_argument("checkpoints", nargs="+", metavar="[NAME=]CHECKPOINT",
                   help="checkpoint files (final.pt / main.pt); NAME= labels the curve")
    p.add_argument("--drop-rates", default=None,
                   help="comma-separated test drop rates (default: each checkpoint's eval_drop_rates, "
                        "0,0.1,...,0.9 unless its run set others)")
    p.add_argument("--markov", default=None, metavar="P_DD",
                   help="use Markov drops with this p_drop_to_drop (stationary rate = each drop rate; "
                        "default: Bernoulli drops)")
    p.add_argument("--random-rate", action="append", default=[], metavar="LOW,HIGH",
                   help="add a condition whose drop rate is drawn per episode from U[LOW, HIGH] (a link whose "
                        "rate is unknown); repeat for several ranges (default: none)")
    p.add_argument("--exploration-type", default="deterministic",
                   choices=("deterministic", "random", "mode", "mean", "median"),
                   help="how a stochastic policy acts (TorchRL's set_exploration_type)")
    p.add_argument("--env", default=None, help="evaluate on this env (default: the checkpoint's)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per drop condition")
    p.add_argument("--max-steps", type=int, default=1000, help="cap on an episode's steps")
    p.add_argument("--seed", type=int, default=0, help="seed of the envs and the drop draws (same seed: same episodes)")
    p.add_argument("--target-return", type=float, default=None, help="default: the checkpoint's")
    p.add_argument("--out", default="eval", help="output directory: one JSON + CSV per checkpoint, drop_curve.png")
    p.add_argument("--workers", type=int, default=None,
                   help="processes stepping the envs (default: as many as measured faster; same results for any N)")
    p.add_argument("--device", default="cpu", help="where the policies run (cpu, cuda, cuda:N, auto)")
    p.add_argument("--num-threads", type=int, default=RunConfig.num_threads, metavar="N",
                   help=field_docs()["num_threads"])
    p.add_argument("--download", action="store_true",
                   help="fetch a checkpoint's Minari dataset from the server when it is not on this machine "
                        "(to normalise with its reference returns)")
    p.add_argument("--predictor", default=None, metavar="DYNAMICS_PT",
                   help="fill lost frames with this dynamics model (`defog dynamics`): PredictedFrameTransform "
                        "after the frame-drop transform (default: none, a lost frame is the held one)")
    p.add_argument("--zero-span", action="store_true",
                   help="with --predictor: give a predicted frame drop span 0 (default: the true span)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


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


def parse_random_rates(items) -> list:
    """``["0,1", "0.5,0.9"]`` -> the :class:`~torchrl_defog.RandomRateDrop` conditions of ``--random-rate``."""
    from ..drop import RandomRateDrop

    out = []
    for item in items:
        parts = [t for t in str(item).replace(" ", "").split(",") if t]
        try:
            if len(parts) != 2:
                raise ValueError("expected two rates LOW,HIGH")
            out.append(RandomRateDrop(float(parts[0]), float(parts[1])))
        except ValueError as err:
            raise ValueError(f"--random-rate {item!r}: {err}") from None
    return out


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


def reference_scores(agent, env: str, *, download: bool = False):
    """The reference returns to normalise ``agent``'s returns in ``env`` with, in this order:

    1. those the checkpoint records (``agent.stats.ref_min_score`` / ``ref_max_score``);
    2. the ``ref_min_score`` / ``ref_max_score`` of the checkpoint's dataset (``cfg.dataset_id``
       under ``cfg.dataset_root``), when it is on this machine (``download=True``: fetched when
       it is not) and ``env`` is the env it was recorded on;
    3. the env's built-in ones (:meth:`~torchrl_defog.eval.sweep.ReferenceScores.builtin`), with
       a note saying why not the dataset's;
    4. none (``source="none"``): normalised scores are NaN.

    Raises :class:`~torchrl_defog.data.minari.DownloadError` when ``download=True`` and the
    dataset can be neither found nor fetched.
    """
    from ..data.minari import dataset_info, resolve_dataset_path
    from ..families import family_for
    from .sweep import ReferenceScores, _usable

    cfg, stats = agent.cfg, agent.stats
    spec = family_for(env).env_entry(env)
    ds = cfg.dataset_id
    source = f"dataset:{ds}"
    lo, hi = getattr(stats, "ref_min_score", None), getattr(stats, "ref_max_score", None)
    try:
        trained_env_id = family_for(cfg.env).env_entry(cfg.env).env_id
    except ValueError:
        trained_env_id = None
    if _usable(lo, hi) and trained_env_id in (None, spec.env_id):
        return ReferenceScores(float(lo), float(hi), source)
    try:
        info = dataset_info(resolve_dataset_path(ds, root=cfg.dataset_root, download=download))
    except FileNotFoundError:
        hint = "" if download or ds.startswith("defog/") else " (`defog eval --download` fetches a hub dataset)"
        note = f"dataset {ds!r} is not on this machine{hint}"
    except (ValueError, NotImplementedError) as err:  # DatasetError: damaged metadata
        note = f"dataset {ds!r} cannot be read ({' '.join(str(err).split())[:200]})"
    else:
        recorded_on = info.env_id or trained_env_id
        if recorded_on not in (None, spec.env_id):
            note = f"dataset {ds!r} was recorded on {recorded_on!r}, not {spec.env_id!r}"
        elif _usable(info.ref_min_score, info.ref_max_score):
            return ReferenceScores(float(info.ref_min_score), float(info.ref_max_score), source)
        elif info.ref_min_score is None or info.ref_max_score is None:
            note = f"dataset {ds!r} has no ref_min_score/ref_max_score"
        else:
            note = f"dataset {ds!r} has unusable reference returns ({info.ref_min_score!r}, {info.ref_max_score!r})"
    return ReferenceScores.builtin(spec.name, spec.ref_min_score, spec.ref_max_score, note)


def evaluate_checkpoints(specs, *, drop_rates, episodes, max_steps, seed, target_return, out, progress=True,
                         markov=None, env=None, workers=None, device="cpu", download=False, random_rates=(),
                         exploration_type="deterministic", predictor=None, zero_span=False, plot=True):
    """Sweep each checkpoint over the drop conditions; write its json / csv under ``out`` and, with
    ``plot`` (the default), ``out/drop_curve.png`` of them all. Returns ``(sweeps, png)``, ``png``
    ``None`` without ``plot`` (a caller that draws one figure of several calls)."""
    from ..agents import load_agent
    from .plot import plot_drop_curves
    from .sweep import evaluate_drop_rates

    out = Path(out)
    sweeps = []
    fill_transform = None
    if predictor is not None:
        from ..envs import PredictedFrameTransform
        from ..modules import DynamicsModel

        model = DynamicsModel.from_checkpoint(predictor)
        fill_transform = lambda: PredictedFrameTransform(model, zero_span=zero_span)  # noqa: E731
    elif zero_span:
        raise ValueError("--zero-span sets the span of predicted frames: it needs --predictor")
    for spec in specs:
        name, _, path = spec.rpartition("=")
        agent = load_agent(path, name=name or None)
        if str(device) != "cpu":
            from ..devices import resolve_device

            agent.policy.to(resolve_device(str(device)))
        agent_env = env or agent.cfg.env
        check_agent_env(agent, agent_env)
        ref = reference_scores(agent, agent_env, download=download)
        if ref.source == "none":
            print(f"defog eval: warning: {agent.name}: {ref.describe()}", file=sys.stderr)
        else:
            print(f"{agent.name}: {ref.describe()}")
        rates = list(agent.cfg.eval_drop_rates) if drop_rates is None else drop_rates
        conds = (rates if markov is None else [markov_with_rate(r, markov) for r in rates]) + list(random_rates)
        sweep = evaluate_drop_rates(
            agent.inference, agent_env, drop_rates=conds, episodes=episodes, seed=seed,
            target_return=target_return or agent.cfg.target_return, max_steps=max_steps,
            agent=agent.name, progress=progress, workers=workers, reference=ref, exploration_type=exploration_type,
            fill_transform=fill_transform,
        )
        sweep.train_process = agent.train_process
        stem = agent.name.replace("/", "_")
        sweep.to_json(out / f"{stem}.json")
        sweep.to_csv(out / f"{stem}.csv")
        sweeps.append(sweep)
    if not plot:
        return sweeps, None
    rows = [r for s in sweeps for r in s.summary()]
    return sweeps, plot_drop_curves(rows, out / "drop_curve.png")


def run(args: argparse.Namespace) -> int:
    from ..data.minari import DownloadError
    from ..devices import set_num_threads
    from ..interrupt import exit_code

    started = time.time()
    try:
        set_num_threads(args.num_threads)
        rates = None if args.drop_rates is None else parse_rates(args.drop_rates)
        sweeps, png = evaluate_checkpoints(
            args.checkpoints, drop_rates=rates, episodes=args.episodes, max_steps=args.max_steps,
            seed=args.seed, target_return=args.target_return, out=args.out,
            progress=not args.no_progress, markov=None if args.markov is None else float(args.markov),
            env=args.env, workers=args.workers, device=args.device, download=args.download,
            random_rates=parse_random_rates(args.random_rate), exploration_type=args.exploration_type,
            predictor=args.predictor, zero_span=args.zero_span,
        )
    except (ValueError, FileNotFoundError, DownloadError) as err:
        print(f"defog eval: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:  # Ctrl-C / SIGTERM: the env workers are shut down on the way out
        done = sorted(p.name for p in Path(args.out).glob("*.json") if p.stat().st_mtime >= started)
        print(f"interrupted: {len(done)} checkpoint(s) evaluated, in {args.out}" + (f" ({', '.join(done)})" if done
              else "") + "; rerun the same command to evaluate again")
        return exit_code(err)
    print(format_matrix(sweeps) if len(sweeps) > 1 else format_table(sweeps[0].summary()))
    print(f"plot: {png}")
    return 0


def _norm(x: float) -> str:
    """A normalised score for the tables: ``-`` when there is none (NaN)."""
    return "-" if x != x else f"{x:.1f}"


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
            cells.append("-" if r is None else f"{r['return_mean']:.0f} ({_norm(r['normalized_mean'])})")
        lines.append(f"{c:>6}" + "".join(f"{x:>{max(w, 16)}}" for x in cells))
    return "\n".join(lines)


def format_table(rows) -> str:
    w = max([len("agent")] + [len(r["agent"]) for r in rows]) + 2
    head = f"{'agent':<{w}}{'drop':>6}{'return':>10}{'± sem':>9}{'norm':>8}"
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['agent']:<{w}}{r['condition']:>6}{r['return_mean']:>10.1f}{r['return_sem']:>9.1f}"
            f"{_norm(r['normalized_mean']):>8}"
        )
    return "\n".join(lines)
