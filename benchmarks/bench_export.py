"""Batch-1 step latency of an exported DeFog policy (``defog export``) vs the eager controller.

One action per call from the full step (held frame, return-to-go, K-step context, policy), at
the ``hopper-medium-small`` preset (hidden 64, 2 layers, K 20; random weights: latency does not
depend on them), medians over ``--reps`` steps after a warm-up, ``--threads`` torch threads:

- ``controller``: :class:`~torchrl_defog.deploy.DeFogController` ``act`` (input checks included);
- ``step_eager``: :class:`~torchrl_defog.deploy.DeFogStep` called directly;
- ``program``: the ``torch.export`` file (``torch.export.load(...).module()``);
- ``torchscript``: the ``torch.jit.trace`` fallback;
- ``aoti``: the AOTInductor package (``--format aoti``; compiling it takes ~35 s on 2 cores,
  skipped with ``--no-aoti``).

Target: an exported batch-1 step at most 0.5 ms at the small preset.

    python benchmarks/bench_export.py [--preset hopper-medium-small] [--threads 1] [--reps 500] [--no-aoti]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch


def _policy(preset: str):
    from torchrl_defog.configs import get_preset
    from torchrl_defog.deploy import DeFogController
    from torchrl_defog.trainers.recipe import build_policy

    cfg = get_preset(preset)

    class Stats:
        obs_dim, act_dim = 11, 3
        obs_mean, obs_std = torch.zeros(11), torch.ones(11)

    torch.manual_seed(0)
    _, policy = build_policy(cfg, Stats)
    return DeFogController(policy.eval(), context_len=cfg.context_len), cfg


def _time_steps(fn, reps: int) -> float:
    for _ in range(30):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def _stepper(f, inputs, state):
    box = [tuple(state)]

    def one():
        with torch.inference_mode():
            out = f(*inputs, *box[0])
        box[0] = tuple(out[1:])

    return one


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="hopper-medium-small")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=500)
    ap.add_argument("--no-aoti", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from torchrl_defog.deploy.export import _load, export_policy

    ctrl, cfg = _policy(args.preset)
    step = ctrl.step_module
    obs = torch.randn(11)
    inputs = (  # one on-time frame per step
        obs.unsqueeze(0), torch.ones(1, dtype=torch.bool), torch.zeros(1, dtype=torch.long), torch.zeros(1),
        torch.zeros(1, dtype=torch.bool), torch.full((1,), 3600.0), torch.full((1,), float("nan")),
    )
    ctrl.reset(obs, 3600.0)
    results = {"controller": _time_steps(lambda: ctrl.act(obs, 1.0), args.reps),
               "step_eager": _time_steps(_stepper(step, inputs, step.initial_state(1)), args.reps)}
    formats = ["program", "torchscript"] + ([] if args.no_aoti else ["aoti"])
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in formats:
            path = Path(tmp) / f"policy_{fmt}.pt2"
            t0 = time.perf_counter()
            export_policy(ctrl, path, batch_size=1, format=fmt)
            build = time.perf_counter() - t0
            fn, meta = _load(path)
            state = [torch.zeros(s["shape"], dtype=getattr(torch, s["dtype"])) for s in meta["state"]]
            results[fmt] = _time_steps(_stepper(fn, inputs, state), args.reps)
            print(f"  {fmt}: export {build:.1f} s")
    print(f"{args.preset} (hidden {cfg.hidden}, {cfg.n_layer} layers, K {cfg.context_len}), batch 1, "
          f"{args.threads} thread(s), median of {args.reps} steps:")
    for name, ms in results.items():
        print(f"  {name:12s} {ms:7.3f} ms/step")


if __name__ == "__main__":
    main()
