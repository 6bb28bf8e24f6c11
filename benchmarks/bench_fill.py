"""Added batch-1 latency of the predicted-frame fill: ``DeFogController.act`` with and without a predictor.

The policy is a ``--preset`` one (default ``hopper-medium-base``: hidden 64, 2 layers, K 20,
max drop span 64; random weights: latency does not depend on them), the predictor the default
``defog dynamics`` model (3x256 SiLU MLP, one member, Hopper's 11 + 3 inputs). Three streams of
frames, each timed for both controllers:

- ``on time``: every frame arrives with age 0 (the fill runs no model step);
- ``lost``: every frame is lost (one model step per act: the previous estimate moved forward);
- ``late 3``: every frame arrives 3 steps old (three model steps: rolled through the 3 actions
  sent since).

Each cell is the median of ``--reps`` steps after a warm-up; ``--repeats`` rounds alternate
which controller goes first; the table gives the median over rounds and the added latency
(the median of the per-round differences). ``--formats program aoti`` also times the exported
files (``defog export`` with and without ``--predictor``, through ``load_exported``) on the same
streams; ``--export-dir DIR`` keeps them there and reuses them on the next run (an AOTInductor
build takes ~40 s per file on 2 cores).

    python benchmarks/bench_fill.py [--preset hopper-medium-base] [--threads 1] [--reps 300] [--repeats 5]
        [--formats program aoti] [--export-dir DIR]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

STREAMS = {"on time": dict(lost=False, age=0), "lost": dict(lost=True, age=0), "late 3": dict(lost=False, age=3)}


def _median_step_ms(ctrl, stream: dict, reps: int, obs: torch.Tensor) -> float:
    ctrl.reset(obs, 3600.0)
    frame = None if stream["lost"] else obs
    for k in range(1, 21):                          # warm-up (an age is at most the steps since reset)
        ctrl.act(frame, 1.0, age=min(stream["age"], k))
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        ctrl.act(frame, 1.0, age=stream["age"])
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def main() -> None:
    from bench_export import _policy
    from machine import describe

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="hopper-medium-base")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--formats", nargs="*", default=[], choices=("program", "aoti", "torchscript"),
                    help="also time these exported formats")
    ap.add_argument("--export-dir", default=None, help="keep the exported files here and reuse them")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from torchrl_defog.deploy import DeFogController, export_policy, load_exported
    from torchrl_defog.modules import DynamicsModel

    plain, cfg = _policy(args.preset)
    torch.manual_seed(1)
    model = DynamicsModel(11, 3).eval()           # the `defog dynamics` default: 3x256, one member
    net = plain.step_module.net
    from torchrl_defog.modules import make_defog_policy

    filled = DeFogController(make_defog_policy(net), context_len=cfg.context_len, predictor=model)
    pairs = {"controller": (plain, filled)}
    tmp = tempfile.TemporaryDirectory()
    where = Path(args.export_dir or tmp.name)
    where.mkdir(parents=True, exist_ok=True)
    for fmt in args.formats:
        for name, ctrl in (("plain", plain), ("filled", filled)):
            path = where / f"{args.preset}_{fmt}_{name}.pt2"
            if not path.is_file():
                t = time.perf_counter()
                export_policy(ctrl, path, format=fmt)
                print(f"  exported {path.name} in {time.perf_counter() - t:.0f} s", flush=True)
        pairs[fmt] = tuple(load_exported(where / f"{args.preset}_{fmt}_{n}.pt2") for n in ("plain", "filled"))
    obs = torch.randn(11)
    print(describe(args.threads), flush=True)
    cells = {(p, s, v): [] for p in pairs for s in STREAMS for v in (0, 1)}
    t0 = time.perf_counter()
    for r in range(args.repeats):
        order = (0, 1) if r % 2 == 0 else (1, 0)
        for p, pair in pairs.items():
            for s, stream in STREAMS.items():
                for v in order:
                    cells[p, s, v].append(_median_step_ms(pair[v], stream, args.reps, obs))
        print(f"  round {r + 1}/{args.repeats} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"{args.preset} (hidden {cfg.hidden}, {cfg.n_layer} layers, K {cfg.context_len}), predictor "
          f"{model.depth}x{model.hidden}, batch 1, {args.threads} thread(s), medians of {args.reps} steps, "
          f"{args.repeats} rounds in alternating order ({time.perf_counter() - t0:.0f} s):")
    print("| path | frames | without predictor (ms) | with predictor (ms) | added (ms) |")
    print("|---|---|---|---|---|")
    for p in pairs:
        for s in STREAMS:
            off, on = cells[p, s, 0], cells[p, s, 1]
            added = statistics.median(b - a for a, b in zip(off, on))
            print(f"| {p} | {s} | {statistics.median(off):.3f} | {statistics.median(on):.3f} | {added:+.3f} |")
    tmp.cleanup()


if __name__ == "__main__":
    main()
