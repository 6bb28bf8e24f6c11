"""Speed of FrameDropSampler next to TorchRL's plain SliceSampler, on the same storage.

A Hopper-shaped offline dataset (observation 11, action 3, TED keys) of ``--n`` transitions
(1M by default) in trajectories of 50-1000 steps. Measured, as medians over ``--repeats``
rounds in alternating order (each round times ``--calls`` calls of every contender):

- ``rb.sample()`` of a 256 x 20 batch through a ``TensorDictReplayBuffer``:
  * ``slice``: ``SliceSampler(slice_len=20, traj_key="episode", output_layout="batch_time",
    strict_length=False)``, TorchRL's stock way to get [B, T] windows with a mask;
  * ``slice_cached``: the same with ``cache_values=True`` (boundaries computed once);
  * ``defog``: ``FrameDropSampler`` + ``FrameDropStorage`` at drop rate 0.8, mask re-draws
    excluded (``update_interval=None``); ``defog_plain``: the sampler on the plain storage.
- the mask re-draw over the whole dataset (Bernoulli 0.8 and Markov(0.2, 0.9)).

Targets (issue 4): sampling at most 1.5x ``slice``; a re-draw under 100 ms.

Usage: ``python benchmarks/bench_sampler.py [--quick] [--n N] [--threads T]``
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.samplers import SliceSampler

from torchrl_defog import MarkovDrop
from torchrl_defog.data import FrameDropSampler, FrameDropStorage, add_trajectory_keys


def hopper_like(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    lengths = []
    while sum(lengths) < n:
        lengths.append(int(torch.randint(50, 1001, (), generator=g)))
    lengths[-1] -= sum(lengths) - n
    if lengths[-1] == 0:
        lengths.pop()
    lengths = torch.tensor(lengths)
    episode = torch.repeat_interleave(torch.arange(len(lengths)), lengths)
    last = torch.zeros(n, 1, dtype=torch.bool)
    last[lengths.cumsum(0) - 1] = True
    obs = torch.randn(n, 11, generator=g)
    data = TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, 3, generator=g) * 2 - 1,
            "episode": episode,
            "next": {
                "observation": obs + 0.01 * torch.randn(n, 11, generator=g),
                "reward": torch.rand(n, 1, generator=g),
                "done": last,
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": last.clone(),
            },
        },
        [n],
    )
    return add_trajectory_keys(data)


def time_calls(fn, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few repeats: a smoke test")
    parser.add_argument("--n", type=int, default=1_000_000, help="transitions in the dataset")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--context", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--calls", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.calls = 3, 10
    torch.set_num_threads(args.threads)
    B, K = args.batch, args.context

    data = hopper_like(args.n)
    plain = TensorStorage(data)
    storage = FrameDropStorage(data)  # the same TensorDict: one copy of the dataset

    def slice_rb(**kw):
        sampler = SliceSampler(
            slice_len=K, traj_key="episode", output_layout="batch_time", strict_length=False, **kw
        )
        return TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=B * K)

    def defog_rb(st):
        sampler = FrameDropSampler(K, drop_rate=0.8, update_interval=None, seed=0)
        return TensorDictReplayBuffer(storage=st, sampler=sampler, batch_size=B)

    contenders = {
        "slice": slice_rb(),
        "slice_cached": slice_rb(cache_values=True),
        "defog": defog_rb(storage),
        "defog_plain": defog_rb(plain),
    }
    for rb in contenders.values():  # warm-up (and the first mask draw)
        out = rb.sample()
        assert out.shape == (B, K), out.shape

    results = {name: [] for name in contenders}
    names = list(contenders)
    for r in range(args.repeats):
        order = names if r % 2 == 0 else names[::-1]
        for name in order:
            results[name].append(time_calls(contenders[name].sample, args.calls))

    sampler = contenders["defog"].sampler
    redraw = {}
    for label, proc in (("bernoulli(0.8)", None), ("markov(0.2,0.9)", MarkovDrop(0.2, 0.9))):
        if proc is not None:
            sampler.set_process(proc)
        times = [time_calls(sampler.draw_mask, 1) for _ in range(max(3, args.repeats))]
        redraw[label] = statistics.median(times)

    med = {k: statistics.median(v) for k, v in results.items()}
    print(f"dataset: {args.n} transitions, {int(data['episode'][-1]) + 1} trajectories; "
          f"batch {B} x {K}; torch threads {args.threads}; {args.repeats} rounds x {args.calls} calls")
    print(f"{'sampler':<14}{'median ms':>12}{'vs slice':>10}{'vs cached':>11}")
    for name, t in med.items():
        print(f"{name:<14}{t * 1e3:>12.3f}{t / med['slice']:>10.2f}{t / med['slice_cached']:>11.2f}")
    for label, t in redraw.items():
        print(f"mask re-draw {label:<17}{t * 1e3:>9.1f} ms")
    ok_sample = med["defog"] <= 1.5 * med["slice"]
    ok_redraw = max(redraw.values()) < 0.1
    print(f"targets: sample <= 1.5x slice: {'met' if ok_sample else 'MISSED'}; "
          f"re-draw < 100 ms: {'met' if ok_redraw else 'MISSED'}")


if __name__ == "__main__":
    main()
