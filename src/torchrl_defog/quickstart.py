"""``defog quickstart``: the main job, end to end, on 2 CPU cores.

1. regenerate the default dataset (Hopper medium) from the bundled behaviour policy;
2. train DeFog (main stage + freeze-trunk) and a vanilla Decision Transformer, ``small`` preset;
3. evaluate DeFog, DeFog without finetuning and DT across test drop rates 0.0 ... 0.9 (with
   ``--predictor`` also a dynamics model, trained beside them, and DeFog and DT with the lost
   frames predicted: :class:`~torchrl_defog.envs.PredictedFrameTransform`);
4. write the table (CSV/JSON) and the plot ``drop_curve.png``.

``--fills predicted`` trains DeFog on predicted fills instead (``RunConfig.predictor``: the
dropped frames of its training windows are a dynamics model's rollouts through the dataset's
actions) and evaluates it with the same model filling the lost frames, spans kept: the model is
trained first, beside DT, and DeFog starts when it is saved.

The two trainings run side by side, one process each with one torch thread (``--jobs 2``, the
default): on 2 cores that is the fastest way on a quiet machine and the one that does not stall on
a busy one (``BENCHMARKS.md``, "Threads"). ``--jobs 1`` trains them one after the other in this
process.

Re-running it reuses what is already there (dataset, finished runs) and resumes an interrupted
training from its checkpoint. Ctrl-C and SIGTERM (a scheduler, ``timeout``, a container stop) stop
it the same way: a training saves its checkpoint after the step under way; the exit status is 130
after Ctrl-C, 143 after SIGTERM.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

#: the predictor's Adam steps in the quickstart (the `defog dynamics` default is 20000)
PREDICTOR_STEPS = 10000
#: how often it saves its checkpoint (a kill loses at most this many steps, about 3 s on 2 cores;
#: a save is a few milliseconds)
PREDICTOR_SAVE_EVERY = 500

#: ``--fills``: what DeFog's dropped training frames hold
FILLS = ("held", "predicted")

HELP = "the main job: generate Hopper medium, train DeFog + DT (small preset), sweep drop rates, plot"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .configs import RunConfig, field_docs

    p.add_argument("--out", default="runs/quickstart",
                   help="output directory: the dataset (data/), the two runs (defog/, dt/), the sweeps and plot (eval/)")
    p.add_argument("--env", default="hopper", help="MuJoCo env of the dataset and the runs")
    p.add_argument("--level", default="medium", help="dataset level")
    p.add_argument("--preset", default=None, help="training preset (default: <env>-<level>-small)")
    p.add_argument("--seed", type=int, default=0, help="seed of the dataset, both runs and the evaluation")
    p.add_argument("--steps", type=int, default=None, help="main-stage steps of both runs (default: the preset's)")
    p.add_argument("--finetune-steps", type=int, default=None,
                   help="DeFog's freeze-trunk steps (default: the preset's; DT has no such stage)")
    p.add_argument("--episodes", type=int, default=None, help="eval episodes per drop rate (default: the preset's)")
    p.add_argument("--data-steps", type=int, default=None, help="dataset size in transitions (default: the level's)")
    p.add_argument("--drop-rates", default="0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9",
                   help="comma-separated test drop rates")
    p.add_argument("--max-steps", type=int, default=1000, help="eval episode cap")
    p.add_argument("--num-threads", type=int, default=RunConfig.num_threads, metavar="N",
                   help=field_docs()["num_threads"])
    p.add_argument("--jobs", type=int, default=2, metavar="N",
                   help="trainings run side by side, one process each (1: one after the other, in this process)")
    p.add_argument("--predictor", action="store_true",
                   help="also train a dynamics model (defog dynamics) and sweep DeFog and DT with lost frames "
                        "predicted from the last delivered one through the actions sent since")
    p.add_argument("--fills", choices=FILLS, default="held",
                   help="what DeFog's dropped training frames hold: 'held' the last delivered frame (the paper), "
                        "'predicted' a dynamics model's rollout through the dataset's actions (the model is "
                        "trained first; DeFog is then tested with it filling the lost frames, spans kept)")
    p.add_argument("--predictor-steps", type=int, default=PREDICTOR_STEPS, metavar="N",
                   help="with --predictor or --fills predicted: the dynamics model's Adam steps")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from .configs import get_preset
    from .eval.eval_cmd import parse_rates

    t0 = time.perf_counter()
    out = Path(args.out)
    progress = not args.no_progress
    try:
        if args.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
        if args.predictor_steps < 1:
            raise ValueError(f"--predictor-steps must be >= 1, got {args.predictor_steps}")
        rates = parse_rates(args.drop_rates)
        overrides = {"seed": args.seed, "dataset_root": str(out / "data")}
        if args.steps is not None:
            overrides["steps"] = args.steps
        if args.finetune_steps is not None:
            overrides["finetune_steps"] = args.finetune_steps
        if args.episodes is not None:
            overrides["eval_episodes"] = args.episodes
        base = get_preset(args.preset or f"{args.env}-{args.level}-small", num_threads=args.num_threads, **overrides)
    except ValueError as err:
        print(f"defog quickstart: error: {err}", file=sys.stderr)
        return 2
    from .devices import set_num_threads
    from .interrupt import exit_code

    set_num_threads(base.num_threads)  # the evaluation's too, when both runs are reused
    try:
        return _stages(args, base, out, rates, progress, t0)
    except KeyboardInterrupt as err:  # Ctrl-C / SIGTERM outside training (a training saves its own checkpoint)
        print(f"interrupted: rerun the same command to continue (it reuses the dataset and the trained runs in "
              f"{out})")
        return exit_code(err)


def _stages(args, base, out: Path, rates, progress: bool, t0: float) -> int:
    from .configs import METHODS
    from .datasets import collect_dataset, dataset_id_for
    from .eval.eval_cmd import evaluate_checkpoints, format_matrix
    from .interrupt import exit_code
    from .trainers.recipe import train_run

    data_root = out / "data"
    # 1. data
    ds_dir = data_root / dataset_id_for(base.env, base.level)
    if not ds_dir.exists():
        print(f"[1/3] generating {dataset_id_for(base.env, base.level)} from the bundled policy")
        r = collect_dataset(base.env, base.level, steps=args.data_steps, seed=args.seed, out=data_root,
                            progress=progress)
        print(f"      {r.episodes} episodes, {r.transitions} transitions, mean return "
              f"{r.mean_return:.1f} (normalised {r.normalized_score:.1f}) in {r.seconds:.1f} s")
    else:
        print(f"[1/3] reusing dataset {ds_dir}")

    # 2. training
    from .trainers.algorithms import for_method

    predicted_fills = args.fills == "predicted"
    predictor = out / "dynamics" / "dynamics.pt" if args.predictor or predicted_fills else None
    runs, todo = {}, []
    if predictor is not None and predictor.exists():
        print(f"[2/3] reusing the dynamics model: {predictor}")
    elif predictor is not None:
        resume = (predictor.parent / "dynamics_checkpoint.pt").exists()
        # (DeFog on predicted fills waits for it: first in the list, so one after the other trains it first)
        todo.append(("dynamics", _train_predictor, (base, predictor.parent, args.seed, args.predictor_steps), None))
        print(f"[2/3] training the dynamics model ({args.predictor_steps} steps)" + (" (resuming)" if resume else ""))
    for method in ("defog", "dt"):
        cfg, _ = for_method(base, method)  # DT does not read --finetune-steps: the preset's value stays
        name, after = method, None
        if method == "defog" and predicted_fills:  # its own directory: a held-frame run there is another agent
            cfg, name, after = cfg.replace(predictor=str(predictor.resolve())), "defog_predicted", "dynamics"
        run_dir = runs[method] = out / name
        if (run_dir / "final.pt").exists():
            print(f"[2/3] reusing trained {name}: {run_dir / 'final.pt'}")
            continue
        resume = (run_dir / "checkpoint.pt").exists()
        stages = METHODS.get(method).stages(cfg)
        todo.append((name, _train_one, (cfg, run_dir, resume), after if any(t[0] == after for t in todo) else None))
        print(f"[2/3] training {name} ({' + '.join(f'{s.steps(cfg)} {s.name}' for s in stages)} steps"
              + (", dropped frames predicted" if cfg.predictor else "") + ")"
              + (" (resuming)" if resume else "") + (" once the dynamics model is saved" if todo[-1][3] else ""))
    stopped_here = False
    if len(todo) > 1 and args.jobs > 1:
        results, stopped_here = _train_side_by_side(todo, min(args.jobs, len(todo)))
    else:
        results = {}
        for name, fn, fn_args, _ in todo:  # listed with each training after the one it waits for
            results[name] = fn(*fn_args, progress=progress)
            if results[name].get("interrupted"):
                break
    stopped = [str(res["checkpoint"]) for res in results.values() if res.get("interrupted")]
    if stopped or stopped_here:
        print(f"interrupted: rerun the same command to resume from {', '.join(stopped) or 'the start'}")
        return exit_code()

    # 3. evaluation
    print(f"[3/3] evaluating at drop rates {rates}, {base.eval_episodes} episodes each")
    defog = runs["defog"]
    # one call per way of filling a lost frame: (specs, predictor, zero_span)
    if predicted_fills:  # DeFog trained on predicted fills is tested with them, spans kept (as trained)
        calls = [([f"DeFog, predicted fills={defog / 'final.pt'}",
                   f"DeFog, predicted fills (no finetune)={defog / 'main.pt'}"], predictor, False),
                 ([f"DT={runs['dt'] / 'final.pt'}"], None, False)]
        if args.predictor:
            calls.append(([f"DT + predictor={runs['dt'] / 'final.pt'}"], predictor, True))
    else:
        calls = [([f"DeFog={defog / 'final.pt'}", f"DeFog (no finetune)={defog / 'main.pt'}",
                   f"DT={runs['dt'] / 'final.pt'}"], None, False)]
        if args.predictor:  # the same checkpoints, lost frames predicted (DeFog sees them with span 0)
            calls.append(([f"DeFog + predictor={defog / 'final.pt'}", f"DT + predictor={runs['dt'] / 'final.pt'}"],
                          predictor, True))
    sweeps = []
    for specs, fill, zero_span in calls:  # one plot of every agent, drawn once below
        more, _ = evaluate_checkpoints(
            specs, drop_rates=rates, episodes=base.eval_episodes, max_steps=args.max_steps, seed=args.seed,
            target_return=None, out=out / "eval", progress=progress, predictor=fill, zero_span=zero_span,
            plot=False,
        )
        sweeps += more
    from .eval.plot import plot_drop_curves

    png = plot_drop_curves([r for sw in sweeps for r in sw.summary()], out / "eval" / "drop_curve.png")
    print("return (normalised score) per test drop rate:")
    print(format_matrix(sweeps))
    print(f"plot: {png}\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


def _train_one(cfg, run_dir, resume: bool, progress: bool = False) -> dict:
    """One training (in this process or a worker: one torch thread; a worker shows no progress
    bar, two would interleave), the result's paths as strings."""
    from .devices import set_num_threads
    from .trainers.recipe import train_run

    set_num_threads(cfg.num_threads)
    t0 = time.perf_counter()
    res = train_run(cfg, run_dir, resume=resume, progress=progress)
    out = {k: (str(v) if isinstance(v, Path) else v) for k, v in res.items()}
    out["seconds"] = time.perf_counter() - t0
    return out


def _train_predictor(base, out_dir: Path, seed: int, steps: int, progress: bool = False) -> dict:
    """The dynamics model of the quickstart's dataset (``defog dynamics``'s recipe, ``steps``
    Adam steps): resumable from ``dynamics_checkpoint.pt``, saved weights-only with its
    open-loop report."""
    import json

    from .data import load_dataset
    from .datasets import dataset_id_for
    from .devices import set_num_threads
    from .io import atomic_write_text
    from .trainers.dynamics import DynamicsConfig, train_dynamics

    set_num_threads(base.num_threads)
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = load_dataset(dataset_id_for(base.env, base.level), root=base.dataset_root)
    # one network, not the default five: the main job stays within its few minutes (five networks
    # predict better, BENCHMARKS.md / RESULTS.md, for about five times the CPU)
    model, report = train_dynamics(data, DynamicsConfig(steps=steps, ensemble_size=1, seed=seed), progress=progress,
                                   checkpoint=out_dir / "dynamics_checkpoint.pt",
                                   save_every=PREDICTOR_SAVE_EVERY)
    model.save(out_dir / "dynamics.pt", report=report)
    atomic_write_text(out_dir / "dynamics.json", json.dumps(report, indent=1))
    return {"final": str(out_dir / "dynamics.pt"), "seconds": time.perf_counter() - t0}


def _train_side_by_side(todo: list, jobs: int) -> tuple:
    """The trainings of ``todo`` (``(name, fn, args, after)``: ``after`` the name of a training it
    waits for, or None) in ``jobs`` worker processes (spawned: nothing of this process's torch
    state is inherited): ``(name -> the training's result, whether a stop came)``. A training
    that waits starts when the one it waits for has finished, in the worker that frees first;
    if that one was stopped, it does not start. Ctrl-C / SIGTERM here is forwarded to the
    workers, whose trainings save their checkpoints after the step under way, as in this process."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from .interrupt import pool_initializer, run_task, stop_workers

    together = "side by side" if jobs == len(todo) else f"{jobs} at a time"
    print(f"      {len(todo)} trainings {together}, one process and one torch thread each "
          "(--jobs 1: one after the other)", flush=True)
    results, waiting = {}, [t for t in todo if t[3] is not None]
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                             initializer=pool_initializer) as pool:
        futures = {pool.submit(run_task, fn, *fn_args): name for name, fn, fn_args, after in todo if after is None}
        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    name = futures[future]
                    results[name] = res = future.result()
                    if res.get("interrupted"):
                        continue
                    print(f"      {name} trained in {res['seconds']:.0f} s: {res['final']}", flush=True)
                    for task in [t for t in waiting if t[3] == name]:
                        waiting.remove(task)
                        started = pool.submit(run_task, task[1], *task[2])
                        futures[started] = task[0]
                        pending.add(started)
        except KeyboardInterrupt:
            stop_workers(pool)  # forward the stop, wait for the workers' checkpoints
            for future, name in futures.items():
                if name not in results and future.done() and not future.cancelled():
                    try:
                        results[name] = future.result()
                    except BaseException:  # noqa: BLE001 - stopped before it saved anything
                        pass
            return results, True
        except Exception:  # a training failed (a bad checkpoint, a busy run): the others save and stop, then the error
            stop_workers(pool)
            raise
    return results, False


def main(argv=None) -> int:
    """``python -m torchrl_defog.quickstart ARGS``: ``defog quickstart ARGS``."""
    from .interrupt import sigterm_as_interrupt

    p = argparse.ArgumentParser(prog="defog quickstart", description=HELP)
    add_arguments(p)
    args = p.parse_args(argv)
    with sigterm_as_interrupt():
        return run(args)


if __name__ == "__main__":
    sys.exit(main())
