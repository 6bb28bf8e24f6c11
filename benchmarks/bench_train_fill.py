"""Train-time cost of predicted fills: sampling DeFog windows with held frames against predicted ones.

``make_defog_buffer(..., placeholder="predicted")`` fills the dropped frames with the dynamics
model's rollouts through the dataset's actions: at each mask re-draw every dropped frame of the
dataset, ``max(span)`` batched model calls. This benchmark gives what that costs per mask draw
against ``placeholder="last"`` (held frames, no model call):

On the quickstart's dataset (Hopper medium, regenerated from the bundled policy, ``--data-steps``),
at the ``small`` preset's sampling (batch 32, K 20, a mask re-draw every 100 batches; ``--batch-size
64`` the ``base`` preset's) and drop rates 0.5 (main stage) and 0.8 (freeze-trunk stage). The
model is the ``defog dynamics`` recipe (3x256 SiLU; ``--ensemble-sizes``: 1 as the quickstart
trains, 5 the default), random weights (the cost does not depend on them). Each cell: seconds per
mask draw of 100 batches (``--draws`` draws), the median over ``--repeats`` rounds that alternate
the order; the ratio is against ``held`` in the same round.

Measured and not taken: computing only the frames the sampled windows read (and the steps their
rollouts pass through), each once per mask, was about 1-2x cheaper per draw with one network and
1.5-3x with five on this dataset (2x dearer on a 5000-step one), but a frame's value then
depends, at rounding level, on which batch computed it (a batched matmul rounds by its shape), so
a run resumed between two re-draws would not be bit-identical to the uninterrupted one
(``tests/trainers/test_recipe.py::test_resume_equals_uninterrupted[*-predicted_fills]``).

    python benchmarks/bench_train_fill.py [--data-steps N] [--batch-size 32] [--threads 1] [--draws 3] [--repeats 3]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import torch

CONTEXT, INTERVAL = 20, 100


def _seconds_per_draw(data, model, mode: str, rate: float, draws: int, seed: int, batch: int) -> float:
    from torchrl_defog.data import make_defog_buffer

    kw = {} if mode == "held" else dict(placeholder="predicted", predictor=model)
    rb = make_defog_buffer(data, context_len=CONTEXT, batch_size=batch, drop_rate=rate, update_interval=INTERVAL,
                           seed=seed, **kw)
    for _ in range(INTERVAL):  # the first mask draw and the buffer's set-up, not timed
        rb.sample()
    t0 = time.perf_counter()
    for _ in range(draws * INTERVAL):
        rb.sample()
    return (time.perf_counter() - t0) / draws


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data-steps", type=int, default=None, help="dataset size (default: the level's)")
    p.add_argument("--ensemble-sizes", type=int, nargs="+", default=[1, 5])
    p.add_argument("--rates", type=float, nargs="+", default=[0.5, 0.8])
    p.add_argument("--batch-size", type=int, default=32, help="32: the small preset's; 64: base's")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--draws", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)

    from machine import describe  # noqa: E402  (benchmarks/machine.py)
    from torchrl_defog.data import load_dataset
    from torchrl_defog.datasets import dataset_id_for, generate_dataset
    from torchrl_defog.modules import DynamicsModel

    torch.set_num_threads(args.threads)
    root = tempfile.mkdtemp()
    generate_dataset("hopper", "medium", steps=args.data_steps, out=root)
    data = load_dataset(dataset_id_for("hopper", "medium"), root=root)
    print(f"{describe(args.threads)}; {data.shape[0]} transitions; batch {args.batch_size}, K {CONTEXT}, "
          f"re-draw every {INTERVAL} batches; seconds per mask draw, median of {args.repeats} rounds")
    modes = ["held", "predicted"]
    print("| model | drop rate | held (s) | predicted (s) | predicted / held |")
    print("|---|---|---|---|---|")
    for members in args.ensemble_sizes:
        torch.manual_seed(0)
        model = DynamicsModel(data["observation"].shape[-1], data["action"].shape[-1], hidden=256, depth=3,
                              ensemble_size=members)
        for rate in args.rates:
            times = {m: [] for m in modes}
            for r in range(args.repeats):
                order = modes if r % 2 == 0 else modes[::-1]
                for m in order:
                    times[m].append(_seconds_per_draw(data, model, m, rate, args.draws, seed=r, batch=args.batch_size))
            med = {m: statistics.median(v) for m, v in times.items()}
            ratio = {m: statistics.median(a / h for a, h in zip(times[m], times["held"])) for m in modes}
            print(f"| {members} network{'s' if members > 1 else ''} | {rate} | {med['held']:.3f} | "
                  f"{med['predicted']:.3f} | {ratio['predicted']:.1f}x |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
