"""The offline stages on TorchRL's ``Trainer`` loop against the hand-written loop they replaced.

:class:`~torchrl_defog.trainers.OfflineTrainer` runs its steps in a ``torchrl.trainers.Trainer``
(an offline data source yielding one sampled batch per step, the package's update as TorchRL's
``OptimizationStepper``, the package's stages fired from TorchRL's). The rule it had to meet: at
most 5% of steps/s at the ``base`` preset, identical weights. Both contenders run the same
``defog train`` of a ``base`` preset (same data, model, loss, buffer, drop-mask refreshes,
freeze-trunk switch, log and checkpoint hooks) through :func:`~torchrl_defog.trainers.train_run`;
only ``train()`` differs:

- ``handwritten``: the package's former loop, kept here as the reference (a ``while`` loop over
  :meth:`~torchrl_defog.trainers.OfflineTrainer.optim_step` firing the ``post_step`` ops);
- ``torchrl``: the library's :class:`~torchrl_defog.trainers.OfflineTrainer` (TorchRL's loop);
- ``torchrl_logging``: the same with TorchRL's ``auto_log_optim_steps`` on (TorchRL's default:
  every step's losses appended to ``_log_dict``; the library turns it off).

Timed: ``trainer.train()`` alone (wall and process CPU s), medians over ``--repeats`` rounds in
alternating order; the final weights of every round are compared across contenders (an exact
match means the golden runs do not change).

    python benchmarks/bench_trainer_loop.py [--preset hopper-medium-base] [--steps 600]
        [--finetune-steps 200] [--repeats 4] [--threads 1]

Run it on a quiet machine (nothing else training) and name the CPU with its figures.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrl_defog.trainers import OfflineTrainer

ROOT = Path(__file__).resolve().parents[1]


class HandWrittenLoop(OfflineTrainer):
    """The loop the package had before its stages ran on TorchRL's (TorchRL hooks not fired)."""

    def train(self) -> None:
        t0, s0 = time.perf_counter(), self.step
        self._compile_modules()
        try:
            while self.step < self.total_steps and not self._stop_training:
                logs = self.optim_step()
                logs["steps_per_s"] = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
                self._last_logs = logs
                self._fire("post_step", self, logs)
            self.flush_checks()
        except KeyboardInterrupt:
            self.interrupted = True
        finally:
            self._uncompile()
            self._fire("end", self)


class TorchRLLogging(OfflineTrainer):
    def train(self) -> None:
        self.loop.auto_log_optim_steps = True
        super().train()


CONTENDERS = {"handwritten": HandWrittenLoop, "torchrl": OfflineTrainer, "torchrl_logging": TorchRLLogging}


def run_once(kind: str, cfg, out: Path) -> dict:
    from torchrl_defog.trainers import recipe

    cls = CONTENDERS[kind]
    timing = {}

    class Timed(cls):
        def train(self):
            w0, c0 = time.perf_counter(), time.process_time()
            super().train()
            timing.update(wall=time.perf_counter() - w0, cpu=time.process_time() - c0, steps=self.step)

    original = recipe.OfflineTrainer
    recipe.OfflineTrainer = Timed
    try:
        recipe.train_run(cfg, out, progress=False)
    finally:
        recipe.OfflineTrainer = original
    state = torch.load(out / "final.pt", weights_only=True, map_location="cpu")
    timing["weights"] = state["policy_state"]
    return timing


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="hopper-medium-base")
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--finetune-steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=4)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--contenders", nargs="+", default=["handwritten", "torchrl", "torchrl_logging"],
                   choices=list(CONTENDERS))
    p.add_argument("--dataset-root", default=str(ROOT / "results" / "base" / "data"))
    args = p.parse_args(argv)

    from torchrl_defog.configs import get_preset

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from machine import describe

    torch.set_num_threads(args.threads)
    cfg = get_preset(args.preset, dataset_root=args.dataset_root, logger="none", steps=args.steps,
                     finetune_steps=args.finetune_steps, eval_every=0, checkpoint_every=0,
                     num_threads=args.threads)
    print(f"{describe(args.threads)}; preset {args.preset}, "
          f"{args.steps} + {args.finetune_steps} steps, {args.repeats} rounds, alternating")
    results = {k: [] for k in args.contenders}
    reference = None
    identical = True
    for r in range(args.repeats):
        order = args.contenders if r % 2 == 0 else list(reversed(args.contenders))
        for kind in order:
            with tempfile.TemporaryDirectory() as tmp:
                t = run_once(kind, cfg, Path(tmp) / "run")
            if reference is None:
                reference = t["weights"]
            else:
                identical &= same_weights(reference, t["weights"])
            results[kind].append(t)
            print(f"  round {r} {kind:16s} {t['steps'] / t['wall']:7.2f} steps/s wall, "
                  f"{t['steps'] / t['cpu']:7.2f} steps/CPU-s", flush=True)
    base = statistics.median(t["steps"] / t["wall"] for t in results[args.contenders[0]])
    base_cpu = statistics.median(t["steps"] / t["cpu"] for t in results[args.contenders[0]])
    print(f"\n{'loop':16s} {'steps/s':>9s} {'ratio':>7s} {'steps/CPU-s':>12s} {'ratio':>7s}")
    for kind, ts in results.items():
        w = statistics.median(t["steps"] / t["wall"] for t in ts)
        c = statistics.median(t["steps"] / t["cpu"] for t in ts)
        print(f"{kind:16s} {w:9.2f} {w / base:7.3f} {c:12.2f} {c / base_cpu:7.3f}")
    print(f"final weights identical across loops and rounds: {identical}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
