"""Training steps/s against torch's intra-op threads, on a quiet machine and beside a busy process.

The question behind ``--num-threads``'s default: with the ``small`` and ``base`` presets (a
2-layer, 64-wide transformer, batches of 32 / 64), does a second intra-op thread help, and what
does it cost when another process wants a core? Each measurement is a fresh process (``--child``)
training the preset's main stage through :func:`~torchrl_defog.trainers.train_run` for
``--seconds`` of wall time after ``--warmup`` steps; steps/s is the steps of that window over its
wall time. Conditions:

- ``quiet``: nothing else of this script runs;
- ``busy``: one competing process spins on one core (a pure-Python loop) for the whole
  measurement, as another job on a shared machine would.

Rounds alternate the order of the conditions and of the thread counts; the table gives medians.
Stop other jobs first (``uptime`` should show a load near 0) and name the CPU with the figures
(the first line printed).

    python benchmarks/bench_threads.py [--presets hopper-medium-small hopper-medium-base]
        [--threads 1 2] [--conditions quiet busy] [--repeats 3] [--seconds 8]
        [--dataset-root results/base/data]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPIN = "while True: pass"


def child(preset: str, threads: int, seconds: float, warmup: int, dataset_root: str) -> dict:
    """One measurement in this process: the preset's main stage with ``threads`` intra-op threads."""
    import torch

    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers import OfflineTrainer, recipe

    torch.set_num_threads(threads)
    window = {}

    class Timed(OfflineTrainer):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.register_op("post_step", self._time)

        def _time(self, tr, logs):
            now = time.perf_counter()
            if tr.step == warmup:
                window.update(t0=now, s0=tr.step, c0=time.process_time())
            elif "t0" in window and now - window["t0"] >= seconds:
                window.update(t1=now, s1=tr.step, c1=time.process_time())
                tr.request_stop("timed")

    cfg = get_preset(preset, dataset_root=dataset_root, logger="none", steps=1_000_000, finetune_steps=0,
                     eval_every=0, checkpoint_every=0, num_threads=threads)
    original = recipe.OfflineTrainer
    recipe.OfflineTrainer = Timed
    try:
        with tempfile.TemporaryDirectory() as tmp:
            recipe.train_run(cfg, Path(tmp) / "run", progress=False)
    finally:
        recipe.OfflineTrainer = original
    steps, wall = window["s1"] - window["s0"], window["t1"] - window["t0"]
    return {"steps": steps, "wall": wall, "steps_per_s": steps / wall,
            "steps_per_cpu_s": steps / max(window["c1"] - window["c0"], 1e-9), "threads": torch.get_num_threads()}


def measure(preset: str, threads: int, condition: str, args) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    spinner = subprocess.Popen([sys.executable, "-c", SPIN]) if condition == "busy" else None
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--child", preset, str(threads), "--seconds", str(args.seconds),
             "--warmup", str(args.warmup), "--dataset-root", args.dataset_root],
            env=env, capture_output=True, text=True, check=False,
        )
    finally:
        if spinner is not None:
            spinner.kill()
            spinner.wait()
    if out.returncode != 0:
        raise SystemExit(f"measurement {preset} {threads} thread(s) {condition} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["hopper-medium-small", "hopper-medium-base"],
                   help="presets to time (default: %(default)s)")
    p.add_argument("--threads", nargs="+", type=int, default=[1, 2], help="intra-op thread counts (default: %(default)s)")
    p.add_argument("--conditions", nargs="+", default=["quiet", "busy"], choices=("quiet", "busy"),
                   help="quiet, or beside one process spinning on a core (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="rounds, in alternating order (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=8.0, help="timed wall seconds per measurement (default: %(default)s)")
    p.add_argument("--warmup", type=int, default=10, help="steps before the timed window (default: %(default)s)")
    p.add_argument("--dataset-root", default=str(ROOT / "results" / "base" / "data"),
                   help="Minari root holding defog/hopper/medium-v0 (default: %(default)s)")
    p.add_argument("--child", nargs=2, metavar=("PRESET", "THREADS"), default=None,
                   help="internal: one measurement in this process, printed as JSON")
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child[0], int(args.child[1]), args.seconds, args.warmup, args.dataset_root)))
        return 0

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from machine import describe

    load = os.getloadavg()
    print(f"{describe(1).rsplit(';', 1)[0]}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at start; "
          f"{args.repeats} rounds of {args.seconds:g} s, alternating", flush=True)
    results: dict = {}
    for r in range(args.repeats):
        conds = args.conditions if r % 2 == 0 else list(reversed(args.conditions))
        threads = args.threads if r % 2 == 0 else list(reversed(args.threads))
        for cond in conds:
            for preset in args.presets:
                for t in threads:
                    m = measure(preset, t, cond, args)
                    results.setdefault((preset, t, cond), []).append(m)
                    print(f"  round {r} {preset:22s} {t} thread(s) {cond:5s} {m['steps_per_s']:7.2f} steps/s "
                          f"({m['steps']} steps in {m['wall']:.1f} s), {m['steps_per_cpu_s']:6.2f} steps/CPU-s",
                          flush=True)
    print(f"\n| preset | threads | {' | '.join(f'{c} steps/s' for c in args.conditions)} | "
          f"{' | '.join(f'{c} range' for c in args.conditions)} |")
    print("|---|---|" + "---|" * (2 * len(args.conditions)))
    for preset in args.presets:
        for t in args.threads:
            runs = [[m["steps_per_s"] for m in results[preset, t, c]] for c in args.conditions]
            med = " | ".join(f"{statistics.median(v):.1f}" for v in runs)
            rng = " | ".join(f"{min(v):.1f}-{max(v):.1f}" for v in runs)
            print(f"| {preset} | {t} | {med} | {rng} |")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
