"""``defog remote``: return versus loss rate and versus delay through real UDP sockets.

For every checkpoint (``NAME=PATH``) an operator process runs the controller; this process is
the robot (the MuJoCo env, real time, one control step per ``dt``). Conditions: one Bernoulli
link per ``--loss`` rate (no delay), one per ``--delay-ms`` mean (exponential delays, no loss),
and any ``--link SPEC`` (``ge:P_GB:P_BG[:LOSS_GOOD:LOSS_BAD[:DELAY_MS]]`` bursts,
``trace:FILE`` recorded arrival times). Writes ``remote.csv`` / ``remote.json`` and
``remote.png`` (return vs loss rate, return vs mean delay) to ``--out``. With ``--predictor
dynamics.pt`` (``defog dynamics``) every operator fills lost and late frames with the model's
rollouts (``--zero-span``: span 0 with a predicted frame).
"""
from __future__ import annotations

import sys

HELP = "run the env and the controller in two processes over a lossy, late UDP link on localhost"


def add_arguments(p) -> None:
    p.add_argument("checkpoints", nargs="+", metavar="NAME=CKPT", help="policies to compare, e.g. DeFog=runs/defog/final.pt")
    p.add_argument("--loss", type=float, nargs="*", default=[0.0, 0.3, 0.6, 0.9], help="Bernoulli loss rates")
    p.add_argument("--delay-ms", type=float, nargs="*", default=[8.0, 16.0, 32.0], help="mean delays (ms), no loss")
    p.add_argument("--link", action="append", default=[], help="extra link spec (ge:..., trace:FILE), repeatable")
    p.add_argument("--episodes", type=int, default=2, help="episodes per policy and link")
    p.add_argument("--max-steps", type=int, default=500, help="cap on an episode's steps")
    p.add_argument("--deadline-ms", type=float, default=None, help="reply deadline after a step starts (default: the env's dt)")
    p.add_argument("--operator-timeout", type=float, default=2.0, help="seconds without any reply before the robot gives up")
    p.add_argument("--seed", type=int, default=0, help="seed of the envs and the links")
    p.add_argument("--predictor", default=None, metavar="PATH",
                   help="dynamics model (dynamics.pt from `defog dynamics`): every operator predicts lost frames "
                        "and rolls late ones forward through the actions sent since (default: none, frames held)")
    p.add_argument("--zero-span", action="store_true", help="with --predictor: feed drop span 0 with a predicted frame")
    p.add_argument("--out", default="remote", help="output directory (tables and plot)")


def _conditions(args) -> list:
    conds = [(f"bernoulli:{p:g}", p, 0.0) for p in args.loss]
    conds += [(f"bernoulli:0:{d:g}", 0.0, d) for d in args.delay_ms if d > 0]
    for spec in args.link:
        conds.append((spec, None, None))
    return conds


def start_operator(checkpoint: str, *, dt: float, idle_s: float = 30.0, fail_after=None, start_timeout: float = 120.0,
                   predictor=None, zero_span: bool = False):
    """``(process, port)`` of an operator child process serving ``checkpoint`` (with the dynamics
    model at the path ``predictor``, if given) on 127.0.0.1."""
    import multiprocessing as mp

    from .remote import OperatorLost, operator_main

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=operator_main, args=(checkpoint, child),
                       kwargs=dict(dt=dt, idle_s=idle_s, fail_after=fail_after,
                                   predictor=None if predictor is None else str(predictor), zero_span=zero_span),
                       daemon=True)
    proc.start()
    if not parent.poll(start_timeout):
        proc.terminate()
        raise OperatorLost(f"the operator for {checkpoint} did not start within {start_timeout:.0f} s")
    kind, value = parent.recv()
    if kind == "error":
        proc.join(5)
        raise ValueError(f"operator could not load {checkpoint}: {value}")
    return proc, int(value)


def stop_operator(proc, timeout: float = 10.0) -> None:
    proc.join(timeout)
    if proc.is_alive():
        proc.terminate()
        proc.join(5)


def run(args) -> int:
    import json
    from pathlib import Path

    import gymnasium as gym
    import numpy as np

    from ..families import family_for
    from .link import make_injector
    from .remote import OperatorLost, RobotLink, env_dt, run_robot_episode

    named = []
    for item in args.checkpoints:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = Path(item).parent.name or item, item
        if not Path(path).is_file():
            print(f"defog remote: error: checkpoint {path!r} does not exist", file=sys.stderr)
            return 2
        named.append((name, path))
    if args.zero_span and args.predictor is None:
        print("defog remote: error: --zero-span feeds span 0 with a predicted frame; it needs --predictor PATH",
              file=sys.stderr)
        return 2
    if args.predictor is not None and not Path(args.predictor).is_file():
        print(f"defog remote: error: predictor {args.predictor!r} does not exist (train one with `defog dynamics`)",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, path in named:
        from ..trainers.checkpoint import load_checkpoint

        env_name = load_checkpoint(Path(path))["config"]["env"]
        env_id = family_for(env_name).env_entry(env_name).env_id
        env = gym.make(env_id)
        dt = env_dt(env)
        deadline = dt if args.deadline_ms is None else args.deadline_ms / 1000.0
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        try:
            proc, port = start_operator(path, dt=dt, predictor=args.predictor, zero_span=args.zero_span)
        except (ValueError, OperatorLost) as err:
            print(f"defog remote: error: {err}", file=sys.stderr)
            env.close()
            return 2 if isinstance(err, ValueError) else 3
        try:
            link = RobotLink(port, env=env_name, obs_dim=obs_dim, act_dim=act_dim, max_steps=args.max_steps)
            episode = 0
            for spec, loss, delay in _conditions(args):
                injector = make_injector(spec, seed=args.seed)
                eps = []
                for e in range(args.episodes):
                    episode += 1
                    eps.append(run_robot_episode(link, env, injector, episode=episode, seed=args.seed + e,
                                                 max_steps=args.max_steps, dt=dt, deadline_s=deadline,
                                                 operator_timeout_s=args.operator_timeout))
                rets = [x.ret for x in eps]
                steps = sum(x.steps for x in eps)
                row = dict(policy=name, link=spec, loss=loss, mean_delay_ms=delay, predictor=args.predictor,
                           zero_span=bool(args.zero_span), episodes=len(eps),
                           return_mean=float(np.mean(rets)), return_std=float(np.std(rets)),
                           steps=steps, on_time=sum(x.on_time for x in eps) / max(steps, 1),
                           measured_loss=sum(x.frames_lost for x in eps) / max(steps, 1),
                           measured_delay_ms=float(np.mean([x.mean_sent_delay_ms for x in eps])))
                rows.append(row)
                print(f"{name:8s} {spec:22s} return {row['return_mean']:8.1f} +- {row['return_std']:6.1f}  "
                      f"on time {row['on_time']:.2f}  lost {row['measured_loss']:.2f}  "
                      f"delay {row['measured_delay_ms']:.1f} ms", flush=True)
            link.close()
        except (OperatorLost, ValueError) as err:   # lost operator / refused at the handshake
            print(f"defog remote: error: {err}", file=sys.stderr)
            return 3 if isinstance(err, OperatorLost) else 2
        finally:
            stop_operator(proc)
            env.close()
    (out / "remote.json").write_text(json.dumps(rows, indent=1))
    keys = list(rows[0]) if rows else []
    with open(out / "remote.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join("" if r[k] is None else str(r[k]) for k in keys) + "\n")
    _plot(rows, out / "remote.png")
    print(f"wrote {out / 'remote.csv'}, {out / 'remote.json'}, {out / 'remote.png'}")
    return 0


def _plot(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    for name in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == name]
        lo = sorted((r["loss"], r["return_mean"], r["return_std"]) for r in mine if r["mean_delay_ms"] == 0.0)
        de = sorted((r["mean_delay_ms"], r["return_mean"], r["return_std"]) for r in mine if r["loss"] == 0.0)
        for ax, pts in ((a, lo), (b, de)):
            if pts:
                x, y, s = zip(*pts)
                ax.errorbar(x, y, yerr=s, marker="o", capsize=3, label=name)
    a.set_xlabel("packet loss rate (Bernoulli)")
    b.set_xlabel("mean packet delay (ms, exponential)")
    for ax in (a, b):
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("through UDP on localhost, reply deadline = dt")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
